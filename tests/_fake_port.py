"""A scripted far end for SerialActuator unit tests: a pyserial-like port on a VirtualClock and a device that speaks
the protocol at the frame level (docs/protocol.md), with every answer and every port failure under the test's control.

The twin (sim://) runs the real firmware; this is for what the twin cannot be told to do: answer late by an exact
amount, leave out one reply, speak another protocol version, or a port whose every call can fail.
"""

from __future__ import annotations

import threading
import time

import serial

from rig.hardware._framing import FrameDecoder, encode_frame
from rig.hardware._messages import pack
from rig.hardware._protocol_codes import PROTOCOL_VERSION, Command, Event, Message, State, Status


class FakeDevice:
    """ACKs every command (OK unless ``refuse``-d, nothing for a ``mute``-d one); a HELLO reply after HELLO, one
    telemetry frame after STATUS, each ``reply_s`` after the command arrived (``telemetry_s``: the telemetry's own
    delay). ``got``: every command received, as (Command, seq, payload)."""

    def __init__(self, clock) -> None:
        self.clock = clock
        self.t_boot_s = clock.now()
        self.port: FakePort | None = None
        self.seq = 0
        self.got: list[tuple[Command, int, bytes]] = []
        self.refuse: dict[Command, int] = {}
        self.mute: set[Command] = set()
        self.silent = False                 # answers nothing at all
        self.protocol = PROTOCOL_VERSION
        self.build = 7
        self.no_hello = False
        self.hello_s = 0.0                  # the HELLO reply's own delay after its ACK
        self.n_sent = 0
        self.reply_s = 0.0
        self.telemetry_s = 0.0
        self.state, self.position_um, self.target_um = State.IDLE, 5000, 5000
        self.period_s: float | None = None  # periodic telemetry (the firmware's 20 ms), off unless set
        self._next_s = clock.now()

    def tick(self, now: float) -> None:
        """The periodic telemetry due by ``now``, each stamped when it was sent."""
        if self.period_s is None:
            self._next_s = now
            return
        while self._next_s + self.period_s <= now:
            self._next_s += self.period_s
            if not self.silent:
                self.port.deliver_at(self._next_s, encode_frame(
                    Message.TELEMETRY, self.seq, pack(Message.TELEMETRY, round((self._next_s - self.t_boot_s) * 1000),
                                                      self.position_um, self.target_um, 0, self.state, 0, 8000)))
                self.seq = (self.seq + 1) & 0xFF
                self.n_sent += 1

    def t_ms(self) -> int:
        return round((self.clock.now() - self.t_boot_s) * 1000)

    def send(self, type_: int, payload: bytes, delay_s: float = 0.0) -> None:
        self.port.deliver(encode_frame(type_, self.seq, payload), delay_s)
        self.seq = (self.seq + 1) & 0xFF
        self.n_sent += 1

    def telemetry(self, delay_s: float = 0.0, t_ms: int | None = None, state: State | None = None) -> None:
        self.send(Message.TELEMETRY, pack(Message.TELEMETRY, self.t_ms() if t_ms is None else t_ms,
                                          self.position_um, self.target_um, 0,
                                          self.state if state is None else state, 0, 8000), delay_s)

    def event(self, event: Event, delay_s: float = 0.0) -> None:
        self.send(Message.EVENT, pack(Message.EVENT, event, self.t_ms()), delay_s)

    def hello(self, delay_s: float = 0.0) -> None:
        self.send(Message.HELLO, pack(Message.HELLO, self.protocol, self.build, b"fake_actuator", 0, 0), delay_s)

    def reboot(self) -> None:
        """Its clock restarts and it says BOOT."""
        self.t_boot_s = self.clock.now()
        self.seq = 0
        self.event(Event.BOOT)

    def receive(self, frame) -> None:
        cmd = Command(frame.type)
        self.got.append((cmd, frame.seq, frame.payload))
        if self.silent or cmd in self.mute:
            return
        self.send(Message.ACK, pack(Message.ACK, frame.seq, frame.type, self.refuse.get(cmd, Status.OK)),
                  self.reply_s)
        if cmd == Command.HELLO and not self.no_hello:
            self.hello(self.reply_s + self.hello_s)
        elif cmd == Command.STATUS:
            self.telemetry(self.reply_s + self.telemetry_s)

    def sent(self, cmd: Command | None = None) -> list:
        """The commands received (of one type)."""
        return [g for g in self.got if cmd is None or g[0] == cmd]


