"""open_port_actuator(url): the driver of a real port or of the real firmware in simavr, by URL scheme.

  serial:///dev/ttyUSB0 or /dev/ttyUSB0   a real Arduino running firmware/rig_actuator (115200 8N1)
  (sim:// is the in-process twin: rig.devices.open_actuator opens it and all of these)
  simavr://?lag-ms=30&start-mm=5          the real firmware ELF in simavr (firmware/sim/build/rig_simavr), options
                                          passed to the harness as --key value
  socket://host:port, rfc2217://, loop:// any other pyserial URL
"""

from __future__ import annotations

import bisect
import os
import select
import shutil
import subprocess
import tempfile
import threading
from importlib import resources
import time
from pathlib import Path
from urllib.parse import parse_qsl, urlsplit

import serial
import serial.tools.list_ports

from rig.errors import DeviceUnavailable
from rig.hardware._protocol_codes import BAUD
from rig.hardware._serial_actuator import SerialActuator, require_real_clock

_CHECKOUT_FIRMWARE = Path(__file__).resolve().parents[2] / "firmware"
_PYSERIAL_SCHEMES = ("socket", "rfc2217", "loop", "spy", "hwgrep", "alt", "cp2110")


def list_ports() -> list[dict]:
    """The serial ports on this machine: device, description, hwid."""
    return [{"device": p.device, "description": p.description, "hwid": p.hwid}
            for p in sorted(serial.tools.list_ports.comports(), key=lambda p: p.device)]


def open_port_actuator(url: str, clock=None, **kw) -> SerialActuator:
    """The driver of a real port (a device path, serial://, a pyserial URL) or of the real firmware in simavr
    (simavr://). The in-process twin (sim://) lives in rig.sim: ``rig.devices.open_actuator`` picks either."""
    scheme = urlsplit(url).scheme if "://" in url else ""
    if scheme == "sim":
        raise DeviceUnavailable(f"{url!r} is the in-process twin: open it with rig.devices.open_actuator")
    require_real_clock(clock, url)
    if scheme == "simavr":
        return _open_simavr(url, clock, **kw)
    if scheme in ("serial", ""):
        path = urlsplit(url).path if scheme else url
        return SerialActuator(_open_serial(path, url), source=url if scheme else f"serial://{path}", clock=clock, **kw)
    if scheme in _PYSERIAL_SCHEMES:
        try:
            port = serial.serial_for_url(url, baudrate=BAUD, timeout=0.005)
        except (serial.SerialException, ValueError) as exc:
            raise DeviceUnavailable(f"cannot open {url!r}: {exc}") from None
        return SerialActuator(port, source=url, clock=clock, **kw)
    raise DeviceUnavailable(f"unknown actuator URL scheme {scheme!r} in {url!r}; use serial://PATH, a device "
                            "path, sim://, simavr:// or a pyserial URL")


def _open_serial(path: str, url: str) -> serial.Serial:
    try:
        return serial.Serial(path, BAUD, timeout=0.005, write_timeout=1.0, exclusive=True)
    except (serial.SerialException, OSError, ValueError) as exc:
        reason = getattr(exc, "strerror", None) or str(exc)
        raise DeviceUnavailable(f"cannot open serial port {path!r} ({reason}); {_port_fix(exc, reason)}") from None


def _port_fix(exc: BaseException, reason: str) -> str:
    """What to do about a port that would not open, from the OS error (docs/bringup.md, step 0)."""
    import errno
    code = getattr(exc, "errno", None)
    text = str(reason).lower()
    if code == errno.EACCES or "permission denied" in text:
        return ("add yourself to the dialout group (sudo usermod -aG dialout $USER, then log out and in); "
                "see docs/bringup.md")
    if code == errno.EBUSY or "busy" in text or "lock" in text:
        return ("another program has the port (a serial monitor, ModemManager: "
                "sudo systemctl disable --now ModemManager)")
    ports = ", ".join(p["device"] for p in list_ports()) or "none found"
    return f"ports on this machine: {ports}"


def firmware_dir() -> Path:
    """The firmware sources to build and run: ``firmware/`` of a source checkout, else (an installed wheel) a
    copy of the sources shipped in the package (``rig/_firmware``) under the user's cache, where make may write."""
    if (_CHECKOUT_FIRMWARE / "Makefile").is_file():
        return _CHECKOUT_FIRMWARE
    shipped = resources.files("rig").joinpath("_firmware")
    if not shipped.joinpath("Makefile").is_file():
        raise DeviceUnavailable("the firmware sources are not installed with this rig; reinstall it "
                                "(pip install rml-glove-rig) or work from a source checkout")
    from rig import version
    # keyed by the sources' content too: a reinstalled wheel of the same version with other sources must not
    # build from a stale copy
    cache = (Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "rig"
             / f"firmware-{version()}-{_sources_digest(shipped)}")
    if not (cache / "Makefile").is_file():
        cache.parent.mkdir(parents=True, exist_ok=True)
        tmp = Path(tempfile.mkdtemp(prefix=".firmware-", dir=cache.parent))
        with resources.as_file(shipped) as src:
            shutil.copytree(src, tmp, dirs_exist_ok=True)
        try:
            tmp.rename(cache)
        except OSError:   # another process got there first
            shutil.rmtree(tmp, ignore_errors=True)
    return cache


