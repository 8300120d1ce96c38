"""Plane calibration (rig.calibration._plane) at unit level: exact image points, closed-form frames, files.

Image points here come from plain ``cv2.projectPoints`` of known poses (no rendering, no detector), so the pose,
the model frame and the camera check are compared with closed-form values to 1e-6; the few tests that need an
image draw only the stand's ArUco markers (rig.sim._references.draw_references) on a flat grey background.
Tolerances on those (0.3 mm, 0.3 px) are about twice the ArUco re-solve's own error measured in
tests/test_plane_check.py (0.17 mm shift on an unbumped camera).
"""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

import rig.calibration._plane as plane_mod
from rig.calibration._board import BoardDetection, make_board
from rig.calibration._file import Calibration, PlanePose
from rig.calibration._intrinsics import circle_centre_bias
from rig.calibration._plane import (CHECK_MAX_SHIFT_MM, CHECK_MAX_THETA_DEG, WARN_PLANE_RMS_PX, board_pose,
                                    calibrate_plane, calibrate_plane_from_references, check_plane,
                                    detect_references, draw_plane_axes, load_references, marker_centres_px,
                                    plane_check_message, plane_from_board)
from rig.errors import CalibrationError
from rig.model import load_design
from rig.sim._references import bumped, draw_references
from rig.sim._render import default_sim_calibration

SIM = default_sim_calibration()                 # 1280x720, fx 1000 px, k1 -0.1, plane 280 mm away, tilted 16°
INTRINSICS = Calibration(SIM.camera_matrix, SIM.dist_coeffs, SIM.image_size, rms_px=0.0,
                         quality={"intrinsics": "kept"})
DESIGN = load_design("paper-optimized")
# A board pose in view of SIM: 260 mm away, tilted 12° and 8°, turned 20° (board mm → camera)
RVEC_B = cv2.Rodrigues(cv2.Rodrigues(np.radians([12.0, 0.0, 0.0]))[0] @ cv2.Rodrigues(np.radians([0.0, 8.0, 20.0]))[0])[0].ravel()
TVEC_B = np.array([-70.0, -40.0, 260.0])


def rz(deg):
    a = math.radians(deg)
    return np.array([[math.cos(a), -math.sin(a), 0.0], [math.sin(a), math.cos(a), 0.0], [0.0, 0.0, 1.0]])


def rot(rvec):
    return cv2.Rodrigues(np.asarray(rvec, float).reshape(3, 1))[0]


def project(cal, pts3, rvec, tvec):
    px, _ = cv2.projectPoints(np.asarray(pts3, float).reshape(-1, 3), np.asarray(rvec, float),
                              np.asarray(tvec, float), cal.camera_matrix, cal.dist_coeffs)
    return px.reshape(-1, 2)


def model_to_camera(model_xy, origin, angle, flip_y, height):
    """The module docstring's frame, written out: board = origin + Rz(angle) · diag(1, ±1) · model, lifted
    ``height`` towards the camera (board z = -height); then the board pose."""
    m = np.column_stack([model_xy, np.zeros(len(model_xy))])
    m[:, 1] *= -1.0 if flip_y else 1.0
    board = (rz(angle) @ m.T).T + np.array([origin[0], origin[1], -height])
    return (rot(RVEC_B) @ board.T).T + TVEC_B


PROBE = np.array([[0.0, 0.0], [45.0, 0.0], [80.0, 25.0], [30.0, 60.0], [-15.0, 20.0]])


# --- board_pose -----------------------------------------------------------------------------------------------
def board_points():
    return make_board("chessboard", "9x6", 20.0).object_points()


def test_board_pose_recovers_an_exact_pose_with_zero_rms():
    obj = board_points()
    img = project(INTRINSICS, obj, RVEC_B, TVEC_B)
    rvec, tvec, rms = board_pose(INTRINSICS, img.reshape(-1, 1, 2).tolist(), obj.reshape(-1, 1, 3).tolist())
    assert rvec.shape == (3,) and tvec.shape == (3,)
    assert np.allclose(rvec, RVEC_B, atol=1e-7) and np.allclose(tvec, TVEC_B, atol=1e-5)
    assert rms < 1e-6


def test_board_pose_is_the_least_squares_pose_and_its_rms_the_reprojection_rms():
    obj = board_points()
    noise = np.random.default_rng(3).normal(0.0, 0.4, (len(obj), 2))
    img = project(INTRINSICS, obj, RVEC_B, TVEC_B) + noise
    rvec, tvec, rms = board_pose(INTRINSICS, img, obj)
    # plain OpenCV: the iterative (LM) solution from the true pose is the same minimum
    ok, r_ref, t_ref = cv2.solvePnP(obj, img, INTRINSICS.camera_matrix, INTRINSICS.dist_coeffs,
                                    RVEC_B.reshape(3, 1).copy(), TVEC_B.reshape(3, 1).copy(), True,
                                    cv2.SOLVEPNP_ITERATIVE)
    assert ok and np.allclose(rvec, r_ref.ravel(), atol=1e-6) and np.allclose(tvec, t_ref.ravel(), atol=1e-4)
    res = project(INTRINSICS, obj, rvec, tvec) - img
    assert rms == pytest.approx(math.sqrt(np.mean(np.sum(res ** 2, axis=1))), rel=1e-9)
    assert 0.2 < rms < 0.8                                   # the noise's own RMS (0.4 √2 ≈ 0.57)


def test_board_pose_takes_integer_coordinates():
    # a board of whole-mm points and pixels rounded to whole pixels (a hand-measured target): still solved
    obj = board_points().astype(int)
    img = np.round(project(INTRINSICS, obj, RVEC_B, TVEC_B)).astype(int)
    rvec, tvec, rms = board_pose(INTRINSICS, img, obj)
    assert np.allclose(tvec, TVEC_B, atol=0.5) and 0.1 < rms < 0.5      # rounding: ~0.4 px RMS