class FakePort:
    """pyserial-like: ``read``/``in_waiting`` give what the device sent once it is due on the clock. ``fail``:
    method name → exception raised by every call of it (``in_waiting`` too) until removed. ``stalled``: bytes are
    waiting but ``read`` returns none (a reader that has not got to them yet). ``stuck``: ``read`` blocks (in real
    time) until ``unstick()``, a reader thread hung in the driver. Like pyserial, reading or writing a closed port
    fails, and ``read(n)`` with nothing there blocks up to ``timeout`` (real time) when n > 0."""

    def __init__(self, clock, device: FakeDevice | None = None) -> None:
        self.clock = clock
        self.device = device or FakeDevice(clock)
        self.device.port = self
        self.timeout = None
        self.is_open = True
        self.fail: dict[str, BaseException] = {}
        self.stalled = False
        self.stuck = False
        self._unstuck = threading.Event()
        self.in_stuck_read = threading.Event()     # set once a read is blocked by ``stuck``
        self.writes: list[bytes] = []
        self.calls = {"open": 0, "close": 0, "reset_input_buffer": 0, "read": 0}
        self._queue: list[tuple[float, bytes]] = []
        self._rx = bytearray()              # due, not read yet
        self._decoder = FrameDecoder()

    def _check(self, name: str) -> None:
        if name in self.fail:
            raise self.fail[name]

    def deliver(self, data: bytes, delay_s: float = 0.0) -> None:
        self.deliver_at(self.clock.now() + delay_s, data)

    def deliver_at(self, t_s: float, data: bytes) -> None:
        self._queue.append((t_s, bytes(data)))
        self._queue.sort(key=lambda c: c[0])

    def _due(self) -> list[tuple[float, bytes]]:
        now = self.clock.now()
        self.device.tick(now)
        n = 0
        while n < len(self._queue) and self._queue[n][0] <= now:
            n += 1
        out, self._queue = self._queue[:n], self._queue[n:]
        return out

    @property
    def in_waiting(self) -> int:
        self._check("in_waiting")
        now = self.clock.now()
        self.device.tick(now)
        return len(self._rx) + sum(len(d) for t, d in self._queue if t <= now)

    def unstick(self) -> None:
        self.stuck = False
        self._unstuck.set()

    def _read_checks(self) -> None:
        self.calls["read"] += 1
        if self.stuck:
            self.in_stuck_read.set()
            self._unstuck.wait(30.0)
        self._check("read")
        if not self.is_open:
            raise serial.SerialException("Attempting to use a port that is not open")

    def read(self, size: int = 1) -> bytes:
        if not isinstance(size, int):
            raise TypeError(f"read size must be an int, not {type(size).__name__}")
        self._read_checks()
        if self.stalled:
            return b""
        if size > 0 and not self._rx and not self.in_waiting and self.timeout:
            time.sleep(self.timeout)
        for _, d in self._due():
            self._rx += d
        out = bytes(self._rx[:size])
        del self._rx[:size]
        return out

    def write(self, data: bytes) -> int:
        self._check("write")
        if not self.is_open:
            raise serial.SerialException("Attempting to use a port that is not open")
        self.writes.append(bytes(data))
        for frame in self._decoder.feed(bytes(data)):
            self.device.receive(frame)
        return len(data)

    def open(self) -> None:
        self.calls["open"] += 1
        self._check("open")
        self.is_open = True

    def close(self) -> None:
        self.calls["close"] += 1
        self.is_open = False
        self._check("close")

    def reset_input_buffer(self) -> None:
        self.calls["reset_input_buffer"] += 1
        self._check("reset_input_buffer")
        self._due()
        self._rx.clear()

    def sent_frames(self) -> list:
        """Every frame the host wrote, decoded afresh."""
        dec = FrameDecoder()
        return [f for w in self.writes for f in dec.feed(w)]


class FakeTimedPort(FakePort):
    """The same with the sim transport's ``read_timed`` (each chunk with its arrival time)."""

    def read_timed(self) -> list[tuple[float, bytes]]:
        self._read_checks()
        return [] if self.stalled else self._due()
