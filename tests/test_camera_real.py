"""The real camera path without a camera: a V4L2-like double (tests/_fake_camera.py) behind the V4L2 source checks
format negotiation, read-back refusal, driver time stamps and drop counting; an MJPG run records the camera's
bytes untouched and replays to the same angles; device nodes are live, never files."""

import json
import os
import subprocess
import sys
import time

import cv2
import numpy as np
import pytest

from rig.errors import DeviceUnavailable
from rig.hardware._camera import FrameTracker, open_camera
from rig.hardware._clock import MonotonicClock, VirtualClock
from rig.hardware._v4l2 import V4L2Camera

from _fake_camera import FakeV4L2Device, JpegCamera

ASK = {"pixel_format": "MJPG", "width": 1280, "height": 720, "fps": 60.0, "buffers": 2}


def test_the_asked_mode_is_set_read_back_and_reported():
    dev = FakeV4L2Device()
    cam = V4L2Camera("/dev/video7", MonotonicClock(), {**ASK, "exposure_us": 5000, "white_balance_k": 4000,
                                                       "focus": 30, "gain": 10}, device=dev)
    got = cam.report["got"]
    assert (got["pixel_format"], got["width"], got["height"], got["fps"]) == ("MJPG", 1280, 720, 60.0)
    assert got["exposure_us"] == 5000 and got["exposure_auto"] is False
    assert got["white_balance_k"] == 4000 and got["white_balance_auto"] is False
    assert got["focus"] == 30 and got["focus_auto"] is False and got["gain"] == 10
    assert cam.report["mismatches"] == [] and cam.report["asked"]["exposure_us"] == 5000
    sets = [c[1] for c in dev.calls if c[0] == "set_control"]
    # auto off before the value, or the camera refuses the value
    assert sets.index("exposure_auto") < sets.index("exposure_absolute")
    assert sets.index("white_balance_auto") < sets.index("white_balance_temperature")
    assert dev.calls[0][0] == "set_format" and not dev.started   # streaming starts at the first read
    frame = cam.read()
    assert dev.started and frame.fourcc == "MJPG" and frame.encoded == dev.delivered[0]
    assert frame.image.shape == (720, 1280, 3)
    cam.close()
    assert dev.closed


@pytest.mark.parametrize("modes, message", [
    ({"MJPG": [(1280, 720, 30.0)]}, "30 fps instead of 60"),
    ({"YUYV": [(1280, 720, 60.0)]}, "pixel format 'YUYV' instead of 'MJPG'"),
    ({"MJPG": [(640, 480, 60.0)]}, "size 640x480 instead of 1280x720"),
])
def test_a_camera_not_in_the_asked_mode_is_refused_before_streaming(modes, message):
    dev = FakeV4L2Device(modes)
    with pytest.raises(DeviceUnavailable, match=message):
        V4L2Camera("/dev/video7", MonotonicClock(), ASK, device=dev)
    assert dev.closed and not any(c[0] == "start" for c in dev.calls)


def test_a_control_the_camera_lacks_is_refused_too():
    dev = FakeV4L2Device(drop_controls=("white_balance_temperature",))
    with pytest.raises(DeviceUnavailable, match="white balance cannot be set or read back"):
        V4L2Camera("/dev/video7", MonotonicClock(), {**ASK, "white_balance_k": 4000}, device=dev)


def test_allow_mismatch_turns_the_refusal_into_a_warning(capsys):
    dev = FakeV4L2Device({"MJPG": [(1280, 720, 30.0)]})
    cam = V4L2Camera("/dev/video7", MonotonicClock(), {**ASK, "allow_mismatch": True}, device=dev)
    assert cam.report["mismatches"] == ["30 fps instead of 60"]
    assert "rig: warning: v4l2:///dev/video7: 30 fps instead of 60" in capsys.readouterr().err
    cam.close()


@pytest.mark.parametrize("soe, sign", [(False, -1), (True, +1)])
def test_the_driver_stamp_is_moved_to_mid_exposure(soe, sign):
    dev = FakeV4L2Device(latency_s=0.040, soe=soe)
    cam = V4L2Camera("/dev/video7", MonotonicClock(), {**ASK, "exposure_us": 8000}, device=dev)
    frame = cam.read()
    driver_t = dev.stamped[0]        # the double stamps "now - 40 ms" on CLOCK_MONOTONIC
    assert frame.stamp == "driver" and frame.exposure_s == pytest.approx(0.008)
    assert frame.t_s == pytest.approx(driver_t + sign * 0.004, abs=1e-9)
    assert frame.t_arrival_s - driver_t >= 0.040        # the arrival time is at least the latency late
    cam.close()