def test_a_failed_solve_is_one_clear_error(monkeypatch):
    monkeypatch.setattr(plane_mod.cv2, "solvePnP", lambda *a, **k: (False, None, None))
    with pytest.raises(CalibrationError, match=r"^could not compute the board pose \(solvePnP failed\); retake the "
                                               r"image with the whole board sharp and in view$"):
        board_pose(INTRINSICS, np.zeros((6, 2)), board_points()[:6])


# --- plane_from_board: the frame conventions ------------------------------------------------------------------
@pytest.mark.parametrize("origin, angle, flip_y, height", [
    ((0.0, 0.0), 0.0, False, 0.0), ((40.0, 30.0), 25.0, False, 0.0), ((50.0, 20.0), 90.0, True, 0.0),
    ((-10.0, 15.0), -35.0, False, 6.0), ((12.0, -8.0), 160.0, True, 4.5)])
def test_the_model_frame_follows_its_definition(origin, angle, flip_y, height):
    rvec, tvec = plane_from_board(RVEC_B, TVEC_B, origin, angle, flip_y, height)
    assert rvec.shape == (3,) and tvec.shape == (3,)
    R = rot(rvec)
    assert np.linalg.det(R) == pytest.approx(1.0)
    cam = (R @ np.column_stack([PROBE, np.zeros(len(PROBE))]).T).T + tvec
    assert np.allclose(cam, model_to_camera(PROBE, origin, angle, flip_y, height), atol=1e-9)


def test_the_frame_defaults_are_the_board_frame():
    rvec, tvec = plane_from_board(RVEC_B.tolist(), TVEC_B.reshape(3, 1))
    assert np.allclose(rot(rvec), rot(RVEC_B), atol=1e-12) and np.allclose(tvec, TVEC_B, atol=1e-12)
    rvec, tvec = plane_from_board([0, 0, 0], [0, 0, 300])               # integers: a board square on
    assert np.allclose(rvec, 0.0) and np.allclose(tvec, [0.0, 0.0, 300.0])


# --- calibrate_plane (the detector replaced by exact points) --------------------------------------------------
class ExactDetector:
    """What a perfect detector would return for ``board`` at the board pose (points ``keep``)."""
    bias = False
    keep = None

    def __init__(self, board):
        self.board = board

    def detect(self, image):
        obj = self.board.object_points()
        ids = np.arange(len(obj)) if self.keep is None else np.asarray(self.keep)
        obj = obj[ids]
        img = project(INTRINSICS, obj, RVEC_B, TVEC_B)
        if self.bias:   # blob centroids, not the images of the centres
            img = img + circle_centre_bias(self.board, obj, RVEC_B, TVEC_B, INTRINSICS.camera_matrix,
                                           INTRINSICS.dist_coeffs)
        return BoardDetection(img, obj, ids, self.keep is None)


@pytest.fixture
def exact(monkeypatch):
    monkeypatch.setattr(plane_mod, "BoardDetector", ExactDetector)
    monkeypatch.setattr(ExactDetector, "keep", None)
    monkeypatch.setattr(ExactDetector, "bias", False)
    return ExactDetector


def blank():
    w, h = SIM.image_size
    return np.full((h, w), 128, np.uint8)


def test_calibrate_plane_sets_the_plane_and_reports_it(exact):
    board = make_board("chessboard", "9x6", 20.0)
    origin, angle = (40.0, 30.0), 25.0
    cal, report = calibrate_plane(blank(), INTRINSICS, board, origin, angle, source="board.png")
    rvec, tvec = plane_from_board(RVEC_B, TVEC_B, origin, angle)
    assert np.allclose(rot(cal.plane.rvec), rot(rvec), atol=1e-7) and np.allclose(cal.plane.tvec, tvec, atol=1e-5)
    assert cal.plane.rms_px == report["rms_px"] and report["rms_px"] < 1e-6
    assert np.array_equal(cal.camera_matrix, INTRINSICS.camera_matrix) and cal.rms_px == INTRINSICS.rms_px
    q = cal.quality["plane"]
    assert q["image"] == "board.png" and q["board_points"] == 54 and q["rms_px"] == report["rms_px"]
    assert q["origin_mm"] == [40.0, 30.0] and q["angle_deg"] == 25.0 and q["flip_y"] is False
    assert q["height_mm"] == 0.0 and q["warnings"] == []
    assert np.allclose(q["board_rvec"], RVEC_B, atol=1e-7) and np.allclose(q["board_tvec"], TVEC_B, atol=1e-5)
    assert cal.quality["intrinsics"] == "kept" and "plane" not in INTRINSICS.quality     # a copy, not the input
    assert report["board_points"] == 54 and report["warnings"] == [] and "missing_references" not in report
    # the report's geometry, in closed form from the camera-frame points
    j1, x10, y10 = project(INTRINSICS, model_to_camera(np.array([[0.0, 0], [10, 0], [0, 10]]), origin, angle,
                                                       False, 0.0), np.zeros(3), np.zeros(3))
    assert np.allclose(report["j1_px"], j1, atol=1e-5) and np.allclose(report["x_axis_10mm_px"], x10, atol=1e-5)
    assert np.allclose(report["y_axis_10mm_px"], y10, atol=1e-5)
    assert np.allclose(report["plane_rvec"], cal.plane.rvec) and np.allclose(report["plane_tvec_mm"], tvec, atol=1e-5)
    assert report["distance_mm"] == pytest.approx(np.linalg.norm(tvec), rel=1e-9)
    normal = rot(RVEC_B)[:, 2]
    assert report["tilt_deg"] == pytest.approx(math.degrees(math.acos(abs(normal[2]))), abs=1e-6)
    x1 = project(INTRINSICS, model_to_camera(np.array([[1.0, 0.0]]), origin, angle, False, 0.0), np.zeros(3),
                 np.zeros(3))[0]
    assert report["mm_per_px"] == pytest.approx(1.0 / np.hypot(*(x1 - j1)), rel=1e-6)


