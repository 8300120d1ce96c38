"""Replay tests: the detector on rendered sequences with known truth (centroids, angles, identity, occlusion)."""

import dataclasses

import cv2
import numpy as np
import pytest

from rig.model import forward, load_design
from rig.sim._render import Renderer, RenderConditions, default_sim_calibration
from rig.vision import MarkerDetector, find_blobs

DESIGN = load_design("paper-optimized")
CAL = default_sim_calibration()          # has lens distortion (k1 = -0.1) and a tilted plane


def _sequence(conditions, n=24, seed=0, design=DESIGN, theta1_deg=(0.0, 37.0)):
    r = Renderer(CAL, design, conditions, seed=seed)
    pose = forward(design, np.radians(np.linspace(*theta1_deg, n)))
    return [r.render(pose.theta1[i], pose.theta2[i], pose.theta3[i]) for i in range(n)]


def _replay(frames, detector, reset_each=False):
    """Centroid errors (px), angle errors (deg), identity errors, detections."""
    px_err, ang_err, identity_errors, dets = [], [], 0, []
    for f in frames:
        if reset_each:
            detector.reset()
        d = detector.detect(f.image)
        dets.append(d)
        for name, p in d.markers.items():
            e = np.subtract(p, f.markers_px[name])
            if np.hypot(*e) > 2.0:          # named the wrong blob
                identity_errors += 1
            else:
                px_err.append(e)
        truth = np.degrees(f.theta_rad)
        ang_err.append([np.nan if a is None else a - t for a, t in zip(d.theta_deg, truth)])
    return np.array(px_err), np.array(ang_err), identity_errors, dets


def _rms(e):
    return float(np.sqrt(np.nanmean(np.sum(e ** 2, axis=1)) if e.ndim == 2 and e.shape[1] == 2 else np.nanmean(e ** 2)))


@pytest.fixture(scope="module")
def clean_frames():
    return _sequence(RenderConditions(), n=30)


@pytest.fixture(scope="module")
def hard_frames():
    return _sequence(RenderConditions(noise_sigma=3.0, blur_px=4.0, blur_angle_deg=60, distractors=10), n=30, seed=7)


def test_clean_frames_give_centroids_within_005_px_and_angles_within_005_deg(clean_frames):
    px, ang, wrong, dets = _replay(clean_frames, MarkerDetector(CAL, DESIGN))
    assert wrong == 0 and len(px) == 4 * len(clean_frames)
    assert _rms(px) <= 0.05
    assert np.all(np.sqrt(np.mean(ang ** 2, axis=0)) <= 0.05)
    assert all(not d.flags for d in dets)


def test_noise_blur_and_distortion_stay_within_02_px_and_02_deg_with_no_identity_errors(hard_frames):
    px, ang, wrong, dets = _replay(hard_frames, MarkerDetector(CAL, DESIGN))
    assert wrong == 0 and len(px) == 4 * len(hard_frames)
    assert _rms(px) <= 0.2
    assert np.all(np.sqrt(np.mean(ang ** 2, axis=0)) <= 0.2)


def test_distractors_never_get_a_marker_name_even_without_tracking(hard_frames):
    assert len(find_blobs(hard_frames[0].image, MarkerDetector(CAL, DESIGN).config)) > 4   # they are really there
    _, _, wrong, dets = _replay(hard_frames, MarkerDetector(CAL, DESIGN), reset_each=True)
    assert wrong == 0
    assert all(not d.missing for d in dets)


def test_the_perspective_correction_brings_blob_centroids_to_the_disc_centres(clean_frames):
    det = MarkerDetector(CAL, DESIGN)
    raw_err, cor_err = [], []
    for f in clean_frames[:10]:
        d = det.detect(f.image)
        for b in find_blobs(f.image, det.config):
            name = min(f.markers_px, key=lambda n: np.hypot(b.x - f.markers_px[n][0], b.y - f.markers_px[n][1]))
            raw_err.append(np.subtract((b.x, b.y), f.markers_px[name]))
            cor_err.append(np.subtract(d.markers[name], f.markers_px[name]))
    assert _rms(np.array(cor_err)) < 0.6 * _rms(np.array(raw_err))


@pytest.mark.parametrize("hidden", ["J1", "J2", "J3", "TIP"])
def test_an_occluded_marker_is_reported_missing_and_no_angle_uses_it(hidden):
    frames = _sequence(RenderConditions(occlude=[hidden], distractors=6, noise_sigma=1.0), n=12, seed=2)
    px, ang, wrong, dets = _replay(frames, MarkerDetector(CAL, DESIGN))
    assert wrong == 0
    depends = {"J1": [0], "J2": [0, 1], "J3": [1, 2], "TIP": [2]}[hidden]
    for d in dets:
        assert d.missing == [hidden] and hidden not in d.markers and f"missing:{hidden}" in d.flags
        for k in range(3):
            assert (d.theta_deg[k] is None) == (k in depends)
    # the angles that can still be measured are as good as ever
    good = [k for k in range(3) if k not in depends]
    assert np.all(np.sqrt(np.mean(ang[:, good] ** 2, axis=0)) <= 0.05)