def test_a_stamp_not_on_the_monotonic_clock_falls_back_to_arrival_and_says_so():
    for dev in (FakeV4L2Device(monotonic=False), FakeV4L2Device(timestamps=[12.0, 12.0166])):
        cam = V4L2Camera("/dev/video7", MonotonicClock(), ASK, device=dev)
        t0 = time.monotonic()
        frame = cam.read()
        assert frame.stamp == "arrival" and t0 <= frame.t_s <= time.monotonic()
        cam.close()
    assert "not on the host's monotonic clock" in cam._tracker.note


def test_drops_are_counted_from_sequence_gaps_and_from_time_stamp_gaps():
    now = time.monotonic()
    period = 1 / 60
    # 0, 1, 2, [3, 4 lost], 5, 6; then a gap in time with no sequence gap (a driver that does not count them)
    seqs = [0, 1, 2, 5, 6, 7]
    ts = [now - 0.05 - period * (10 - k) for k in (0, 1, 2, 5, 6, 10)]    # all in the past, < 1 s old
    small = {"MJPG": [(320, 240, 60.0)]}
    cam = V4L2Camera("/dev/video7", MonotonicClock(), {**ASK, "width": 320, "height": 240},
                     device=FakeV4L2Device(small, sequences=seqs, timestamps=ts, image=np.zeros((240, 320, 3), np.uint8)))
    frames = [cam.read() for _ in seqs]
    assert [f.dropped for f in frames] == [0, 0, 0, 2, 0, 3]
    assert [f.sequence for f in frames] == seqs and all(f.stamp == "driver" for f in frames)
    cam.close()


def test_arrival_stamps_without_sequence_never_invent_drops():
    tr = FrameTracker(60.0, VirtualClock(), None)
    img = np.zeros((2, 2, 3), np.uint8)
    frames = [tr.frame(img, k, t_arrival=t, driver_t=None, sequence=None) for k, t in enumerate((0, 0.05, 0.051))]
    assert [f.dropped for f in frames] == [0, 0, 0] and {f.stamp for f in frames} == {"arrival"}


def test_yuyv_frames_are_decoded_and_carry_no_encoded_bytes():
    dev = FakeV4L2Device({"YUYV": [(1280, 720, 60.0)]}, image=np.full((720, 1280, 3), (200, 60, 20), np.uint8))
    cam = V4L2Camera("/dev/video7", MonotonicClock(), {**ASK, "pixel_format": "YUYV"}, device=dev)
    frame = cam.read()
    assert frame.encoded is None and frame.fourcc == "YUYV"
    assert np.abs(frame.image.astype(int)[360, 640] - (200, 60, 20)).max() <= 6
    cam.close()


def test_a_device_node_is_live_and_a_missing_one_is_an_error_not_an_empty_file():
    with pytest.raises(DeviceUnavailable, match="/dev/video97 does not exist"):
        open_camera("/dev/video97", MonotonicClock())
    with pytest.raises(DeviceUnavailable, match="does not exist"):
        open_camera("/dev/v4l/by-id/usb-Nope-video-index0", MonotonicClock())
    if sys.platform.startswith("linux") and not os.path.exists("/dev/video97"):
        with pytest.raises(DeviceUnavailable, match="camera 97: /dev/video97 does not exist"):
            open_camera("97", MonotonicClock())
    cam = open_camera("/dev/video7", MonotonicClock(), settings=ASK, v4l2_device=FakeV4L2Device())
    assert isinstance(cam, V4L2Camera) and cam.live and cam.source == "v4l2:///dev/video7"
    cam.close()


def test_the_real_rig_refuses_a_camera_in_the_wrong_mode_before_anything_moves(tmp_path, monkeypatch):
    """rig run's one camera opener: the fake camera gives 30 fps when 60 are asked → error, no dataset."""
    import rig.hardware._camera as camera_mod
    import rig.hardware._v4l2 as v4l2_mod
    from rig.run import config_from_dict, run_experiment
    from rig.sim._render import default_sim_calibration
    dev = FakeV4L2Device({"MJPG": [(1280, 720, 30.0)]})
    monkeypatch.setattr(v4l2_mod, "LinuxpyDevice", lambda path: dev)
    real_exists = os.path.exists
    monkeypatch.setattr(camera_mod.os.path, "exists", lambda p: p == "/dev/video7" or real_exists(p))
    monkeypatch.setattr(camera_mod, "_have_linuxpy", lambda backend: True)
    default_sim_calibration().save(tmp_path / "cal.json")
    cfg = config_from_dict({"camera": {"device": "/dev/video7"}}, "<test>")
    with pytest.raises(DeviceUnavailable, match="30 fps instead of 60"):
        run_experiment(cfg, sim=False, port="sim://?start_mm=0", calibration_path=str(tmp_path / "cal.json"),
                       out_dir=tmp_path / "ds")
    assert dev.closed and not (tmp_path / "ds").exists()