def test_calibrate_plane_defaults_are_the_board_frame(exact):
    colour = np.dstack([blank()] * 3)                         # a BGR image is taken as well as a grey one
    cal, _ = calibrate_plane(colour, INTRINSICS, make_board("chessboard", "9x6", 20.0))
    assert np.allclose(rot(cal.plane.rvec), rot(RVEC_B), atol=1e-7) and np.allclose(cal.plane.tvec, TVEC_B, atol=1e-5)
    q = cal.quality["plane"]
    assert (q["image"], q["origin_mm"], q["angle_deg"], q["flip_y"], q["height_mm"]) == ("image", [0.0, 0.0], 0.0,
                                                                                          False, 0.0)


def test_flip_and_height_reach_the_plane_and_its_record(exact):
    board = make_board("chessboard", "9x6", 20.0)
    cal, _ = calibrate_plane(blank(), INTRINSICS, board, (12.0, -8.0), 160.0, True, 4.5)
    R, t = cal.plane.R, np.asarray(cal.plane.tvec)
    cam = (R @ np.column_stack([PROBE, np.zeros(len(PROBE))]).T).T + t
    assert np.allclose(cam, model_to_camera(PROBE, (12.0, -8.0), 160.0, True, 4.5), atol=1e-5)
    q = cal.quality["plane"]
    assert q["flip_y"] is True and q["height_mm"] == 4.5 and q["origin_mm"] == [12.0, -8.0] and q["angle_deg"] == 160.0
    assert q["image"] == "image"


def test_circle_centres_are_corrected_for_their_perspective_bias(exact):
    board = make_board("acircles", "4x11", 12.0, 8.0)
    exact.bias = True
    cal, report = calibrate_plane(blank(), INTRINSICS, board, (0.0, 0.0), 0.0)
    truth = Calibration(INTRINSICS.camera_matrix, INTRINSICS.dist_coeffs, INTRINSICS.image_size,
                        plane=PlanePose(RVEC_B, TVEC_B))
    err = np.abs(cal.pixel_to_plane(truth.plane_to_pixel(PROBE)) - PROBE).max()
    # uncorrected, the same points give the biased pose (what a chessboard's corners would not suffer)
    raw = board_pose(INTRINSICS, ExactDetector(board).detect(None).image_points, board.object_points())
    raw_cal = Calibration(INTRINSICS.camera_matrix, INTRINSICS.dist_coeffs, INTRINSICS.image_size,
                          plane=PlanePose(raw[0], raw[1]))
    raw_err = np.abs(raw_cal.pixel_to_plane(truth.plane_to_pixel(PROBE)) - PROBE).max()
    assert err < 1e-3 < raw_err and report["rms_px"] < 0.1 * raw[2]
    # circles without a diameter: nothing to correct with (the pose is the raw one)
    plain = make_board("acircles", "4x11", 12.0)
    exact.bias = False
    cal2, _ = calibrate_plane(blank(), INTRINSICS, plain, (0.0, 0.0), 0.0)
    assert np.allclose(cal2.plane.tvec, TVEC_B, atol=1e-5)


def test_six_board_points_are_enough_and_five_are_not(exact):
    board = make_board("charuco", "9x6", 20.0, 15.0)
    exact.keep = [0, 1, 2, 8, 9, 10]                        # two rows: not on one line
    cal, report = calibrate_plane(blank(), INTRINSICS, board, (0.0, 0.0), 0.0)
    assert report["board_points"] == 6 and np.allclose(cal.plane.tvec, TVEC_B, atol=1e-3)
    exact.keep = [0, 1, 2, 8, 9]
    with pytest.raises(CalibrationError, match=r"^x.png: only 5 board points found; uncover more of the board$"):
        calibrate_plane(blank(), INTRINSICS, board, (0.0, 0.0), 0.0, source="x.png")


def test_board_points_all_on_one_row_are_refused_not_a_nan_plane(exact):
    # six ChArUco corners of one row: solvePnP "succeeds" with a NaN pose, which must not become the plane
    exact.keep = [0, 1, 2, 3, 4, 5]
    with pytest.raises(CalibrationError, match=r"^could not compute the board pose"):
        calibrate_plane(blank(), INTRINSICS, make_board("charuco", "9x6", 20.0, 15.0), (0.0, 0.0), 0.0)


def test_calibrate_plane_refusals_are_one_line_each():
    board = make_board("chessboard", "9x6", 20.0)
    with pytest.raises(CalibrationError, match=r"^small.png: image is 640x480 but the intrinsics are for 1280x720; "
                                               r"use the same camera mode$"):
        calibrate_plane(np.zeros((480, 640), np.uint8), INTRINSICS, board, source="small.png")
    with pytest.raises(CalibrationError, match=r"^a 8x6 chessboard looks the same turned round, so its origin is "
                                               r"ambiguous; for the plane use a ChArUco board, a chessboard whose "
                                               r"counts differ in parity \(e.g. 9x6\) or an asymmetric grid with an "
                                               r"odd row count$"):
        calibrate_plane(blank(), INTRINSICS, make_board("chessboard", "8x6", 20.0))
    with pytest.raises(CalibrationError, match=r"^blank.png: no 9x6 chessboard found; check --pattern and --size, "
                                               r"and that the whole board is in view$"):
        calibrate_plane(blank(), INTRINSICS, board, source="blank.png")


# --- the report's warnings --------------------------------------------------------------------------------------
def test_the_report_warns_past_the_rms_limit_and_of_missing_references():
    cal = Calibration(SIM.camera_matrix, SIM.dist_coeffs, SIM.image_size, plane=SIM.plane, quality={"plane": {}})
    assert plane_mod._plane_report(cal, WARN_PLANE_RMS_PX, 20)["warnings"] == []
    r = plane_mod._plane_report(cal, 0.75, 20, missing=[4, 9])
    assert r["warnings"] == ["reference markers [4, 9] not found",
                             "plane RMS 0.75 px > 0.5 px: is the target flat and sharp, and are the intrinsics from "
                             "this camera at this focus?"]
    assert r["missing_references"] == [4, 9] and cal.quality["plane"]["warnings"] == r["warnings"]
    assert r["rms_px"] == 0.75 and r["board_points"] == 20


