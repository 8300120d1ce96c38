"""Linkage-plane pose from one image of a board laid in the linkage plane (or of ArUco markers fixed on the stand).

solvePnP gives the board pose (board mm → camera). The user says where J1 sits in board coordinates
(``origin_mm``) and at which angle the model's x axis (along the straight finger) lies from the board's x axis,
measured towards the board's y axis (``angle_deg``). With ``flip_y`` the model's y (towards flexion) points
against the rotated board y (the camera sees the finger from the other side). Then

    board = origin + Rz(angle) · diag(1, ±1) · model     ⇒    R_plane = R_board · Rz(angle) · diag(1, ±1, ±1)
    t_plane = R_board · (origin, -height) + t_board

so that X_cam = R_plane · (x_mm, y_mm, 0) + t_plane in the model frame. ``height_mm`` lifts the frame from the
board surface towards the camera (markers standing proud of the board).
"""

from __future__ import annotations

from dataclasses import replace

import cv2
import numpy as np

from rig.errors import CalibrationError
from rig.calibration._board import Board, BoardDetector
from rig.calibration._intrinsics import circle_centre_bias
from rig.calibration._file import Calibration, PlanePose

WARN_PLANE_RMS_PX = 0.5


def board_pose(calibration: Calibration, image_points, object_points) -> tuple[np.ndarray, np.ndarray, float]:
    """solvePnP for a planar target (IPPE, then Levenberg-Marquardt); returns rvec, tvec, RMS px."""
    obj = np.asarray(object_points, np.float64).reshape(-1, 3)
    img = np.asarray(image_points, np.float64).reshape(-1, 2)
    K, dist = calibration.camera_matrix, calibration.dist_coeffs
    ok, rvec, tvec = cv2.solvePnP(obj, img, K, dist, flags=cv2.SOLVEPNP_IPPE)
    # points all on one line (one row of a partly covered board): IPPE "succeeds" with a NaN pose
    if not ok or not (np.isfinite(rvec).all() and np.isfinite(tvec).all()):
        raise CalibrationError("could not compute the board pose (solvePnP failed); retake the image with the "
                               "whole board sharp and in view")
    rvec, tvec = cv2.solvePnPRefineLM(obj, img, K, dist, rvec, tvec)
    proj, _ = cv2.projectPoints(obj, rvec, tvec, K, dist)
    rms = float(np.sqrt(np.mean(np.sum((proj.reshape(-1, 2) - img) ** 2, axis=1))))
    return rvec.reshape(3), tvec.reshape(3), rms


def plane_from_board(rvec_board, tvec_board, origin_mm=(0.0, 0.0), angle_deg: float = 0.0, flip_y: bool = False,
                     height_mm: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """Model-frame plane pose (rvec, tvec) from the board pose and where J1 / the finger axis lie on the board."""
    Rb = cv2.Rodrigues(np.asarray(rvec_board, float).reshape(3, 1))[0]
    a = np.radians(angle_deg)
    Rz = np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1.0]])
    F = np.diag([1.0, -1.0, -1.0]) if flip_y else np.eye(3)   # a half turn about x: proper, keeps det R = +1
    R = Rb @ Rz @ F
    t = Rb @ np.array([origin_mm[0], origin_mm[1], -height_mm]) + np.asarray(tvec_board, float).reshape(3)
    return cv2.Rodrigues(R)[0].reshape(3), t