def _sources_digest(root) -> str:
    """A short hash of every shipped firmware file's path and bytes (build outputs are not shipped)."""
    import hashlib
    h = hashlib.sha256()
    stack = [(root, "")]
    while stack:
        node, rel = stack.pop()
        for child in sorted(node.iterdir(), key=lambda c: c.name):
            name = f"{rel}/{child.name}"
            if child.is_dir():
                stack.append((child, name))
            elif child.is_file():
                h.update(name.encode() + b"\0" + child.read_bytes() + b"\0")
    return h.hexdigest()[:12]


def firmware_paths() -> tuple[Path, Path]:
    """(firmware ELF, simavr harness) as ``make -C firmware`` and ``make -C firmware sim`` build them."""
    root = firmware_dir()
    return root / "build" / "rig_actuator.elf", root / "sim" / "build" / "rig_simavr"


class _SimavrActuator(SerialActuator):
    """SerialActuator on the pty of a simavr harness it started; close() also stops the harness.

    The harness's truth is readable: :meth:`true_position_mm` (the plant's rod, a measuring reference for
    `rig actuator bringup --reference sim`) and :meth:`led_pin_edges` (D8 as the simulated pin saw it)."""

    def __init__(self, port, source, proc, clock=None, truth_dir: Path | None = None, **kw) -> None:
        super().__init__(port, source, clock=clock, **kw)
        self.process = proc
        self._truth_dir = truth_dir
        self._led_log: list[tuple[float, int]] = []
        self._led_log_pos = 0
        self._led_log_lock = threading.Lock()

    def true_position_mm(self) -> float:
        """The simulated rod's position (the harness rewrites its truth file every 10 ms of simulated time)."""
        if self._truth_dir is None:
            raise DeviceUnavailable(f"{self.source}: the harness was started without a truth file")
        for _ in range(50):
            try:
                fields = (self._truth_dir / "truth").read_text().split()
                return float(fields[1])
            except (OSError, ValueError, IndexError):   # not written yet, or read mid-write: try again
                time.sleep(0.01)
        raise DeviceUnavailable(f"{self.source}: the harness's truth file is unreadable")

    def led_pin_edges(self) -> list[tuple[float, int]]:
        """(t_ms since the last AVR reset, level) of every D8 edge the simulated pin made."""
        if self._truth_dir is None:
            return []
        try:
            lines = (self._truth_dir / "led").read_text().splitlines()
        except OSError:
            return []
        out = []
        for line in lines:
            parts = line.split()
            if len(parts) == 2:
                out.append((float(parts[0]), int(parts[1])))
        return out

    # --- the sync LED as the webcam twin sees it (rig.sim._webcam), from the harness's --led-log ---------------
    def device_time(self, t_host_s: float) -> float:
        """The device's millis clock (s) at host time ``t_host_s``: the harness runs the AVR against the host's
        monotonic clock, so through the smallest host − device difference of the last few telemetry frames, less
        a frame's time on the wire (it is stamped before it is sent)."""
        from rig.hardware._messages import wire_s
        from rig.hardware._protocol_codes import Message
        with self._lock:
            # the last few (80 ms): simavr on a busy machine runs the AVR slower than real time, in jumps
            offsets = [tel.t_host_s - tel.t_device_s for _, tel in list(self._recent)[-4:]]
        if offsets:
            self._led_offset_s = min(offsets) - wire_s(Message.TELEMETRY, BAUD)
        return float(t_host_s) - getattr(self, "_led_offset_s", 0.0)

    def led_state(self, t_device_s: float) -> bool:
        """D8 at device time ``t_device_s`` (since the last AVR reset), from the harness's LED log (AVR cycle time);
        the log is re-read as it grows."""
        edges = self._led_log_edges()
        i = bisect.bisect_right(edges, (float(t_device_s), 2)) - 1
        return i >= 0 and bool(edges[i][1])

    def _led_log_edges(self) -> list[tuple[float, int]]:
        """(t_device_s, level) of the D8 edges since the last AVR reset, parsed incrementally."""
        with self._led_log_lock:
            if self._truth_dir is None:
                return self._led_log
            try:
                with open(self._truth_dir / "led", "rb") as f:
                    f.seek(self._led_log_pos)
                    data = f.read()
            except OSError:
                return self._led_log
            end = data.rfind(b"\n") + 1            # whole lines only: the harness may be mid-write
            self._led_log_pos += end
            edges = list(self._led_log)
            for line in data[:end].decode(errors="replace").splitlines():
                parts = line.split()
                try:
                    t, level = float(parts[0]) / 1000.0, int(parts[1])
                except (ValueError, IndexError):
                    continue
                if edges and t < edges[-1][0]:      # an AVR reset: its clock starts again
                    edges = []
                edges.append((t, level))
            self._led_log = edges                   # replaced, never mutated: readers in other threads are safe
            return edges

    def reset_device(self) -> None:
        """Reset the simulated AVR (the harness resets it on SIGUSR1)."""
        import signal
        self.process.send_signal(signal.SIGUSR1)

    def close(self) -> None:
        try:
            super().close()
        finally:
            stop_process(self.process)
            if self._truth_dir is not None:
                shutil.rmtree(self._truth_dir, ignore_errors=True)


