"""The synthetic camera: a CameraSource that renders the simulated linkage plant at a fixed frame rate.

Like a real camera it exposes frames on its own schedule, whatever the reader does:

- on a real clock a capture thread wakes at each frame time, takes the true actuator stroke at that instant,
  steps the linkage plant (backlash, as-built geometry), hands the frame to two render workers (render, JPEG) and
  queues it in a small buffer (``buffer_frames``, like a driver's ring of buffers); when the reader falls that far
  behind, new frames are dropped and counted (the next delivered frame carries the gap, and ``drop_causes`` whose
  each one was);
- ``processes=True`` (``rig run --sim`` in real time): the render workers are two processes of their own, as a
  real camera is hardware of its own: the picture and its JPEG are made outside rig's process, so they neither
  hold its GIL nor show in its CPU figures. A frame with the sync LED is handed over once its exposure is over,
  with the LED's state at its rows' exposure times read from the device then (``LedSamples``);
- on a VirtualClock (``rig run --sim --fast``) ``read()`` advances the clock to each frame time itself, so nothing
  is ever dropped and runs are deterministic. It looks one frame ahead: frame k+1 is exposed (clock advanced,
  plant stepped) and rendered by a worker thread while the caller processes frame k (OpenCV drawing releases the
  GIL, so rendering overlaps detection and recording). An exception raised by ``idle`` while advancing to frame
  k+1 (the run's end, a stop request) is held and raised by the next ``read()``, so frame k is still delivered.
"""

from __future__ import annotations

import dataclasses
import math
import os
import queue
import signal
import threading
import time
from collections import Counter, deque
from concurrent.futures import Future, ProcessPoolExecutor, ThreadPoolExecutor

from rig.errors import DeviceUnavailable
from rig.hardware._camera import CameraFrame, CameraSource
from rig.hardware._jpeg import decode_jpeg
from rig.hardware._clock import VirtualClock
from rig.sim._render import LedSamples
from rig.sim._webcam import deliver

_CAUSES = ("capture", "render", "reader", "bus")
_WORKER: dict = {}      # a render process's renderer and webcam settings (set by _worker_init)


def render_shot(renderer, spec, th, exposure):
    """(frame without its picture, picture, camera bytes) of one exposure: the picture is None when the camera
    sends bytes (MJPG), the bytes None for a raw camera or a plain render (``spec`` None)."""
    frame = renderer.render(*th) if spec is None else renderer.render(*th, exposure=exposure)
    image, frame.image = frame.image, None
    data = None if spec is None else deliver(spec, image)
    return frame, (image if data is None else None), data


def _worker_init(recipe: dict, spec, parent: int) -> None:
    signal.signal(signal.SIGINT, signal.SIG_IGN)   # Ctrl-C is the rig's to handle: it closes the camera
    import numpy as np

    from rig.hardware._open import twin_priority
    from rig.sim._render import Renderer
    try:
        os.setsid()   # a session of its own: its scheduler group can be put ahead of the host's, not rig's with it
    except OSError:
        pass
    twin_priority(os.getpid())   # a real camera's exposures do not wait for the host's CPU

    def orphaned() -> None:      # rig killed (kill -9), even before this process got here: nothing else ends it
        while os.getppid() == parent:
            time.sleep(0.5)
        os._exit(0)
    threading.Thread(target=orphaned, name="rig-sim-orphan-watch", daemon=True).start()
    renderer = Renderer(**recipe)
    renderer.rng = np.random.default_rng([int(recipe["seed"]), os.getpid()])   # each process its own noise
    _WORKER.update(renderer=renderer, spec=spec)
    # one frame with every effect drawn, so the first real frames do not pay for the first-use costs
    from rig.sim._render import MARKER_NAMES, Exposure, Highlight, Led
    warm = Exposure(theta_rate=(0.3, 0.5, 0.8), exposure_s=0.008, readout_s=0.015, led=Led(),
                    highlight=Highlight(MARKER_NAMES[-1]), led_on=LedSamples([], []))
    render_shot(renderer, spec, (0.3, 0.6, 0.9), warm if spec is not None else None)
    import gc
    gc.collect()
    gc.freeze()   # as the run's loop: a full collection of the libraries' objects would stall a frame's drawing


def _worker_render(th, exposure):
    return render_shot(_WORKER["renderer"], _WORKER["spec"], th, exposure)


def _worker_ready() -> int:
    time.sleep(0.05)     # long enough that a process still starting gets one of these, not only the first one up
    return os.getpid()