def calibrate_plane(image: np.ndarray, calibration: Calibration, board: Board, origin_mm=(0.0, 0.0),
                    angle_deg: float = 0.0, flip_y: bool = False, height_mm: float = 0.0,
                    source: str = "image") -> tuple[Calibration, dict]:
    """A copy of ``calibration`` with its ``plane`` set from one board image; also a report dict."""
    h, w = image.shape[:2]
    if (w, h) != tuple(calibration.image_size):
        raise CalibrationError(f"{source}: image is {w}x{h} but the intrinsics are for "
                               f"{calibration.image_size[0]}x{calibration.image_size[1]}; use the same camera mode")
    if not board.orientation_unique():
        raise CalibrationError(f"a {board.size_text} {board.pattern} looks the same turned round, so its origin is "
                               f"ambiguous; for the plane use a ChArUco board, a chessboard whose counts differ in "
                               f"parity (e.g. 9x6) or an asymmetric grid with an odd row count")
    det = BoardDetector(board).detect(image)
    if det is None:
        raise CalibrationError(f"{source}: no {board.size_text} {board.pattern} found; check --pattern and --size, "
                               f"and that the whole board is in view")
    if len(det.ids) < 6:
        raise CalibrationError(f"{source}: only {len(det.ids)} board points found; uncover more of the board")
    rvec_b, tvec_b, rms = board_pose(calibration, det.image_points, det.object_points)
    if board.pattern in ("circles", "acircles") and board.marker_mm:
        for _ in range(3):          # remove the perspective bias of blob centres (see _calibrate)
            bias = circle_centre_bias(board, det.object_points, rvec_b, tvec_b, calibration.camera_matrix,
                                      calibration.dist_coeffs)
            rvec_b, tvec_b, rms = board_pose(calibration, det.image_points - bias, det.object_points)
    rvec, tvec = plane_from_board(rvec_b, tvec_b, origin_mm, angle_deg, flip_y, height_mm)
    quality = dict(calibration.quality)
    quality["plane"] = {"image": source, "board_points": int(len(det.ids)), "rms_px": rms,
                        "origin_mm": list(map(float, origin_mm)), "angle_deg": float(angle_deg),
                        "flip_y": bool(flip_y), "height_mm": float(height_mm),
                        "board_rvec": rvec_b.tolist(), "board_tvec": tvec_b.tolist()}
    out = replace(calibration, plane=PlanePose(rvec, tvec, rms), quality=quality)
    return out, _plane_report(out, rms, len(det.ids))


def _plane_report(out: Calibration, rms: float, n_points: int, missing=None) -> dict:
    origin_px, x_px, y_px = out.plane_to_pixel([[0, 0], [10, 0], [0, 10]])
    normal = out.plane.R[:, 2]
    tvec = np.asarray(out.plane.tvec, float)
    report = {"rms_px": rms, "board_points": n_points, "plane_rvec": np.asarray(out.plane.rvec).tolist(),
              "plane_tvec_mm": tvec.tolist(), "distance_mm": float(np.linalg.norm(tvec)),
              "tilt_deg": float(np.degrees(np.arccos(min(1.0, abs(normal[2]))))),
              "mm_per_px": out.mm_per_px(), "j1_px": origin_px.tolist(), "x_axis_10mm_px": x_px.tolist(),
              "y_axis_10mm_px": y_px.tolist(), "warnings": []}
    if missing:
        report["missing_references"] = missing
        report["warnings"].append(f"reference markers {missing} not found")
    if rms > WARN_PLANE_RMS_PX:
        report["warnings"].append(f"plane RMS {rms:.2f} px > {WARN_PLANE_RMS_PX} px: is the target flat and sharp, "
                                  f"and are the intrinsics from this camera at this focus?")
    out.quality["plane"]["warnings"] = report["warnings"]
    return report



def draw_plane_axes(image: np.ndarray, calibration: Calibration, length_mm: float = 30.0) -> np.ndarray:
    """A BGR copy of ``image`` with the model frame drawn: J1 (origin), x (red, finger), y (green, flexion)."""
    vis = cv2.cvtColor(image, cv2.COLOR_GRAY2BGR) if image.ndim == 2 else image.copy()
    o, x, y = calibration.plane_to_pixel([[0, 0], [length_mm, 0], [0, length_mm]])
    p = lambda q: (int(round(q[0])), int(round(q[1])))  # noqa: E731
    cv2.arrowedLine(vis, p(o), p(x), (0, 0, 255), 2, cv2.LINE_AA, tipLength=0.15)
    cv2.arrowedLine(vis, p(o), p(y), (0, 200, 0), 2, cv2.LINE_AA, tipLength=0.15)
    cv2.circle(vis, p(o), 5, (255, 0, 0), 2, cv2.LINE_AA)
    cv2.putText(vis, "J1", (p(o)[0] + 6, p(o)[1] - 6), cv2.FONT_HERSHEY_SIMPLEX, 0.6, (255, 0, 0), 1, cv2.LINE_AA)
    return vis


