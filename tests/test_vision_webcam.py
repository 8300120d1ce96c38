"""The webcam twin and the detector on its frames (issue 10 items 5-6, issue 12 item 4's camera half).

Replay (the Done-when): the paper's speed, exposures up to the whole frame period, a 15 ms rolling shutter, MJPEG
quality 65-90 at 4:2:0, white-balance casts (and auto loops), glossy highlights on a third of the frames: every
marker found and named in >= 97 % of frames, angles against the mid-exposure truth within the tolerances below.
"""

import math

import cv2
import numpy as np
import pytest

from rig.errors import ConfigError
from rig.hardware._clock import VirtualClock
from rig.model import SliderCrank, load_design
from rig.run import config_from_dict
from rig.run._config import DEFAULTS
from rig.sim._camera import SimCamera
from rig.sim._linkage import LinkagePlant, PlantSpec
from rig.sim._render import Led, Renderer, RenderConditions, default_sim_calibration
from rig.sim._webcam import Webcam, WebcamSpec
from rig.vision._detector import MarkerDetector

DESIGN = load_design("paper-optimized")
CAL = default_sim_calibration()
GEOMETRY = SliderCrank.from_json(DEFAULTS["actuator"]["geometry"])
FPS = 60.0
SPEED = 3.5          # mm/s: the paper's 0.32 rad/s at joint 1

# Measured on this replay: every marker found and named in 100 % of the 360 frames (each segment, and the ~1/3 with
# a highlight); angle RMS 0.020 / 0.043 / 0.060 deg (theta1..3), max 0.087 / 0.153 / 0.299 deg. Tolerances: the
# measured RMS x ~1.7 and max x 1.5, inside the 0.15 / 0.6 deg.
RMS_TOL_DEG = 0.10
MAX_TOL_DEG = 0.45
FOUND_MIN = 0.97

# (jpeg quality, exposure ms, locked white-balance cast B/G/R, auto exposure + white balance, seed)
SEGMENTS = [
    (90, 16.6, (1.0, 1.0, 1.0), False, 1),
    (65, 16.6, (1.0, 1.0, 1.0), False, 2),
    (80, 16.6, (0.85, 1.0, 1.15), False, 3),      # warm light
    (65, 16.6, (1.1, 1.0, 0.9), False, 4),        # cold light
    (75, 8.0, (1.0, 1.0, 1.0), True, 5),          # auto exposure and white balance drifting
    (85, 12.0, (0.9, 1.0, 1.1), False, 6),
]


def _camera(spec: WebcamSpec, seed: int, *, led=None, led_state=None):
    plant = LinkagePlant(DESIGN, GEOMETRY, PlantSpec(backlash_deg=(0.4, 0.8, 1.2)))
    renderer = Renderer(CAL, plant.design, RenderConditions(noise_sigma=1.5), seed=seed)
    clock = VirtualClock()
    lo, hi = 0.0, 7.34
    period = 2 * (hi - lo) / SPEED
    phase0 = 0.37 * seed                # each segment starts elsewhere in the cycle (both directions covered)

    def stroke(t):
        ph = (t + phase0) % period
        return lo + SPEED * ph if ph < period / 2 else hi - SPEED * (ph - period / 2)
    webcam = Webcam(spec, 1 / FPS, seed=seed, led=led, led_state=led_state)
    return SimCamera(renderer, plant, stroke, clock, fps=FPS, webcam=webcam)


def _frames(spec: WebcamSpec, seed: int, n: int, **kw):
    cam = _camera(spec, seed, **kw)
    try:
        return [cam.read() for _ in range(n)]
    finally:
        cam.close()


def _replay(frames, readout_s=0.015, use_time=True):
    det = MarkerDetector(CAL, DESIGN, readout_s=readout_s)
    found, errs, dets = 0, [], []
    for f in frames:
        d = det.detect(f.image, t_s=f.t_s if use_time else None)
        dets.append(d)
        if not d.missing:
            found += 1
            errs.append(np.subtract(d.theta_deg, f.truth["theta_deg"]))
    return found / len(frames), np.array(errs), dets


