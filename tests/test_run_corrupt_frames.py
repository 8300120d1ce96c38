"""A camera frame that does not decode (a truncated JPEG: a USB glitch) is flagged and recorded as delivered, and
the run goes on; a camera whose frames stay undecodable fails the run with one line, the actuator stopped."""

import copy
import math

import numpy as np
import pytest

from rig.data import open_dataset
from rig.errors import CorruptFrameError
from rig.hardware._jpeg import decode_jpeg
from rig.run import run_experiment
from rig.run._runner import CORRUPT_IN_A_ROW_MAX

from _run_helpers import small_config


def _config(rate, frame_format="camera"):
    cfg = copy.deepcopy(small_config())
    cfg["sim"]["camera"].update(fourcc="MJPG", corrupt_rate=rate, drop_rate=0.0)
    cfg["recording"]["frame_format"] = frame_format
    return cfg


@pytest.mark.parametrize("frame_format", ["camera", "png"])
def test_a_corrupt_frame_is_flagged_recorded_as_it_came_and_the_run_goes_on(tmp_path, frame_format):
    result = run_experiment(_config(0.1, frame_format), sim=True, fast=True, out_dir=tmp_path / "ds", duration_s=3.0)
    ds = open_dataset(tmp_path / "ds")
    assert result.status == "complete", result.reason
    flagged = ds.frames["flags"].map(lambda f: "corrupt_frame" in f)
    assert 2 <= flagged.sum() == result.summary["corrupt_frames"] < len(ds.frames) // 2
    bad, good = ds.frames[flagged], ds.frames[~flagged]
    assert bad["theta2_deg"].isna().all() and bad["missing"].map(len).eq(4).all()
    # the bytes as the camera sent them, whatever the frame format: they still do not decode
    for rel in bad["image"]:
        assert rel.endswith(".jpg")
        with pytest.raises(CorruptFrameError):
            decode_jpeg((tmp_path / "ds" / rel).read_bytes())
    assert good["theta2_deg"].notna().mean() > 0.9          # the frames after one are found again
    assert ds.events["detail"].str.contains("does not decode").any()
    assert ds.manifest["counts"]["rerun_images"] == len(ds.frames) - flagged.sum()   # no broken image in the .rrd


def test_a_camera_whose_frames_stay_corrupt_fails_the_run_in_one_line_with_the_actuator_stopped(tmp_path):
    cfg = _config(1.0)
    result = run_experiment(cfg, sim=True, fast=True, out_dir=tmp_path / "ds", duration_s=3.0)
    assert result.status == "failed" and "\n" not in result.reason
    assert "first 5 frames do not decode" in result.reason
    ds = open_dataset(tmp_path / "ds")
    assert ds.events["detail"].str.contains("actuator stopped").any()


def test_corrupt_frames_in_a_row_during_the_run_fail_it(tmp_path, monkeypatch):
    # frames decode at the check, then stop decoding: the run ends after CORRUPT_IN_A_ROW_MAX of them
    import rig.sim._webcam as W
    shots = {"n": 0}
    original = W.Webcam.shot

    def shot(self, *a, **k):
        s = original(self, *a, **k)
        shots["n"] += 1
        s.corrupt = shots["n"] > 20
        return s
    monkeypatch.setattr(W.Webcam, "shot", shot)
    result = run_experiment(_config(0.0), sim=True, fast=True, out_dir=tmp_path / "ds", duration_s=5.0)
    assert result.status == "failed" and f"{CORRUPT_IN_A_ROW_MAX} frames in a row do not decode" in result.reason
    ds = open_dataset(tmp_path / "ds")
    flagged = ds.frames["flags"].map(lambda f: "corrupt_frame" in f)
    assert flagged.sum() == CORRUPT_IN_A_ROW_MAX and not flagged.iloc[:15].any()   # every one recorded
    assert math.isnan(ds.frames["theta1_deg"].iloc[-1]) and np.isfinite(ds.frames["theta1_deg"].iloc[5])


def test_a_replay_flags_the_same_frames(tmp_path):
    from rig.analysis._redetect import redetect
    run_experiment(_config(0.1), sim=True, fast=True, out_dir=tmp_path / "ds", duration_s=2.0)
    ds = open_dataset(tmp_path / "ds")
    live = ds.frames["flags"].map(lambda f: "corrupt_frame" in f).to_numpy()
    replayed, _ = redetect(tmp_path / "ds")
    flagged = replayed["flags"].map(lambda f: "detect_error" in str(f)).to_numpy()
    assert live.any() and np.array_equal(flagged, live)
    assert replayed.loc[live, "theta1_deg"].isna().all()
