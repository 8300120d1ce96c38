"""The in-process twin: the firmware's own C (firmware/rig_actuator) compiled for the host, over the shared plant.

``firmware/twin`` builds ``librig_twin.so`` from protocol.c, controller.c, calibration.c, sync_led.c, cobs.c and the
plant the simavr harness uses (firmware/sim/plant.c) with a host HAL (firmware/twin/host_hal.c): a virtual millisecond
clock stepped 1 ms per control tick as the sketch's loop, the pot read as the mean of ~9 noisy 10-bit conversions per
millisecond, the H-bridge drive gated by STBY into the plant, UART byte queues, the LED pin's edges with their device
time, and a 1 kB EEPROM that survives a reset. :class:`FirmwareTwin` loads it with ctypes (built on demand with gcc)
and gives the transport (rig/sim/_actuator.py) what it needs: bytes in, frames out with their times, the truth.

It has no clock of its own: the transport calls :meth:`FirmwareTwin.advance_to` with the host clock's time and feeds
it bytes, so it runs in real or virtual time alike.
"""

from __future__ import annotations

import bisect
import ctypes
import math
import shutil
import subprocess
import threading
from dataclasses import dataclass, fields
from pathlib import Path

from rig.errors import RigError
from rig.hardware._protocol_codes import Fault, State

CAL_MAX_POINTS = 12                 # rig_config.h RIG_CAL_MAX_POINTS
POT_SHAPES = {0: "bow", 1: "s", 2: "wave"}   # plant.h PLANT_POT_*
_BATCH_MS = 1000                    # the longest run of milliseconds between two collections of device bytes


class _Params(ctypes.Structure):     # plant.h plant_params_t
    _fields_ = [(name, ctypes.c_double) for name in (
        "stroke_mm", "max_speed_mm_s", "lag_s", "backlash_mm", "load", "breakaway", "sag", "stall_at_mm",
        "noise_mv", "pwm_noise_mv", "pot_mv_at_0", "pot_mv_at_stroke", "pot_nonlin_pct")] + [
        ("pot_shape", ctypes.c_int), ("open_drift_mv_s", ctypes.c_double), ("swap_motor", ctypes.c_int),
        ("seed", ctypes.c_uint32)]


class _Truth(ctypes.Structure):      # twin.h twin_truth_t
    _fields_ = [("rod_mm", ctypes.c_double), ("motor_mm", ctypes.c_double), ("speed_mm_s", ctypes.c_double),
                ("now_ms", ctypes.c_uint32), ("last_host_ms", ctypes.c_uint32),
                ("position_um", ctypes.c_int32), ("target_um", ctypes.c_int32), ("min_um", ctypes.c_int32),
                ("max_um", ctypes.c_int32), ("max_speed_um_s", ctypes.c_uint32), ("output", ctypes.c_int16),
                ("adc_x16", ctypes.c_uint16), ("watchdog_ms", ctypes.c_uint16), ("telemetry_ms", ctypes.c_uint16),
                ("state", ctypes.c_uint8), ("faults", ctypes.c_uint8), ("enable", ctypes.c_uint8),
                ("led", ctypes.c_uint8), ("cal_count", ctypes.c_uint8), ("sensor_open", ctypes.c_uint8),
                ("frames_ok", ctypes.c_uint16), ("duplicates", ctypes.c_uint16), ("bad_crc", ctypes.c_uint16),
                ("bad_cobs", ctypes.c_uint16), ("too_short", ctypes.c_uint16), ("too_long", ctypes.c_uint16),
                ("kp", ctypes.c_float), ("ki", ctypes.c_float), ("kd", ctypes.c_float)]


_lib = None
_lib_lock = threading.Lock()


def twin_library_path() -> Path:
    from rig.hardware._open import firmware_dir
    return firmware_dir() / "twin" / "build" / "librig_twin.so"