def _start_processes(renderer, spec, n: int, source: str) -> ProcessPoolExecutor:
    """``n`` render processes (spawned: rig's threads are not forked), started now, with SIGINT ignored from the
    start (an interpreter keeps an inherited SIG_IGN), so a Ctrl-C in the terminal reaches only rig itself.

    Each builds its renderer from the recipe (calibration, design, conditions: kilobytes; the renderer's own
    tables are tens of MB, which spawning would write through a pipe while the caller waits)."""
    import multiprocessing
    pool = ProcessPoolExecutor(max_workers=n, mp_context=multiprocessing.get_context("spawn"),
                               initializer=_worker_init, initargs=(renderer.recipe(), spec, os.getpid()))
    main = threading.current_thread() is threading.main_thread()
    old = signal.signal(signal.SIGINT, signal.SIG_IGN) if main else None
    try:
        ready = [pool.submit(_worker_ready) for _ in range(n)]   # each submit starts a process
    finally:
        if main:
            signal.signal(signal.SIGINT, old)
    try:
        seen, deadline = set(), time.monotonic() + 120
        while True:        # until every process has started (a fast one may take several of these)
            seen.update(f.result(timeout=max(0.1, deadline - time.monotonic())) for f in ready)
            if len(seen) >= n:
                break
            if time.monotonic() > deadline:
                raise TimeoutError(f"{len(seen)} of {n} started")
            ready = [pool.submit(_worker_ready) for _ in range(n)]
    except Exception as exc:  # noqa: BLE001 - a process that cannot start is a camera that is not there
        pool.shutdown(wait=False, cancel_futures=True)
        raise DeviceUnavailable(f"{source}: the render processes did not start ({exc!r}); a script that starts "
                                "a real-time sim run needs an `if __name__ == \"__main__\":` guard (they are "
                                "spawned, and import the main module)") from None
    return pool


def _chain(src: Future, dst: Future) -> None:
    if src.cancelled():
        dst.cancel()
    elif src.exception() is not None:
        dst.set_exception(src.exception())
    else:
        dst.set_result(src.result())


