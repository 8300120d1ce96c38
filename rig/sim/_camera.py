"""The synthetic camera: a CameraSource that renders the simulated linkage plant at a fixed frame rate.

Like a real camera it exposes frames on its own schedule, whatever the reader does:

- on a real clock a capture thread wakes at each frame time, takes the true actuator stroke at that instant,
  steps the linkage plant (backlash, as-built geometry), renders and queues the frame in a small buffer
  (``buffer_frames``, like a driver's ring of buffers); when the reader falls that far behind, new frames are
  dropped and counted;
- on a VirtualClock (``rig run --sim --fast``) ``read()`` advances the clock to each frame time itself, so nothing
  is ever dropped and runs are deterministic. It looks one frame ahead: frame k+1 is exposed (clock advanced,
  plant stepped) and rendered by a worker thread while the caller processes frame k (OpenCV drawing releases the
  GIL, so rendering overlaps detection and recording). An exception raised by ``idle`` while advancing to frame
  k+1 (the run's end, a stop request) is held and raised by the next ``read()``, so frame k is still delivered.
"""

from __future__ import annotations

import math
import queue
import threading
from concurrent.futures import Future, ThreadPoolExecutor

from rig.errors import DeviceUnavailable
from rig.hardware._camera import CameraFrame, CameraSource
from rig.hardware._clock import VirtualClock


class SimCamera(CameraSource):
    """Renders ``plant.step(stroke_fn())`` with ``renderer`` at ``fps`` frames per second of the rig clock."""

    live = True

    def __init__(self, renderer, plant, stroke_fn, clock, fps: float = 60.0, buffer_frames: int = 4,
                 threaded: bool | None = None) -> None:
        self.renderer, self.plant, self.stroke_fn, self.clock = renderer, plant, stroke_fn, clock
        self.fps = float(fps)
        self.period_s = 1.0 / self.fps
        w, h = renderer.calibration.image_size
        self.source = f"sim-camera://{w}x{h}@{self.fps:g}"
        self.threaded = not isinstance(clock, VirtualClock) if threaded is None else threaded
        self._t0 = clock.now()
        self._next = 0           # index of the next frame to expose
        self._dropped_pending = 0
        self.dropped_total = 0
        self.lost = False        # fault injection: the camera goes away
        self.idle = None         # virtual clock: called between short sleeps while waiting for a frame
        self.max_sleep_s = 0.02  # ... so the host keeps talking to the actuator (its watchdog is 0.5 s)
        self._queue: queue.Queue = queue.Queue(maxsize=max(1, int(buffer_frames)))
        self._stop = threading.Event()
        self._error: BaseException | None = None
        self._thread = None
        self._render_pool: ThreadPoolExecutor | None = None
        self._ahead: tuple[int, float, dict, Future] | None = None   # virtual clock: the next frame, rendering
        self._held: BaseException | None = None
        self._started = False

    def _start(self) -> None:
        """The camera starts exposing at the first read (so no frame predates the run)."""
        self._started = True
        self._t0 = self.clock.now()
        if self.threaded:
            self._thread = threading.Thread(target=self._capture_loop, name="rig-sim-camera", daemon=True)
            self._thread.start()

    @property
    def image_size(self):
        return tuple(self.renderer.calibration.image_size)

    def _expose(self, index: int, t_s: float) -> CameraFrame:
        stroke_mm = float(self.stroke_fn())
        th1, th2, th3 = self.plant.step(stroke_mm)
        frame = self.renderer.render(th1, th2, th3)
        truth = {"stroke_mm": stroke_mm, "theta_deg": tuple(math.degrees(a) for a in (th1, th2, th3)),
                 "markers_px": frame.markers_px, "visible": frame.visible}
        return CameraFrame(image=frame.image, t_s=t_s, index=index, truth=truth)

    def _expose_ahead(self):
        """Advance the virtual clock to the next frame time (servicing the rig), step the plant, start rendering."""
        t_due = self._t0 + self._next * self.period_s
        while (now := self.clock.now()) < t_due - 1e-9:    # (1e-9: summed 20 ms sleeps fall short by rounding)
            self.clock.sleep(min(t_due - now, self.max_sleep_s))
            if self.idle is not None and self.clock.now() < t_due - 1e-9:
                self.idle()
        if self.idle is not None:   # service at the exposure instant: the actuator twin is stepped to now
            self.idle()
        stroke_mm = float(self.stroke_fn())
        th = self.plant.step(stroke_mm)
        if self._render_pool is None:
            self._render_pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="rig-sim-render")
        job = self._render_pool.submit(self.renderer.render, *th)
        truth = {"stroke_mm": stroke_mm, "theta_deg": tuple(math.degrees(a) for a in th)}
        index = self._next
        self._next += 1
        return index, t_due, truth, _Image(job, truth)

    def _capture_loop(self) -> None:
        try:
            while not self._stop.is_set():
                t_due = self._t0 + self._next * self.period_s
                now = self.clock.now()
                if now < t_due:
                    self._stop.wait(t_due - now)
                    continue
                if now >= t_due + self.period_s:       # the renderer itself fell behind: those exposures are lost
                    k = int(math.floor((now - self._t0) / self.period_s + 1e-9))
                    self._dropped_pending += k - self._next
                    self._next = k
                    t_due = self._t0 + k * self.period_s
                frame = self._expose(self._next, t_due)
                self._next += 1
                try:
                    self._queue.put_nowait(frame)
                except queue.Full:                     # the reader is too slow: the buffer overflows
                    self._dropped_pending += 1
        except BaseException as exc:  # noqa: BLE001 - handed to the reader
            self._error = exc

    def read(self) -> CameraFrame | None:
        if self.lost:
            raise DeviceUnavailable(f"{self.source}: the camera stopped delivering frames")
        if not self._started:
            self._start()
        if not self.threaded:
            if self._held is not None:
                exc, self._held = self._held, None
                raise exc
            current = self._ahead or self._expose_ahead()
            try:
                self._ahead = self._expose_ahead()
            except BaseException as exc:  # noqa: BLE001 - delivered after the frame already exposed
                self._ahead, self._held = None, exc
            index, t_due, truth, image = current
            return CameraFrame(image=image.result(), t_s=t_due, index=index, truth=truth)
        try:
            frame = self._queue.get(timeout=max(1.0, 20 * self.period_s))
        except queue.Empty:
            raise DeviceUnavailable(f"{self.source}: no frame for {max(1.0, 20 * self.period_s):g} s"
                                    + (f" ({self._error})" if self._error else "")) from None
        dropped, self._dropped_pending = self._dropped_pending, 0
        frame.dropped = dropped
        self.dropped_total += dropped
        return frame

    def close(self) -> None:
        if self._render_pool is not None:
            self._render_pool.shutdown(wait=True)
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)


class _Image:
    """The image of a frame being rendered; ``result()`` waits for it and fills in the truth's marker pixels."""

    def __init__(self, job: Future, truth: dict) -> None:
        self._job, self._truth = job, truth

    def result(self):
        frame = self._job.result()
        self._truth.update(markers_px=frame.markers_px, visible=frame.visible)
        return frame.image