def test_tracking_takes_the_windowed_path_after_the_first_frame_and_reset_forgets(clean_frames):
    det = MarkerDetector(CAL, DESIGN)
    flags = [det.detect(f.image).tracked for f in clean_frames[:8]]
    assert flags[0] is False and all(flags[2:])
    det.reset()
    assert det.detect(clean_frames[8].image).tracked is False


def test_a_lost_track_falls_back_to_the_full_frame_and_finds_the_markers_again(clean_frames):
    det = MarkerDetector(CAL, DESIGN)
    det.detect(clean_frames[0].image)
    det.detect(clean_frames[1].image)
    d = det.detect(clean_frames[20].image)          # a jump far beyond the predicted windows
    assert d.tracked is False and not d.missing
    for name, p in d.markers.items():
        assert np.hypot(*np.subtract(p, clean_frames[20].markers_px[name])) < 0.1


def test_a_linkage_off_its_design_lengths_is_flagged(clean_frames):
    longer = dataclasses.replace(DESIGN, l2=DESIGN.l2 + 2.5)
    frames = _sequence(RenderConditions(), n=6, design=longer, theta1_deg=(5, 30))
    _, _, wrong, dets = _replay(frames, MarkerDetector(CAL, DESIGN))
    assert wrong == 0
    assert all("link_length_mismatch" in d.flags for d in dets)
    _, _, _, ok = _replay(clean_frames[:6], MarkerDetector(CAL, DESIGN))
    assert all("link_length_mismatch" not in d.flags for d in ok)


def test_dim_light_is_flagged_low_contrast_but_still_measured():
    frames = _sequence(RenderConditions(illumination=0.28, noise_sigma=1.0), n=6, seed=1)
    px, _, wrong, dets = _replay(frames, MarkerDetector(CAL, DESIGN))
    assert wrong == 0 and len(px) == 24
    assert all("low_contrast" in d.flags for d in dets)
    assert _rms(px) <= 0.2


def test_without_calibration_markers_are_named_by_link_ratios_and_no_angles_are_given(hard_frames):
    px, ang, wrong, dets = _replay(hard_frames, MarkerDetector(None, DESIGN))
    assert wrong == 0 and len(px) == 4 * len(hard_frames)
    assert all(d.theta_deg == (None, None, None) and not d.plane_mm for d in dets)
    assert _rms(px) <= 0.2     # raw blob centroids: no perspective correction without a calibration


def test_without_calibration_a_partial_chain_is_never_named_before_j1_was_anchored():
    frames = _sequence(RenderConditions(occlude=["J3"], distractors=8), n=8, seed=2)
    _, _, wrong, dets = _replay(frames, MarkerDetector(None, DESIGN), reset_each=True)
    assert wrong == 0
    assert all(d.markers == {} and "unanchored_chain" in d.flags for d in dets)


def test_without_calibration_j1_seen_once_anchors_the_chain_through_a_later_occlusion():
    full = _sequence(RenderConditions(distractors=8), n=4, seed=2, theta1_deg=(0, 4))
    hidden = _sequence(RenderConditions(occlude=["J3"], distractors=8), n=6, seed=2, theta1_deg=(5, 10))
    det = MarkerDetector(None, DESIGN)
    _, _, wrong, dets = _replay(full + hidden, det)
    assert wrong == 0
    assert all(d.missing == ["J3"] for d in dets[4:])


def test_a_blob_at_the_right_distance_but_off_every_pose_of_the_model_is_not_named():
    r = Renderer(CAL, DESIGN, RenderConditions(occlude=["J3", "TIP"]), seed=0)
    f = r.render_theta1(np.radians(10))
    j2 = f.points_mm["J2"]
    bend = f.theta_rad[0] + np.radians(150)          # link 2 folded back 150°: no pose of the linkage does that
    fake = j2 + DESIGN.l2 * np.array([np.cos(bend), np.sin(bend)])
    image = f.image.copy()
    r._draw_disc(image, fake, 3.0, None, (205, 95, 25))
    assert len(find_blobs(image, MarkerDetector(CAL, DESIGN).config)) == 3
    d = MarkerDetector(CAL, DESIGN).detect(image)
    assert sorted(d.markers) == ["J1", "J2"] and d.missing == ["J3", "TIP"]
    loose = MarkerDetector(CAL, DESIGN, MarkerDetector(CAL, DESIGN).config.replace(path_tol_mm=500.0, bend_tol_deg=90.0))
    assert "J3" in loose.detect(image).markers      # only the model gates (path, bends) kept it out


