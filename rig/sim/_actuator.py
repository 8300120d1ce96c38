"""The in-process simulated actuator: the real driver over a loop://-like transport with the firmware's own C behind it.

URL: ``sim://?lag_ms=30&max_speed_mm_s=20&load=0.1&breakaway=0.16&sag=0.08&backlash_mm=0.25&start_mm=5
&stall_at_mm=40&noise_um=33&pwm_noise_mv=5&pot_nonlin_pct=2&pot_shape=0&open_drift_mv_s=50&swap_motor=1
&calibrated=1&seed=0&delay_ms=0&baud=115200`` (all optional; the plant's defaults are the L16-P data sheet's,
docs/firmware.md).
:class:`SimActuator` is :class:`rig.hardware.SerialActuator`, so the protocol code under test is the code that
drives the real rig; behind the transport runs the firmware's C (rig/sim/_firmware_twin.py). The transport moves
bytes at the baud rate, steps the twin to ``clock.now()`` whenever the host reads or writes, and carries the
fault-injection hooks.
With a VirtualClock it runs synchronously (no threads, deterministic); with the monotonic clock in real time.
"""

from __future__ import annotations

import bisect
import math
import random
import threading
from collections import deque
from urllib.parse import parse_qsl, urlsplit

import serial

from rig.errors import ConfigError
from rig.hardware._clock import MonotonicClock
from rig.hardware._serial_actuator import SerialActuator
from rig.sim._firmware_twin import FirmwareTwin, PlantOptions
from rig.sim._sync_led import level_at

_TRANSPORT_OPTIONS = {"delay_ms": 0.0, "baud": 115200.0}
# (option, lowest, highest, what it is): the plant's physical sense, and 32 bits for the telemetry
_RANGES = (("lag_ms", 0, 10_000, "ms"), ("max_speed_mm_s", 0.1, 1000, "mm/s"), ("load", 0, 0.99, "fraction"),
           ("breakaway", 0, 1, "fraction"), ("sag", 0, 0.9, "fraction"), ("backlash_mm", 0, 10, "mm"),
           ("start_mm", -1000, 1000, "mm"), ("stall_at_mm", 0, 1000, "mm"), ("noise_um", 0, 10_000, "um"),
           ("noise_mv", 0, 1000, "mV"), ("pwm_noise_mv", 0, 1000, "mV"), ("pot_nonlin_pct", -10, 10, "%"),
           ("pot_bow_pct", -10, 10, "%"), ("pot_shape", 0, 2, "shape"), ("open_drift_mv_s", 0, 100_000, "mV/s"),
           ("swap_motor", 0, 1, "flag"), ("calibrated", 0, 1, "flag"), ("seed", 0, 2**32 - 1, "integer"),
           ("delay_ms", 0, 10_000, "ms"), ("baud", 300, 10_000_000, "baud"))


