"""The actuator driver over a serial port (pyserial, or any object with its read/write/open/close interface).

Handshake (protocol version checked), per-command ACK timeout with retries under the same seq, heartbeats every
100 ms, link loss after 250 ms without a valid frame, reopening a vanished port, re-handshake after a link loss or
firmware reset, sequence-gap counting. Only CRC-valid telemetry updates the state, and none is accepted across a
reset until the device has been re-checked.

With the monotonic clock a reader thread does the I/O. With a VirtualClock (the in-process sim) there are no
threads: I/O happens whenever the caller reads, waits or polls, so a caller must poll at least every ~100 ms of
virtual time or the firmware's watchdog sees a silent host (as it would on the real rig).
"""

from __future__ import annotations

import logging
import threading
import time
from collections import deque
from dataclasses import dataclass

import serial

from rig.errors import ActuatorFault, ConfigError, DeviceTimeout, DeviceUnavailable, ProtocolError
from rig.hardware._actuator import STROKE_MM, Actuator, OutOfRangeError, _number
from rig.hardware._clock import VirtualClock
from rig.hardware._framing import Frame, FrameDecoder, encode_frame
from rig.hardware._messages import (CAL_MAX_POINTS, LED_EVENTS, OPEN_LOOP_PASS_LIMITS, Ack, DeviceEvent, DeviceHello,
                                    DeviceInfo, Telemetry, _name, fault_names, pack)
from rig.hardware._protocol_codes import PROTOCOL_VERSION, Command, Event, Message, State, Status

log = logging.getLogger(__name__)

HEARTBEAT_S = 0.1
LINK_TIMEOUT_S = 0.25
APP_SILENT_S = 2.0       # heartbeats stop when the application has not called the driver for this long
REOPEN_EVERY_S = 0.5
EEPROM_BUSY_S = 3.0      # link silence tolerated while SET_CALIBRATION writes the EEPROM
SYNC_STEP_S = 0.001      # virtual-time step while waiting without threads
DRIVEN = (State.MOVING, State.HOLDING, State.HOMING)


@dataclass(frozen=True)
class HostEvent:
    """Something the host saw on the link: link_lost, link_restored, port_lost, port_reopened, reset_detected."""

    kind: str
    reason: str
    t_host_s: float