# -- fixed reference markers on the stand ------------------------------------------------------------------------
def load_references(path) -> dict[int, tuple[float, float]]:
    """Reference-marker file: CSV lines ``id,x_mm,y_mm`` (a header line and # comments allowed)."""
    from pathlib import Path
    path = Path(path)
    from rig._files import read_regular_file
    raw = read_regular_file(path, CalibrationError, "--references file", max_bytes=1 << 20)
    try:
        lines = raw.decode("utf-8").splitlines()
    except UnicodeDecodeError:
        raise CalibrationError(f"--references {path}: not a text file (CSV lines id,x_mm,y_mm)") from None
    refs: dict[int, tuple[float, float]] = {}
    for n, line in enumerate(lines, 1):
        line = line.split("#", 1)[0].strip()
        if not line or line.lower().startswith("id"):
            continue
        parts = [p.strip() for p in line.split(",")]
        try:
            marker_id, x, y = int(parts[0]), float(parts[1]), float(parts[2])
        except (ValueError, IndexError):
            raise CalibrationError(f"--references {path}:{n}: {line!r} is not 'id,x_mm,y_mm'") from None
        if not (np.isfinite(x) and np.isfinite(y)):
            raise CalibrationError(f"--references {path}:{n}: {line!r}: x_mm, y_mm must be finite numbers")
        if marker_id in refs:
            raise CalibrationError(f"--references {path}:{n}: marker id {marker_id} appears twice")
        refs[marker_id] = (x, y)
    if len(refs) < 4:
        raise CalibrationError(f"--references {path}: {len(refs)} marker(s), need at least 4 not on one line")
    return refs


def marker_centres_px(calibration: Calibration, corners) -> np.ndarray:
    """Image of each square marker's centre: where its diagonals cross, found in undistorted coordinates (the
    crossing is preserved by perspective, the corners' mean is not)."""
    c = np.asarray(corners, np.float64).reshape(-1, 4, 2)
    n = calibration.undistort_normalized(c.reshape(-1, 2)).reshape(-1, 4, 2)
    h = lambda p: np.column_stack([p, np.ones(len(p))])  # noqa: E731
    centre = np.cross(np.cross(h(n[:, 0]), h(n[:, 2])), np.cross(h(n[:, 1]), h(n[:, 3])))
    rays = np.column_stack([centre[:, :2] / centre[:, 2:3], np.ones(len(centre))])
    px, _ = cv2.projectPoints(rays, np.zeros(3), np.zeros(3), calibration.camera_matrix, calibration.dist_coeffs)
    return px.reshape(-1, 2)