def twin_priority(pid: int) -> None:
    """A real Uno has a CPU of its own, and so has a real camera; a twin emulating one in real time (the simavr
    harness, the sim camera's render processes) gets ahead of the host's work (nice -10) so a loaded machine does
    not stall the simulated device. Needs root (or CAP_SYS_NICE); else as is.

    The harness runs in a session of its own, and with the kernel's autogroup scheduling (Debian's default) a
    process's nice only ranks it inside its session's group: across sessions the CPU is shared by group, so a
    CPU-bound process in another terminal halves the harness whatever its nice. The group's own nice
    (/proc/PID/autogroup) is what ranks it against the others."""
    try:
        os.setpriority(os.PRIO_PROCESS, pid, -10)
    except (PermissionError, OSError, AttributeError):
        return
    try:
        if os.getsid(pid) != pid:
            return    # not a session leader: its group is the caller's, which must not be raised with it
        with open(f"/proc/{pid}/autogroup", "w") as fh:
            fh.write("-10")
    except OSError:   # no autogroup support (or not allowed): the process nice is all there is
        pass


def start_harness(options: list[str], elf: Path | None = None, harness: Path | None = None,
                  timeout_s: float = 10.0) -> tuple[subprocess.Popen, str]:
    """Start the simavr harness and return (process, pty path) from its first stdout line."""
    if elf is None or harness is None:
        default_elf, default_harness = firmware_paths()
        elf, harness = elf or default_elf, harness or default_harness
    for path, make in ((harness, "make -C firmware sim"), (elf, "make -C firmware")):
        if not path.exists():
            raise DeviceUnavailable(f"{path} is missing; build it with `{make}` (or run `rig firmware sim`)")
    # stderr goes to a file: an unread pipe would fill up and stall the harness.
    log = tempfile.TemporaryFile(mode="w+")
    proc = subprocess.Popen([str(harness), str(elf), *options], stdout=subprocess.PIPE, stderr=log, text=True,
                            start_new_session=True)
    twin_priority(proc.pid)
    ready, _, _ = select.select([proc.stdout], [], [], timeout_s)
    line = proc.stdout.readline().strip() if ready else ""
    if not line.startswith("PTY "):
        stop_process(proc)
        log.seek(0)
        err = log.read().strip().splitlines()
        raise DeviceUnavailable(f"simavr harness did not print 'PTY <path>' within {timeout_s:g} s (got {line!r}; "
                                f"{err[-1] if err else 'no stderr'})")
    log.close()
    return proc, line.split(None, 1)[1]


def stop_process(proc: subprocess.Popen) -> None:
    if proc.poll() is None:
        proc.terminate()
        try:
            proc.wait(timeout=3)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
    if proc.stdout:
        proc.stdout.close()


def _open_simavr(url: str, clock, **kw) -> SerialActuator:
    import os
    options: list[str] = []
    for key, value in parse_qsl(urlsplit(url).query, keep_blank_values=True):
        if key == "log" and value and os.path.lexists(value):
            # The harness opens its plant log with fopen("w"): a URL from a config must never replace a file.
            raise DeviceUnavailable(f"simavr:// log={value!r} exists; the plant log is only written to a new file "
                                    "(name one that does not exist)")
        options += [f"--{key.replace('_', '-')}"] + ([value] if value else [])
    # The harness rewrites its truth file every 10 ms of simulated time from its main loop: on a disk, a busy
    # machine's writeback throttling can hold such a write for a fraction of a second, and the simulated Uno
    # falls silent (a "lost link"). In memory (tmpfs) where there is one.
    shm = Path("/dev/shm")
    truth_dir = Path(tempfile.mkdtemp(prefix="rig-simavr-", dir=shm if shm.is_dir() and os.access(shm, os.W_OK)
                                      else None))
    options += ["--truth", str(truth_dir / "truth"), "--led-log", str(truth_dir / "led")]
    try:
        proc, pty = start_harness(options)
    except BaseException:
        shutil.rmtree(truth_dir, ignore_errors=True)
        raise
    try:
        port = serial.Serial(pty, BAUD, timeout=0.005, write_timeout=1.0)
    except (serial.SerialException, OSError) as exc:
        stop_process(proc)
        shutil.rmtree(truth_dir, ignore_errors=True)
        raise DeviceUnavailable(f"cannot open the simavr pty {pty!r}: {exc}") from None
    return _SimavrActuator(port, url, proc, clock=clock, truth_dir=truth_dir, **kw)
