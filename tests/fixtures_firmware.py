"""Firmware build and simavr harness helpers for tests (importable by any test module).

`build_firmware()` runs `make -C firmware`, `make -C firmware sim` once per session (raises with the make
output on failure); `start_harness(*options) -> (proc, pty_path)` starts firmware/sim/build/rig_simavr on the
built ELF; SIGUSR1 to `proc` resets the AVR. `harness` is a pytest fixture doing both and stopping it after.
Also a minimal hand-made frame codec (binascii.crc_hqx + cobs) so these tests do not depend on rig.hardware.
"""

from __future__ import annotations

import binascii
import contextlib
import fcntl
import os
import select
import shutil
import signal
import struct
import subprocess
import time
from pathlib import Path

import pytest
from cobs import cobs

ROOT = Path(__file__).resolve().parents[1]
FIRMWARE_DIR = ROOT / "firmware"
ELF = FIRMWARE_DIR / "build" / "rig_actuator.elf"
HARNESS = FIRMWARE_DIR / "sim" / "build" / "rig_simavr"

_build_result: tuple[bool, str] | None = None


class FirmwareBuildError(RuntimeError):
    """make failed; the message holds its output."""


def toolchain_missing() -> str | None:
    """Name of the first missing tool or library needed for the firmware and harness, or None."""
    for tool in ("make", "avr-gcc", "avr-g++", "avr-objcopy", "avr-size", "gcc"):
        if shutil.which(tool) is None:
            return tool
    if not Path("/usr/include/simavr/sim_avr.h").exists():
        return "libsimavr-dev (/usr/include/simavr/sim_avr.h)"
    return None


def skip_or_fail_without_toolchain() -> None:
    """Skip when the toolchain is missing, except under CI where that is a failure."""
    missing = toolchain_missing()
    if missing:
        message = f"firmware toolchain missing: {missing} (apt-get install gcc-avr avr-libc libsimavr-dev)"
        if os.environ.get("CI"):
            pytest.fail(message)
        pytest.skip(message)


def run_make(*targets: str) -> subprocess.CompletedProcess:
    """make in firmware/, one at a time across processes (pytest-xdist workers build and run it in parallel)."""
    with open(FIRMWARE_DIR / ".make.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        return subprocess.run(["make", "-C", str(FIRMWARE_DIR), *targets], capture_output=True, text=True)


def build_firmware() -> str:
    """Build the firmware ELF and the harness once per session; return make's output, raise on failure."""
    global _build_result
    if _build_result is None:
        out = []
        ok = True
        for targets in ((), ("sim",)):
            proc = run_make(*targets)
            out.append(proc.stdout + proc.stderr)
            if proc.returncode != 0:
                ok = False
                break
        _build_result = (ok, "\n".join(out))
    ok, output = _build_result
    if not ok:
        raise FirmwareBuildError(f"make -C firmware failed:\n{output}")
    return output


def start_harness(*options: str, timeout_s: float = 10.0) -> tuple[subprocess.Popen, str]:
    """Start rig_simavr on the built firmware with plant options; return (process, pty path)."""
    build_firmware()
    proc = subprocess.Popen(
        [str(HARNESS), str(ELF), *options],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,   # a session (and scheduler autogroup) of its own, as rig starts it
    )
    from rig.hardware._open import twin_priority
    twin_priority(proc.pid)   # the simulated Uno ahead of the tests' load, as a real one has its own CPU
    ready, _, _ = select.select([proc.stdout], [], [], timeout_s)
    line = proc.stdout.readline() if ready else ""
    if not line.startswith("PTY "):
        stop_harness(proc)
        err = proc.stderr.read() if proc.stderr else ""
        raise RuntimeError(f"rig_simavr did not print its PTY line (got {line!r}); stderr: {err}")
    return proc, line.split(None, 1)[1].strip()


def stop_harness(proc: subprocess.Popen) -> None:
    """SIGTERM, then SIGKILL if it does not exit."""
    if proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(timeout=5)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


@contextlib.contextmanager
def running_harness(*options: str):
    """`with running_harness("--load", "0.2") as (proc, pty): ...` stops the harness however it ends."""
    skip_or_fail_without_toolchain()
    proc, pty = start_harness(*options)
    try:
        yield proc, pty
    finally:
        stop_harness(proc)


@pytest.fixture
def harness():
    """A running harness with the default plant (rod at 5 mm): (proc, pty_path)."""
    with running_harness("--start-mm", "5") as running:
        yield running


# --- a minimal frame codec, written from docs/protocol.md -------------------------------------------------

CMD_HELLO, CMD_HOME, CMD_MOVE, CMD_STOP, CMD_ESTOP = 0x01, 0x02, 0x03, 0x04, 0x05
CMD_SET_LIMITS, CMD_SET_GAINS, CMD_STATUS, CMD_HEARTBEAT, CMD_CLEAR_FAULT = 0x06, 0x07, 0x08, 0x09, 0x0A
CMD_SET_WATCHDOG, CMD_SET_TELEMETRY = 0x0B, 0x0C
MSG_ACK, MSG_HELLO, MSG_TELEMETRY, MSG_EVENT = 0x80, 0x81, 0x82, 0x83


def encode_frame(msg_type: int, seq: int, payload: bytes = b"") -> bytes:
    body = bytes([msg_type, seq & 0xFF]) + payload
    crc = binascii.crc_hqx(body, 0xFFFF)
    return cobs.encode(body + struct.pack("<H", crc)) + b"\x00"


def decode_frame(encoded: bytes) -> tuple[int, int, bytes] | None:
    """(type, seq, payload) of one encoded frame without its delimiter, or None if it is damaged."""
    try:
        raw = cobs.decode(encoded)
    except cobs.DecodeError:
        return None
    if len(raw) < 4 or binascii.crc_hqx(raw[:-2], 0xFFFF) != struct.unpack("<H", raw[-2:])[0]:
        return None
    return raw[0], raw[1], raw[2:-2]


def parse_telemetry(payload: bytes) -> dict:
    t_ms, pos, target, out, state, faults, adc = struct.unpack("<IiihBBH", payload)
    return dict(t_ms=t_ms, position_um=pos, target_um=target, output=out, state=state, faults=faults, adc=adc)


class FrameReader:
    """Split a serial stream into decoded device frames (type, seq, payload, arrival time).

    `bad` counts damaged frames after the first good one; a damaged first frame is only the tail of a frame
    that was on the wire when the port was opened (pyserial flushes input on open), counted in `bad_leading`.
    """

    def __init__(self, port):
        self.port = port
        self.buffer = b""
        self.bad = 0
        self.bad_leading = 0
        self.good = 0

    def read(self, timeout_s: float) -> list[tuple[int, int, bytes, float]]:
        frames = []
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            chunk = self.port.read(self.port.in_waiting or 1)
            now = time.monotonic()
            self.buffer += chunk
            while b"\x00" in self.buffer:
                encoded, self.buffer = self.buffer.split(b"\x00", 1)
                if not encoded:
                    continue
                frame = decode_frame(encoded)
                if frame is None:
                    if self.good:
                        self.bad += 1
                    else:
                        self.bad_leading += 1
                else:
                    self.good += 1
                    frames.append((*frame, now))
            if frames and not chunk:
                break
        return frames
