"""The one calibration file format: camera intrinsics, optionally the linkage-plane pose, and the board used.

JSON, schema-versioned, human-readable, written atomically. The mapping to OpenCV is direct:
``camera_matrix`` is OpenCV's K (3x3), ``dist_coeffs`` its distortion vector (k1, k2, p1, p2[, k3, ...]) and
``distortion_model`` its ROS name (``plumb_bob``, ``rational_polynomial``; optional when reading),
``image_size`` is (width, height). The plane pose maps linkage-plane millimetres to camera coordinates,
``X_cam = R · (x, y, 0) + t`` with R = Rodrigues(``plane.rvec``) and t = ``plane.tvec`` (mm), exactly like
OpenCV's solvePnP output for an object whose points lie at z = 0. The plane frame is the model's: origin at J1,
x along the straight finger, y towards flexion (see rig.model).
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import ClassVar, Literal

import numpy as np
from pydantic import Field, model_validator

from rig._files import FileModel, check, read_data, validate
from rig._jsonable import jsonable
from rig.calibration._formats import check_distortion_model, distortion_model

from rig.errors import CalibrationError

SCHEMA = "rig.calibration"
SCHEMA_VERSION = 1


@dataclass
class PlanePose:
    """Pose of the linkage plane in the camera frame (rvec: Rodrigues vector, tvec: mm)."""

    rvec: np.ndarray
    tvec: np.ndarray
    rms_px: float | None = None
    #: ArUco markers fixed on the stand, for the start-of-run check that the camera has not moved:
    #: {"dictionary": "DICT_4X4_50", "marker_mm": side, "positions_mm": {"id": [x, y, z]}} (model frame)
    references: dict | None = None
    #: Height of each joint marker's centre above the plane (mm, towards the camera), e.g. {"TIP": 3.0}:
    #: a marker on a higher layer of the print is seen where its ray meets that height, not the plane.
    marker_heights_mm: dict | None = None

    @property
    def R(self) -> np.ndarray:
        import cv2
        return cv2.Rodrigues(np.asarray(self.rvec, dtype=float).reshape(3, 1))[0]


@dataclass
class Calibration:
    """Camera intrinsics (+ optional linkage plane) as stored in a calibration file."""

    camera_matrix: np.ndarray
    dist_coeffs: np.ndarray
    image_size: tuple[int, int]
    rms_px: float | None = None
    plane: PlanePose | None = None
    board: dict | None = None
    quality: dict = field(default_factory=dict)   # per-view errors, parameter std devs, warnings
    source: str = ""

    # -- geometry ----------------------------------------------------------------------------------------
    def undistort_normalized(self, pixels) -> np.ndarray:
        """Distorted pixel coordinates (N, 2) → ideal normalized camera coordinates (N, 2)."""
        import cv2
        pts = np.asarray(pixels, dtype=np.float64).reshape(-1, 1, 2)
        crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 50, 1e-12)
        out = cv2.undistortPoints(pts, self.camera_matrix, self.dist_coeffs, None, None, None, crit)
        return out.reshape(-1, 2)

    def pixel_to_plane(self, pixels, height_mm: float = 0.0) -> np.ndarray:
        """Distorted pixels (N, 2) → linkage-plane coordinates in mm (N, 2) of points ``height_mm`` above the
        plane (towards the camera; 0: in it). Needs the plane pose."""
        if self.plane is None:
            raise CalibrationError(f"{self.source or 'calibration'}: has no linkage plane; run `rig calibrate plane` first")
        n = self.undistort_normalized(pixels)
        R, t = self.plane.R, np.asarray(self.plane.tvec, dtype=float).reshape(3)
        H = np.column_stack([R[:, 0], R[:, 1], t + R[:, 2] * _up(R) * height_mm])   # plane (z = h) → image
        h = np.linalg.solve(H, np.column_stack([n, np.ones(len(n))]).T).T
        return h[:, :2] / h[:, 2:3]

    def plane_to_pixel(self, plane_mm, height_mm: float = 0.0) -> np.ndarray:
        """Linkage-plane mm (N, 2) of points ``height_mm`` above the plane → distorted pixel coordinates (N, 2)."""
        import cv2
        if self.plane is None:
            raise CalibrationError(f"{self.source or 'calibration'}: has no linkage plane; run `rig calibrate plane` first")
        p = np.asarray(plane_mm, dtype=np.float64).reshape(-1, 2)
        z = _up(self.plane.R) * float(height_mm) if height_mm else 0.0     # (R: a Rodrigues call, ±1 times h)
        obj = np.column_stack([p, np.full(len(p), z)])
        img, _ = cv2.projectPoints(obj, np.asarray(self.plane.rvec, float), np.asarray(self.plane.tvec, float),
                                   self.camera_matrix, self.dist_coeffs)
        return img.reshape(-1, 2)

    def marker_height_mm(self, name: str) -> float:
        """The plane's recorded height of joint marker ``name`` (0 when none is recorded)."""
        heights = (self.plane.marker_heights_mm or {}) if self.plane is not None else {}
        return float(heights.get(name, 0.0))

    def mm_per_px(self) -> float:
        """Approximate plane scale at the plane origin (mm per pixel), for tolerances."""
        a, b = self.plane_to_pixel([[0.0, 0.0], [1.0, 0.0]])
        return 1.0 / float(np.hypot(*(b - a)))

    # -- files ---------------------------------------------------------------------------------------------
    def to_dict(self) -> dict:
        d = {
            "schema": SCHEMA,
            "schema_version": SCHEMA_VERSION,
            "image_size": [int(self.image_size[0]), int(self.image_size[1])],
            "camera_matrix": np.asarray(self.camera_matrix, float).tolist(),
            "dist_coeffs": np.asarray(self.dist_coeffs, float).reshape(-1).tolist(),
            "distortion_model": distortion_model(np.asarray(self.dist_coeffs).size),
            "rms_px": self.rms_px,
            "board": self.board,
            "quality": self.quality,
            "plane": None,
        }
        if self.plane is not None:
            d["plane"] = {"rvec": np.asarray(self.plane.rvec, float).reshape(3).tolist(),
                          "tvec": np.asarray(self.plane.tvec, float).reshape(3).tolist(),
                          "rms_px": self.plane.rms_px,
                          "frame": "origin J1, x along the straight finger, y towards flexion; mm"}
            if self.plane.references:
                d["plane"]["references"] = self.plane.references
            if self.plane.marker_heights_mm:
                d["plane"]["marker_heights_mm"] = self.plane.marker_heights_mm
        return d

    def save(self, path: str | Path) -> Path:
        """Write atomically (temp file + rename) so a crash never leaves half a calibration."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
        tmp.write_text(json.dumps(jsonable(self.to_dict()), indent=2) + "\n")
        os.replace(tmp, path)
        return path


class PlaneReferences(FileModel):
    """Stand reference markers in the model frame (mm), as `rig calibrate plane --references` records them."""

    dictionary: str = Field(description="OpenCV ArUco dictionary, e.g. DICT_4X4_50")
    marker_mm: float | None = Field(None, description="marker side (mm), when known", gt=0)
    positions_mm: dict[str, list[float]] = Field(description="marker id -> centre [x, y, z] in the model frame (mm)",
                                                 min_length=4)

    @model_validator(mode="after")
    def _xyz(self) -> PlaneReferences:
        for key, xyz in self.positions_mm.items():
            if not key.isdigit() or len(xyz) != 3:
                raise check(f"positions_mm.{key}", f"{xyz!r}", "marker id (digits) -> [x, y, z] in mm")
        return self


class PlaneFile(FileModel):
    """The linkage plane in the camera frame: X_cam = Rodrigues(rvec) . (x, y, 0) + tvec (mm)."""

    rvec: list[float] = Field(description="Rodrigues rotation vector (rad)", min_length=3, max_length=3)
    tvec: list[float] = Field(description="translation of the plane origin J1 in the camera frame (mm); z > 0",
                              min_length=3, max_length=3)
    rms_px: float | None = Field(None, description="reprojection error of the plane fit (px)", ge=0)
    frame: str = Field("", description="free text naming the plane frame")
    references: PlaneReferences | None = Field(None, description="ArUco markers fixed on the stand, re-solved "
                                                                 "before every run (has the camera moved?)")
    marker_heights_mm: dict[Literal["J1", "J2", "J3", "TIP"], float] | None = Field(
        None, description="height of each joint marker above the plane, towards the camera (mm)")

    @model_validator(mode="after")
    def _in_front(self) -> PlaneFile:
        if not self.tvec[2] > 0:
            raise check("tvec[2]", f"{self.tvec[2]} puts the plane behind the camera", "tvec z > 0")
        return self


class CalibrationFile(FileModel):
    """A camera calibration (JSON): OpenCV's K and distortion vector, the image size, optionally the plane."""

    file_kind: ClassVar[str] = "a calibration file (rig.calibration)"

    schema_: Literal["rig.calibration"] = Field(alias="schema", description="file kind")
    schema_version: Literal[1] = Field(description="file format version")
    image_size: list[int] = Field(description="[width, height] the intrinsics are for (px)", min_length=2,
                                  max_length=2)
    camera_matrix: list[list[float]] = Field(description="OpenCV K: [[fx, 0, cx], [0, fy, cy], [0, 0, 1]] (px)",
                                             min_length=3, max_length=3)
    dist_coeffs: list[float] = Field(description="OpenCV distortion vector (k1, k2, p1, p2[, k3, ...]): 4, 5, 8, "
                                                 "12 or 14 entries", min_length=4, max_length=14)
    distortion_model: str | None = Field(None, description="name of the distortion model (e.g. plumb_bob, "
                                                           "rational_polynomial); absent: OpenCV's by length")
    rms_px: float | None = Field(None, description="reprojection error of the calibration (px)", ge=0)
    plane: PlaneFile | None = Field(None, description="the linkage plane (`rig calibrate plane`)")
    board: dict | None = Field(None, description="the board the calibration used (free-form)")
    quality: dict = Field(default_factory=dict, description="per-view errors, parameter std devs, warnings "
                                                            "(free-form)")

    @model_validator(mode="after")
    def _shapes(self) -> CalibrationFile:
        for i, size in enumerate(self.image_size):
            if not 0 < size <= 65535:   # 65535: the largest PNG/JPEG side
                raise check(f"image_size[{i}]", f"{size} is not an image size", "[width, height], 1..65535")
        K = self.camera_matrix
        if any(len(row) != 3 for row in K):
            raise check("camera_matrix", "is not 3x3", "[[fx, 0, cx], [0, fy, cy], [0, 0, 1]]")
        if not (K[0][0] > 0 and K[1][1] > 0 and abs(K[2][2] - 1) <= 1e-9):
            raise check("camera_matrix", f"fx = {K[0][0]}, fy = {K[1][1]}, K[2][2] = {K[2][2]}",
                        "[[fx, 0, cx], [0, fy, cy], [0, 0, 1]] with fx, fy > 0")
        if len(self.dist_coeffs) not in (4, 5, 8, 12, 14):
            raise check("dist_coeffs", f"has {len(self.dist_coeffs)} entries", "4, 5, 8, 12 or 14 entries")
        return self