def _build(twin_dir: Path) -> None:
    """``make -C firmware/twin`` (up to date: nothing happens); a clear one-line error without a C compiler."""
    lib = twin_dir / "build" / "librig_twin.so"
    missing = [tool for tool in ("make", "gcc") if shutil.which(tool) is None]
    if missing:
        if lib.exists():
            return   # built before; no toolchain to check it is current
        raise RigError(f"cannot build the in-process twin ({lib}): {', '.join(missing)} not found; install a C "
                       "compiler (apt-get install build-essential)")
    import fcntl
    with open(twin_dir.parent / ".make.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)   # one make at a time: parallel runs or test workers share the tree
        proc = subprocess.run(["make", "-s", "-C", str(twin_dir)], capture_output=True, text=True)
    if proc.returncode != 0:
        tail = (proc.stderr or proc.stdout).strip().splitlines()[-1:] or ["no output"]
        raise RigError(f"make -C {twin_dir} failed: {tail[0]}")


def library() -> ctypes.CDLL:
    """The twin's shared library, built on demand (once per process) and loaded."""
    global _lib
    with _lib_lock:
        if _lib is None:
            path = twin_library_path()
            _build(path.parent.parent)
            lib = ctypes.CDLL(str(path))
            P, T, U8, U16, U32 = ctypes.POINTER, ctypes.c_void_p, ctypes.c_uint8, ctypes.c_uint16, ctypes.c_uint32
            sig = {
                "plant_default_params": (None, [P(_Params)]),
                "twin_create": (T, [P(_Params), ctypes.c_double]),
                "twin_destroy": (None, [T]), "twin_reset": (None, [T]), "twin_poll": (None, [T]),
                "twin_feed": (ctypes.c_size_t, [T, ctypes.c_char_p, ctypes.c_size_t]),
                "twin_step": (U32, [T, U32]),
                "twin_take": (ctypes.c_size_t, [T, P(U8), P(U32), ctypes.c_size_t]),
                "twin_take_led": (ctypes.c_size_t, [T, P(U32), P(U8), ctypes.c_size_t]),
                "twin_truth": (None, [T, P(_Truth)]),
                "twin_rod_at": (ctypes.c_double, [T, ctypes.c_double]),
                "twin_calibration": (U8, [T, P(U16), P(U16)]),
                "twin_eeprom_calibration": (U8, [T, P(U16), P(U16)]),
                "twin_set_sensor_open": (None, [T, ctypes.c_int]),
                "twin_bringup_table": (None, [T, ctypes.POINTER(ctypes.c_uint16), ctypes.POINTER(ctypes.c_uint16)]),
                "twin_sizeof_truth": (ctypes.c_size_t, []), "twin_sizeof_params": (ctypes.c_size_t, []),
            }
            for name, (res, args) in sig.items():
                fn = getattr(lib, name)
                fn.restype, fn.argtypes = res, args
            if lib.twin_sizeof_truth() != ctypes.sizeof(_Truth) or lib.twin_sizeof_params() != ctypes.sizeof(_Params):
                raise RigError(f"{path} does not match rig/sim/_firmware_twin.py (rebuild: make -C firmware twin)")
            _lib = lib
        return _lib


def default_params() -> _Params:
    """The plant's defaults (plant.c plant_default_params: the L16-P data sheet, each with its source)."""
    p = _Params()
    library().plant_default_params(ctypes.byref(p))
    return p


@dataclass
class PlantOptions:
    """Actuator physics (the `sim://` URL options of the same names). None: the plant's default (plant.c, from the
    Actuonix L16 data sheet; docs/firmware.md)."""

    lag_ms: float | None = None          # motor speed time constant
    max_speed_mm_s: float | None = None  # speed at full drive, no load
    load: float | None = None            # fraction of full drive eaten by the running friction/load
    breakaway: float | None = None       # fraction of full drive needed to start from rest (stiction)
    sag: float | None = None             # fraction of the speed lost at full drive (supply and driver sag)
    backlash_mm: float | None = None     # play between screw and rod
    start_mm: float = 5.0                # rod position at power-up
    stall_at_mm: float | None = None     # a hard obstacle the rod cannot pass
    noise_um: float | None = None        # pot noise per conversion (1 sigma, on the rod), motor off
    noise_mv: float | None = None        # the same in mV at the wiper (noise_um wins if both are given)
    pwm_noise_mv: float | None = None    # rms noise added at full PWM duty
    pot_nonlin_pct: float | None = None  # the pot's peak deviation from a line, % of its span ...
    pot_shape: float | None = None       # ... of this shape: 0 bow 4u(1-u), 1 sin(2 pi u), 2 sin(4 pi u)
    pot_bow_pct: float | None = None     # pot_nonlin_pct with shape 0 (the wiper reads this % high mid-stroke)
    open_drift_mv_s: float | None = None  # an open wiper's drift towards 0 V
    swap_motor: float = 0.0              # 1: the motor leads swapped at the bridge (the rod runs the wrong way)
    calibrated: float = 0.0              # 1: bring-up done: a 12-point feedback calibration in the EEPROM
    seed: int = 0

    def params(self) -> _Params:
        p = default_params()
        span_mv_per_um = (p.pot_mv_at_stroke - p.pot_mv_at_0) / (p.stroke_mm * 1000.0)
        for name, value in (("lag_s", None if self.lag_ms is None else self.lag_ms / 1000.0),
                            ("max_speed_mm_s", self.max_speed_mm_s), ("load", self.load),
                            ("breakaway", self.breakaway), ("sag", self.sag), ("backlash_mm", self.backlash_mm),
                            ("noise_mv", self.noise_mv), ("pwm_noise_mv", self.pwm_noise_mv),
                            ("pot_nonlin_pct", self.pot_nonlin_pct), ("open_drift_mv_s", self.open_drift_mv_s)):
            if value is not None:
                setattr(p, name, float(value))
        if self.noise_um is not None:
            p.noise_mv = self.noise_um * span_mv_per_um
        if self.pot_shape is not None:
            p.pot_shape = int(self.pot_shape)
        if self.pot_bow_pct is not None:
            p.pot_nonlin_pct, p.pot_shape = float(self.pot_bow_pct), 0
        p.stall_at_mm = -1.0 if self.stall_at_mm is None else float(self.stall_at_mm)
        p.swap_motor = 1 if self.swap_motor else 0
        p.seed = int(self.seed) & 0xFFFFFFFF
        return p

    @classmethod
    def names(cls) -> list[str]:
        return [f.name for f in fields(cls)]


class TwinPlant:
    """The plant's truth, read from the twin (positions in um as the Python model had them)."""

    def __init__(self, twin: "FirmwareTwin") -> None:
        self._twin = twin
        self.opts = twin.opts

    @property
    def rod_um(self) -> float:
        return self._twin.truth().rod_mm * 1000.0

    def rod_um_at(self, t_s: float) -> float:
        """The rod at model time ``t_s``: what a camera exposed at ``t_s`` sees. Up to a millisecond past the twin's
        last step it is extrapolated, up to 254 ms before it read from the twin's history (a camera thread that
        reached the exposure late). ``rod_um`` is the rod at the last whole millisecond."""
        tw = self._twin
        return library().twin_rod_at(tw._h, (t_s - tw.t_boot_s) * 1000.0 - tw._now_ms) * 1000.0

    @property
    def screw_um(self) -> float:
        return self._twin.truth().motor_mm * 1000.0

    @property
    def speed_um_s(self) -> float:
        return self._twin.truth().speed_mm_s * 1000.0

    @property
    def sensor_open(self) -> bool:
        return bool(self._twin.truth().sensor_open)

    @sensor_open.setter
    def sensor_open(self, value: bool) -> None:
        library().twin_set_sensor_open(self._twin._h, 1 if value else 0)


class FirmwareTwin:
    """The firmware's C, stepped by the transport. `outbox` holds (time_s, frame bytes) it sent; `led_pin` the
    (model time s, level) of every D8 edge; `t_boot_s` the model time of the last boot or reset."""

    def __init__(self, opts: PlantOptions, t0_s: float = 0.0) -> None:
        self._lib = lib = library()
        self.opts = opts
        start_mm = min(max(float(opts.start_mm), 0.0), 50.0)
        self._h = lib.twin_create(ctypes.byref(opts.params()), start_mm)
        if not self._h:
            raise RigError("the in-process twin could not be created (out of memory)")
        self.plant = TwinPlant(self)
        self.outbox: list[tuple[float, bytes]] = []
        self.led_pin: list[tuple[float, int]] = []
        self._led_times: list[float] = []
        self._pending = bytearray()
        self._buf = (ctypes.c_uint8 * 65536)()
        self._ms_buf = (ctypes.c_uint32 * 65536)()
        self._led_ms = (ctypes.c_uint32 * 4096)()
        self._led_lv = (ctypes.c_uint8 * 4096)()
        self._now_ms = 0
        self.t_boot_s = self.t_s = t0_s
        if opts.calibrated:
            self._install_calibration()
            self._lib.twin_take(self._h, self._buf, self._ms_buf, len(self._buf))   # the first boot's frames
            self._lib.twin_take_led(self._h, self._led_ms, self._led_lv, len(self._led_ms))
            self._lib.twin_reset(self._h)   # power-up with the calibration in the EEPROM
        self._collect()

    def _install_calibration(self) -> None:
        """What `rig actuator bringup` leaves in the EEPROM with a perfect reference (the plant's own table, as
        the simavr harness's), stored through the firmware's own SET_CALIBRATION. Its ACK is not the host's to see."""
        from rig.hardware._framing import encode_frame
        from rig.hardware._messages import pack
        from rig.hardware._protocol_codes import Command
        x16, um = (ctypes.c_uint16 * CAL_MAX_POINTS)(), (ctypes.c_uint16 * CAL_MAX_POINTS)()
        self._lib.twin_bringup_table(self._h, x16, um)
        fields = [v for pair in zip(x16, um) for v in pair]
        frame = encode_frame(Command.SET_CALIBRATION, 0, pack(Command.SET_CALIBRATION, CAL_MAX_POINTS, *fields))
        self._lib.twin_feed(self._h, frame, len(frame))
        self._lib.twin_poll(self._h)
        if len(self.eeprom_cal) != CAL_MAX_POINTS:
            raise RigError("the in-process twin refused its own calibration (SET_CALIBRATION)")
        self._lib.twin_take(self._h, self._buf, self._ms_buf, len(self._buf))   # its ACK

    def __del__(self) -> None:
        h, self._h = getattr(self, "_h", None), None
        if h:
            self._lib.twin_destroy(h)

    # --- lifecycle -------------------------------------------------------------------------------------------
    def boot(self, t_s: float) -> None:
        """An AVR reset (or power-up) at model time t_s: the firmware boots, the plant and EEPROM keep their state."""
        self._collect()
        self._lib.twin_reset(self._h)
        self._now_ms = 0
        self._pending.clear()
        self.t_boot_s = self.t_s = t_s
        self._collect()

    # --- time ------------------------------------------------------------------------------------------------
    def _ms(self) -> int:
        return self._now_ms

    def advance_to(self, t_s: float, host_bytes_at=None, next_host_s=None) -> None:
        """Run the loop up to model time t_s. `host_bytes_at(t)` returns the host bytes arrived by time t;
        `next_host_s()` the arrival time of the next ones (or None), so quiet stretches run in one call."""
        lib, h = self._lib, self._h
        while True:
            k_end = math.floor((t_s - self.t_boot_s) * 1000.0 + 1e-6)
            if k_end <= self._now_ms:
                break
            k = min(k_end, self._now_ms + _BATCH_MS)
            if host_bytes_at is not None:
                arrival = next_host_s() if next_host_s is not None else None
                if next_host_s is None:
                    k = self._now_ms + 1              # no look-ahead: a tick at a time
                elif arrival is not None:
                    k = min(k, max(self._now_ms + 1, math.ceil((arrival - self.t_boot_s) * 1000.0 - 1e-6)))
            if k - 1 > self._now_ms:
                lib.twin_step(h, k - 1 - self._now_ms)
            self.t_s = self.t_boot_s + k / 1000.0
            if host_bytes_at is not None:
                data = host_bytes_at(self.t_s)
                if data:
                    lib.twin_feed(h, data, len(data))
            self._now_ms = lib.twin_step(h, 1)
            self._collect()

    def receive(self, data: bytes) -> None:
        """Bytes from the host, handled at the present model time."""
        self._lib.twin_feed(self._h, data, len(data))
        self._lib.twin_poll(self._h)
        self._collect()

    def _collect(self) -> None:
        lib, h = self._lib, self._h
        while True:
            n = lib.twin_take(h, self._buf, self._ms_buf, len(self._buf))
            if not n:
                break
            data, stamps = bytes(self._buf[:n]), self._ms_buf
            for i, b in enumerate(data):
                self._pending.append(b)
                if b == 0 and any(self._pending):   # a frame ends (lone delimiters stay in front of the next)
                    self.outbox.append((self.t_boot_s + stamps[i] / 1000.0, bytes(self._pending)))
                    self._pending.clear()
        while True:
            n = lib.twin_take_led(h, self._led_ms, self._led_lv, len(self._led_ms))
            if not n:
                break
            for i in range(n):
                t = self.t_boot_s + self._led_ms[i] / 1000.0
                self.led_pin.append((t, int(self._led_lv[i])))
                self._led_times.append(t)

    # --- truth -----------------------------------------------------------------------------------------------
    def truth(self) -> _Truth:
        out = _Truth()
        self._lib.twin_truth(self._h, ctypes.byref(out))
        return out

    def led_state(self, t_s: float) -> int:
        """The LED pin's level at model time t_s (as far as the twin has run; off before its first edge)."""
        i = bisect.bisect_right(self._led_times, t_s)
        return self.led_pin[i - 1][1] if i else 0

    @property
    def state(self) -> State:
        return State(self.truth().state)

    @property
    def faults(self) -> Fault:
        return Fault(self.truth().faults)

    @property
    def output(self) -> int:
        return int(self.truth().output)

    @property
    def position_um(self) -> int:
        return int(self.truth().position_um)

    @property
    def min_um(self) -> int:
        return int(self.truth().min_um)

    @property
    def max_um(self) -> int:
        return int(self.truth().max_um)

    @property
    def _last_host_s(self) -> float:
        """Model time of the last valid host frame (it fed the watchdog)."""
        return self.t_boot_s + self.truth().last_host_ms / 1000.0

    @property
    def stats(self) -> dict:
        t = self.truth()
        return {k: int(getattr(t, k)) for k in ("frames_ok", "duplicates", "bad_crc", "bad_cobs", "too_short",
                                                 "too_long")}

    def _cal(self, fn) -> list[tuple[int, int]]:
        x16, um = (ctypes.c_uint16 * CAL_MAX_POINTS)(), (ctypes.c_uint16 * CAL_MAX_POINTS)()
        n = fn(self._h, x16, um)
        return [(int(x16[i]), int(um[i])) for i in range(n)]

    @property
    def cal(self) -> list[tuple[int, int]]:
        """The feedback calibration in use ((x16, um) points; [] = the two-point default)."""
        return self._cal(self._lib.twin_calibration)

    @property
    def eeprom_cal(self) -> list[tuple[int, int]]:
        """The calibration the EEPROM holds (it survives a reset)."""
        return self._cal(self._lib.twin_eeprom_calibration)
