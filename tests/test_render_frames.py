"""The synthetic camera: geometry of the truth, exact discs, determinism, occlusion, distractors, its calibration."""

from pathlib import Path

import cv2
import numpy as np
import pytest

from rig.errors import CalibrationError, VisionError
from rig.model import forward, load_design
from rig.sim._render import MARKER_NAMES, Renderer, RenderConditions, default_sim_calibration, linkage_points
from rig.vision import load_calibration

ROOT = Path(__file__).resolve().parents[1]
DESIGN = load_design("paper-optimized")


@pytest.fixture(scope="module")
def cal():
    return default_sim_calibration()


def _blue_mask(image):
    hsv = cv2.cvtColor(image, cv2.COLOR_BGR2HSV)
    return cv2.inRange(hsv, (95, 90, 40), (130, 255, 255))


def test_shipped_sim_camera_file_is_the_default_sim_calibration(cal):
    shipped = load_calibration(ROOT / "calibration" / "sim-camera.json")
    assert shipped.image_size == (1280, 720)
    np.testing.assert_allclose(shipped.camera_matrix, cal.camera_matrix)
    np.testing.assert_allclose(shipped.dist_coeffs, cal.dist_coeffs)
    np.testing.assert_allclose(shipped.plane.rvec, cal.plane.rvec)
    np.testing.assert_allclose(shipped.plane.tvec, cal.plane.tvec)


def test_sim_camera_is_realistic_tilted_and_sees_the_whole_stroke(cal):
    assert 900 <= cal.camera_matrix[0, 0] <= 1100 and -0.15 <= cal.dist_coeffs[0] <= -0.05
    normal = cal.plane.R[:, 2]
    tilt_deg = np.degrees(np.arccos(abs(normal[2])))
    assert 10 <= tilt_deg <= 20
    assert 250 <= np.linalg.norm(cal.plane.tvec) <= 350
    pose = forward(DESIGN, np.radians(np.linspace(0, 37, 38)))
    for pts in pose.points.values():
        px = cal.plane_to_pixel(pts.reshape(-1, 2))
        assert np.all((px > 30) & (px < np.array([1250, 690])))


def test_truth_is_the_projection_of_the_joint_centres_from_link_lengths_and_angles(cal):
    r = Renderer(cal, DESIGN, RenderConditions(), seed=0)
    th = (0.31, 1.2, 2.0)   # explicit angles, not on the model's path: the plant may add backlash
    frame = r.render(*th)
    pts = linkage_points(DESIGN, *th)
    assert np.hypot(*(pts["J3"] - pts["J2"])) == pytest.approx(DESIGN.l2)
    assert np.hypot(*(pts["TIP"] - pts["J3"])) == pytest.approx(DESIGN.l3)
    for name in MARKER_NAMES:
        np.testing.assert_allclose(frame.markers_px[name], cal.plane_to_pixel(pts[name][None])[0], atol=1e-9)
        assert frame.visible[name]
    model = forward(DESIGN, np.array([0.3]))
    f2 = r.render_theta1(0.3)
    np.testing.assert_allclose(f2.points_mm["TIP"], model.points["TIP"][0], atol=1e-9)


def test_marker_discs_have_the_area_and_centroid_of_the_projected_disc(cal):
    r = Renderer(cal, DESIGN, RenderConditions(), seed=0)
    ring = np.column_stack([np.cos(np.linspace(0, 2 * np.pi, 512, endpoint=False)),
                            np.sin(np.linspace(0, 2 * np.pi, 512, endpoint=False))])
    for centre in ([0.0, 0.0], [44.0, 0.0], [25.9, 51.9], [91.0, 1.3]):
        img = np.zeros((720, 1280, 3), np.uint8)
        r._draw_disc(img, np.array(centre), 3.0, None, (250, 250, 250))
        cover = img[..., 0] / (250.0 * r._illum)
        cover[img[..., 0] == 0] = 0
        outline = cal.plane_to_pixel(np.array(centre) + 3.0 * ring)
        m = cv2.moments(outline.astype(np.float32))
        ys, xs = np.indices(cover.shape)
        assert cover.sum() == pytest.approx(m["m00"], rel=0.01)
        cx, cy = (cover * xs).sum() / cover.sum(), (cover * ys).sum() / cover.sum()
        assert np.hypot(cx - m["m10"] / m["m00"], cy - m["m01"] / m["m00"]) < 0.01
        # ... and that area centroid is not the projected centre: the offset the detector corrects for.
        centre_px = cal.plane_to_pixel(np.array([centre]))[0]
        assert np.hypot(cx - centre_px[0], cy - centre_px[1]) > 0.003