def calibration_from_dict(data: dict, source: str = "<dict>") -> Calibration:
    """Validate a calibration mapping and build a :class:`Calibration`; errors name the field and the fix."""
    f = validate(CalibrationFile, data, source, CalibrationError)
    check_distortion_model(f.distortion_model, len(f.dist_coeffs), source)   # optional (older files lack it)
    plane = None if f.plane is None else PlanePose(
        np.asarray(f.plane.rvec, float), np.asarray(f.plane.tvec, float), f.plane.rms_px,
        f.plane.references.model_dump() if f.plane.references is not None else None,
        dict(f.plane.marker_heights_mm) if f.plane.marker_heights_mm else None)
    return Calibration(np.asarray(f.camera_matrix, float), np.asarray(f.dist_coeffs, float),
                       (f.image_size[0], f.image_size[1]), f.rms_px, plane, f.board, f.quality, source)


def load_calibration(path: str | Path) -> Calibration:
    """Read and validate a calibration file."""
    return calibration_from_dict(read_data(path, CalibrationError, "json", "calibration file"), str(path))


def _up(R) -> float:
    """+1 or −1: the sign that makes the plane's z axis point towards the camera (heights are positive up)."""
    return -1.0 if float(np.asarray(R)[2, 2]) > 0 else 1.0
