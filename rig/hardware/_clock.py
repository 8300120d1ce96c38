"""One monotonic clock for the whole rig, and a virtual twin for faster-than-real-time simulation.

Everything that timestamps (camera frames, telemetry, the runner) takes a clock, so `rig run --sim --fast` can
swap the wall clock for :class:`VirtualClock` and every part still agrees on time.
"""

from __future__ import annotations

import threading
import time


class MonotonicClock:
    """Real time: ``time.monotonic`` and ``time.sleep``."""

    source = "monotonic"

    def now(self) -> float:
        return time.monotonic()

    def sleep(self, seconds: float) -> None:
        if seconds > 0:
            time.sleep(seconds)


class VirtualClock:
    """Simulated time that only advances when someone sleeps (or calls :meth:`advance`). Thread-safe."""

    source = "virtual"

    def __init__(self, start: float = 0.0) -> None:
        self._t = float(start)
        self._lock = threading.Lock()

    def now(self) -> float:
        with self._lock:
            return self._t

    def sleep(self, seconds: float) -> None:
        if seconds > 0:
            self.advance(seconds)

    def advance(self, seconds: float) -> None:
        with self._lock:
            self._t += float(seconds)