def test_same_seed_same_frames_and_noise_changes_with_the_seed(cal):
    cond = RenderConditions(noise_sigma=3.0, distractors=3)
    a = Renderer(cal, DESIGN, cond, seed=5).render(0.2, 0.7, 1.2).image
    b = Renderer(cal, DESIGN, cond, seed=5).render(0.2, 0.7, 1.2).image
    c = Renderer(cal, DESIGN, cond, seed=6).render(0.2, 0.7, 1.2).image
    assert np.array_equal(a, b)
    assert not np.array_equal(a, c)
    noise = a.astype(float) - Renderer(cal, DESIGN, RenderConditions(distractors=3), seed=5).render(0.2, 0.7, 1.2).image
    assert 2.0 < noise[:100, 1000:1200].std() < 4.0


def test_an_occluded_marker_is_invisible_and_leaves_no_blue_there(cal):
    r = Renderer(cal, DESIGN, RenderConditions(occlude=["J3"]), seed=0)
    frame = r.render_theta1(np.radians(10))
    assert frame.visible == {"J1": True, "J2": True, "J3": False, "TIP": True}
    mask = _blue_mask(frame.image)
    for name, (u, v) in frame.markers_px.items():
        patch = mask[int(v) - 8:int(v) + 9, int(u) - 8:int(u) + 9]
        assert (patch.mean() > 100) == (name != "J3")


def test_distractors_are_marker_coloured_but_off_the_linkage(cal):
    r = Renderer(cal, DESIGN, RenderConditions(distractors=8), seed=3)
    clean = Renderer(cal, DESIGN, RenderConditions(), seed=3)
    n_blue = cv2.connectedComponents(_blue_mask(r._background))[0] - 1
    assert n_blue >= 2
    assert cv2.connectedComponents(_blue_mask(clean._background))[0] - 1 == 0
    blue = _blue_mask(r._background)
    for th in np.radians(np.linspace(0, 37, 10)):
        f = r.render_theta1(th)
        for u, v in f.markers_px.values():
            assert blue[int(v) - 15:int(v) + 16, int(u) - 15:int(u) + 16].max() == 0


def test_bad_conditions_and_a_calibration_without_plane_are_clear_errors(cal):
    with pytest.raises(VisionError, match="unknown marker 'J5'"):
        RenderConditions(occlude=["J5"])
    with pytest.raises(VisionError, match="noise_sigma"):
        RenderConditions(noise_sigma=-1)
    bare = default_sim_calibration()
    bare.plane = None
    with pytest.raises(CalibrationError, match="plane"):
        Renderer(bare, DESIGN)


def test_motion_blur_spreads_the_marker_without_moving_it(cal):
    sharp = Renderer(cal, DESIGN, RenderConditions(), seed=0).render_theta1(0.2)
    blurred = Renderer(cal, DESIGN, RenderConditions(blur_px=6, blur_angle_deg=30), seed=0).render_theta1(0.2)
    u, v = (int(round(c)) for c in sharp.markers_px["J2"])
    roi = np.s_[v - 25:v + 25, u - 25:u + 25]
    ms, mb = _blue_mask(sharp.image[roi]), _blue_mask(blurred.image[roi])
    assert not np.array_equal(ms, mb)
    m1, m2 = cv2.moments(ms, True), cv2.moments(mb, True)
    assert abs(m1["m10"] / m1["m00"] - m2["m10"] / m2["m00"]) < 0.5
    assert sharp.markers_px == blurred.markers_px
