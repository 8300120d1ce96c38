"""Camera sources: OpenCV video files and image sequences, globs, and the simulated camera's frame pacing."""


import cv2
import numpy as np
import pytest

from rig.errors import DeviceUnavailable
from rig.hardware._camera import ImageFolderCamera, OpenCVCamera, open_camera
from rig.hardware._clock import MonotonicClock, VirtualClock


def _frames(n=5, shape=(48, 64, 3)):
    return [np.full(shape, 20 * i, np.uint8) for i in range(n)]


def test_a_lossless_video_file_is_read_frame_by_frame_then_ends(tmp_path):
    path = tmp_path / "clip.mkv"
    vw = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"FFV1"), 30, (64, 48))
    for f in _frames():
        vw.write(f)
    vw.release()
    cam = open_camera(str(path), VirtualClock())
    assert isinstance(cam, OpenCVCamera) and cam.source == f"file://{path}" and not cam.live
    got = []
    while (frame := cam.read()) is not None:
        got.append(frame)
    cam.close()
    assert [f.index for f in got] == [0, 1, 2, 3, 4]
    assert all(np.array_equal(f.image, ref) for f, ref in zip(got, _frames()))


def test_a_printf_pattern_and_a_glob_read_the_same_image_sequence(tmp_path):
    for i, f in enumerate(_frames()):
        cv2.imwrite(str(tmp_path / f"img_{i:04d}.png"), f)
    by_glob = open_camera(str(tmp_path / "img_*.png"), VirtualClock())
    assert isinstance(by_glob, ImageFolderCamera) and by_glob.source.startswith("glob://")
    by_pattern = open_camera(str(tmp_path / "img_%04d.png"), VirtualClock())
    for ref in _frames():
        assert np.array_equal(by_glob.read().image, ref) and np.array_equal(by_pattern.read().image, ref)
    assert by_glob.read() is None and by_pattern.read() is None


def test_a_missing_camera_source_is_one_clear_error(tmp_path):
    with pytest.raises(DeviceUnavailable, match="does not exist"):
        open_camera(str(tmp_path / "nope.mkv"), VirtualClock())
    with pytest.raises(DeviceUnavailable, match="no image matches"):
        open_camera(str(tmp_path / "*.png"), VirtualClock())


class _StubRenderer:
    class calibration:
        image_size = (64, 48)

    def render(self, *th):
        class F:
            image = np.zeros((48, 64, 3), np.uint8)
            markers_px, visible = {}, {}
        return F()


class _StubPlant:
    def step(self, stroke):
        return (0.0, 0.0, 0.0)


def test_the_sim_camera_on_a_virtual_clock_delivers_every_frame_on_schedule_and_services_the_rig():
    clock = VirtualClock()
    from rig.sim._camera import SimCamera
    cam = SimCamera(_StubRenderer(), _StubPlant(), lambda t: 1.0, clock, fps=10.0)
    calls = []
    cam.idle = lambda: calls.append(clock.now())
    frames = [cam.read() for _ in range(4)]
    cam.close()
    assert [f.t_s for f in frames] == pytest.approx([0.0, 0.1, 0.2, 0.3])
    assert all(f.dropped == 0 for f in frames)
    # the rig is serviced at every exposure instant and every 20 ms of virtual time in between
    frame_times = {round(f.t_s, 9) for f in frames}
    assert frame_times <= {round(t, 9) for t in calls}
    assert np.diff(calls).max() <= 0.02 + 1e-9


def test_the_threaded_sim_camera_counts_frames_lost_when_the_reader_falls_behind():
    import time

    from rig.sim._camera import SimCamera
    cam = SimCamera(_StubRenderer(), _StubPlant(), lambda t: 1.0, MonotonicClock(), fps=100.0, buffer_frames=2)
    try:
        first = cam.read()
        time.sleep(0.3)                 # ~30 frame periods: the 2-frame buffer overflows
        frames = [first, cam.read(), cam.read(), cam.read()]   # what the buffer held, then fresh exposures
        # How many were lost, and where, depends on how much CPU the camera thread got (a loaded machine also
        # loses exposures in the thread itself); that every lost one is counted on the next frame does not, and
        # with 30 periods asleep and 2 buffers some must be lost.
        assert first.index == 0
        for before, after in zip(frames, frames[1:]):
            assert after.index - before.index - 1 == after.dropped, [(f.index, f.dropped) for f in frames]
        assert sum(f.dropped for f in frames) >= 1
        # and each lost exposure before a delivered frame has exactly one cause (those after the last one read are
        # in no frame's gap and not counted); a full buffer is the reader's (or, while a picture is still being
        # drawn, the simulator's), never the bus's (rate 0)
        causes = cam.drop_causes
        assert sum(causes.values()) == sum(f.dropped for f in frames) == cam.dropped_total and causes["bus"] == 0
        assert causes["reader"] + causes["render"] >= 1, causes
    finally:
        cam.close()


def test_exposures_the_capture_thread_reaches_late_are_taken_with_the_stroke_of_their_own_time():
    import time

    from rig.sim._camera import SimCamera
    calls = []

    def stroke(t):                      # the third exposure's thread stalls 0.12 s (7 periods at 60 fps)
        calls.append(t)
        if len(calls) == 3:
            time.sleep(0.12)
        return 2.0 * t
    cam = SimCamera(_StubRenderer(), _StubPlant(), stroke, MonotonicClock(), fps=60.0, buffer_frames=12)
    try:
        frames = [cam.read() for _ in range(14)]
    finally:
        cam.close()
    assert [f.index for f in frames] == list(range(14)) and not any(f.dropped for f in frames)
    assert cam.drop_causes["capture"] == 0
    for f in frames:                    # each frame's truth is the stroke at its exposure, not when it was taken
        assert f.truth["stroke_mm"] == pytest.approx(2.0 * f.t_s)
    assert np.diff([f.t_s for f in frames]) == pytest.approx(1 / 60)