def calibrate_plane_from_references(image: np.ndarray, calibration: Calibration,
                                    references: dict[int, tuple[float, float]], dictionary: str = "DICT_4X4_50",
                                    origin_mm=(0.0, 0.0), angle_deg: float = 0.0, flip_y: bool = False,
                                    height_mm: float = 0.0, source: str = "image") -> tuple[Calibration, dict]:
    """Plane pose from ArUco markers fixed to the stand at known plane positions (their centres, in mm).

    ``references`` are in stand coordinates; ``origin_mm``/``angle_deg``/``flip_y``/``height_mm`` place the model
    frame in them exactly as for a board (all zero: the references are already in the model frame)."""
    from rig.calibration._board import aruco_dictionary, to_gray
    h, w = image.shape[:2]
    if (w, h) != tuple(calibration.image_size):
        raise CalibrationError(f"{source}: image is {w}x{h} but the intrinsics are for "
                               f"{calibration.image_size[0]}x{calibration.image_size[1]}; use the same camera mode")
    params = cv2.aruco.DetectorParameters()
    params.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_SUBPIX
    detector = cv2.aruco.ArucoDetector(aruco_dictionary(dictionary), params)
    corners, ids, _rejected = detector.detectMarkers(to_gray(image))
    ids = [] if ids is None else ids.reshape(-1).tolist()
    found = [(i, c) for i, c in zip(ids, corners) if i in references]
    missing = sorted(set(references) - {i for i, _ in found})
    if len(found) < 4:
        raise CalibrationError(f"{source}: {len(found)} of the {len(references)} reference markers found "
                               f"(missing ids {missing}); need 4. Check --dictionary {dictionary} and the lighting")
    mm = np.array([references[i] for i, _ in found], float)
    if np.linalg.matrix_rank(mm - mm.mean(axis=0), tol=1.0) < 2:
        raise CalibrationError(f"{source}: the reference markers found lie on one line; uncover more of them")
    centres = marker_centres_px(calibration, np.array([c.reshape(4, 2) for _, c in found]))
    rvec_s, tvec_s, rms = board_pose(calibration, centres, np.column_stack([mm, np.zeros(len(mm))]))
    rvec, tvec = plane_from_board(rvec_s, tvec_s, origin_mm, angle_deg, flip_y, height_mm)
    # The references in the model frame, kept with the plane: every run re-solves them (check_plane).
    Rs, Rp = cv2.Rodrigues(rvec_s)[0], cv2.Rodrigues(rvec)[0]
    cam = (Rs @ np.column_stack([mm, np.zeros(len(mm))]).T).T + tvec_s
    model = (Rp.T @ (cam - tvec).T).T
    refs = {"dictionary": dictionary, "marker_mm": None,
            "positions_mm": {str(i): [float(v) for v in xyz] for (i, _), xyz in zip(found, model)}}
    quality = dict(calibration.quality)
    quality["plane"] = {"image": source, "references": {str(k): list(v) for k, v in references.items()},
                        "found": [i for i, _ in found], "missing": missing, "rms_px": rms,
                        "origin_mm": list(map(float, origin_mm)), "angle_deg": float(angle_deg),
                        "flip_y": bool(flip_y), "height_mm": float(height_mm)}
    out = replace(calibration, plane=PlanePose(rvec, tvec, rms, references=refs), quality=quality)
    return out, _plane_report(out, rms, len(found), missing)


# -- has the camera moved since the calibration? ---------------------------------------------------------------
#: A plane pose that moved more than this since calibration is refused before anything moves: the joint markers'
#: positions as the rig would misread them (mm) and the joint angles' error (degrees) over the design's stroke.
CHECK_MAX_SHIFT_MM = 0.4
CHECK_MAX_THETA_DEG = 0.25


def detect_references(image: np.ndarray, calibration: Calibration) -> tuple[list[int], np.ndarray]:
    """The calibration's stand reference markers found in ``image``: their ids and centre pixels."""
    from rig.calibration._board import aruco_dictionary, to_gray
    refs = calibration.plane.references
    params = cv2.aruco.DetectorParameters()
    params.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_SUBPIX
    detector = cv2.aruco.ArucoDetector(aruco_dictionary(refs["dictionary"]), params)
    corners, ids, _ = detector.detectMarkers(to_gray(image))
    ids = [] if ids is None else ids.reshape(-1).tolist()
    found = [(i, c) for i, c in zip(ids, corners) if str(i) in refs["positions_mm"]]
    if not found:
        return [], np.zeros((0, 2))
    return [i for i, _ in found], marker_centres_px(calibration, np.array([c.reshape(4, 2) for _, c in found]))