@pytest.fixture(scope="module")
def replay():
    out = []
    for quality, exposure_ms, cast, auto, seed in SEGMENTS:
        spec = WebcamSpec(jpeg_quality=quality, exposure_ms=exposure_ms, readout_ms=15.0, wb_gains_bgr=cast,
                          auto_exposure=auto, auto_white_balance=auto, highlight_fraction=1 / 3, drop_rate=0.0)
        frames = _frames(spec, seed, 60)
        out.append((spec, frames, *_replay(frames)))
    return out


def test_every_marker_is_found_and_named_on_webcam_frames(replay):
    for spec, frames, found, _, dets in replay:
        assert found >= FOUND_MIN, (spec, found, [d.flags for d in dets if d.missing][:3])
    highlighted = [(f, d) for _, frames, _, _, dets in replay for f, d in zip(frames, dets) if f.truth["highlight"]]
    n = sum(len(r[1]) for r in replay)
    assert 0.25 <= len(highlighted) / n <= 0.42                       # a third of the frames carry a highlight
    assert sum(not d.missing for _, d in highlighted) / len(highlighted) >= FOUND_MIN


def test_angles_match_the_mid_exposure_truth(replay):
    errs = np.concatenate([e for *_, e, _ in replay])
    rms = np.sqrt((errs ** 2).mean(axis=0))
    worst = np.abs(errs).max(axis=0)
    print(f"webcam replay: {len(errs)} frames, rms {np.round(rms, 3)} deg, max {np.round(worst, 3)} deg")
    assert np.all(rms <= RMS_TOL_DEG) and np.all(worst <= MAX_TOL_DEG), (rms, worst)


def test_the_exposures_are_as_stated_blur_at_the_papers_speed_and_the_casts():
    spec = WebcamSpec(exposure_ms=16.6, drop_rate=0.0, highlight_fraction=0.0)
    frames = _frames(spec, 1, 40)
    blur = np.array([[f.truth["blur_px"][n] for n in ("J2", "J3", "TIP")] for f in frames[1:]])
    # each marker is blurred along its own velocity: the TIP several times J2 (~90 vs ~15 mm/s in the issue)
    assert np.median(blur[:, 2] / np.maximum(blur[:, 0], 1e-6)) > 2.5
    assert blur[:, 2].max() > 2.5                                  # px over a whole-period exposure
    tip_v = np.array([f.truth["markers_px"]["TIP"] for f in frames])
    assert np.median(np.hypot(*np.diff(tip_v, axis=0).T)) * FPS > 150   # px/s: the TIP really moves


def test_the_reported_blur_length_follows_the_true_one(replay):
    pairs = np.array([(d.blur_px[n], f.truth["blur_px"][n]) for _, frames, _, _, dets in replay
                      for f, d in zip(frames, dets) for n in ("J3", "TIP") if n in d.blur_px])
    long = pairs[pairs[:, 1] > 2.5]
    assert len(long) > 50
    err = long[:, 0] - long[:, 1]
    # measured: bias +0.2..0.8 px, sd ~0.8 px above 2.5 px; below ~2 px the estimate has a 1-2 px floor
    assert abs(err.mean()) < 1.0 and err.std() < 1.2, (err.mean(), err.std())


def test_rolling_shutter_offsets_are_reported_and_corrected(replay):
    _, frames, _, errs, dets = replay[0]
    for f, d in zip(frames, dets):
        for n, dt in d.time_offset_s.items():
            assert dt == pytest.approx(f.truth["marker_time_offset_s"][n], abs=1e-4)   # row time within 0.1 ms
    assert sum(d.shutter_corrected for d in dets) >= len(dets) - 2
    _, raw_errs, _ = _replay(frames, readout_s=0.0)
    rms = np.sqrt((errs ** 2).mean(axis=0))
    raw = np.sqrt((raw_errs ** 2).mean(axis=0))
    print(f"rolling shutter: theta rms corrected {np.round(rms, 3)}, uncorrected {np.round(raw, 3)} deg")
    assert raw[2] > 1.5 * rms[2], (raw, rms)       # uncorrected, the rows' time offsets show in theta3


