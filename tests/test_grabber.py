"""The grabber thread (rig.hardware._grabber): the loop's pauses cost no frames, every frame it must drop is counted
on the next one, a camera's error comes after the frames it delivered, and the read's CPU stays on the frame."""

import time

import numpy as np
import pytest

from rig.errors import DeviceUnavailable
from rig.hardware._camera import CameraFrame
from rig.hardware._clock import MonotonicClock
from rig.hardware._grabber import Grabber
from rig.sim._camera import SimCamera


class _Live:
    """A live camera at ``fps``: frame k when its time comes, then DeviceUnavailable after ``n`` frames."""

    live, source = True, "fake://live"

    def __init__(self, fps=200.0, n=10_000):
        self.period, self.n, self.k, self.closed = 1 / fps, n, 0, False
        self.t0 = time.monotonic()

    def read(self):
        if self.k >= self.n:
            raise DeviceUnavailable("fake://live: the camera went away")
        time.sleep(max(0.0, self.t0 + self.k * self.period - time.monotonic()))
        np.sqrt(np.arange(20_000.0)).sum()                  # a little decoding work
        f = CameraFrame(image=np.zeros((4, 4, 3), np.uint8), t_s=self.k * self.period, index=self.k, sequence=self.k)
        self.k += 1
        return f

    def close(self):
        self.closed = True


def _gaps_are_counted(frames):
    for a, b in zip(frames, frames[1:]):
        assert b.sequence - a.sequence - 1 == b.dropped, [(f.sequence, f.dropped) for f in frames]


def test_frames_the_loop_is_too_slow_for_are_dropped_and_counted_on_the_next_one():
    cam = Grabber(_Live(fps=200.0), fps=200.0, max_s=0.0)     # the smallest queue: 4 frames
    try:
        frames = [cam.read()]
        time.sleep(0.2)                                      # 40 periods: the queue overflows
        frames += [cam.read() for _ in range(8)]
    finally:
        cam.close()
    _gaps_are_counted(frames)
    assert cam.dropped_by_grabber >= 1 and sum(f.dropped for f in frames) >= 1
    assert cam.camera.closed                                  # closing the grabber closes the camera
    assert all(f.read_cpu_s > 0 for f in frames)              # the read's CPU is the frame's


def test_a_camera_error_comes_after_every_frame_it_delivered():
    cam = Grabber(_Live(fps=500.0, n=5), fps=500.0)
    try:
        time.sleep(0.1)                                      # the camera has failed by now
        got = [cam.read().sequence for _ in range(5)]
        with pytest.raises(DeviceUnavailable, match="went away"):
            cam.read()
    finally:
        cam.close()
    assert got == [0, 1, 2, 3, 4]


def test_a_pause_longer_than_the_driver_buffers_costs_no_frame_with_the_grabber():
    from tests.test_run_camera import _StubPlant, _StubRenderer

    def frames_after_a_pause(grab: bool):
        cam = SimCamera(_StubRenderer(), _StubPlant(), lambda t: 1.0, MonotonicClock(), fps=30.0, buffer_frames=3)
        cam = Grabber(cam, fps=30.0, max_s=1.0) if grab else cam
        try:
            frames = [cam.read()]
            time.sleep(0.3)                                  # 9 periods: more than the camera's 3 buffers hold
            frames += [cam.read() for _ in range(10)]
            return cam, frames
        finally:
            cam.close()

    bare, frames = frames_after_a_pause(grab=False)
    _gaps_are_counted(frames)
    assert sum(f.dropped for f in frames) >= 1               # without it the buffers overflow
    grabbed, frames = frames_after_a_pause(grab=True)
    _gaps_are_counted(frames)
    # the grabber's 30-frame queue took the pause; what the twin still lost (its threads starved) is its own
    assert grabbed.dropped_by_grabber == 0
    assert grabbed.drop_causes["reader"] == grabbed.camera.drop_causes["reader"]
    assert sum(grabbed.drop_causes.values()) == sum(f.dropped for f in frames)