def test_a_plane_facing_the_camera_has_no_tilt_and_its_scale_in_closed_form():
    K = SIM.camera_matrix
    cal = Calibration(K, np.zeros(5), SIM.image_size, plane=PlanePose(np.zeros(3), np.array([5.0, -3.0, 250.0])),
                      quality={"plane": {}})
    r = plane_mod._plane_report(cal, 0.1, 12)
    assert r["tilt_deg"] == 0.0 and r["distance_mm"] == pytest.approx(math.sqrt(25 + 9 + 250 ** 2))
    assert r["mm_per_px"] == pytest.approx(250.0 / K[0, 0])
    assert np.allclose(r["j1_px"], [K[0, 0] * 5 / 250 + K[0, 2], K[1, 1] * -3 / 250 + K[1, 2]])
    tilted = Calibration(K, np.zeros(5), SIM.image_size, quality={"plane": {}},
                         plane=PlanePose(np.radians([30.0, 0.0, 0.0]), np.array([0.0, 0.0, 250.0])))
    assert plane_mod._plane_report(tilted, 0.1, 12)["tilt_deg"] == pytest.approx(30.0)


# --- draw_plane_axes --------------------------------------------------------------------------------------------
def colour_mask(img, bgr, tol=40):
    return np.all(np.abs(img.astype(int) - np.array(bgr)) <= tol, axis=2)


def near_segment(shape, a, b, r):
    yy, xx = np.mgrid[:shape[0], :shape[1]]
    p = np.stack([xx, yy], -1).astype(float)
    d = b - a
    s = np.clip(((p - a) @ d) / max(float(d @ d), 1e-12), 0.0, 1.0)
    return np.linalg.norm(p - (a + s[..., None] * d), axis=-1) <= r


def test_the_drawn_axes_red_along_x_green_along_y_and_j1_in_blue():
    gray = np.full((SIM.image_size[1], SIM.image_size[0]), 90, np.uint8)
    full = draw_plane_axes(gray, SIM, 30.0)
    assert full.shape == gray.shape + (3,) and full.dtype == np.uint8 and (gray == 90).all()
    o, x, y = SIM.plane_to_pixel([[0, 0], [30.0, 0], [0, 30.0]])
    # look at the drawing's neighbourhood only (nothing is drawn elsewhere)
    x0, y0 = (np.floor(np.min([o, x, y], axis=0)) - 40).astype(int)
    x1, y1 = (np.ceil(np.max([o, x, y], axis=0)) + 40).astype(int)
    assert (full[:y0] == 90).all() and (full[y1:] == 90).all() and (full[:, :x0] == 90).all() and \
        (full[:, x1:] == 90).all()
    out = full[y0:y1, x0:x1]
    o, x, y = o - [x0, y0], x - [x0, y0], y - [x0, y0]
    at = lambda q: out[int(round(q[1])), int(round(q[0]))]  # noqa: E731
    exact = lambda bgr: (out == np.array(bgr, np.uint8)).all(axis=2)  # noqa: E731
    red, green, blue = colour_mask(out, (0, 0, 255)), colour_mask(out, (0, 200, 0)), colour_mask(out, (255, 0, 0))
    L = np.hypot(*(x - o))
    # the shafts end at the axes' 30 mm points, in exactly red (0, 0, 255) and green (0, 200, 0)
    assert tuple(at(x)) == (0, 0, 255) and tuple(at(y)) == (0, 200, 0)
    assert tuple(at((o + x) / 2)) == (0, 0, 255) and tuple(at((o + y) / 2)) == (0, 200, 0)
    assert not (red & ~near_segment(red.shape, o, x, 0.15 * L + 3)).any()
    assert not (green & ~near_segment(green.shape, o, y, 0.15 * np.hypot(*(y - o)) + 3)).any()
    # 2 px thick and anti-aliased (cv2 LINE_AA: blended edge pixels; a 3 px line covers 5 strong pixels across)
    mid = np.round((o + x) / 2).astype(int)
    column = out[mid[1] - 6:mid[1] + 7, mid[0]].astype(int)
    strong = (column[:, 2] >= 200) & (column[:, :2] <= 60).all(axis=1)
    blended = (column[:, 2] > column[:, 0] + 20) & (column[:, 2] < 200)
    assert 2 <= strong.sum() <= 3 and blended.any()
    midy = np.round((o + y) / 2).astype(int)
    row = out[midy[1], midy[0] - 6:midy[0] + 7].astype(int)
    assert 2 <= ((row[:, 1] >= 180) & (row[:, 0] <= 60)).sum() <= 3 and ((row[:, 1] > row[:, 0] + 20) &
                                                                        (row[:, 1] < 180)).any()
    # the arrow heads: 0.15 of the shaft at ±45° back from the tip (cv2.arrowedLine's tipLength)
    for tip, mask in ((x, red), (y, green)):
        length = np.hypot(*(tip - o))
        back = (o - tip) / length
        for s in (1.0, -1.0):
            c, si = math.cos(s * math.pi / 4), math.sin(s * math.pi / 4)
            end = tip + 0.15 * length * np.array([c * back[0] - si * back[1], si * back[0] + c * back[1]])
            assert near_segment(mask.shape, end, end, 2.0)[mask].any(), (tip, s)
    # J1: a ring of radius 5, 2 px (a 3 px ring has ~160 strong pixels, this one ~110), and the label up and
    # right of it, both exactly blue (255, 0, 0)
    yy, xx = np.mgrid[:red.shape[0], :red.shape[1]]
    r = np.hypot(xx - round(o[0]), yy - round(o[1]))
    strong_blue = (out[..., 0] >= 200) & (out[..., 1] <= 60) & (out[..., 2] <= 60)
    ring = strong_blue & (r <= 9)
    assert 4.7 < r[ring].mean() < 5.6 and r[ring].max() < 7.0 and 80 < ring.sum() < 140
    blended_blue = (out[..., 0].astype(int) > out[..., 2].astype(int) + 20) & (out[..., 0] < 200)
    assert (blended_blue & (r <= 9)).any()                                   # anti-aliased ring
    assert (exact((255, 0, 0)) & (r <= 9)).any()
    label = strong_blue & (xx >= round(o[0]) + 5) & (yy <= round(o[1]) - 5)
    assert 35 <= label.sum() <= 75 and (exact((255, 0, 0)) & label).any()
    assert (blended_blue & (xx >= round(o[0]) + 5) & (yy <= round(o[1]) - 5)).any()     # anti-aliased text
    assert xx[label].min() >= round(o[0]) + 6 and xx[label].max() <= round(o[0]) + 30
    assert yy[label].max() <= round(o[1]) - 6 and yy[label].min() >= round(o[1]) - 22
    assert not (strong_blue & (r > 9) & ~label).any()
    # a colour image is copied, not drawn on
    bgr = np.full(gray.shape + (3,), 90, np.uint8)
    assert np.array_equal(draw_plane_axes(bgr, SIM), draw_plane_axes(gray, SIM)) and (bgr == 90).all()