class SimTransport:
    """A pyserial-like port whose far end is a :class:`FirmwareTwin` (faults injectable, see the methods)."""

    def __init__(self, firmware: FirmwareTwin, clock, baud: float = 115200, delay_s: float = 0.0,
                 seed: int = 0) -> None:
        self.firmware = firmware
        self.clock = clock
        self.byte_s = 10.0 / baud          # 8N1: ten bit times a byte
        self.delay_s = delay_s             # extra latency each way (a slow USB adapter, a busy device)
        self.is_open = True
        self.timeout = 0.0
        self._lock = threading.RLock()
        self._rng = random.Random(seed)
        self._to_device: deque[tuple[float, bytes]] = deque()
        self._to_host: deque[tuple[float, bytes]] = deque()
        self._device_line_free_s = self._host_line_free_s = clock.now()
        self._vanished = False
        self._silent_until_s = float("-inf")
        self._drop = self._flip = self._truncate = self._drop_host = 0
        self.bytes_to_host = self.bytes_to_device = 0

    # --- fault injection -----------------------------------------------------------------------------------
    def inject_garbage(self, data: bytes) -> None:
        """Bytes on the line towards the host, now (noise, a stray banner)."""
        with self._lock:
            self._to_host.append((self.clock.now(), bytes(data)))

    def corrupt_next(self, n: int = 1) -> None:
        """Flip one random bit in each of the next n device frames."""
        self._flip += n

    def drop_next(self, n: int = 1) -> None:
        """Lose the next n device frames entirely."""
        self._drop += n

    def truncate_next(self, n: int = 1) -> None:
        """Cut the next n device frames short (their delimiter still arrives)."""
        self._truncate += n

    def drop_host_next(self, n: int = 1) -> None:
        """Lose the next n host writes before they reach the device."""
        self._drop_host += n

    def silence(self, duration_s: float) -> None:
        """The device sends nothing for duration_s (it still listens and runs)."""
        self._silent_until_s = self.clock.now() + duration_s

    def vanish(self) -> None:
        """The port disappears (USB unplugged): reads, writes and open() fail until :meth:`reappear`."""
        with self._lock:
            self._vanished = True
            self._to_host.clear()
            self._to_device.clear()

    def reappear(self) -> None:
        with self._lock:
            self._step()
            self._vanished = False

    def reset_firmware(self) -> None:
        """The AVR resets (brown-out, watchdog reset, DTR): the firmware reboots, the rod stays where it is."""
        with self._lock:
            self._step()
            self.firmware.boot(self.clock.now())

    # --- the pyserial-like interface -----------------------------------------------------------------------
    def sync(self) -> None:
        """Run the device up to clock.now() (it runs on even while the host is away or the port is gone)."""
        with self._lock:
            self._step()

    def open(self) -> None:
        self.sync()
        if self._vanished:
            raise serial.SerialException("sim port vanished")
        self.is_open = True

    def close(self) -> None:
        self.is_open = False

    def reset_input_buffer(self) -> None:
        with self._lock:
            self._step()
            self._to_host.clear()

    def write(self, data: bytes) -> int:
        with self._lock:
            self._step()       # the device runs on whatever happens to the port
            self._check()
            now = self.clock.now()
            self.bytes_to_device += len(data)
            if self._drop_host:
                self._drop_host -= 1
                return len(data)
            start = max(now, self._device_line_free_s)
            self._device_line_free_s = start + len(data) * self.byte_s
            self._to_device.append((self._device_line_free_s + self.delay_s, bytes(data)))
            return len(data)

    def read_timed(self) -> list[tuple[float, bytes]]:
        """The chunks that have arrived by now, each with its arrival time (non-blocking)."""
        with self._lock:
            self._step()
            self._check()
            now = self.clock.now()
            out = []
            while self._to_host and self._to_host[0][0] <= now:
                out.append(self._to_host.popleft())
            return out

    def read(self, size: int = 1) -> bytes:
        return b"".join(chunk for _, chunk in self.read_timed())

    def _check(self) -> None:
        if self._vanished or not self.is_open:
            raise serial.SerialException("sim port vanished" if self._vanished else "sim port is closed")

    # --- the far end ---------------------------------------------------------------------------------------
    def _bytes_for_device(self, t_s: float) -> bytes:
        parts = []
        while self._to_device and self._to_device[0][0] <= t_s:
            parts.append(self._to_device.popleft()[1])
        return b"".join(parts)

    def _next_for_device(self) -> float | None:
        return self._to_device[0][0] if self._to_device else None

    def _step(self) -> None:
        fw = self.firmware
        fw.advance_to(self.clock.now(), self._bytes_for_device, self._next_for_device)
        if not fw.outbox:
            return
        for t_emit, frame in fw.outbox:
            if t_emit < self._silent_until_s or self._vanished:
                continue
            if self._drop:
                self._drop -= 1
                continue
            if self._flip:
                self._flip -= 1
                i = self._rng.randrange(len(frame) - 1)
                frame = frame[:i] + bytes((frame[i] ^ (1 << self._rng.randrange(8)),)) + frame[i + 1:]
            elif self._truncate:
                self._truncate -= 1
                frame = frame[: max(1, (len(frame) - 1) // 2)] + b"\x00"
            start = max(t_emit, self._host_line_free_s)
            self._host_line_free_s = start + len(frame) * self.byte_s
            self.bytes_to_host += len(frame)
            self._to_host.append((self._host_line_free_s + self.delay_s, frame))
        fw.outbox.clear()


def parse_sim_url(url: str) -> tuple[PlantOptions, dict]:
    """Plant options and transport options from a ``sim://?key=value&...`` URL."""
    parts = urlsplit(url)
    plant_keys = set(PlantOptions.names())
    plant: dict = {}
    transport = dict(_TRANSPORT_OPTIONS)
    for key, value in parse_qsl(parts.query, keep_blank_values=True):
        if key not in plant_keys and key not in transport:
            known = ", ".join(sorted([*plant_keys, *transport]))
            raise ConfigError(f"unknown sim:// option {key!r} in {url!r}; known options: {known}")
        try:
            number = float(value)
        except ValueError:
            raise ConfigError(f"sim:// option {key}={value!r} in {url!r} is not a number") from None
        if not math.isfinite(number):
            raise ConfigError(f"sim:// option {key}={value!r} in {url!r} must be a finite number")
        if key in transport:
            transport[key] = number
        else:
            plant[key] = int(number) if key == "seed" else number
    for key, lo, hi, what in _RANGES:
        value = plant.get(key, transport.get(key))
        if value is not None and not lo <= value <= hi:
            raise ConfigError(f"sim:// option {key}={value!r} in {url!r} is out of range ({what}: {lo:g}..{hi:g})")
    if "pot_bow_pct" in plant and ("pot_nonlin_pct" in plant or "pot_shape" in plant):
        raise ConfigError(f"sim:// pot_bow_pct in {url!r} is pot_nonlin_pct with pot_shape=0: give one or the other")
    if "pot_shape" in plant and plant["pot_shape"] != int(plant["pot_shape"]):
        raise ConfigError(f"sim:// pot_shape={plant['pot_shape']!r} in {url!r} must be 0 (bow), 1 (s) or 2 (wave)")
    return PlantOptions(**plant), transport


class SimActuator(SerialActuator):
    """The SerialActuator driver over a :class:`SimTransport`. `.plant` and `.firmware` give the sim's truth."""

    def __init__(self, url: str = "sim://", clock=None, **kw) -> None:
        clock = clock or MonotonicClock()
        opts, topts = parse_sim_url(url)
        self.firmware = FirmwareTwin(opts, t0_s=clock.now())
        self.plant = self.firmware.plant
        self.transport = SimTransport(self.firmware, clock, baud=topts["baud"], delay_s=topts["delay_ms"] / 1000.0,
                                      seed=opts.seed)
        super().__init__(self.transport, source=url, clock=clock, **kw)

    def true_position_mm(self) -> float:
        """The simulated rod's position (a measuring reference for `rig actuator bringup --reference sim`)."""
        self.transport.sync()
        return self.plant.rod_um / 1000.0

    # --- the sync LED as the webcam twin sees it (rig.sim._webcam): sampled by its capture thread -----------
    def device_time(self, t_host_s: float) -> float:
        """The device's millis clock (s since its last boot) at rig-clock time ``t_host_s`` (the twin runs on the
        rig clock, so this is exact; a reset moves it)."""
        return float(t_host_s) - self.firmware.t_boot_s

    def led_state(self, t_device_s: float) -> bool:
        """D8 at device time ``t_device_s``: the pin's recorded edges as far as the twin has run, beyond that (a
        camera row exposed a few ms past the twin's last step) the firmware's documented code."""
        fw = self.firmware
        boot = fw.t_boot_s
        covered = getattr(fw, "t_s", -math.inf)     # read before the pin: every edge up to it is recorded
        t = float(t_device_s) + boot
        if t > covered:
            return bool(level_at(t_device_s))
        pin = fw.led_pin
        i = bisect.bisect_right(pin, (t, 2)) - 1
        return i >= 0 and pin[i][0] >= boot - 1e-9 and bool(pin[i][1])   # a boot leaves the pin dark
