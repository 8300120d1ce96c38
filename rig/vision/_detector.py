"""MarkerDetector: frame → named marker positions (px, plane mm) → joint angles, tracking frame to frame.

Full frame: coarse search on a decimated copy, subpixel centroid of each candidate at full resolution, identity
from the kinematic chain (rig.vision._identify). Once every marker is named, the next frame only searches a
window around each marker's constant-velocity prediction; any loss, or a chain that no longer fits the link
lengths, falls back to the full frame in the same call.

Perspective: the centroid of a projected disc is not the projection of its centre (a few hundredths of a pixel
here). With a calibration the detector removes that offset, computed from the disc's projected outline at the
measured plane position, so ``markers`` estimates the image of each disc *centre* (what the renderer reports as
truth). Without a calibration ``markers`` are the raw blob centroids.

Webcam frames (rig.sim._webcam, real UVC cameras):

- rolling shutter: row y is exposed ``(y + 0.5 - H/2) / H * readout_s`` after the frame's reference instant (the
  centre row's mid-exposure, what the frame's ``t_s`` estimates). ``time_offset_s`` reports that per marker; when
  ``readout_s`` is given and ``detect`` gets the frame time, each marker is moved back to the reference instant
  along its tracked image velocity (``markers``, ``plane_mm`` and the angles are then all at one instant);
- motion blur: a symmetric blur keeps the centroid at mid-exposure; ``blur_px`` is each marker's blur length,
  from the weight's second moments minus those of the sharp projected disc (Σ = Σ_disc + L²/12 · d dᵀ);
- the area check compares each marker with its peers; blur and 4:2:0 chroma leave the area estimate unbiased
  (rig.vision._blobs), and a highlight inside a marker is filled, so none of them reads as partial or merged.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np

from rig.errors import VisionError
from rig.model._design import Design, load_design
from rig.model._kinematics import joint_angles_from_points
from rig.vision._blobs import Blob, find_blobs, median, refine_blobs
from rig.calibration._file import Calibration
from rig.vision._config import MarkerConfig
from rig.vision._identify import NAMES, assign, proven_chain

_OUTLINE = np.column_stack([np.cos(np.linspace(0, 2 * np.pi, 64, endpoint=False)),
                            np.sin(np.linspace(0, 2 * np.pi, 64, endpoint=False))])


@dataclass
class Detection:
    """Named markers of one frame, their plane positions and the joint angles they give."""

    markers: dict[str, tuple[float, float]] = field(default_factory=dict)   # px, original (distorted) image
    missing: list[str] = field(default_factory=list)
    theta_deg: tuple[float | None, float | None, float | None] = (None, None, None)
    plane_mm: dict[str, tuple[float, float]] = field(default_factory=dict)
    flags: list[str] = field(default_factory=list)
    tracked: bool = False
    candidates: int = 0                     # marker-coloured blobs considered (full-frame path)
    contrast: dict[str, float] = field(default_factory=dict)
    blur_px: dict[str, float] = field(default_factory=dict)        # motion-blur length of each marker (px)
    time_offset_s: dict[str, float] = field(default_factory=dict)  # rolling shutter: its row's exposure - frame's
    shutter_corrected: bool = False          # markers moved back to the frame's reference instant

    def to_dict(self) -> dict:
        t1, t2, t3 = self.theta_deg
        return {"markers": [{"name": n, "x": x, "y": y} for n, (x, y) in self.markers.items()],
                "missing": list(self.missing), "theta1": t1, "theta2": t2, "theta3": t3,
                "plane_mm": {n: list(p) for n, p in self.plane_mm.items()}, "flags": list(self.flags),
                "tracked": self.tracked, "blur_px": dict(self.blur_px), "time_offset_s": dict(self.time_offset_s),
                "shutter_corrected": self.shutter_corrected}


class _PlaneMapper:
    """Calibration.pixel_to_plane with the plane homography inverted once (the same maths, fewer steps a call)."""

    _CRIT = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 50, 1e-12)

    def __init__(self, calibration: Calibration):
        self.K = np.asarray(calibration.camera_matrix, float)
        self.dist = np.asarray(calibration.dist_coeffs, float)
        R, t = calibration.plane.R, np.asarray(calibration.plane.tvec, float).reshape(3)
        self.Hinv = np.linalg.inv(np.column_stack([R[:, 0], R[:, 1], t]))

    def __call__(self, px: np.ndarray) -> np.ndarray:
        n = cv2.undistortPoints(np.asarray(px, np.float64).reshape(-1, 1, 2), self.K, self.dist, None, None, None,
                                self._CRIT).reshape(-1, 2)
        h = n @ self.Hinv[:, :2].T + self.Hinv[:, 2]
        return h[:, :2] / h[:, 2:3]


@dataclass
class _Track:
    pos: dict[str, np.ndarray]
    vel: dict[str, np.ndarray]
    diameter: dict[str, float]
    t_s: float | None = None
    vel_s: dict[str, np.ndarray] = field(default_factory=dict)   # px/s, from frame times (rolling-shutter fix)


class MarkerDetector:
    """Finds and names the J1, J2, J3, TIP markers; see the module docstring. Keeps a track across calls."""

    def __init__(self, calibration: Calibration | None = None, design: Design | None = None,
                 config: MarkerConfig | None = None, *, readout_s: float = 0.0):
        if not (np.isfinite(readout_s) and readout_s >= 0):
            raise VisionError(f"readout_s = {readout_s!r} must be a finite number >= 0 (0: a global shutter)")
        self.readout_s = float(readout_s)
        self._periods: list[float] = []     # recent frame intervals (s): their median is the frame period
        self._t_s: float | None = None
        self.calibration = calibration
        self.design = design if design is not None else load_design()
        self.config = config or MarkerConfig()
        self._axis = self.config.chroma_axis()
        self._lengths = (self.design.l1, self.design.l2, self.design.l3)
        self._planar = calibration is not None and calibration.plane is not None
        self._plane = _PlaneMapper(calibration) if self._planar else None
        self._heights = dict(calibration.plane.marker_heights_mm or {}) if self._planar else {}   # mm above the plane
        self._offset_cache: dict[tuple[int, int], tuple[np.ndarray, np.ndarray]] = {}   # 1 mm cell → offset, jac
        self._track: _Track | None = None
        self._paths: dict[str, np.ndarray] | None = None   # model paths of J2, J3, TIP (plane mm), lazily
        self._bends = None                                  # model (θ2−θ1, θ3−θ2) curve, lazily
        self._unanchored = False                      # last full search found only a partial chain, no calibration
        self._j1_locked: np.ndarray | None = None     # uncalibrated: J1's pseudo-mm position once seen
        self._scale: float | None = None              # uncalibrated: px per (pseudo) mm
        self._sign: float | None = None               # uncalibrated: bending sense in the image, once seen

    def reset(self) -> None:
        """Forget the track (next frame is searched in full)."""
        self._track = None
        self._j1_locked = None
        self._scale = None
        self._sign = None

    # -- public ------------------------------------------------------------------------------------------------
    def detect(self, image, t_s: float | None = None) -> Detection:
        """Named markers and angles of one BGR frame (uint8, H x W x 3), or of a frame decoded on demand
        (rig.hardware._jpeg.JpegPixels: only the tracked windows are decoded); ``t_s``: its time (s), for the
        rolling-shutter correction (module docstring)."""
        self._check_image(image)
        self._t_s = None if t_s is None else float(t_s)
        self._height = image.shape[0]
        if self._track is not None and len(self._track.pos) == 4:
            hit = self._tracked(image)
            if hit is not None:
                return self._finish(hit[0], tracked=True, candidates=4, raw_plane=hit[1])
        if not isinstance(image, np.ndarray):
            image = image.full()
        blobs = find_blobs(image, self.config, self._axis)
        self._unanchored = False
        found = self._identify(blobs)
        return self._finish(found, tracked=False, candidates=len(blobs))

    # -- steps -------------------------------------------------------------------------------------------------
    def _check_image(self, image) -> None:
        lazy = not isinstance(image, np.ndarray) and callable(getattr(image, "windows", None))
        if not (isinstance(image, np.ndarray) or lazy) or image.dtype != np.uint8 or image.ndim != 3 \
                or image.shape[2] != 3:
            got = getattr(image, "shape", type(image).__name__)
            raise VisionError(f"expected an 8-bit BGR image (H x W x 3), got {got}; convert it before detection")
        if min(image.shape[:2]) < 16:   # nothing to find, and the decimation step would make it empty
            raise VisionError(f"image is {image.shape[1]}x{image.shape[0]}: too small to hold markers")
        if self.calibration is not None:
            w, h = (int(v) for v in self.calibration.image_size)
            if image.shape[1] != w or image.shape[0] != h:
                raise VisionError(f"image is {image.shape[1]}x{image.shape[0]} but the calibration "
                                  f"({self.calibration.source or 'given'}) is for {w}x{h}; use that camera's calibration")

    def _to_plane(self, px: np.ndarray) -> np.ndarray:
        if self._planar:
            return self._plane(px)
        return px / (self._scale or 1.0)

    def _identify(self, blobs: list[Blob]) -> dict[str, Blob]:
        if not blobs:
            return {}
        cfg = self.config
        px = np.array([[b.x, b.y] for b in blobs])
        diam = np.array([b.equiv_diameter_px for b in blobs])
        predicted, predict_tol = None, 0.0
        if self._planar:
            pts = self._plane(px)
            expected = self._apparent_diameters(pts)
            tol, j1_prior, j1_tol, sign = cfg.identity_tol_mm, np.zeros(2), cfg.j1_tol_mm, 1.0
        else:
            if self._scale is None:
                self._scale = _common_size(diam) / cfg.marker_diameter_mm
            pts = px / self._scale
            expected = np.full(len(blobs), self._scale * cfg.marker_diameter_mm)
            tol = cfg.uncalibrated_tol * np.asarray(self._lengths)       # per link: the tilt scales each alike
            j1_prior, j1_tol, sign = self._j1_locked, cfg.j1_tol_mm, self._sign
        # Markers are all the same physical size: a blob of another apparent size is not one of them.
        keep = np.flatnonzero((diam > 0.8 * expected) & (diam < 1.25 * expected))
        if not len(keep):
            return {}
        if self._track is not None:
            predicted = {n: self._to_plane((p + self._track.vel[n])[None])[0] for n, p in self._track.pos.items()}
            predict_tol = 3 * float(np.max(tol))
        allowed = self._near_model_paths(pts[keep]) if self._planar else None
        ids = assign(pts[keep], self._lengths, tol, j1_prior=j1_prior, j1_tol=j1_tol, predicted=predicted,
                     predict_tol=predict_tol, flexion_sign=sign, allowed=allowed, bends=self._model_bends())
        if not self._planar and j1_prior is None and len(ids) < 4:
            # Without a calibration and before J1 was ever seen in a full chain, a partial chain has no anchor:
            # any pair of blobs at the right distance would do. Name only what three markers prove (link lengths
            # from the marker size, bend): else report them missing rather than guess.
            ids = proven_chain(pts[keep], self._lengths, tol, self._model_bends(), sign)
            if not ids:
                self._unanchored = True
                return {}
        return {n: blobs[keep[i]] for n, i in ids.items()}

    def _model_bends(self):
        """The design's (θ2−θ1, θ3−θ2) curve over its stroke (and some margin), with the tolerance for a chain.

        In the plane (calibrated) the tolerance covers backlash and as-built deviations; in the raw image it also
        covers the foreshortening of angles by the plane's tilt.
        """
        if self._bends is None:
            from rig.model._kinematics import assembly_range, forward
            lo, hi = assembly_range(self.design)
            th1 = np.radians(np.arange(max(lo, -10.0) + 1e-6, min(hi, self.design.theta1_end + 15.0), 0.25))
            pose = forward(self.design, th1, check=False)
            ok = np.isfinite(pose.theta2) & np.isfinite(pose.theta3)
            tol = np.radians(self.config.bend_tol_deg * (1.0 if self._planar else 2.0))
            self._bends = (pose.theta2[ok] - pose.theta1[ok], pose.theta3[ok] - pose.theta2[ok], tol)
        return self._bends

    def _near_model_paths(self, plane_pts: np.ndarray) -> dict[str, np.ndarray]:
        """Per marker, which points lie within ``path_tol_mm`` of the path the design's model sweeps for it.

        Backlash and as-built deviations move a marker by a few mm at most; a blob far from every pose the
        linkage can take is not that marker, whatever its distances to the others.
        """
        if self._paths is None:
            from rig.model._kinematics import assembly_range, forward
            lo, hi = assembly_range(self.design)
            pose = forward(self.design, np.radians(np.arange(lo + 1e-6, hi, 0.25)), check=False)
            self._paths = {n: pose.points[n][np.all(np.isfinite(pose.points[n]), axis=1)] for n in NAMES[1:]}
        tol = self.config.path_tol_mm
        out = {}
        for name, path in self._paths.items():
            d2 = ((plane_pts[:, None, :] - path[None]) ** 2).sum(axis=2).min(axis=1)
            out[name] = d2 <= tol * tol
        return out

    def _apparent_diameters(self, plane_pts: np.ndarray) -> np.ndarray:
        """Expected image diameter (px) of a marker disc at each plane point."""
        r = self.config.marker_diameter_mm / 2
        offs = np.array([[r, 0.0], [-r, 0.0], [0.0, r], [0.0, -r]])
        proj = self.calibration.plane_to_pixel((plane_pts[:, None, :] + offs[None]).reshape(-1, 2)).reshape(-1, 4, 2)
        return 0.5 * (np.hypot(*(proj[:, 0] - proj[:, 1]).T) + np.hypot(*(proj[:, 2] - proj[:, 3]).T))

    def _tracked(self, image) -> tuple[dict[str, Blob], np.ndarray] | None:
        cfg, tr = self.config, self._track
        h, w = image.shape[:2]
        preds, halves, requests = [], [], []
        for name in NAMES:
            pred = tr.pos[name] + tr.vel[name]
            speed = float(np.hypot(*tr.vel[name]))
            half = tr.diameter[name] / 2 + cfg.track_margin_px + 0.5 * speed
            x0, y0 = int(pred[0] - half), int(pred[1] - half)
            x1, y1 = int(pred[0] + half) + 2, int(pred[1] + half) + 2
            if x0 < 0 or y0 < 0 or x1 > w or y1 > h:
                return None
            preds.append(pred)
            halves.append(half)
            requests.append(((x0, y0, x1, y1), (pred[0], pred[1])))
        if not isinstance(image, np.ndarray):     # decoded on demand: only these windows
            image = image.windows([win for win, _ in requests])
        found = {}
        for name, pred, half, b in zip(NAMES, preds, halves, refine_blobs(image, requests, cfg, self._axis)):
            if b is None or np.hypot(b.x - pred[0], b.y - pred[1]) > half:
                return None
            found[name] = b
        # The chain must still fit the design (guards against a swap onto a blob that wandered into a window).
        pts = self._to_plane(np.array([[found[n].x, found[n].y] for n in NAMES]))
        tol = cfg.identity_tol_mm if self._planar else cfg.uncalibrated_tol * np.asarray(self._lengths)
        links = np.hypot(*(pts[1:] - pts[:-1]).T)
        if np.any(np.abs(links - self._lengths) > tol):
            return None
        return found, pts

    def _offsets(self, plane_pts: np.ndarray):
        """Perspective offsets (px), local px → mm Jacobians, disc image areas (px²) and second moments (px²: xx,
        xy, yy), from a lazy 1 mm grid.

        Within a cell the offset changes by < 0.001 px; the Jacobian turns the (0.03 px) offset into a plane
        shift without a second pass through the lens model.
        """
        cells = [(int(np.floor(x)), int(np.floor(y))) for x, y in plane_pts]
        todo = [c for c in dict.fromkeys(cells) if c not in self._offset_cache]
        if todo:
            self._offset_cache.update(zip(todo, zip(*self._perspective_offsets(np.array(todo, float) + 0.5))))
        hits = [self._offset_cache[c] for c in cells]
        return tuple(np.array([h[k] for h in hits]) for k in range(4))

    def prepare(self) -> None:
        """Compute ahead what the first frames would compute on the way (a run calls it before its first frame):
        with a calibration, the perspective-offset grid along the model's paths and 2 mm around them (backlash,
        as-built deviations), vectorized in chunks (one call for all ~3400 cells took 4x as long: its temporaries
        outgrow the caches). Cell by cell, a marker sweeping its path for the first time paid ~0.3 ms in every
        other frame. Each cell's values do not depend on the others computed with it."""
        if not self._planar:
            return
        if self._paths is None:
            self._near_model_paths(np.zeros((0, 2)))
        pts = np.vstack([np.zeros((1, 2))] + list(self._paths.values()))
        base = np.unique(np.floor(pts).astype(np.int64), axis=0)
        ring = np.array([(dx, dy) for dx in range(-2, 3) for dy in range(-2, 3)])
        cells = np.unique((base[:, None, :] + ring[None]).reshape(-1, 2), axis=0)
        todo = [k for k in ((int(x), int(y)) for x, y in cells) if k not in self._offset_cache]
        for i in range(0, len(todo), 256):
            chunk = todo[i:i + 256]
            self._offset_cache.update(zip(chunk, zip(*self._perspective_offsets(np.array(chunk, float) + 0.5))))

    def _perspective_offsets(self, plane_pts: np.ndarray):
        """Centroid of each projected disc minus the projection of its centre (px), d(mm)/d(px), its area (px²),
        its second central moments (xx, xy, yy; px²)."""
        r = self.config.marker_diameter_mm / 2
        n = len(plane_pts)
        h = 0.25
        outline = (plane_pts[:, None, :] + r * _OUTLINE[None]).reshape(-1, 2)
        proj = self.calibration.plane_to_pixel(np.vstack([outline, plane_pts, plane_pts + [h, 0], plane_pts + [0, h]]))
        poly = proj[:-3 * n].reshape(n, -1, 2)
        centre, px_dx, px_dy = proj[-3 * n:-2 * n], proj[-2 * n:-n], proj[-n:]
        x, y = poly[..., 0] - centre[:, None, 0], poly[..., 1] - centre[:, None, 1]
        xn, yn = np.roll(x, -1, axis=1), np.roll(y, -1, axis=1)
        cross = x * yn - xn * y
        area = cross.sum(axis=1) / 2
        cx = ((x + xn) * cross).sum(axis=1) / (6 * area)
        cy = ((y + yn) * cross).sum(axis=1) / (6 * area)
        sxx = ((x * x + x * xn + xn * xn) * cross).sum(axis=1) / (12 * area) - cx * cx
        syy = ((y * y + y * yn + yn * yn) * cross).sum(axis=1) / (12 * area) - cy * cy
        sxy = ((x * yn + 2 * x * y + 2 * xn * yn + xn * y) * cross).sum(axis=1) / (24 * area) - cx * cy
        d_px_d_mm = np.stack([(px_dx - centre) / h, (px_dy - centre) / h], axis=2)     # (n, 2 px, 2 mm)
        return np.column_stack([cx, cy]), np.linalg.inv(d_px_d_mm), area, np.column_stack([sxx, sxy, syy])

    def _finish(self, found: dict[str, Blob], tracked: bool, candidates: int,
                raw_plane: np.ndarray | None = None) -> Detection:
        cfg = self.config
        det = Detection(tracked=tracked, candidates=candidates)
        names = [n for n in NAMES if n in found]
        raw = np.array([[found[n].x, found[n].y] for n in names]).reshape(-1, 2)
        px, plane = raw, None
        if self._planar and names:
            plane = self._plane(raw) if raw_plane is None else raw_plane
            offset, jac, area, disc_cov = self._offsets(plane)
            # A marker partly hidden (or merged with something touching it) has the wrong area, and its centroid
            # is off by up to a pixel: report it missing, never a biased position.
            ratio = np.array([found[n].area_px for n in names]) / area
            ref = median(ratio) if len(names) >= 3 else 1.0
            lo, hi = (cfg.min_area_ratio, cfg.max_area_ratio) if len(names) >= 3 else (0.9, 1.12)
            bad = [(n, "partial" if r < lo * ref else "merged") for n, r in zip(names, ratio)
                   if not lo * ref <= r <= hi * ref]
            if bad:
                keep = [k for k, n in enumerate(names) if n not in dict(bad)]
                det.flags += [f"{why}:{n}" for n, why in bad]
                names = [names[k] for k in keep]
                raw, plane, offset, jac, disc_cov = raw[keep], plane[keep], offset[keep], jac[keep], disc_cov[keep]
            det.blur_px = {n: _blur_length(found[n].cov_px2, dc) for n, dc in zip(names, disc_cov)}
            shift = offset + self._shutter_shift(names, raw, det)
            px = raw - shift
            plane = plane - np.einsum("nij,nj->ni", jac, shift)
            for k, n in enumerate(names):    # a marker on a higher layer: where its ray meets its own height
                if self._heights.get(n):
                    plane[k] = self.calibration.pixel_to_plane(px[k:k + 1], height_mm=self._heights[n])[0]
        det.missing = [n for n in NAMES if n not in names]
        det.flags = [f"missing:{n}" for n in det.missing] + det.flags
        if not names:
            det.flags.append("unanchored_chain" if self._unanchored else "no_markers")
            self._track = None
            return det
        det.markers = {n: (float(x), float(y)) for n, (x, y) in zip(names, px)}
        det.contrast = {n: found[n].contrast for n in names}
        if any(found[n].contrast < cfg.min_contrast for n in names):
            det.flags.append("low_contrast")
        pts = plane if plane is not None else self._to_plane(raw)
        pos = dict(zip(names, pts))
        # Link lengths of consecutive markers that were both found.
        # Only in mm: uncalibrated pseudo-mm carry the tilt and the lens (several %), no basis for a flag.
        tol = cfg.link_tol_mm
        for k in range(3 if self._planar else 0):
            a, b = NAMES[k], NAMES[k + 1]
            if a in pos and b in pos and abs(np.hypot(*(pos[b] - pos[a])) - self._lengths[k]) > tol:
                det.flags.append("link_length_mismatch")
                break
        if plane is not None and "J1" in pos and float(np.hypot(*pos["J1"])) > cfg.j1_drift_mm:
            det.flags.append("j1_drift")     # J1 is fixed to the stand: the camera or the stand has moved
        if plane is not None:
            det.plane_mm = {n: (float(x), float(y)) for n, (x, y) in zip(names, plane)}
            det.theta_deg = _angles_deg(pos)
        self._update_track(found, names, raw, pos)
        return det

    def _shutter_shift(self, names, raw: np.ndarray, det: Detection) -> np.ndarray:
        """Per marker, the image motion (px) between the frame's reference instant and its row's exposure."""
        shift = np.zeros_like(raw)
        if self.readout_s <= 0:
            return shift
        H = float(self._height)
        dt = (raw[:, 1] + 0.5 - H / 2) / H * self.readout_s
        det.time_offset_s = {n: float(t) for n, t in zip(names, dt)}
        tr = self._track
        if tr is None or self._t_s is None or tr.t_s is None:
            return shift
        vel = [tr.vel_s.get(n) for n in names]
        if any(v is None for v in vel):
            return shift
        det.shutter_corrected = True
        return np.array(vel) * dt[:, None]

    def _frame_interval(self, t_s: float, t_prev: float) -> float:
        """The time between two frames, as a whole number of frame periods (time stamps jitter; frames drop)."""
        dt = t_s - t_prev
        if dt <= 0:
            return 0.0
        self._periods = (self._periods + [dt])[-15:]
        period = median(self._periods)
        return max(1, round(dt / period)) * period

    def _update_track(self, found, names, raw, pos) -> None:
        old = self._track
        new = _Track({}, {}, {}, t_s=self._t_s)
        dt = self._frame_interval(self._t_s, old.t_s) if old is not None and old.t_s is not None \
            and self._t_s is not None else 0.0
        for n, p in zip(names, raw):
            new.pos[n] = p
            new.vel[n] = (p - old.pos[n]) if old is not None and n in old.pos else np.zeros(2)
            if dt > 0 and n in old.pos:
                new.vel_s[n] = (p - old.pos[n]) / dt
            new.diameter[n] = found[n].diameter_px
        self._track = new
        if not self._planar:
            if "J1" in pos and self._j1_locked is None:
                self._j1_locked = np.asarray(pos["J1"], float)
            if len(names) == 4 and self._sign is None:
                d = np.diff(raw, axis=0)
                bend = float(np.sum(d[:-1, 0] * d[1:, 1] - d[:-1, 1] * d[1:, 0]))
                self._sign = float(np.sign(bend)) if abs(bend) > 1e-9 else None
            if len(names) == 4 and self._j1_locked is not None:
                # Refine the pixel scale from the named chain (links are known lengths).
                links = np.hypot(*(raw[1:] - raw[:-1]).T)
                scale = float(links.sum() / sum(self._lengths))
                self._j1_locked = self._j1_locked * (self._scale / scale)
                self._scale = scale