def test_explicit_angles_off_the_model_path_as_with_backlash_are_measured_frame_by_frame():
    rng = np.random.default_rng(11)
    r = Renderer(CAL, DESIGN, RenderConditions(noise_sigma=1.0, distractors=5), seed=11)
    det = MarkerDetector(CAL, DESIGN)
    for th1 in np.radians(rng.uniform(0, 37, 8)):
        pose = forward(DESIGN, np.array([th1]))
        th = (th1, pose.theta2[0] + np.radians(rng.uniform(-3, 3)), pose.theta3[0] + np.radians(rng.uniform(-3, 3)))
        det.reset()
        d = det.detect(r.render(*th).image)
        assert not d.missing and "link_length_mismatch" not in d.flags
        np.testing.assert_allclose(d.theta_deg, np.degrees(th), atol=0.05)


@pytest.mark.parametrize("design_name", ["paper-original"])
def test_another_design_is_rendered_and_measured_with_its_own_link_lengths(design_name):
    design = load_design(design_name)
    frames = _sequence(RenderConditions(noise_sigma=1.0), n=8, design=design, theta1_deg=(0, design.theta1_end))
    px, ang, wrong, dets = _replay(frames, MarkerDetector(CAL, design))
    assert wrong == 0 and len(px) == 32
    assert np.all(np.sqrt(np.mean(ang ** 2, axis=0)) <= 0.05)


@pytest.mark.parametrize("cast_bgr", [(0.7, 1.0, 1.25), (1.2, 1.0, 0.8), (0.6, 0.9, 1.4)])
def test_a_warm_or_cold_colour_cast_of_the_lab_light_does_not_break_detection(cast_bgr):
    frames = _sequence(RenderConditions(noise_sigma=1.5), n=6, seed=4)
    det = MarkerDetector(CAL, DESIGN)
    for f in frames:
        cast = np.clip(f.image * np.array(cast_bgr), 0, 255).astype(np.uint8)
        d = det.detect(cast)
        assert not d.missing
        for name, p in d.markers.items():
            assert np.hypot(*np.subtract(p, f.markers_px[name])) < 0.1


@pytest.mark.parametrize("chord_px", [4.0, 8.0])      # hides about 26 % and 7 % of the J3 disc
def test_a_partly_hidden_marker_is_reported_missing_not_at_a_biased_position(chord_px):
    r = Renderer(CAL, DESIGN, RenderConditions(noise_sigma=1.0), seed=3)
    f = r.render_theta1(np.radians(12))
    image = f.image.copy()
    x, y = f.markers_px["J3"]
    cv2.rectangle(image, (int(round(x + chord_px)), int(y - 20)), (int(x + 30), int(y + 20)), (90, 110, 150), -1)
    d = MarkerDetector(CAL, DESIGN).detect(image)
    assert "J3" in d.missing and "partial:J3" in d.flags
    assert d.theta_deg[0] is not None and d.theta_deg[1] is None and d.theta_deg[2] is None


def test_a_big_blue_object_right_next_to_a_marker_neither_hides_nor_replaces_it():
    r = Renderer(CAL, DESIGN, RenderConditions(), seed=0)
    f = r.render_theta1(np.radians(5))
    image = f.image.copy()
    tip = f.points_mm["TIP"]
    r._draw_disc(image, tip + np.array([9.8, 0.0]), 6.0, None, (205, 95, 25))   # 0.8 mm gap to the TIP marker
    d = MarkerDetector(CAL, DESIGN).detect(image)
    assert not d.missing
    assert np.hypot(*np.subtract(d.markers["TIP"], f.markers_px["TIP"])) < 0.1


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_the_detectors_median_is_numpys_median(dtype):
    from rig.vision._blobs import median
    rng = np.random.default_rng(7)
    for n in range(1, 80):                       # odd and even counts, ties included
        a = np.round(rng.normal(size=n), 1 if n % 3 else 6).astype(dtype)
        assert median(a) == float(np.median(a)), n
    assert median([4.0, 1.0, 3.0, 2.0]) == 2.5 and np.isnan(median(np.array([], dtype)))


def test_prepare_fills_the_offset_grid_ahead_and_changes_no_value(hard_frames):
    # rig run calls prepare() before its first frame: the perspective offsets along the model's paths are computed
    # in one call, and a run sweeping the paths computes (almost) none on the way; the detections are the same
    ahead, lazy = MarkerDetector(CAL, DESIGN), MarkerDetector(CAL, DESIGN)
    ahead.prepare()
    cells = len(ahead._offset_cache)
    assert cells > 500
    computed = []
    original = ahead._perspective_offsets
    ahead._perspective_offsets = lambda pts: computed.append(len(pts)) or original(pts)
    for f in hard_frames:
        a, b = ahead.detect(f.image), lazy.detect(f.image)
        assert a.to_dict() == b.to_dict()
    assert sum(computed) <= 2 and len(lazy._offset_cache) > 30
    # without a calibration there is no grid to fill
    bare = MarkerDetector(None, DESIGN)
    bare.prepare()
    assert bare._offset_cache == {}
