"""The synthetic camera: a CameraSource that renders the simulated linkage plant at a fixed frame rate.

Each ``read()`` waits on the rig clock for the next frame time (a VirtualClock just advances), asks for the true
actuator stroke at that instant, steps the linkage plant (backlash, as-built geometry) and renders. When the reader
is late by more than a frame period, the frames it missed are counted as dropped, as a real camera with a small
buffer would lose them.
"""

from __future__ import annotations

import math

import numpy as np

from rig.hardware._camera import CameraFrame, CameraSource


class SimCamera(CameraSource):
    """Renders ``plant.step(stroke_fn())`` with ``renderer`` at ``fps`` frames per second of the rig clock."""

    live = True

    def __init__(self, renderer, plant, stroke_fn, clock, fps: float = 60.0) -> None:
        self.renderer, self.plant, self.stroke_fn, self.clock = renderer, plant, stroke_fn, clock
        self.fps = float(fps)
        self.period_s = 1.0 / self.fps
        w, h = renderer.calibration.image_size if hasattr(renderer, "calibration") else (None, None)
        self.source = f"sim-camera://{w}x{h}@{self.fps:g}"
        self._t0 = clock.now()
        self._next = 0           # index of the next frame to deliver
        self.dropped_total = 0
        self.lost = False        # fault injection: the camera goes away

    @property
    def image_size(self):
        return tuple(self.renderer.calibration.image_size)

    def read(self) -> CameraFrame | None:
        if self.lost:
            from rig.errors import DeviceUnavailable
            raise DeviceUnavailable(f"{self.source}: the camera stopped delivering frames")
        t_due = self._t0 + self._next * self.period_s
        now = self.clock.now()
        dropped = 0
        if now < t_due:
            self.clock.sleep(t_due - now)
        elif now >= t_due + self.period_s:   # late: the frames exposed meanwhile are gone
            k = int(math.floor((now - self._t0) / self.period_s + 1e-9))
            dropped = k - self._next
            self._next = k
            t_due = self._t0 + k * self.period_s
        stroke_mm = float(self.stroke_fn())
        th1, th2, th3 = self.plant.step(stroke_mm)
        frame = self.renderer.render(th1, th2, th3)
        truth = {"stroke_mm": stroke_mm, "theta_deg": tuple(math.degrees(a) for a in (th1, th2, th3)),
                 "markers_px": frame.markers_px, "visible": frame.visible}
        out = CameraFrame(image=frame.image, t_s=t_due, index=self._next, dropped=dropped, truth=truth)
        self._next += 1
        self.dropped_total += dropped
        return out