def check_plane(image: np.ndarray, calibration: Calibration, design, *, max_shift_mm: float = CHECK_MAX_SHIFT_MM,
                max_theta_deg: float = CHECK_MAX_THETA_DEG) -> dict:
    """Re-solve the plane pose from the stand's reference markers in ``image`` and say how far it moved.

    The design's joint points over its stroke: how far they moved relative to the camera (``shift_mm``, 3D, the
    worst point), where the stored calibration would misread them in the plane (``misread_mm``), and the error of
    the joint angles computed from those misread points (``theta_error_deg``, the worst of θ1..θ3).
    """
    from rig.model._kinematics import forward, joint_angles_from_points
    refs = calibration.plane.references if calibration.plane is not None else None
    if not refs:
        return {"checked": False, "ok": True, "note": "the calibration has no stand reference markers"}
    ids, centres = detect_references(image, calibration)
    if len(ids) < 4:
        missing = sorted(set(refs["positions_mm"]) - {str(i) for i in ids}, key=int)
        return {"checked": False, "ok": False, "references_found": len(ids),
                "note": f"{len(ids)} of {len(refs['positions_mm'])} stand reference markers in view (missing ids "
                        f"{', '.join(missing)}); need 4 to check the camera has not moved"}
    obj = np.array([refs["positions_mm"][str(i)] for i in ids], float)
    K, dist = calibration.camera_matrix, calibration.dist_coeffs
    rvec0 = np.asarray(calibration.plane.rvec, float).reshape(3, 1).copy()
    tvec0 = np.asarray(calibration.plane.tvec, float).reshape(3, 1).copy()
    ok, rvec, tvec = cv2.solvePnP(obj, centres, K, dist, rvec0.copy(), tvec0.copy(), True,   # (updated in place)
                                  cv2.SOLVEPNP_ITERATIVE)
    if not ok:
        return {"checked": False, "ok": False, "note": "the stand reference markers' pose could not be solved"}
    proj, _ = cv2.projectPoints(obj, rvec, tvec, K, dist)
    rms = float(np.sqrt(np.mean(np.sum((proj.reshape(-1, 2) - centres) ** 2, axis=1))))
    moved = replace(calibration, plane=PlanePose(rvec.reshape(3), tvec.reshape(3)))
    pose = forward(design, np.radians(np.linspace(0.0, design.theta1_end, 9)), check=False).points
    names = ("J1", "J2", "J3", "TIP")
    true = {n: np.asarray(pose[n], float) for n in names}
    seen = {n: calibration.pixel_to_plane(moved.plane_to_pixel(true[n])) for n in names}
    # How far the markers moved relative to the camera (3D), and where the rig would misread them (in the plane).
    R0, R1 = calibration.plane.R, cv2.Rodrigues(rvec)[0]
    shift = 0.0
    for n in names:
        p3 = np.column_stack([true[n], np.zeros(len(true[n]))])
        d = (p3 @ R1.T + tvec.reshape(3)) - (p3 @ R0.T + tvec0.reshape(3))
        shift = max(shift, float(np.nanmax(np.linalg.norm(d, axis=1))))
    misread = max(float(np.nanmax(np.hypot(*(seen[n] - true[n]).T))) for n in names)
    theta = np.degrees(np.abs(np.array(joint_angles_from_points(seen)) - np.array(joint_angles_from_points(true))))
    dR = calibration.plane.R.T @ cv2.Rodrigues(rvec)[0]
    rotation = float(np.degrees(np.arccos(np.clip((np.trace(dR) - 1) / 2, -1.0, 1.0))))
    report = {"checked": True, "references_found": len(ids), "rms_px": rms, "shift_mm": shift,
              "misread_mm": misread,
              "theta_error_deg": float(np.nanmax(theta)), "rotation_deg": rotation,
              "translation_mm": float(np.linalg.norm(tvec.reshape(3) - tvec0.reshape(3))),
              "max_shift_mm": float(max_shift_mm), "max_theta_deg": float(max_theta_deg)}
    report["ok"] = bool(shift <= max_shift_mm and report["theta_error_deg"] <= max_theta_deg)
    return report


def plane_check_message(report: dict) -> str:
    """The one line that refuses a run whose camera moved (or cannot be checked)."""
    if not report.get("checked"):
        return (f"camera check: {report.get('note')}; uncover them, or set calibration_check.enabled = false "
                "to run unchecked")
    return (f"the camera has moved since its plane calibration: the joint markers moved up to "
            f"{report['shift_mm']:.2f} mm (tolerance {report['max_shift_mm']:g}) and the joint angles would read up to "
            f"{report['theta_error_deg']:.2f} deg (tolerance {report['max_theta_deg']:g}; the plane turned "
            f"{report['rotation_deg']:.2f} deg, moved {report['translation_mm']:.2f} mm); nothing has moved. "
            "Redo `rig calibrate plane` or fix the camera mount")