def test_the_default_axes_are_30_mm_long():
    gray = np.full((SIM.image_size[1], SIM.image_size[0]), 90, np.uint8)
    assert np.array_equal(draw_plane_axes(gray, SIM), draw_plane_axes(gray, SIM, 30.0))
    assert not np.array_equal(draw_plane_axes(gray, SIM), draw_plane_axes(gray, SIM, 20.0))


# --- reference files ----------------------------------------------------------------------------------------
def test_a_reference_file_with_a_header_comments_and_blank_lines(tmp_path):
    f = tmp_path / "refs.csv"
    f.write_text("ID, X_mm, Y_mm\n# the stand's corners\n\n 3 , -20 , -25.5 # plate\n7,110,-25\n"
                 "11,-20,70 # post # (second hash)\n15,115,72\n")
    assert load_references(f) == {3: (-20.0, -25.5), 7: (110.0, -25.0), 11: (-20.0, 70.0), 15: (115.0, 72.0)}
    assert load_references(str(f)) == load_references(f)


@pytest.mark.parametrize("text, message", [
    ("3,0,0\n7,oops,1\n", r"refs.csv:2: '7,oops,1' is not 'id,x_mm,y_mm'$"),
    ("3,0\n", r"refs.csv:1: '3,0' is not 'id,x_mm,y_mm'$"),
    ("x3,0,0\n", r"refs.csv:1: 'x3,0,0' is not 'id,x_mm,y_mm'$"),
    ("3,0,0\n7,10,0\n8,0,inf\n", r"refs.csv:3: '8,0,inf': x_mm, y_mm must be finite numbers$"),
    ("3,0,0\n7,nan,0\n", r"refs.csv:2: '7,nan,0': x_mm, y_mm must be finite numbers$"),
    ("3,0,0\n7,10,0\n3,5,5\n", r"refs.csv:3: marker id 3 appears twice$"),
    ("3,0,0\n7,10,0\n9,0,10\n", r"refs.csv: 3 marker\(s\), need at least 4 not on one line$"),
    ("", r"refs.csv: 0 marker\(s\), need at least 4 not on one line$"),
])
def test_a_bad_reference_file_is_one_clear_error(tmp_path, text, message):
    f = tmp_path / "refs.csv"
    f.write_text(text)
    with pytest.raises(CalibrationError, match=r"^--references .*" + message):
        load_references(f)


def test_a_reference_file_that_is_not_text_or_too_big_or_missing(tmp_path):
    f = tmp_path / "refs.csv"
    f.write_bytes(b"3,0,0\n\xff\xfe,1,1\n")
    with pytest.raises(CalibrationError, match=r"^--references .*refs.csv: not a text file \(CSV lines id,x_mm,y_mm\)$"):
        load_references(f)
    f.write_bytes(b"#" * ((1 << 20) + 1))
    with pytest.raises(CalibrationError, match=r"--references file is 1 MB, more than a --references file can be"):
        load_references(f)
    f.write_bytes(b"#" * (1 << 20))
    with pytest.raises(CalibrationError, match="0 marker"):      # exactly 1 MiB: read (and empty)
        load_references(f)
    with pytest.raises(CalibrationError, match=r"nope.csv: --references file not found$"):
        load_references(tmp_path / "nope.csv")


# --- marker centres and the stand's references ----------------------------------------------------------------
def test_a_marker_centre_is_where_its_diagonals_cross_under_the_lens():
    # squares at known places on the plane: the image of each centre, through plain projectPoints, is the answer
    # (the mean of the four imaged corners is not: perspective and distortion move it)
    centres = np.array([[-47.0, -6.0], [112.0, 72.0], [40.0, 30.0]])
    half = 7.0
    corners = np.array([[[cx - half, cy - half], [cx + half, cy - half], [cx + half, cy + half], [cx - half, cy + half]]
                        for cx, cy in centres])
    px = SIM.plane_to_pixel(corners.reshape(-1, 2)).reshape(-1, 4, 2)
    want = SIM.plane_to_pixel(centres)
    got = marker_centres_px(SIM, px.reshape(-1, 1, 4, 2).tolist())
    assert got.shape == (3, 2) and np.allclose(got, want, atol=1e-6)
    assert np.abs(px.mean(axis=1) - want).max() > 0.05


def stand_image(cal, refs=None):
    """Grey background with ``cal``'s reference markers drawn where ``cal`` sees them."""
    if refs is not None:
        cal = Calibration(cal.camera_matrix, cal.dist_coeffs, cal.image_size,
                          plane=PlanePose(cal.plane.rvec, cal.plane.tvec, references=refs))
    w, h = cal.image_size
    img = np.full((h, w, 3), 128, np.uint8)
    draw_references(img, cal)
    return img