def _blur_length(cov, disc_cov) -> float:
    """Motion-blur length (px) from the measured minus the sharp disc's second moments: a line blur of length L adds
    L²/12 along its direction only, so L² = 12 (λmax − λmin); isotropic spreads (JPEG chroma, pixel box, the lens's
    anti-aliasing) add to both eigenvalues and cancel."""
    sxx, sxy, syy = (a - b for a, b in zip(cov, disc_cov))
    return float(np.sqrt(12.0 * 2.0 * np.sqrt(0.25 * (sxx - syy) ** 2 + sxy * sxy)))


def _common_size(diameters: np.ndarray) -> float:
    """The apparent marker size: the diameter shared (within 10 %) by the most blobs; the markers are four equals."""
    counts = [(np.sum(np.abs(diameters / d - 1) < 0.1), d) for d in diameters]
    best = max(c for c, _ in counts)
    return float(np.median([d for c, d in counts if c == best]))


def _angles_deg(pos: dict[str, np.ndarray]):
    """θ1..θ3 in degrees from whichever consecutive pairs are present (None where a marker is missing)."""
    if all(n in pos for n in NAMES):
        th = joint_angles_from_points(pos)
        return tuple(float(np.degrees(t)) for t in th)

    def link(a, b):
        if a in pos and b in pos:
            d = pos[b] - pos[a]
            return float(np.arctan2(d[1], d[0]))
        return None
    th = [link("J1", "J2"), link("J2", "J3"), link("J3", "TIP")]
    # Unwrap each link angle next to the previous one (relative joint angles lie in -180..180°); an isolated
    # link is put in the model's range (-90° .. 270°).
    for k in range(3):
        if th[k] is None:
            continue
        ref = th[k - 1] if k > 0 and th[k - 1] is not None else np.pi / 2
        th[k] = ref + (th[k] - ref + np.pi) % (2 * np.pi) - np.pi
    return tuple(None if t is None else float(np.degrees(t)) for t in th)