def test_the_twin_delivers_mjpeg_420_bytes_and_the_picture_decoded_from_them():
    f = _frames(WebcamSpec(jpeg_quality=70, drop_rate=0.0), 2, 2)[1]
    assert f.fourcc == "MJPG" and f.encoded[:2] == b"\xff\xd8"
    assert np.array_equal(f.image, cv2.imdecode(np.frombuffer(f.encoded, np.uint8), cv2.IMREAD_COLOR))
    sof = f.encoded.index(b"\xff\xc0")          # baseline SOF0: 3 components, Y 2x2, Cb and Cr 1x1 (4:2:0)
    comps = f.encoded[sof + 10:sof + 19]
    assert comps[1] == 0x22 and comps[4] == 0x11 and comps[7] == 0x11
    assert len(f.encoded) < 0.35e6


def test_time_stamps_are_late_by_the_jittered_latency_and_the_truth_keeps_the_exposure():
    spec = WebcamSpec(latency_ms=35.0, latency_jitter_ms=3.0, drop_rate=0.0)
    frames = _frames(spec, 3, 60)
    late = np.array([f.t_s - f.truth["t_mid_exposure_s"] for f in frames]) * 1000
    assert all(f.stamp == "driver" for f in frames)
    np.testing.assert_allclose(late, [f.truth["camera_latency_ms"] for f in frames], atol=1e-9)
    assert abs(late.mean() - 35.0) < 1.5 and 1.5 < late.std() < 4.5 and np.all(np.abs(late - 35) <= 9 + 1e-9)
    np.testing.assert_allclose(np.diff([f.truth["t_mid_exposure_s"] for f in frames]), 1 / FPS, atol=1e-9)


def test_dropped_frames_show_as_sequence_gaps_and_the_virtual_clock_run_is_deterministic():
    spec = WebcamSpec(drop_rate=0.2, fourcc="MJPG")
    a, b = _frames(spec, 4, 30), _frames(spec, 4, 30)
    seq = [f.sequence for f in a]
    assert sum(f.dropped for f in a) >= 2
    assert all(s1 - s0 - 1 == f.dropped for s0, s1, f in zip(seq, seq[1:], a[1:]))
    assert [f.encoded for f in a] == [f.encoded for f in b]


def test_auto_exposure_and_white_balance_drift_only_when_not_locked():
    locked = _frames(WebcamSpec(drop_rate=0.0), 5, 60)
    auto = _frames(WebcamSpec(drop_rate=0.0, auto_exposure=True, auto_white_balance=True), 5, 60)
    assert np.ptp([f.truth["gains_bgr"] for f in locked], axis=0).max() == 0
    assert len({f.exposure_s for f in locked}) == 1
    g = np.array([f.truth["gains_bgr"] for f in auto])
    assert np.ptp(g, axis=0).min() > 0.01 and len({f.exposure_s for f in auto}) > 30