class SerialActuator(Actuator):
    """The protocol driver. ``port``: an open pyserial-like object; ``source``: the URL it came from."""

    def __init__(self, port, source: str, clock=None, threaded: bool | None = None) -> None:
        super().__init__(source, clock)
        self._port = port
        self._threaded = not isinstance(self.clock, VirtualClock) if threaded is None else threaded
        self._timed = hasattr(port, "read_timed")    # the sim transport knows when each byte arrived
        if not self._timed:
            port.timeout = 0.005 if self._threaded else 0
        self._lock = threading.RLock()
        self._cond = threading.Condition(self._lock)
        self._write_lock = threading.Lock()
        self._command_lock = threading.RLock()   # one command exchange (pending slot, ACK) at a time
        self._settings: dict[Command, tuple] = {}  # last limits/gains/watchdog/telemetry set: re-sent after a reset
        self._decoder = FrameDecoder()
        self._tx_seq = 0
        self._rx_seq: int | None = None
        self._pending: tuple[int, int] | None = None
        self._ack: Ack | None = None
        self._hello: DeviceHello | None = None
        self._latest: Telemetry | None = None
        self._count = 0                       # accepted telemetry frames so far
        self._recent: deque[tuple[int, Telemetry]] = deque(maxlen=16)
        self._telemetry: list[Telemetry] = []
        self._events: list = []
        self._led_edges: deque[DeviceEvent] = deque(maxlen=100_000)   # sync-LED edges (EVENT LED_ON/LED_OFF)
        now = self.clock.now()
        self._last_rx_s = self._last_tx_s = now
        self._last_reopen_s = float("-inf")
        self._app_seen_s = now                # the application's last call into the driver
        self._connected = self._closed = False
        self._link_up = self._port_ok = True
        self._needs_check = False             # link came back: re-handshake before trusting anything
        self._reset_seen = False              # firmware reset seen: no position accepted until re-checked
        self._epoch = 0                       # bumped by every link loss or reset; waits abort when it moves
        self._problem: str | None = None
        self._checking = False                # inside the re-handshake: an unverified device is expected
        self._move_target_mm: float | None = None
        self._move_count = 0
        self._thread: threading.Thread | None = None
        self._stop_thread = threading.Event()
        self.info: DeviceInfo | None = None
        self.closed_telemetry: Telemetry | None = None
        self._counts = dict(frames_rx=0, frames_tx=0, bytes_rx=0, seq_gaps=0, retries=0, timeouts=0,
                            link_losses=0, link_restores=0, port_losses=0, reopens=0, resets=0,
                            bad_payloads=0, unexpected_acks=0, telemetry_unverified=0)

    # --- public state --------------------------------------------------------------------------------------
    @property
    def stats(self) -> dict:
        """Counters: frames and bytes, CRC/COBS errors, sequence gaps, retries, timeouts, link losses, resets."""
        d = self._decoder
        with self._lock:
            return {**self._counts, "crc_errors": d.crc_errors, "cobs_errors": d.cobs_errors,
                    "overlong": d.overlong, "runts": d.runts}

    @property
    def link_problem(self) -> str | None:
        """None while the link is healthy, else why it is not (port gone, silence, firmware reset)."""
        with self._lock:
            if self._closed:
                return "closed"
            if not (self._port_ok and self._link_up) or self._reset_seen or self._needs_check:
                return self._problem or "link not verified"
            return None

    # --- lifecycle -----------------------------------------------------------------------------------------
    def connect(self, timeout_s: float = 3.0) -> DeviceInfo:
        """Handshake: HELLO (protocol version checked) then STATUS. Starts the reader thread when threaded."""
        if self._closed:
            raise DeviceUnavailable(f"actuator {self.source} is closed; open it again")
        with self._lock:
            self._connected = True
            self._last_rx_s = self.clock.now()
        if self._threaded and self._thread is None:
            self._thread = threading.Thread(target=self._reader, name=f"rig-actuator {self.source}", daemon=True)
            self._thread.start()
        # An Uno resets when its port is opened and sits in the bootloader for ~1-2 s: keep asking until timeout_s.
        deadline = self.clock.now() + timeout_s
        while True:
            try:
                return self._handshake()
            except DeviceTimeout:
                if self.clock.now() >= deadline:
                    raise

    def close(self) -> None:
        """Motor off first (best effort: ESTOP, then CLEAR_FAULT unless a fault was already latched), then close."""
        if self._closed:
            return
        try:
            if self._connected and self._port_ok:
                was_faulted = self._latest is not None and self._latest.state in (State.FAULT, State.ESTOP)
                if not (self._link_up and not self._reset_seen):
                    self._blind_estop()
                self._command(Command.ESTOP)
                if not was_faulted:
                    self._command(Command.CLEAR_FAULT)
                self.closed_telemetry = self._fresh_telemetry()
        except (DeviceTimeout, DeviceUnavailable, ProtocolError, ActuatorFault) as exc:
            self._problem = f"could not confirm the stop on close: {exc}"
            log.warning("%s: %s", self.source, self._problem)   # nothing else can tell anyone once closed
        finally:
            self._closed = True
            self._stop_thread.set()
            if self._thread is not None and self._thread is not threading.current_thread():
                self._thread.join(timeout=1.0)
            try:
                self._port.close()
            except (serial.SerialException, OSError):
                pass

    # --- commands ------------------------------------------------------------------------------------------
    def home(self, wait: bool = True, timeout_s: float | None = None) -> float | None:
        """Move to the home (retracted) position, the soft minimum, at the firmware's homing speed."""
        self._ready()
        self._command(Command.HOME)
        with self._lock:
            self._move_target_mm, self._move_count = self._min_mm, self._count
        if wait:
            return self.wait_until_settled(timeout_s=timeout_s or 30.0)
        return None

    def start_move(self, position_mm: float, speed_mm_s: float | None = None) -> None:
        """Send a MOVE and return once it is acknowledged (the motion runs on)."""
        pos, speed = self.check_move(position_mm, self._max_speed_mm_s if speed_mm_s is None else speed_mm_s)
        self._ready()
        self._command(Command.MOVE, round(pos * 1000), round(speed * 1000))
        with self._lock:
            self._move_target_mm, self._move_count = pos, self._count

    def move_to(self, position_mm: float, speed_mm_s: float | None = None, wait: bool = True,
                timeout_s: float | None = None) -> float:
        """Move and (by default) wait until settled; returns the position reached (or the present one)."""
        speed = self._max_speed_mm_s if speed_mm_s is None else speed_mm_s
        start = self._latest.position_mm if self._latest is not None else self._min_mm
        self.start_move(position_mm, speed)
        if not wait:
            return self._latest.position_mm if self._latest is not None else float("nan")
        if timeout_s is None:
            timeout_s = abs(float(position_mm) - start) / float(speed) * 1.5 + 2.0
        return self.wait_until_settled(timeout_s=timeout_s)

    def wait_until_settled(self, tolerance_mm: float = 0.1, timeout_s: float | None = None) -> float:
        """Wait for two telemetry frames in HOLDING within tolerance of the last target; returns the position.

        Raises ActuatorFault on a fault or an unexpected stop, DeviceUnavailable on link loss or a reset,
        DeviceTimeout (after stopping the motor) when not settled in time.
        """
        with self._lock:
            target, since, epoch = self._move_target_mm, self._move_count, self._epoch
        if target is None:
            raise ProtocolError("wait_until_settled: no move started; call start_move or home first")
        timeout_s = 30.0 if timeout_s is None else timeout_s

        def settled() -> bool:
            fresh = [t for n, t in self._recent if n > since]
            if not fresh:
                return False
            last = fresh[-1]
            if last.state in (State.FAULT, State.ESTOP):
                raise ActuatorFault(f"actuator {last.state.name} at {last.position_mm:.3f} mm on the way to "
                                    f"{target:g} mm (faults {'|'.join(fault_names(last.faults)) or 'none'}); "
                                    "remove the cause, then clear_fault()")
            if last.state == State.IDLE:
                raise ActuatorFault(f"actuator stopped (IDLE) at {last.position_mm:.3f} mm before reaching "
                                    f"{target:g} mm")
            ok = [t.state == State.HOLDING and abs(t.position_mm - target) <= tolerance_mm
                  and abs(t.target_mm - target) < 0.002 for t in fresh[-2:]]
            return len(ok) == 2 and all(ok)

        if not self._wait(settled, timeout_s, epoch):
            last = self._latest
            where = f"at {last.position_mm:.3f} mm, state {_name(last.state)}" if last else "no telemetry"
            self._safe(self.stop)
            raise DeviceTimeout(f"move to {target:g} mm not settled within {timeout_s:g} s ({where}); "
                                "told to stop and hold where it is; check the load or give it a longer timeout")
        return self._latest.position_mm

    def stop(self) -> None:
        """Controlled stop: hold the present position."""
        self._ready()
        self._command(Command.STOP)

    def estop(self) -> None:
        """Motor off now; latched until clear_fault(). A first ESTOP goes out unacknowledged even when the link
        looks dead (the device may still hear us); then the acknowledged one."""
        self._blind_estop()
        self._ready(allow_unverified=True)
        self._command(Command.ESTOP)

    def _blind_estop(self) -> None:
        if self._connected and not self._closed and self._port_ok:
            self._send_unacked(Command.ESTOP)

    def _send_unacked(self, type_: Command) -> None:
        """One frame that nobody waits for an ACK to (heartbeats, the blind e-stop); a dead port is ignored."""
        with self._lock:
            seq = self._tx_seq
            self._tx_seq = (seq + 1) & 0xFF
        try:
            self._write(encode_frame(type_, seq))
        except DeviceUnavailable:
            pass

    def clear_fault(self) -> None:
        """Clear latched faults and e-stop; the motor stays off (IDLE)."""
        self._ready()
        self._command(Command.CLEAR_FAULT)

    def open_loop(self, duty: int, duration_ms: int, pass_limits: bool = False, wait: bool = True):
        """A bounded open-loop pulse (bring-up): returns (end event, telemetry after it) when ``wait``.

        The firmware bounds the duty and the duration (UNSAFE beyond them), ends the pulse early when the rod stops
        moving (PULSE_STALL) or at a soft limit (PULSE_LIMIT, unless ``pass_limits``: the end search), and keeps
        the watchdog running."""
        duty_i = int(_number("duty", duty, -255, 255))
        ms = int(_number("duration_ms", duration_ms, 1, 65535))
        self._ready()
        with self._lock:
            since = len(self._events)
        self._command(Command.OPEN_LOOP, duty_i, ms, OPEN_LOOP_PASS_LIMITS if pass_limits else 0)
        if not wait:
            return None
        ends = (Event.PULSE_DONE, Event.PULSE_STALL, Event.PULSE_LIMIT, Event.WATCHDOG)
        found: list = []

        def ended() -> bool:
            for ev in self._events[since:]:
                if isinstance(ev, DeviceEvent) and ev.event in ends:
                    found.append(ev)
                    return True
            return False

        with self._lock:
            epoch = self._epoch
        if not self._wait(ended, ms / 1000.0 + 1.0, epoch):
            self._safe(self.stop)
            raise DeviceTimeout(f"open-loop pulse of {ms} ms did not end within {ms / 1000.0 + 1.0:g} s; "
                                "told to stop")
        return found[0], self._fresh_telemetry()

    def set_calibration(self, points: list[tuple[int, float]]) -> None:
        """Store a feedback calibration on the device (EEPROM, CRC): (adc_x16, position_mm) points, increasing;
        an empty list erases it. Only with the motor off."""
        pts = sorted((int(x), float(mm)) for x, mm in points)
        if len(pts) == 1 or len(pts) > CAL_MAX_POINTS:
            raise OutOfRangeError(f"a calibration needs 2..{CAL_MAX_POINTS} points (or none to erase), "
                                  f"got {len(pts)}")
        fields = [len(pts)]
        for x, mm in pts:
            fields += [x, round(mm * 1000)]
        for x, um in zip(fields[1::2], fields[2::2]):
            if not (0 <= x <= 0xFFFF and 0 <= um <= STROKE_MM * 1000):
                raise OutOfRangeError(f"calibration point ({x}, {um / 1000:g} mm) is out of range")
        fields += [0, 0] * (CAL_MAX_POINTS - len(pts))
        self._ready()
        # the device writes its EEPROM (~3.4 ms a byte) before it acknowledges: wait longer than usual
        old = self._ack_timeout_s
        self._ack_timeout_s = max(old, 1.0)
        try:
            self._command(Command.SET_CALIBRATION, *fields)
        finally:
            self._ack_timeout_s = old
        if self.info is not None:
            self.info = DeviceInfo(self.info.firmware, self.info.protocol, self.info.build, self.info.source,
                                   bool(pts), len(pts))

    def set_limits(self, min_mm: float, max_mm: float, max_speed_mm_s: float) -> None:
        lo, hi, vmax = self.check_limits(min_mm, max_mm, max_speed_mm_s)
        self._ready()
        self._command(Command.SET_LIMITS, round(lo * 1000), round(hi * 1000), round(vmax * 1000))
        self._settings[Command.SET_LIMITS] = (round(lo * 1000), round(hi * 1000), round(vmax * 1000),)
        self._min_mm, self._max_mm, self._max_speed_mm_s = lo, hi, vmax

    def set_gains(self, kp: float, ki: float, kd: float) -> None:
        """PID gains, output counts per um of error (and per um s, per um/s)."""
        gains = [_number(n, v, 0.0) for n, v in (("kp", kp), ("ki", ki), ("kd", kd))]
        self._ready()
        self._command(Command.SET_GAINS, *gains)
        self._settings[Command.SET_GAINS] = tuple(gains)

    def set_watchdog(self, ms: int) -> None:
        value = int(_number("watchdog ms", ms, 50, 5000))
        self._ready()
        self._command(Command.SET_WATCHDOG, value)
        self._settings[Command.SET_WATCHDOG] = (value,)

    def set_telemetry(self, ms: int) -> None:
        value = int(_number("telemetry period ms", ms, 10, 1000))
        self._ready()
        self._command(Command.SET_TELEMETRY, value)
        self._settings[Command.SET_TELEMETRY] = (value,)

    def ping(self) -> float:
        """One HEARTBEAT round trip (command sent to ACK handled), in seconds of the actuator's clock."""
        self._ready()
        t0 = self.clock.now()
        self._command(Command.HEARTBEAT)
        return self.clock.now() - t0

    def status(self, fresh: bool = False) -> Telemetry:
        """The latest accepted telemetry (asks for one if none has come yet, or always with ``fresh``)."""
        self._ready()
        if not self._threaded:
            self._io()
        if self._latest is None or fresh:
            return self._fresh_telemetry()
        return self._latest

    def poll(self) -> list[Telemetry]:
        """Accepted telemetry since the last call (and, without threads, the I/O that brings it in).

        Call it (or status/events) at least every APP_SILENT_S while the motor runs: the driver stops feeding the
        firmware watchdog when the application falls silent."""
        self._app_seen_s = self.clock.now()
        if not self._threaded and not self._closed:
            self._io()
        with self._lock:
            out, self._telemetry = self._telemetry, []
        return out

    def led_edges(self) -> list[DeviceEvent]:
        """Sync-LED edges (DeviceEvent LED_ON / LED_OFF with the device time of the edge) since the last call."""
        self._app_seen_s = self.clock.now()
        if not self._threaded and not self._closed:
            self._io()
        with self._lock:
            out = list(self._led_edges)
            self._led_edges.clear()
        return out

    def events(self) -> list:
        """Device events (DeviceEvent) and link events (HostEvent) since the last call."""
        self._app_seen_s = self.clock.now()
        if not self._threaded and not self._closed:
            self._io()
        with self._lock:
            out, self._events = self._events, []
        return out

    # --- the protocol --------------------------------------------------------------------------------------
    def _ready(self, allow_unverified: bool = False) -> None:
        self._app_seen_s = self.clock.now()
        if self._closed:
            raise DeviceUnavailable(f"actuator {self.source} is closed; open it again")
        if not self._connected:
            raise ProtocolError(f"actuator {self.source} is not connected; call connect() first")
        if not self._threaded:
            self._io()
        with self._lock:
            down = not (self._port_ok and self._link_up)
            recheck = self._needs_check or self._reset_seen
        if down:
            raise DeviceUnavailable(f"actuator {self.source}: {self._problem}; waiting for the device to come back")
        if recheck and not allow_unverified:
            self._handshake()

    def _handshake(self) -> DeviceInfo:
        if not self._threaded:   # with a reader thread a flush races its read (the decoder resyncs anyway)
            try:
                self._port.reset_input_buffer()
            except (serial.SerialException, OSError, AttributeError):
                pass
        with self._lock:
            self._hello = None
            self._rx_seq = None   # the flush may have eaten frames: no gap to count
        self._checking = True      # an unverified device is expected until the settings are back on it
        try:
            self._command(Command.HELLO)
            if not self._wait(lambda: self._hello is not None, self.ack_timeout_s * 2):
                raise ProtocolError(f"device on {self.source} acknowledged HELLO but sent no HELLO reply; is it "
                                    "running rig_actuator firmware?")
            hello = self._hello
            if hello.protocol != PROTOCOL_VERSION:
                raise ProtocolError(f"device on {self.source} speaks protocol version {hello.protocol}, this host "
                                    f"speaks {PROTOCOL_VERSION}; flash matching firmware (make -C firmware) or "
                                    "update the rig package")
            self.info = DeviceInfo(hello.name, hello.protocol, hello.build, self.source, hello.calibrated,
                                   hello.calibration_points)
            # A rebooted device is back at its boot limits, gains and periods: what this host set is sent again
            # before anything can move.
            for cmd, fields in self._settings.items():
                self._command(cmd, *fields)
        finally:
            self._checking = False
        with self._lock:
            self._reset_seen = self._needs_check = False
            self._problem = None
            self._link_up = True
        self._fresh_telemetry()
        return self.info

    def _fresh_telemetry(self) -> Telemetry:
        with self._lock:
            before = self._count
        self._command(Command.STATUS)
        if not self._wait(lambda: self._count > before, self.ack_timeout_s * 2):
            raise DeviceTimeout(f"device on {self.source} acknowledged STATUS but sent no telemetry")
        return self._latest

    def _command(self, type_: Command, *fields) -> Ack:
        with self._command_lock:
            return self._exchange(type_, *fields)

    def _exchange(self, type_: Command, *fields) -> Ack:
        payload = pack(type_, *fields)
        with self._lock:
            seq = self._tx_seq
            self._tx_seq = (seq + 1) & 0xFF
            self._pending, self._ack, epoch = (seq, type_), None, self._epoch
        frame = encode_frame(type_, seq, payload)
        try:
            for attempt in range(self.retries + 1):
                if attempt:
                    self._counts["retries"] += 1
                    log.info("%s: no ACK to %s yet, retry %d of %d", self.source, type_.name, attempt, self.retries)
                self._write(frame)
                if self._wait(lambda: self._ack is not None, self.ack_timeout_s, epoch):
                    break
            else:
                self._counts["timeouts"] += 1
                log.warning("%s: no ACK to %s after %d tries", self.source, type_.name, self.retries + 1)
                raise DeviceTimeout(f"no ACK to {type_.name} from {self.source} after {self.retries + 1} tries "
                                    f"({self.ack_timeout_s * 1000:g} ms each); is the device powered and on this "
                                    "port?")
        finally:
            with self._lock:
                self._pending = None
                ack = self._ack
        if ack.status != Status.OK:
            raise _status_error(type_, ack.status, fields)
        return ack

    def _write(self, frame: bytes) -> None:
        with self._write_lock:
            try:
                self._port.write(frame)
            except (serial.SerialException, OSError, TypeError, AttributeError) as exc:   # closed fd: TypeError
                self._port_lost(exc)
                raise DeviceUnavailable(f"actuator {self.source}: {self._problem}") from None
            self._last_tx_s = self.clock.now()
            self._counts["frames_tx"] += 1

    def _wait(self, predicate, timeout_s: float, epoch: int | None = None) -> bool:
        """Wait until predicate() (called under the lock) is true; False on timeout; raises on link loss."""
        deadline = self.clock.now() + timeout_s
        if self._threaded:
            with self._cond:
                while True:
                    self._app_seen_s = self.clock.now()   # waiting inside the driver is the application alive
                    self._check_link()     # also here: a stuck reader must not hide a dead link
                    self._raise_if_broken(epoch)
                    if predicate():
                        return True
                    remaining = deadline - self.clock.now()
                    if remaining <= 0:
                        return False
                    self._cond.wait(min(remaining, 0.02))
        while True:
            self._app_seen_s = self.clock.now()
            self._io()
            with self._lock:
                self._raise_if_broken(epoch)
                if predicate():
                    return True
            if self.clock.now() >= deadline:
                return False
            self.clock.sleep(SYNC_STEP_S)

    def _raise_if_broken(self, epoch: int | None) -> None:
        if self._closed:     # close() in another thread (its own waits come before _closed is set)
            raise DeviceUnavailable(f"actuator {self.source} is closed")
        if epoch is not None and (epoch != self._epoch or not (self._port_ok and self._link_up)
                                  or (self._reset_seen and not self._checking)):
            raise DeviceUnavailable(f"actuator {self.source}: {self._problem}")

    # --- I/O -----------------------------------------------------------------------------------------------
    def _reader(self) -> None:
        while not self._stop_thread.is_set():
            try:
                got = self._io()
            except Exception as exc:  # noqa: BLE001 - whatever the port does, the thread must live on and say so
                self._port_lost(exc)
                got = False
            if not got and (self._timed or not self._port_ok):
                time.sleep(0.001)

    def _io(self) -> bool:
        """One pass of I/O: read what has arrived, handle frames, heartbeat, link check. True if bytes came."""
        now = self.clock.now()
        if not self._port_ok:
            if now - self._last_reopen_s >= REOPEN_EVERY_S:
                self._reopen(now)
            if not self._port_ok:
                return False
        try:
            if self._timed:
                chunks = self._port.read_timed()
            else:
                data = self._port.read(max(1, self._port.in_waiting) if self._threaded else self._port.in_waiting)
                chunks = [(self.clock.now(), data)] if data else []
        except (serial.SerialException, OSError, TypeError) as exc:
            self._port_lost(exc)
            return False
        if chunks:
            with self._cond:
                for t, data in chunks:
                    self._counts["bytes_rx"] += len(data)
                    for frame in self._decoder.feed(data):
                        self._handle(frame, t)
                self._cond.notify_all()
        self._heartbeat()
        self._check_link()
        return bool(chunks)

    def _handle(self, frame: Frame, t: float) -> None:
        self._counts["frames_rx"] += 1
        self._last_rx_s = t
        if not self._link_up and self._port_ok:
            self._link_up, self._needs_check = True, True
            self._counts["link_restores"] += 1
            log.info("%s: link restored; re-checking the device", self.source)
            self._events.append(HostEvent("link_restored", "valid frames again; re-checking the device", t))
        gap = 0 if self._rx_seq is None else (frame.seq - self._rx_seq - 1) & 0xFF
        self._counts["seq_gaps"] += gap
        if gap:
            log.debug("%s: %d frame(s) lost before seq %d", self.source, gap, frame.seq)
        self._rx_seq = frame.seq
        try:
            if frame.type == Message.ACK:
                ack = Ack.from_payload(frame.payload)
                if self._pending == (ack.seq, ack.type) and self._ack is None:
                    self._ack = ack
                elif ack.type != Command.HEARTBEAT:
                    self._counts["unexpected_acks"] += 1   # e.g. a late ACK of a retried command
                    log.debug("%s: unexpected ACK of %s seq %d", self.source, ack.type, ack.seq)
            elif frame.type == Message.TELEMETRY:
                tel = Telemetry.from_payload(frame.payload, t)
                if self._latest is not None and tel.t_device_s + 0.001 < self._latest.t_device_s:
                    self._on_reset(f"firmware reset (device clock went back from {self._latest.t_device_s:.3f} s "
                                   f"to {tel.t_device_s:.3f} s)", t)
                if self._reset_seen or (self._needs_check and not self._checking):
                    # after a reset or a link restore, nothing is accepted until the re-handshake (docs/protocol.md)
                    self._counts["telemetry_unverified"] += 1
                    return
                self._latest = tel
                self._count += 1
                self._recent.append((self._count, tel))
                self._telemetry.append(tel)
            elif frame.type == Message.EVENT:
                event = DeviceEvent.from_payload(frame.payload, t)
                if event.event in LED_EVENTS:
                    self._led_edges.append(event)
                    return
                self._events.append(event)
                if event.event == Event.BOOT and self.info is not None:   # a boot before first contact is no reset
                    self._counts["seq_gaps"] -= gap   # a rebooted device starts counting at 0 again
                    self._on_reset("firmware reset (EVENT BOOT)", t)
            elif frame.type == Message.HELLO:
                self._hello = DeviceHello.from_payload(frame.payload)
            else:
                self._counts["bad_payloads"] += 1
                log.debug("%s: frame of unknown type %r ignored", self.source, frame.type)
        except ProtocolError as exc:
            self._counts["bad_payloads"] += 1
            log.debug("%s: bad payload ignored (%s)", self.source, exc)

    def _on_reset(self, reason: str, t: float) -> None:
        self._counts["resets"] += 1
        log.warning("%s: %s", self.source, reason)
        self._reset_seen = True
        self._latest = None
        self._recent.clear()
        self._epoch += 1
        self._problem = reason + "; motor is off, nothing was accepted across it; re-home before moving"
        self._events.append(HostEvent("reset_detected", reason, t))

    def _heartbeat(self) -> None:
        now = self.clock.now()
        with self._lock:
            # Feed the firmware watchdog only while the device is verifiably there and the application is alive:
            # a dead link or a hung caller must let the firmware stop the motor by itself.
            if (not self._connected or self._closed or not self._port_ok or self._pending is not None
                    or not self._link_up or self._needs_check or self._reset_seen
                    or now - self._app_seen_s > APP_SILENT_S or now - self._last_tx_s < HEARTBEAT_S):
                return
        self._send_unacked(Command.HEARTBEAT)

    def _check_link(self) -> None:
        now = self.clock.now()
        with self._cond:
            # Not before the first handshake: an Uno resets when its port opens and is silent in its bootloader.
            # The device writes its EEPROM (SET_CALIBRATION, ~3.4 ms a byte) before acknowledging, silent meanwhile.
            busy = self._pending is not None and self._pending[1] == Command.SET_CALIBRATION
            limit = EEPROM_BUSY_S if busy else LINK_TIMEOUT_S
            if self._connected and self._link_up and self.info is not None and now - self._last_rx_s > limit \
                    and not self._bytes_waiting():
                self._link_up = False
                self._counts["link_losses"] += 1
                self._epoch += 1
                self._problem = f"link lost: no valid frame for {LINK_TIMEOUT_S * 1000:g} ms"
                self._events.append(HostEvent("link_lost", self._problem, now))
                log.warning("%s: %s", self.source, self._problem)
                self._cond.notify_all()

    def _bytes_waiting(self) -> bool:
        """Bytes arrived that the reader has not taken yet: the device is talking (a starved reader thread on a
        loaded machine is not a dead link; a reader stuck for good stops the heartbeat, and the firmware's
        watchdog stops the motor)."""
        try:
            return bool(getattr(self._port, "in_waiting", 0))
        except (serial.SerialException, OSError, TypeError):
            return False

    def _port_lost(self, exc: Exception) -> None:
        with self._cond:
            if not self._port_ok:
                return
            self._port_ok = self._link_up = False
            self._counts["port_losses"] += 1
            self._epoch += 1
            self._problem = f"port went away ({exc})"
            self._events.append(HostEvent("port_lost", self._problem, self.clock.now()))
            log.warning("%s: %s", self.source, self._problem)
            self._cond.notify_all()
        try:
            self._port.close()
        except (serial.SerialException, OSError):
            pass

    def _reopen(self, now: float) -> None:
        self._last_reopen_s = now
        try:
            self._port.open()
        except (serial.SerialException, OSError, ValueError):
            return
        with self._cond:
            self._port_ok = True
            self._last_rx_s = now
            self._needs_check = True
            self._counts["reopens"] += 1
            self._events.append(HostEvent("port_reopened", "port is back; re-checking the device", now))
            log.info("%s: port is back; re-checking the device", self.source)

    def _safe(self, fn) -> None:
        try:
            fn()
        except (DeviceTimeout, DeviceUnavailable, ProtocolError, ActuatorFault, OutOfRangeError):
            pass


def _status_error(type_: Command, status, fields) -> Exception:
    """The exception for a non-OK ACK, with the firmware's description of the status code."""
    desc = status.description if isinstance(status, Status) else "unknown status"
    name = status.name if isinstance(status, Status) else str(status)
    what = f"device refused {type_.name}{tuple(fields) if fields else ''}: {name} ({desc})"
    if status == Status.FAULTED:
        return ActuatorFault(what)
    if status in (Status.OUT_OF_RANGE, Status.INVALID_ARG, Status.UNSAFE):
        return OutOfRangeError(what)
    if status == Status.BUSY:
        return ActuatorFault(what + "; stop the motion first")
    return ProtocolError(what + "; host and firmware disagree about the protocol")


def require_real_clock(clock, source: str) -> None:
    if isinstance(clock, VirtualClock):
        raise ConfigError(f"a VirtualClock can only drive the in-process simulator (sim://), not {source!r}")