def test_an_mjpg_run_keeps_the_cameras_bytes_and_replays_to_the_same_angles(tmp_path):
    """Recorded as delivered (no re-encode), replayed through the real decoder path: the same angles."""
    from rig.analysis._redetect import redetect
    from rig.data import open_dataset
    from rig.hardware._jpeg import partial_decoder
    from rig.run import run_experiment

    from _run_helpers import small_config
    cams = []

    def jpeg(runner):
        runner.camera = JpegCamera(runner.camera, quality=80)
        cams.append(runner.camera)
    out = tmp_path / "ds"
    result = run_experiment(small_config(speed_mm_s=5.0), sim=True, fast=True, out_dir=out, duration_s=1.0,
                            prepare=jpeg)
    assert result.status == "complete" and result.frames == 30
    ds = open_dataset(out)
    assert ds.problems == [] and ds.frames["image"].str.endswith(".jpg").all()
    for k in (0, 17, 29):   # byte for byte what the camera handed over
        assert ds.read_encoded(k) == cams[0].delivered[k]
    assert list(ds.frames["sequence"]) == list(range(30)) and (ds.frames["stamp"] == "sim").all()
    assert ds.manifest["camera"]["stamp"] == "sim" and ds.manifest["summary"]["cpu_ms_p95"] > 0
    # the loop decoded the JPEGs itself, the tracked ones only in their marker windows (when rig.hardware._jpegrows
    # is built: CI checks it is); the replay below decodes each whole
    s = ds.manifest["summary"]
    assert s["jpeg_frames"] == 29 and s["jpeg_decoder"] == partial_decoder()   # (frame 0: the camera check's, whole)
    assert s["jpeg_frames_decoded_in_part"] >= (25 if partial_decoder() == "rows" else 0)
    live = ds.frames[["theta1_deg", "theta2_deg", "theta3_deg"]].to_numpy(float)
    again, problems = redetect(out)
    replay = again[["theta1_deg", "theta2_deg", "theta3_deg"]].to_numpy(float)
    assert problems == [] and np.isfinite(live).all()
    assert np.abs(replay - live).max() < 1e-9


def test_rig_camera_list_json_is_an_object_with_a_list_even_with_no_camera():
    p = subprocess.run([sys.executable, "-c", "from rig.cli import main; main()", "camera", "list", "--json"],
                       capture_output=True, text=True, timeout=60)
    assert p.returncode == 0, p.stderr
    out = json.loads(p.stdout)
    assert isinstance(out["cameras"], list)
    if not any(n.startswith("video") for n in (os.listdir("/dev") if os.path.isdir("/dev") else [])):
        assert out["cameras"] == []


def test_the_opencv_fallback_sets_fourcc_and_controls_reads_them_back_and_keeps_the_jpeg():
    from rig.hardware._camera import OpenCVCamera

    from _fake_camera import FakeVideoCapture
    cap = FakeVideoCapture()
    cam = OpenCVCamera(0, MonotonicClock(), settings={**ASK, "exposure_us": 4000}, live=True, capture=cap)
    got = cam.report["got"]
    assert cam.report["mismatches"] == [] and got["pixel_format"] == "MJPG" and got["fps"] == 60.0
    assert got["exposure_us"] == 4000 and got["exposure_auto"] is False and got["buffers"] == 2
    frame = cam.read()
    assert frame.fourcc == "MJPG" and frame.encoded[:2] == b"\xff\xd8" and frame.image.shape == (720, 1280, 3)
    assert frame.stamp == "driver" and frame.t_s == pytest.approx(cap.stamped[0] + 0.002, abs=1e-6)   # start of exposure + 2 ms
    cam.close()
    assert cap.released


def test_the_opencv_fallback_refuses_a_slower_camera():
    from rig.hardware._camera import OpenCVCamera

    from _fake_camera import FakeVideoCapture
    cap = FakeVideoCapture(max_fps=30.0)
    with pytest.raises(DeviceUnavailable, match="30 fps instead of 60"):
        OpenCVCamera(0, MonotonicClock(), settings=ASK, live=True, capture=cap)
    assert cap.released


def test_a_dataset_recorded_before_the_camera_columns_reads_as_before():
    from pathlib import Path

    from rig.data import open_dataset
    ds = open_dataset(Path(__file__).resolve().parents[1] / "datasets" / "sample")
    assert ds.problems == []
    assert (ds.frames["sequence"] == -1).all() and (ds.frames["dropped"] == -1).all()
    assert ds.frames["stamp"].isna().all()
    first = ds.frames.iloc[0]
    img = ds.read_image(first)
    assert img is not None and img.ndim == 3 and ds.read_encoded(first)[:4] == b"\x89PNG"