STAND = {0: (-47.0, -6.0), 1: (-47.0, 12.0), 2: (-47.0, 60.0), 3: (112.0, -14.0), 4: (112.0, 72.0)}


def refs_of(stand, marker_mm=10.0):
    return {"dictionary": "DICT_4X4_50", "marker_mm": marker_mm,
            "positions_mm": {str(k): [x, y, 0.0] for k, (x, y) in stand.items()}}


@pytest.fixture(scope="module")
def stand():
    return stand_image(SIM)


def test_detect_references_finds_the_calibrations_markers_only(stand):
    ids, px = detect_references(stand, SIM)
    assert sorted(ids) == [0, 1, 2, 3, 4] and px.shape == (5, 2)
    want = SIM.plane_to_pixel(np.array([STAND[i] for i in ids]))
    # subpixel corners: 0.2 px worst here (without the refinement 0.57 px)
    assert np.hypot(*(px - want).T).max() < 0.3
    fewer = Calibration(SIM.camera_matrix, SIM.dist_coeffs, SIM.image_size,
                        plane=PlanePose(SIM.plane.rvec, SIM.plane.tvec, references=refs_of({1: STAND[1], 4: STAND[4]})))
    ids, px = detect_references(stand, fewer)
    assert sorted(ids) == [1, 4] and px.shape == (2, 2)
    ids, px = detect_references(blank(), SIM)
    assert ids == [] and px.shape == (0, 2)
    # the calibration's dictionary is the one searched
    five = {"dictionary": "DICT_5X5_50", "marker_mm": 10.0, "positions_mm": refs_of(STAND)["positions_mm"]}
    cal5 = Calibration(SIM.camera_matrix, SIM.dist_coeffs, SIM.image_size,
                       plane=PlanePose(SIM.plane.rvec, SIM.plane.tvec, references=five))
    img5 = stand_image(SIM, five)
    assert sorted(detect_references(img5, cal5)[0]) == [0, 1, 2, 3, 4]
    assert detect_references(img5, SIM)[0] == [] and detect_references(stand, cal5)[0] == []


def test_the_plane_from_the_stands_references_in_the_model_frame(stand):
    # the stand's frame is the model frame here (SIM's plane): all zero offsets give back SIM's plane
    cal, report = calibrate_plane_from_references(stand, INTRINSICS, STAND, source="stand.png")
    err = np.abs(cal.pixel_to_plane(SIM.plane_to_pixel(PROBE)) - PROBE).max()
    assert err < 0.3 and report["board_points"] == 5 and report["warnings"] == []
    pos = cal.plane.references["positions_mm"]
    assert cal.plane.references["dictionary"] == "DICT_4X4_50" and cal.plane.references["marker_mm"] is None
    assert set(pos) == {"0", "1", "2", "3", "4"}
    for k, xyz in pos.items():
        assert np.allclose(xyz, [*STAND[int(k)], 0.0], atol=1e-6)     # re-expressed in the model frame: themselves
    q = cal.quality["plane"]
    assert q["image"] == "stand.png" and q["found"] == sorted(q["found"]) or set(q["found"]) == set(STAND)
    assert set(q["found"]) == set(STAND) and q["missing"] == [] and q["references"] == {
        str(k): list(v) for k, v in STAND.items()}
    assert q["origin_mm"] == [0.0, 0.0] and q["angle_deg"] == 0.0 and q["flip_y"] is False and q["height_mm"] == 0.0
    assert q["rms_px"] == report["rms_px"] < 0.3 and cal.plane.rms_px == report["rms_px"]
    assert "plane" not in INTRINSICS.quality


def test_references_in_stand_coordinates_are_placed_by_origin_angle_flip_and_height(stand):
    origin, angle, height = (20.0, 10.0), 30.0, 3.0
    cal, report = calibrate_plane_from_references(stand, INTRINSICS, STAND, "DICT_4X4_50", origin, angle, True,
                                                  height)
    # model m ↔ stand s: s = origin + Rz(angle) diag(1, -1) m, the model frame 3 mm towards the camera
    F = np.diag([1.0, -1.0, -1.0])
    for k, xyz in cal.plane.references["positions_mm"].items():
        s = np.array([*STAND[int(k)], 0.0])
        want = F @ rz(-angle) @ (s - np.array([origin[0], origin[1], -height]))
        assert np.allclose(xyz, want, atol=1e-6), k
    # the plane is SIM's moved by the same rule (the stand is SIM's plane)
    R_s, t_s = SIM.plane.R, np.asarray(SIM.plane.tvec)
    R_want, t_want = R_s @ rz(angle) @ F, R_s @ np.array([origin[0], origin[1], -height]) + t_s
    assert np.abs(cal.plane.R - R_want).max() < 2e-3 and np.abs(np.asarray(cal.plane.tvec) - t_want).max() < 0.6
    q = cal.quality["plane"]
    assert q["origin_mm"] == [20.0, 10.0] and q["angle_deg"] == 30.0 and q["flip_y"] is True and q["height_mm"] == 3.0
    assert q["image"] == "image"


def test_a_missing_reference_is_reported_and_four_are_enough(stand):
    refs = {**STAND, 9: (0.0, 100.0)}                       # not on the stand
    cal, report = calibrate_plane_from_references(stand, INTRINSICS, refs)
    assert report["missing_references"] == [9] and "reference markers [9] not found" in report["warnings"]
    assert cal.quality["plane"]["missing"] == [9] and "9" not in cal.plane.references["positions_mm"]
    four = {k: STAND[k] for k in (0, 2, 3, 4)}
    cal, report = calibrate_plane_from_references(stand, INTRINSICS, four)
    assert report["board_points"] == 4 and np.abs(cal.pixel_to_plane(SIM.plane_to_pixel(PROBE)) - PROBE).max() < 0.5