def test_the_sync_led_is_rendered_row_by_row_with_the_rolling_shutter_and_exposure():
    period = 1 / FPS
    led = Led(position_mm=(-35.0, 5.0), diameter_mm=3.0)
    # a code switching half a period away from the frames' reference instants: each frame sees it on or off
    frames = _frames(WebcamSpec(exposure_ms=8.0, drop_rate=0.0), 6, 6, led=led,
                     led_state=lambda t: ((t + period / 2) % (2 * period)) < period)
    fr = [f.truth["led_fraction"] for f in frames]
    assert all(v is not None and 0 <= v <= 1 for v in fr)
    assert {f.truth["led_on"] for f in frames} == {True, False}
    on = [f for f in frames if f.truth["led_fraction"] > 0.9]
    off = [f for f in frames if f.truth["led_fraction"] < 0.1]
    assert on and off and len(on) + len(off) == len(frames)
    px = CAL.plane_to_pixel(np.array([led.position_mm]))[0].round().astype(int)
    red = lambda f: float(f.image[px[1] - 1:px[1] + 2, px[0] - 1:px[0] + 2, 2].mean())   # noqa: E731
    assert min(red(f) for f in on) > max(red(f) for f in off) + 80
    # a switch inside the exposure: partial brightness
    from rig.sim._render import Exposure
    r = Renderer(CAL, DESIGN, RenderConditions(), seed=0)
    H = CAL.image_size[1]
    t_led = (CAL.plane_to_pixel(np.array([led.position_mm]))[0][1] + 0.5 - H / 2) / H * 0.015
    f = r.render(0.2, 0.6, 1.0, exposure=Exposure(exposure_s=0.008, readout_s=0.015, led=led,
                                                  led_on=lambda t: np.asarray(t) > t_led))
    assert 0.35 < f.extra["led_fraction"] < 0.65
    # a short exposure and the switch at the LED's centre row: rows above (read out earlier) off, below on
    f = r.render(0.2, 0.6, 1.0, exposure=Exposure(exposure_s=0.0001, readout_s=0.015, led=led,
                                                  led_on=lambda t: np.asarray(t) > t_led))
    col = f.image[px[1] - 4:px[1] + 5, px[0], 2].astype(float)
    assert col[-3] > col[2] + 80, col


def test_default_config_keys_and_their_checks():
    cfg = config_from_dict({}, "<t>")
    assert cfg["sim"]["camera_latency_ms"] == 35.0 and cfg["sim"]["camera_latency_jitter_ms"] == 3.0
    assert cfg["sim"]["camera"]["fourcc"] == "MJPG" and cfg["sim"]["camera"]["auto_exposure"] is False
    spec = WebcamSpec.from_config(cfg["sim"])
    assert spec.latency_ms == 35.0 and spec.exposure_ms <= 1000 / cfg["sim"]["fps"]
    for bad, match in [({"camera": {"jpeg_quality": 0}}, "jpeg_quality"),
                       ({"camera": {"exposure_ms": 30.0}}, "exposure_ms"),
                       ({"camera": {"auto_exposure": "yes"}}, "auto_exposure"),
                       ({"camera": {"drop_rate": 1.5}}, "drop_rate"),
                       ({"camera_latency_ms": -1}, "camera_latency_ms"),
                       ({"camera": {"fourcc": "H264"}}, "fourcc"),
                       ({"camera": {"bogus": 1}}, "unknown key"),
                       ({"led": {"position_mm": [1.0]}}, "position_mm")]:
        with pytest.raises(ConfigError, match=match):
            config_from_dict({"sim": bad}, "<t>")
    assert math.isfinite(cfg["sim"]["led"]["diameter_mm"])


def test_a_default_sim_run_records_the_injected_latency_and_the_true_exposure_times(tmp_path):
    from rig.data import open_dataset
    from rig.run import run_experiment
    cfg = config_from_dict({"sim": {"fps": 30.0}, "profile": {"duration_s": 1.0}}, "<test>")
    result = run_experiment(cfg, sim=True, fast=True, out_dir=tmp_path / "ds", duration_s=1.0)
    ds = open_dataset(tmp_path / "ds")
    assert result.status == "complete"
    assert ds.truth["camera_latency_ms"] == 35.0 and ds.truth["camera"]["fourcc"] == "MJPG"
    assert ds.manifest["sources"]["camera"].endswith("/webcam")
    f = ds.frames
    late_ms = (f["t_s"] - f["truth_t_exposure_s"]) * 1000
    assert abs(late_ms.mean() - 35.0) < 2.0 and late_ms.between(26, 44).all()
    assert f["missing"].map(len).eq(0).all() and f["TIP_blur_px"].notna().all()
