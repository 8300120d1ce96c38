"""Grabber: a thread that takes each frame off a live camera as it comes, so the experiment loop's pauses (a
garbage collection, a Rerun flush, a slow disk) do not cost frames.

A camera driver holds only a few buffers (``[camera] buffers``: 2 by default, 33 ms of slack at 60 fps). The
grabber reads each frame at once (dequeue, time stamp, and the decode of a raw frame; an MJPG frame stays the
camera's bytes during a run, which the loop decodes only where it looks: rig.hardware._jpeg) on a thread of its
own, and queues it for the loop, up to ``max_s`` seconds of frames. A frame that finds that queue full is dropped
there and counted on the next delivered frame, as the driver's own gaps are.

The CPU time each read took is in the frame (``read_cpu_s``): rig's per-frame CPU still counts it.
"""

from __future__ import annotations

import threading
import time
from collections import deque


class Grabber:
    """Wraps a live camera (any CameraSource); ``read()`` and ``close()`` as the camera's, every other attribute
    is the camera's own."""

    def __init__(self, camera, fps: float | None, max_s: float = 0.25) -> None:
        self.camera = camera
        self.max_frames = max(4, round(max_s * (fps or 60.0)))
        self.dropped_by_grabber = 0     # frames the loop was too far behind to take (counted as delivered ones carry them)
        self._mine = 0                  # ... of them, since the last queued frame
        self._queue: deque = deque()
        self._cv = threading.Condition()
        self._carry = 0                 # frames lost since the last queued one (the dropped ones' own gaps too)
        self._stop = threading.Event()
        self._error: BaseException | None = None
        self._ended = False
        self._thread: threading.Thread | None = None

    def __getattr__(self, name):        # source, live, stamps, image_size, drop_causes... are the camera's
        return getattr(self.camera, name)

    @property
    def drop_causes(self) -> dict | None:
        """The camera's own account of lost frames (a twin's), with the grabber's drops as the reader's."""
        causes = getattr(self.camera, "drop_causes", None)
        if causes is None:
            return None
        out = dict(causes)
        out["reader"] = out.get("reader", 0) + self.dropped_by_grabber
        return out

    def _run(self) -> None:
        try:
            while not self._stop.is_set():
                t_cpu = time.thread_time()
                frame = self.camera.read()
                if frame is None:
                    break
                frame.read_cpu_s = time.thread_time() - t_cpu
                with self._cv:
                    if len(self._queue) >= self.max_frames:
                        self._carry += frame.dropped + 1
                        self._mine += 1
                        continue
                    frame.dropped += self._carry
                    self.dropped_by_grabber += self._mine
                    self._carry = self._mine = 0
                    self._queue.append(frame)
                    self._cv.notify()
        except BaseException as exc:  # noqa: BLE001 - raised by read() once the frames before it are taken
            self._error = exc
        finally:
            with self._cv:
                self._ended = True
                self._cv.notify_all()

    def read(self):
        """The next frame (the oldest queued), the camera's error once every frame before it was read, or None
        at the end of the stream."""
        if self._thread is None:
            self._thread = threading.Thread(target=self._run, name="rig-grabber", daemon=True)
            self._thread.start()
        with self._cv:
            while not self._queue and not self._ended:
                self._cv.wait()
            if self._queue:
                return self._queue.popleft()
        if self._error is not None and not self._stop.is_set():
            raise self._error
        return None

    def close(self) -> None:
        """Stop grabbing (the thread's read in progress ends within a frame period), then close the camera."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
        self.camera.close()