def test_too_few_or_collinear_references_or_another_image_size_are_refused(stand):
    three = {k: STAND[k] for k in (0, 1, 2)}
    with pytest.raises(CalibrationError, match=r"^s.png: 3 of the 4 reference markers found \(missing ids \[8\]\); "
                                               r"need 4. Check --dictionary DICT_4X4_50 and the lighting$"):
        calibrate_plane_from_references(stand, INTRINSICS, {**three, 8: (0.0, 0.0)}, source="s.png")
    # four on one line (x = -47, and a fourth drawn there too)
    line = {0: (-47.0, -6.0), 1: (-47.0, 12.0), 2: (-47.0, 60.0), 5: (-47.5, 36.0)}
    img = stand_image(SIM, refs_of(line))
    with pytest.raises(CalibrationError, match=r"^image: the reference markers found lie on one line; uncover more "
                                               r"of them$"):
        calibrate_plane_from_references(img, INTRINSICS, line)
    # 1.7 mm off the line: the spread across it (singular value 1.5 mm) is past the 1 mm tolerance, so the set is
    # not called collinear (the solve itself may still find it too thin)
    near = {**line, 5: (-47.0 + 1.7, 36.0)}
    mm = np.array(list(near.values()))
    assert 1.0 < np.linalg.svd(mm - mm.mean(axis=0), compute_uv=False)[-1] < 2.0
    img = stand_image(SIM, refs_of(near))
    try:
        calibrate_plane_from_references(img, INTRINSICS, near)
    except CalibrationError as exc:
        assert "one line" not in str(exc)
    with pytest.raises(CalibrationError, match=r"^image: image is 640x480 but the intrinsics are for 1280x720; use "
                                               r"the same camera mode$"):
        calibrate_plane_from_references(np.zeros((480, 640), np.uint8), INTRINSICS, STAND)


def test_another_dictionary_finds_none(stand):
    with pytest.raises(CalibrationError, match=r"0 of the 5 reference markers found .*--dictionary DICT_5X5_50"):
        calibrate_plane_from_references(stand, INTRINSICS, STAND, "DICT_5X5_50")


# --- check_plane: exact references, closed-form answers ----------------------------------------------------------
def exact_references(monkeypatch, seen_by, ids=(0, 1, 2, 3, 4), offset_px=None):
    """detect_references replaced by the exact images of the references as ``seen_by`` sees them."""
    def fake(image, calibration):
        pos = calibration.plane.references["positions_mm"]
        xy = np.array([pos[str(i)][:2] for i in ids], float)
        px = seen_by.plane_to_pixel(xy)
        return list(ids), px + (0.0 if offset_px is None else offset_px)
    monkeypatch.setattr(plane_mod, "detect_references", fake)


def test_an_unmoved_camera_checks_exactly(monkeypatch):
    exact_references(monkeypatch, SIM)
    r = check_plane(None, SIM, DESIGN)
    assert r["checked"] is True and r["ok"] is True and r["references_found"] == 5
    for k in ("shift_mm", "misread_mm", "theta_error_deg", "rotation_deg", "translation_mm", "rms_px"):
        assert abs(r[k]) < 1e-5, k
    assert r["max_shift_mm"] == CHECK_MAX_SHIFT_MM and r["max_theta_deg"] == CHECK_MAX_THETA_DEG


def test_a_camera_moved_along_the_plane_misreads_by_that_much(monkeypatch):
    exact_references(monkeypatch, bumped(SIM, (1.0, 0.0, 0.0)))
    r = check_plane(None, SIM, DESIGN)
    assert r["checked"] and not r["ok"]
    for k in ("shift_mm", "misread_mm", "translation_mm"):
        assert r[k] == pytest.approx(1.0, abs=1e-5), k
    assert r["theta_error_deg"] < 1e-5 and r["rotation_deg"] < 1e-5
    # the limits are inclusive, and each limit is the one compared
    assert check_plane(None, SIM, DESIGN, max_shift_mm=r["shift_mm"])["ok"] is True
    tight = check_plane(None, SIM, DESIGN, max_shift_mm=r["shift_mm"] * (1 - 1e-6), max_theta_deg=90.0)
    assert tight["ok"] is False and tight["max_shift_mm"] == pytest.approx(r["shift_mm"] * (1 - 1e-6))
    assert tight["max_theta_deg"] == 90.0


def test_a_camera_moved_along_its_normal_shifts_but_misreads_little(monkeypatch):
    exact_references(monkeypatch, bumped(SIM, (0.0, 0.0, 1.0)))
    r = check_plane(None, SIM, DESIGN)
    assert r["shift_mm"] == pytest.approx(1.0, abs=1e-5) and r["translation_mm"] == pytest.approx(1.0, abs=1e-5)
    assert r["misread_mm"] < 0.5 and not r["ok"]


def test_a_camera_turned_in_the_plane_turns_every_angle(monkeypatch):
    from rig.model._kinematics import forward
    exact_references(monkeypatch, bumped(SIM, rotate_deg=(0.0, 0.0, 0.5)))
    r = check_plane(None, SIM, DESIGN, max_shift_mm=10.0)
    assert r["rotation_deg"] == pytest.approx(0.5, abs=1e-5)
    assert r["theta_error_deg"] == pytest.approx(0.5, abs=1e-4)
    assert r["translation_mm"] < 1e-5
    # every joint point turns about J1 by 0.5°: it moves 2 sin(0.25°) times its distance from J1
    pose = forward(DESIGN, np.radians(np.linspace(0.0, DESIGN.theta1_end, 9)), check=False).points
    reach = max(float(np.nanmax(np.hypot(*np.asarray(pose[n], float).T))) for n in ("J1", "J2", "J3", "TIP"))
    assert r["shift_mm"] == pytest.approx(2 * math.sin(math.radians(0.25)) * reach, rel=1e-4)
    assert r["misread_mm"] == pytest.approx(r["shift_mm"], rel=1e-4)
    assert r["ok"] is False                                          # 0.5° > 0.25°
    assert check_plane(None, SIM, DESIGN, max_shift_mm=10.0, max_theta_deg=r["theta_error_deg"])["ok"] is True
    assert check_plane(None, SIM, DESIGN, max_shift_mm=10.0, max_theta_deg=0.499)["ok"] is False