class SimCamera(CameraSource):
    """Renders ``plant.step(stroke_fn(t))`` with ``renderer`` at ``fps`` frames per second of the rig clock: ``t`` is
    the exposure's time, up to ``history_s`` ago (the capture thread may reach an exposure late).

    ``webcam`` (rig.sim._webcam.Webcam): the UVC-webcam twin — each exposure integrates the motion (joint rates
    from the last two plant steps), is read out with a rolling shutter, delivered as MJPEG bytes (decoded in
    ``read()``, on the reader's thread, as a real camera's are), stamped ``driver`` late by the latency, sometimes
    lost. Without it frames are exact instants, raw BGR, stamped ``sim`` at the exposure.
    """

    live = True

    def __init__(self, renderer, plant, stroke_fn, clock, fps: float = 60.0, buffer_frames: int = 4,
                 threaded: bool | None = None, webcam=None, processes: bool = False) -> None:
        self.renderer, self.plant, self.stroke_fn, self.clock = renderer, plant, stroke_fn, clock
        self.webcam = webcam
        self.fps = float(fps)
        self.period_s = 1.0 / self.fps
        w, h = renderer.calibration.image_size
        self.source = f"sim-camera://{w}x{h}@{self.fps:g}" + ("/webcam" if webcam is not None else "")
        self.threaded = not isinstance(clock, VirtualClock) if threaded is None else threaded
        self._t0 = clock.now()
        self._next = 0           # index of the next frame to expose (the driver's sequence number)
        self._lost = Counter()   # exposures lost since the last queued frame, by cause
        self.dropped_total = 0
        # why the exposures before each delivered frame were lost: the twin's own capture thread or renderers fell
        # behind (the simulator starved: a real camera has its own hardware), the reader left no free buffer (rig's
        # loop behind), or the simulated bus lost it (drop_rate). The benchmark counts only "reader" against rig.
        self.drop_causes = dict.fromkeys(_CAUSES, 0)
        self.lost = False        # fault injection: the camera goes away
        self.idle = None         # virtual clock: called between short sleeps while waiting for a frame
        self.max_sleep_s = 0.02  # ... so the host keeps talking to the actuator (its watchdog is 0.5 s)
        self.history_s = 0.2     # how late an exposure can still be taken: stroke_fn(t) reaches this far back
        self._queue: queue.Queue = queue.Queue(maxsize=max(1, int(buffer_frames)))
        self._stop = threading.Event()
        self._error: BaseException | None = None
        self._thread = None
        self._render_pool: ThreadPoolExecutor | ProcessPoolExecutor | None = None
        self.processes = bool(processes) and self.threaded
        if self.processes:   # started and waited for now (a few s), so the run's clock does not wait for them
            self._render_pool = _start_processes(renderer, webcam.spec if webcam else None, 2, self.source)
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
            if self._render_pool is None:
                self._render_pool = ThreadPoolExecutor(max_workers=2, thread_name_prefix="rig-sim-render")
            self._thread = threading.Thread(target=self._capture_loop, name="rig-sim-camera", daemon=True)
            self._thread.start()

    @property
    def image_size(self):
        return tuple(self.renderer.calibration.image_size)

    def _step(self, t_due: float):
        """Expose at ``t_due``: step the plant; returns (index, truth, th, shot) with shot None for a lost frame."""
        stroke_mm = float(self.stroke_fn(t_due))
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

    def _dispatch(self, th, shot, job: Future) -> None:
        """Hand one exposure to a render worker; ``job`` gets (frame, picture, bytes). The LED's state at the times
        its rows were exposed is read now (a render process cannot ask the device)."""
        exposure = None if shot is None else shot.exposure
        if exposure is not None and exposure.led_on is not None:
            times = self.renderer.led_times(exposure)
            exposure = dataclasses.replace(exposure, led_on=LedSamples(times, exposure.led_on(times)))
        spec = self.webcam.spec if self.webcam is not None else None
        if self.processes:
            src = self._render_pool.submit(_worker_render, th, exposure)
        else:
            src = self._render_pool.submit(render_shot, self.renderer, spec, th, exposure)
        src.add_done_callback(lambda f: _chain(f, job))

    def _exposure_over_s(self, shot) -> float:
        """How long after the reference instant the last row of this exposure is read out (0 without a webcam)."""
        if shot is None or shot.exposure.led is None:
            return 0.0
        return 0.5 * (shot.exposure.readout_s + shot.exposure.exposure_s) + 0.002

    def _frame(self, index, t_due, truth, job, shot, lost) -> CameraFrame:
        try:
            frame, image, data = job.result(timeout=max(5.0, 20 * self.period_s) if self.threaded else None)
        except Exception as exc:  # noqa: BLE001 - a renderer that died or hangs is a camera that stopped
            raise DeviceUnavailable(f"{self.source}: frame {index} was not delivered ({exc!r})") from None
        dropped = sum(lost.values())
        for cause, n in lost.items():
            self.drop_causes[cause] += n
        if shot is not None and shot.corrupt and data:    # a USB glitch: the frame's tail never arrived
            data = data[: len(data) * 3 // 5]
        if image is None and not self.lazy_jpeg:   # the reader decodes the camera's bytes, as a real MJPG camera's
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
        lost = Counter()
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
            lost["bus"] += 1        # lost on the way: the next delivered frame's sequence skips it
        if self._render_pool is None:
            self._render_pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="rig-sim-render")
        job = Future()
        self._dispatch(th, shot, job)
        return index, t_due, truth, job, shot, lost

    def _capture_loop(self) -> None:
        from rig.hardware._open import twin_priority
        twin_priority(threading.get_native_id())   # the camera's own clock: ahead of the host's work (this thread)
        # the first exposure is when the thread first runs (a loaded machine may start it late: no frame is lost)
        self._t0 = self.clock.now()
        exposed: deque = deque()   # (time its readout is over, th, shot, job): queued, not yet handed to a renderer
        try:
            while not self._stop.is_set():
                now = self.clock.now()
                while exposed and exposed[0][0] <= now:
                    self._dispatch(*exposed.popleft()[1:])
                t_due = self._t0 + self._next * self.period_s
                if now < t_due:
                    self._stop.wait(min(t_due, exposed[0][0]) - now if exposed else t_due - now)
                    continue
                # The capture thread itself woke late: the exposures it missed are taken now, each with the rod
                # where it was then (a real camera's exposures do not wait for the host's CPU); only those further
                # back than the stroke's history reaches are lost.
                if now - t_due > self.history_s:
                    k = int(math.ceil((now - self.history_s - self._t0) / self.period_s - 1e-9))
                    self._lost["capture"] += k - self._next
                    self._next = k
                    t_due = self._t0 + k * self.period_s
                index, truth, th, shot = self._step(t_due)
                if truth is None:
                    self._lost["bus"] += 1
                    continue
                if self._queue.full():                 # no free buffer, the frame is lost
                    # whose fault: a buffer still waiting for its picture is the simulator's, else the reader's
                    rendering = any(not item[3].done() for item in list(self._queue.queue))
                    self._lost["render" if rendering else "reader"] += 1
                    continue
                job = Future()
                exposed.append((t_due + self._exposure_over_s(shot), th, shot, job))
                item = (index, t_due, truth, job, shot, self._lost)
                self._lost = Counter()
                self._queue.put_nowait(item)
        except BaseException as exc:  # noqa: BLE001 - handed to the reader
            self._error = exc
        for *_, job in exposed:   # stopped: nothing will draw these
            job.cancel()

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
            self._render_pool.shutdown(wait=True, cancel_futures=True)


