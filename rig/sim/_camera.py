"""The synthetic camera: a CameraSource that renders the simulated linkage plant at a fixed frame rate.

Like a real camera it exposes frames on its own schedule, whatever the reader does:

- on a real clock a capture thread wakes at each frame time, takes the true actuator stroke at that instant,
  steps the linkage plant (backlash, as-built geometry), hands the frame to two render workers (render, JPEG) and
  queues it in a small buffer (``buffer_frames``, like a driver's ring of buffers); when the reader falls that far
  behind, new frames are dropped and counted (the next delivered frame carries the gap);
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
from concurrent.futures import ThreadPoolExecutor

from rig.errors import DeviceUnavailable
from rig.hardware._camera import CameraFrame, CameraSource, decode_jpeg
from rig.hardware._clock import VirtualClock


class SimCamera(CameraSource):
    """Renders ``plant.step(stroke_fn())`` with ``renderer`` at ``fps`` frames per second of the rig clock.

    ``webcam`` (rig.sim._webcam.Webcam): the UVC-webcam twin — each exposure integrates the motion (joint rates
    from the last two plant steps), is read out with a rolling shutter, delivered as MJPEG bytes (decoded in
    ``read()``, on the reader's thread, as a real camera's are), stamped ``driver`` late by the latency, sometimes
    lost. Without it frames are exact instants, raw BGR, stamped ``sim`` at the exposure.
    """

    live = True

    def __init__(self, renderer, plant, stroke_fn, clock, fps: float = 60.0, buffer_frames: int = 4,
                 threaded: bool | None = None, webcam=None) -> None:
        self.renderer, self.plant, self.stroke_fn, self.clock = renderer, plant, stroke_fn, clock
        self.webcam = webcam
        self.fps = float(fps)
        self.period_s = 1.0 / self.fps
        w, h = renderer.calibration.image_size
        self.source = f"sim-camera://{w}x{h}@{self.fps:g}" + ("/webcam" if webcam is not None else "")
        self.threaded = not isinstance(clock, VirtualClock) if threaded is None else threaded
        self._t0 = clock.now()
        self._next = 0           # index of the next frame to expose (the driver's sequence number)
        self._dropped_pending = 0
        self.dropped_total = 0
        # why exposures were lost (threaded): the twin's own capture thread or renderers fell behind (the simulator
        # starved: a real camera has its own hardware), the reader left no free buffer (rig's loop behind), or the
        # simulated bus lost it (drop_rate). The benchmark counts only "reader" against rig.
        self.drop_causes = {"capture": 0, "render": 0, "reader": 0, "bus": 0}
        self.lost = False        # fault injection: the camera goes away
        self.idle = None         # virtual clock: called between short sleeps while waiting for a frame
        self.max_sleep_s = 0.02  # ... so the host keeps talking to the actuator (its watchdog is 0.5 s)
        self._queue: queue.Queue = queue.Queue(maxsize=max(1, int(buffer_frames)))
        self._stop = threading.Event()
        self._error: BaseException | None = None
        self._thread = None
        self._render_pool: ThreadPoolExecutor | None = None
        self._ahead: tuple | None = None   # virtual clock: the next frame, rendering
        self._held: BaseException | None = None
        self._started = False
        self._last_theta: tuple | None = None

    def _start(self) -> None:
        """The camera starts exposing at the first read (so no frame predates the run)."""
        self._started = True
        self._t0 = self.clock.now()
        if self.threaded:
            # two render workers: rendering + JPEG (~15-25 ms on the 2-core machine) overlap, so 60 fps holds
            self._render_pool = ThreadPoolExecutor(max_workers=2, thread_name_prefix="rig-sim-render")
            self._thread = threading.Thread(target=self._capture_loop, name="rig-sim-camera", daemon=True)
            self._thread.start()

    @property
    def image_size(self):
        return tuple(self.renderer.calibration.image_size)

    def _step(self, t_due: float):
        """Expose at ``t_due``: step the plant; returns (index, truth, th, shot) with shot None for a lost frame."""
        stroke_mm = float(self.stroke_fn())
        th = tuple(self.plant.step(stroke_mm))
        index = self._next
        self._next += 1
        prev, self._last_theta = self._last_theta, (t_due, th)
        shot = None
        if self.webcam is not None:
            # joint rates over the last step (a frame period; longer after exposures the capture thread missed)
            dt = t_due - prev[0] if prev is not None else 0.0
            rate = tuple((a - b) / dt for a, b in zip(th, prev[1])) if dt > 0 else (0.0, 0.0, 0.0)
            shot = self.webcam.shot(t_due, rate)
            if shot.dropped:
                return index, None, th, "dropped"
        truth = {"stroke_mm": stroke_mm, "theta_deg": tuple(math.degrees(a) for a in th)}
        return index, truth, th, shot

    def _render(self, th, shot):
        """In a render worker: the frame, and what the camera delivers of it."""
        if shot is None:
            frame = self.renderer.render(*th)
            return frame, frame.image, None
        frame = self.renderer.render(*th, exposure=shot.exposure)
        data = self.webcam.deliver(frame.image)
        return frame, (frame.image if data is None else None), data

    def _frame(self, index, t_due, truth, job, shot, dropped) -> CameraFrame:
        frame, image, data = job.result()
        if image is None:    # the reader decodes the camera's bytes, as from a real MJPG camera
            image = decode_jpeg(data, self.source)
        truth.update(markers_px=frame.markers_px, visible=frame.visible)
        if shot is None:
            return CameraFrame(image=image, t_s=t_due, index=index, truth=truth, dropped=dropped, sequence=index,
                               stamp="sim", t_arrival_s=self.clock.now())
        e = shot.exposure
        truth.update(t_mid_exposure_s=t_due, camera_latency_ms=shot.latency_s * 1000, exposure_s=e.exposure_s,
                     readout_s=e.readout_s, gains_bgr=list(e.gains_bgr),
                     highlight=frame.extra.get("highlight", {}).get("marker"),
                     blur_px=frame.extra.get("blur_px", {}),
                     marker_time_offset_s=frame.extra.get("marker_time_offset_s", {}),
                     led_on=frame.extra.get("led_on"), led_fraction=frame.extra.get("led_fraction"))
        return CameraFrame(image=image, t_s=t_due + shot.latency_s, index=index, truth=truth, dropped=dropped,
                           encoded=data, fourcc=self.webcam.spec.fourcc, sequence=index, stamp="driver",
                           t_arrival_s=self.clock.now(), exposure_s=e.exposure_s)

    def _expose_ahead(self):
        """Advance the virtual clock to the next frame time (servicing the rig), step the plant, start rendering."""
        dropped = 0
        while True:
            t_due = self._t0 + self._next * self.period_s
            while (now := self.clock.now()) < t_due - 1e-9:    # (1e-9: summed 20 ms sleeps fall short by rounding)
                self.clock.sleep(min(t_due - now, self.max_sleep_s))
                if self.idle is not None and self.clock.now() < t_due - 1e-9:
                    self.idle()
            if self.idle is not None:   # service at the exposure instant: the actuator twin is stepped to now
                self.idle()
            index, truth, th, shot = self._step(t_due)
            if truth is not None:
                break
            dropped += 1            # lost on the way: the next delivered frame's sequence skips it
        if self._render_pool is None:
            self._render_pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="rig-sim-render")
        return index, t_due, truth, self._render_pool.submit(self._render, th, shot), shot, dropped

    def _capture_loop(self) -> None:
        # the first exposure is when the thread first runs (a loaded machine may start it late: no frame is lost)
        self._t0 = self.clock.now()
        try:
            while not self._stop.is_set():
                t_due = self._t0 + self._next * self.period_s
                now = self.clock.now()
                if now < t_due:
                    self._stop.wait(t_due - now)
                    continue
                if now >= t_due + self.period_s:       # the capture thread itself fell behind: exposures lost
                    k = int(math.floor((now - self._t0) / self.period_s + 1e-9))
                    self._dropped_pending += k - self._next
                    self.drop_causes["capture"] += k - self._next
                    self._next = k
                    t_due = self._t0 + k * self.period_s
                index, truth, th, shot = self._step(t_due)
                if truth is None:
                    self._dropped_pending += 1
                    self.drop_causes["bus"] += 1
                    continue
                if self._queue.full():                 # no free buffer, the frame is lost
                    self._dropped_pending += 1
                    # whose fault: a buffer still waiting for its picture is the simulator's, else the reader's
                    rendering = any(not item[3].done() for item in list(self._queue.queue))
                    self.drop_causes["render" if rendering else "reader"] += 1
                    continue
                item = (index, t_due, truth, self._render_pool.submit(self._render, th, shot), shot,
                        self._dropped_pending)
                self._dropped_pending = 0
                self._queue.put_nowait(item)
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
            frame = self._frame(*current)
            self.dropped_total += frame.dropped
            return frame
        try:
            item = self._queue.get(timeout=max(1.0, 20 * self.period_s))
        except queue.Empty:
            raise DeviceUnavailable(f"{self.source}: no frame for {max(1.0, 20 * self.period_s):g} s"
                                    + (f" ({self._error})" if self._error else "")) from None
        frame = self._frame(*item)
        self.dropped_total += frame.dropped
        return frame

    def close(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
        if self._render_pool is not None:
            self._render_pool.shutdown(wait=True)