def test_a_camera_tilted_about_the_plane_x_axis_shifts_the_flexed_points_most(monkeypatch):
    from rig.model._kinematics import forward
    exact_references(monkeypatch, bumped(SIM, rotate_deg=(0.5, 0.0, 0.0)))
    r = check_plane(None, SIM, DESIGN, max_shift_mm=10.0, max_theta_deg=10.0)
    # a turn about x moves a plane point by 2 sin(0.25°) |y|: the largest |y| over the stroke (flexed, at its end)
    pose = forward(DESIGN, np.radians(np.linspace(0.0, DESIGN.theta1_end, 9)), check=False).points
    y_max = max(float(np.nanmax(np.abs(np.asarray(pose[n], float)[:, 1]))) for n in ("J1", "J2", "J3", "TIP"))
    assert r["shift_mm"] == pytest.approx(2 * math.sin(math.radians(0.25)) * y_max, rel=1e-4)
    assert r["rotation_deg"] == pytest.approx(0.5, abs=1e-5) and r["ok"] is True


def test_a_plane_and_references_written_in_whole_numbers_check(monkeypatch):
    # a hand-written calibration file: integer rvec, tvec and reference positions
    refs = {"dictionary": "DICT_4X4_50", "marker_mm": 10,
            "positions_mm": {str(k): [int(x), int(y), 0] for k, (x, y) in STAND.items()}}
    cal = Calibration(SIM.camera_matrix, SIM.dist_coeffs, SIM.image_size,
                      plane=PlanePose([0, 0, 0], [-30, -30, 300], references=refs))
    exact_references(monkeypatch, cal)
    r = check_plane(None, cal, DESIGN)
    assert r["checked"] and r["ok"] and r["shift_mm"] < 1e-5


def test_the_check_rms_is_the_reprojection_rms_of_its_solution(monkeypatch):
    offset = np.array([[0.6, 0.0], [0.0, 0.0], [0.0, -0.4], [0.0, 0.0], [0.3, 0.3]])
    exact_references(monkeypatch, SIM, offset_px=offset)
    r = check_plane(None, SIM, DESIGN)
    obj = np.array([SIM.plane.references["positions_mm"][str(i)] for i in range(5)], float)
    centres = SIM.plane_to_pixel(obj[:, :2]) + offset
    ok, rvec, tvec = cv2.solvePnP(obj, centres, SIM.camera_matrix, SIM.dist_coeffs,
                                  np.asarray(SIM.plane.rvec, float).reshape(3, 1).copy(),
                                  np.asarray(SIM.plane.tvec, float).reshape(3, 1).copy(), True, cv2.SOLVEPNP_ITERATIVE)
    res = project(SIM, obj, rvec, tvec) - centres
    assert r["rms_px"] == pytest.approx(math.sqrt(np.mean(np.sum(res ** 2, axis=1))), rel=1e-6)
    assert r["rms_px"] > 0.05


def test_a_check_needs_four_references_in_view(monkeypatch):
    refs = refs_of({0: STAND[0], 2: STAND[2], 10: (40.0, 90.0), 3: STAND[3], 4: STAND[4]})
    cal = Calibration(SIM.camera_matrix, SIM.dist_coeffs, SIM.image_size,
                      plane=PlanePose(SIM.plane.rvec, SIM.plane.tvec, references=refs))
    exact_references(monkeypatch, cal, ids=(0, 3, 4))
    r = check_plane(None, cal, DESIGN)
    assert r == {"checked": False, "ok": False, "references_found": 3,
                 "note": "3 of 5 stand reference markers in view (missing ids 2, 10); need 4 to check the camera "
                         "has not moved"}
    exact_references(monkeypatch, cal, ids=(0, 2, 3, 4))
    assert check_plane(None, cal, DESIGN)["checked"] is True


def test_without_references_there_is_nothing_to_check():
    want = {"checked": False, "ok": True, "note": "the calibration has no stand reference markers"}
    assert check_plane(None, INTRINSICS, DESIGN) == want
    cal = Calibration(SIM.camera_matrix, SIM.dist_coeffs, SIM.image_size, plane=PlanePose(SIM.plane.rvec,
                                                                                            SIM.plane.tvec))
    assert check_plane(None, cal, DESIGN) == want


def test_an_unsolvable_check_is_no_pass(monkeypatch):
    exact_references(monkeypatch, SIM)
    monkeypatch.setattr(plane_mod.cv2, "solvePnP", lambda *a, **k: (False, None, None))
    assert check_plane(None, SIM, DESIGN) == {"checked": False, "ok": False,
                                              "note": "the stand reference markers' pose could not be solved"}


def test_the_check_on_a_drawn_stand(stand):
    r = check_plane(stand, SIM, DESIGN)
    assert r["checked"] and r["ok"] and r["shift_mm"] < 0.6 * CHECK_MAX_SHIFT_MM


def test_the_check_messages():
    assert plane_check_message({"checked": False, "note": "2 of 5 in view"}) == (
        "camera check: 2 of 5 in view; uncover them, or set calibration_check.enabled = false to run unchecked")
    r = {"checked": True, "shift_mm": 1.234, "max_shift_mm": 0.4, "theta_error_deg": 0.5678, "max_theta_deg": 0.25,
         "rotation_deg": 0.049, "translation_mm": 1.011}
    assert plane_check_message(r) == (
        "the camera has moved since its plane calibration: the joint markers moved up to 1.23 mm (tolerance 0.4) and "
        "the joint angles would read up to 0.57 deg (tolerance 0.25; the plane turned 0.05 deg, moved 1.01 mm); "
        "nothing has moved. Redo `rig calibrate plane` or fix the camera mount")
