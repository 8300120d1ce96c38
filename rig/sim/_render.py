"""Synthetic camera: renders the linkage of any design at any pose as the calibrated rig camera would see it.

The camera is a pinhole with lens distortion looking at the (tilted) linkage plane, both given by a
:class:`~rig.calibration._file.Calibration` with a plane pose. Everything is drawn in plane millimetres and
mapped through the calibration, so perspective and distortion are exact:

- the static scene (backdrop, stand, illumination gradient, distractors) is drawn once and cached;
- link bars and pivots are polygons outlined densely in the plane, projected, and filled anti-aliased (OpenCV);
- marker discs get analytic coverage: every pixel centre of a small ROI is mapped back to the plane through a
  cached pixel → plane map, and its signed distance to the disc edge (converted to pixels by the local scale)
  gives the covered fraction. No supersampling needed, and the disc is exact under perspective and distortion.

Ground truth: ``frame.markers_px`` is the projection of each disc's *centre*. Under perspective the centroid of
the projected disc differs from it by a few hundredths of a pixel; the detector (rig.vision) corrects for that
when it has a calibration, so the truth here is the geometric one.

Motion blur is a symmetric line kernel (length ``blur_px``, direction ``blur_angle_deg``) over the moving parts,
so it does not move a blob's centroid; sensor noise is Gaussian, drawn from a seeded bank of noise frames.

A webcam's exposure (``render(..., exposure=Exposure(...))``, used by the webcam twin rig.sim._webcam): the joint
angles move at ``theta_rate`` around the frame's reference instant (t = 0: mid-exposure of the centre row). Row r
is exposed over ``exposure_s`` centred on ``(r + 0.5 - H/2) / H * readout_s`` (rolling shutter), and each marker
disc is the average of its exact coverage over that window, so every marker is blurred along its *own* image
velocity (the TIP moves ~6x faster than J2) and sheared by the readout. A glossy highlight (a soft near-white spot
on one marker, moving with it) and the sync LED (a disc on the stand whose brightness in each row is the fraction
of that row's exposure the LED was on) are drawn the same way; per-channel gains (white balance, auto exposure)
scale the whole picture before the noise. Links and pivots are drawn at t = 0 (they are not measured).
"""

from __future__ import annotations

import copy
from collections.abc import Callable
from dataclasses import dataclass, field

import cv2
import numpy as np

from rig.errors import CalibrationError, VisionError
from rig.model._design import Design
from rig.calibration._file import Calibration, PlanePose
from rig.sim._references import SIM_REFERENCES, draw_references

MARKER_NAMES: tuple[str, ...] = ("J1", "J2", "J3", "TIP")
SIM_IMAGE_SIZE = (1280, 720)
_PLANE_MAP_CACHE: dict[bytes, np.ndarray] = {}

# BGR colours of the scene (before illumination).
_BACKDROP_BGR = (150, 156, 160)
_STAND_BGR = (70, 72, 76)
_LINK_BGR = (215, 215, 210)       # white-ish PLA
_CLINK_BGR = (120, 120, 118)      # constraint links, grey
_PIVOT_BGR = (45, 45, 45)
_MARKER_BGR = (205, 95, 25)       # blue
_OCCLUDER_BGR = (95, 120, 160)    # a skin-toned card that hides a marker
_DISTRACTOR_BGR = [(190, 110, 40), (215, 120, 60), (40, 40, 200), (40, 170, 60), (30, 150, 220)]  # blue-ish x2, red, green, orange


def default_sim_calibration() -> Calibration:
    """The simulated rig camera: 1280x720, fx = fy = 1000 px, k1 = -0.1, linkage plane ~280 mm away, tilted ~16°.

    The plane origin (J1) sits left of centre so that the whole stroke (θ1 0..37°, x 0..91 mm, y -5..60 mm) and
    the stand are in view, with the linkage centre near the optical axis.
    """
    w, h = SIM_IMAGE_SIZE
    K = np.array([[1000.0, 0.0, 641.5], [0.0, 1000.0, 358.0], [0.0, 0.0, 1.0]])
    dist = np.array([-0.10, 0.05, 0.0005, -0.0003, 0.0])
    # Tilt: 14° about the camera x axis, 8° about y (≈16° between the plane normal and the optical axis).
    R = cv2.Rodrigues(np.array([np.radians(14.0), 0.0, 0.0]))[0] @ cv2.Rodrigues(np.array([0.0, np.radians(8.0), 0.0]))[0]
    centre_mm = np.array([45.0, 27.0, 0.0])
    tvec = np.array([0.0, 0.0, 280.0]) - R @ centre_mm        # the linkage centre on the optical axis at 280 mm
    rvec = cv2.Rodrigues(R)[0].reshape(3)
    plane = PlanePose(rvec, tvec, 0.0, references=copy.deepcopy(SIM_REFERENCES))
    return Calibration(K, dist, (w, h), rms_px=0.0, plane=plane, board=None,
                       quality={"note": "simulated camera: exact by construction"}, source="sim://camera")


@dataclass
class RenderConditions:
    """What the synthetic camera sees besides the linkage. Lengths in plane mm, image quantities in pixels."""

    noise_sigma: float = 0.0            # Gaussian sensor noise, DN (0..255 scale)
    blur_px: float = 0.0                # motion-blur length in pixels (0: none)
    blur_angle_deg: float = 0.0         # motion-blur direction in the image
    illumination: float = 1.0           # overall gain
    gradient: float = 0.25              # illumination falls by this fraction across the image
    gradient_angle_deg: float = 30.0    # direction in which it falls
    distractors: int = 0                # number of distractor blobs (blue-ish and other colours) off the linkage
    occlude: list[str] = field(default_factory=list)   # marker names hidden behind an occluder
    marker_diameter_mm: float = 6.0
    link_width_mm: float = 9.0          # wider than the markers: a sticker sits fully on its link
    clink_width_mm: float = 2.5
    pivot_diameter_mm: float = 3.0

    def __post_init__(self) -> None:
        bad = [n for n in self.occlude if n not in MARKER_NAMES]
        if bad:
            raise VisionError(f"occlude: unknown marker {bad[0]!r}; expected one of {', '.join(MARKER_NAMES)}")
        for key in ("noise_sigma", "blur_px", "marker_diameter_mm", "link_width_mm", "clink_width_mm",
                    "pivot_diameter_mm", "illumination", "distractors"):
            value = getattr(self, key)
            if not np.isfinite(value) or value < 0:
                raise VisionError(f"render condition {key} = {value!r} must be a finite number >= 0")
        for key, top in (("blur_px", 200.0), ("distractors", 500), ("noise_sigma", 255.0)):
            if getattr(self, key) > top:   # a kernel of 1e9 px would need exabytes
                raise VisionError(f"render condition {key} = {getattr(self, key)!r} must be <= {top:g}")
        if self.marker_diameter_mm <= 0:
            raise VisionError(f"marker_diameter_mm = {self.marker_diameter_mm!r} must be > 0")


@dataclass
class Highlight:
    """A glossy spot on one marker: offset from its centre and 1/e² radius in plane mm, peak gain (>1 saturates)."""

    marker: str
    offset_mm: tuple[float, float] = (0.0, 0.0)
    radius_mm: float = 0.9
    peak: float = 1.6


@dataclass
class Led:
    """The sync LED: a disc in the plane (on the stand) and its BGR colour lit and unlit."""

    position_mm: tuple[float, float] = (-35.0, 5.0)
    diameter_mm: float = 3.0
    on_bgr: tuple[float, float, float] = (120.0, 140.0, 255.0)
    off_bgr: tuple[float, float, float] = (40.0, 40.0, 70.0)


@dataclass
class Exposure:
    """How one frame is exposed (times in s from the frame's reference instant, the centre row's mid-exposure)."""

    theta_rate: tuple[float, float, float] = (0.0, 0.0, 0.0)   # dθ1..3/dt (rad/s) around the reference instant
    exposure_s: float = 0.0
    readout_s: float = 0.0                  # rolling shutter: first to last row
    gains_bgr: tuple[float, float, float] = (1.0, 1.0, 1.0)   # white balance x exposure
    highlight: Highlight | None = None
    led: Led | None = None
    led_on: Callable[[np.ndarray], np.ndarray] | None = None  # times (s, array) -> on (bool array)


class LedSamples:
    """``Exposure.led_on`` as a table: the LED's state at the times a frame's drawing asks for (Renderer.led_times),
    read from the device once the exposure is over. Unlike a closure over the device it pickles, so a render
    process can draw the LED."""

    def __init__(self, times, states) -> None:
        t = np.asarray(times, float).ravel()
        order = np.argsort(t, kind="stable")
        self.times, self.states = t[order], np.asarray(states, bool).ravel()[order]

    def __call__(self, t) -> np.ndarray:
        t = np.asarray(t, float).ravel()
        if not len(self.times):
            return np.zeros(len(t), bool)
        # the nearest sample (the times asked for are the ones sampled)
        i = np.clip(np.searchsorted(self.times, t), 0, len(self.times) - 1)
        before = np.maximum(i - 1, 0)
        return self.states[np.where(np.abs(self.times[before] - t) <= np.abs(self.times[i] - t), before, i)]


@dataclass
class Frame:
    """One rendered frame with its ground truth."""

    image: np.ndarray                       # H x W x 3 uint8 BGR
    markers_px: dict[str, tuple[float, float]]   # true image position of each disc centre (distorted pixels)
    visible: dict[str, bool]
    theta_rad: tuple[float, float, float]
    points_mm: dict[str, np.ndarray]        # every joint and pivot in the plane (mm)
    extra: dict = field(default_factory=dict)   # with an Exposure: LED state, per-marker row times, blur length


def linkage_points(design: Design, theta1: float, theta2: float, theta3: float) -> dict[str, np.ndarray]:
    """Joints and pivots (mm, model frame) for explicit joint angles (rad): links from the design, no loop closure."""
    def e(a):
        return np.array([np.cos(a), np.sin(a)])
    p1, p2, p3, p4 = np.radians([design.phi1, design.phi2, design.phi3, design.phi4])
    j1 = np.zeros(2)
    j2 = design.l1 * e(theta1)
    j3 = j2 + design.l2 * e(theta2)
    tip = j3 + design.l3 * e(theta3)
    return {"J1": j1, "J2": j2, "J3": j3, "TIP": tip,
            "C1A": design.d1 * e(np.pi / 2 - p1),
            "C1B": j2 + design.d2 * e(theta2 - p2 - np.pi / 2),
            "C2A": j2 + design.d3 * e(theta1 - p3 + np.pi / 2),
            "C2B": j3 + design.d4 * e(theta3 - p4 - np.pi / 2)}


_ARC = np.linspace(-np.pi / 2, np.pi / 2, 10)                         # half circle, for bar ends
_HALF = np.column_stack([np.cos(_ARC), np.sin(_ARC)])
_RINGS: dict[int, np.ndarray] = {}


def _chain_points(design: Design, th: np.ndarray) -> dict[str, np.ndarray]:
    """J1, J2, J3, TIP (..., 2) for joint angles ``th`` (..., 3) in rad (vectorised linkage_points)."""
    def e(a):
        return np.stack([np.cos(a), np.sin(a)], axis=-1)
    j2 = design.l1 * e(th[..., 0])
    j3 = j2 + design.l2 * e(th[..., 1])
    return {"J1": np.zeros_like(j2), "J2": j2, "J3": j3, "TIP": j3 + design.l3 * e(th[..., 2])}


def _stadium(a, b, half_width) -> np.ndarray:
    """Outline (20, 2) of a bar with rounded ends from a to b (plane mm)."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    d = b - a
    cs = np.array([d[0], d[1]]) / max(np.hypot(d[0], d[1]), 1e-12)
    rot = np.array([[cs[0], -cs[1]], [cs[1], cs[0]]])          # unit x → bar direction
    half = _HALF @ rot.T * half_width
    return np.vstack([b + half, a - half])


def _circle(c, r, n=24) -> np.ndarray:
    ring = _RINGS.get(n)
    if ring is None:
        t = np.linspace(0, 2 * np.pi, n, endpoint=False)
        ring = _RINGS[n] = np.column_stack([np.cos(t), np.sin(t)])
    return np.asarray(c, float) + r * ring


def _edge_coverage(s_px: np.ndarray, nx: np.ndarray, ny: np.ndarray) -> np.ndarray:
    """Exact area of a unit pixel inside a straight edge at signed distance ``s_px`` with normal (nx, ny).

    The box filter across an edge at an angle is a box of width |nx| convolved with one of width |ny|: linear in
    the middle, quadratic at both ends (so a diagonal edge is not treated like an axis-aligned one).
    """
    a = np.maximum(np.abs(nx), np.abs(ny))
    b = np.minimum(np.abs(nx), np.abs(ny))
    t = np.clip(s_px + 0.5 * (a + b), 0.0, a + b)   # distance from the pixel's outermost corner
    ab2 = np.maximum(2 * a * b, 1e-9)
    lin = (t - 0.5 * b) / a
    cov = np.where(t < b, t * t / ab2, np.where(t < a, lin, 1.0 - (a + b - t) ** 2 / ab2))
    return np.clip(np.where(b < 1e-4, np.clip(lin, 0, 1), cov), 0.0, 1.0)


class Renderer:
    """Draws frames of the linkage (see the module docstring). Deterministic under ``seed`` for a call sequence."""

    def __init__(self, calibration: Calibration, design: Design, conditions: RenderConditions | None = None,
                 seed: int = 0):
        if calibration.plane is None:
            raise CalibrationError(f"{calibration.source or 'calibration'}: the renderer needs a linkage-plane pose")
        self.calibration = calibration
        self.design = design
        self.conditions = conditions or RenderConditions()
        self.seed = seed
        self.rng = np.random.default_rng(seed)
        self.width, self.height = (int(v) for v in calibration.image_size)
        from rig._image_file import DEFAULT_MAX_PIXELS
        if self.width * self.height > DEFAULT_MAX_PIXELS:   # a 1e9 x 1e9 calibration: refuse, not MemoryError
            raise VisionError(f"calibration image_size {self.width}x{self.height} is above the "
                              f"{DEFAULT_MAX_PIXELS / 1e6:g} Mpx an image may have")
        self._plane_map = self._pixel_to_plane_map()
        self._illum = self._illumination_field()
        self._background = self._draw_static()
        self._noise_bank = self._make_noise_bank()
        self._blur_kernel = self._make_blur_kernel()
        self._led_hits: dict = {}     # sync LED (position, diameter) -> its coverage (_led_rows)

    def recipe(self) -> dict:
        """The arguments that build this renderer again (a few kB to send to another process, not its tables)."""
        return {"calibration": self.calibration, "design": self.design, "conditions": self.conditions,
                "seed": self.seed}

    # -- static parts ---------------------------------------------------------------------------------------
    def _pixel_to_plane_map(self) -> np.ndarray:
        """Plane mm of every pixel centre, H x W x 2 float32 (cached per calibration: it takes about a second)."""
        cal = self.calibration
        key = b"".join(np.ascontiguousarray(np.asarray(a, np.float64)).tobytes() for a in
                       (cal.camera_matrix, cal.dist_coeffs, cal.plane.rvec, cal.plane.tvec, cal.image_size))
        if key not in _PLANE_MAP_CACHE:
            xs, ys = np.meshgrid(np.arange(self.width, dtype=np.float64), np.arange(self.height, dtype=np.float64))
            px = np.column_stack([xs.ravel(), ys.ravel()])
            _PLANE_MAP_CACHE.clear()        # one camera at a time is the usual case; keeps memory bounded
            _PLANE_MAP_CACHE[key] = cal.pixel_to_plane(px).reshape(self.height, self.width, 2).astype(np.float32)
        return _PLANE_MAP_CACHE[key]

    def _illumination_field(self) -> np.ndarray:
        c = self.conditions
        ys, xs = np.mgrid[0:self.height, 0:self.width].astype(np.float32)
        a = np.radians(c.gradient_angle_deg)
        u = (xs - self.width / 2) * np.cos(a) + (ys - self.height / 2) * np.sin(a)
        u /= (abs(self.width * np.cos(a)) + abs(self.height * np.sin(a))) / 2 + 1e-9
        r2 = ((xs - self.width / 2) ** 2 + (ys - self.height / 2) ** 2) / (self.width / 2) ** 2
        return (c.illumination * (1.0 - 0.5 * c.gradient * u) * (1.0 - 0.08 * r2)).astype(np.float32)

    def _project(self, plane_mm: np.ndarray) -> np.ndarray:
        return self.calibration.plane_to_pixel(plane_mm)

    def _fill(self, img: np.ndarray, outline_mm: np.ndarray, bgr) -> None:
        """Fill a plane polygon, projected, anti-aliased; colour scaled by the illumination at its centre."""
        pts = self._project(outline_mm)
        cx, cy = np.clip(pts.mean(axis=0), 0, [self.width - 1, self.height - 1]).astype(int)
        g = float(self._illum[cy, cx])
        colour = tuple(float(min(255.0, v * g)) for v in bgr)
        cv2.fillPoly(img, [np.round(pts * 16).astype(np.int32)], colour, cv2.LINE_AA, 4)

    def _draw_static(self) -> np.ndarray:
        c = self.conditions
        rng = np.random.default_rng(self.rng.integers(1 << 31))
        base = np.empty((self.height, self.width, 3), np.float32)
        base[:] = _BACKDROP_BGR
        # A little low-frequency texture so the backdrop is not flat.
        tex = cv2.resize(rng.normal(0, 6, (self.height // 40 + 1, self.width // 40 + 1)).astype(np.float32),
                         (self.width, self.height), interpolation=cv2.INTER_CUBIC)
        base += tex[..., None]
        base *= self._illum[..., None]
        img = np.clip(base, 0, 255).astype(np.uint8)
        # The stand: a plate that holds J1 and C1A (the ground link), and a post down to the table.
        self._fill(img, np.array([[-55.0, -14.0], [8.0, -14.0], [12.0, 20.0], [-55.0, 20.0]]), _STAND_BGR)
        self._fill(img, np.array([[-45.0, 20.0], [-25.0, 20.0], [-25.0, 160.0], [-45.0, 160.0]]), _STAND_BGR)
        draw_references(img, self.calibration)     # ArUco markers fixed on the stand (the moved-camera check)
        self._fill(img, _stadium([0, 0], self.design.d1 * np.array([np.sin(np.radians(self.design.phi1)),
                                                                     np.cos(np.radians(self.design.phi1))]),
                                 c.link_width_mm / 2), _LINK_BGR)
        if c.distractors:
            self._draw_distractors(img, rng)
        return img

    def _swept_markers_mm(self) -> np.ndarray:
        """Points along every link and pivot over the whole stroke and some more (distractors keep clear)."""
        from rig.model._kinematics import forward
        th = np.radians(np.linspace(-5.0, max(40.0, self.design.theta1_end + 5), 60))
        p = forward(self.design, th, check=False).points
        t = np.linspace(0.0, 1.0, 12)[:, None, None]
        pairs = [("J1", "J2"), ("J2", "J3"), ("J3", "TIP"), ("C1A", "C1B"), ("C2A", "C2B"), ("J2", "C1B"),
                 ("J2", "C2A"), ("J3", "C2B"), ("J1", "C1A")]
        pts = np.concatenate([(p[a] + t * (p[b] - p[a])).reshape(-1, 2) for a, b in pairs])
        return pts[np.all(np.isfinite(pts), axis=1)]

    def _draw_distractors(self, img: np.ndarray, rng: np.random.Generator) -> None:
        """Blobs of marker-like and other colours in the plane, kept clear of the linkage's swept area."""
        c = self.conditions
        swept = self._swept_markers_mm()
        placed = 0
        for _ in range(2000):
            if placed >= c.distractors:
                break
            p = np.array([rng.uniform(-60, 130), rng.uniform(-40, 95)])
            r = c.marker_diameter_mm / 2 * rng.uniform(0.6, 1.6)
            if np.min(np.hypot(*(swept - p).T)) < r + c.marker_diameter_mm + c.link_width_mm:
                continue
            px = self._project(p[None])[0]
            if not (20 <= px[0] < self.width - 20 and 20 <= px[1] < self.height - 20):
                continue
            colour = _DISTRACTOR_BGR[placed % len(_DISTRACTOR_BGR)]
            shape = _circle(p, r, 32) if placed % 3 else _stadium(p - [r, 0], p + [r, 0], r * 0.6)
            self._fill(img, shape, colour)
            placed += 1

    def _make_noise_bank(self, n: int = 3, pad: int = 64):
        if self.conditions.noise_sigma <= 0:
            return None
        rng = np.random.default_rng(self.rng.integers(1 << 31))
        bank = []
        for _ in range(n):
            z = rng.normal(0.0, self.conditions.noise_sigma, (self.height + pad, self.width + pad, 3))
            z = np.round(z)
            bank.append((np.clip(z, 0, 255).astype(np.uint8), np.clip(-z, 0, 255).astype(np.uint8)))
        return bank, pad

    def _make_blur_kernel(self):
        L = self.conditions.blur_px
        if L < 0.5:
            return None
        n = int(np.ceil(L)) | 1
        k = np.zeros((n, n), np.float32)
        a = np.radians(self.conditions.blur_angle_deg)
        # A symmetric line of length L through the centre, drawn with fine samples (anti-aliased).
        for s in np.linspace(-L / 2, L / 2, 8 * n):
            x, y = (n - 1) / 2 + s * np.cos(a), (n - 1) / 2 + s * np.sin(a)
            x0, y0 = int(np.floor(x)), int(np.floor(y))
            fx, fy = x - x0, y - y0
            for dx, dy, wgt in ((0, 0, (1 - fx) * (1 - fy)), (1, 0, fx * (1 - fy)), (0, 1, (1 - fx) * fy), (1, 1, fx * fy)):
                if 0 <= x0 + dx < n and 0 <= y0 + dy < n:
                    k[y0 + dy, x0 + dx] += wgt
        k = 0.5 * (k + k[::-1, ::-1])      # exactly point-symmetric: blur never moves a centroid
        return k / k.sum()

    # -- per frame -------------------------------------------------------------------------------------------
    def render(self, theta1: float, theta2: float, theta3: float, exposure: Exposure | None = None) -> Frame:
        """A frame of the linkage at explicit joint angles (rad); ``exposure``: a webcam's (module docstring)."""
        c = self.conditions
        pts = linkage_points(self.design, float(theta1), float(theta2), float(theta3))
        img = self._background.copy()
        extra: dict = {}
        if exposure is not None and exposure.led is not None and exposure.led_on is not None:
            extra.update(self._draw_led(img, exposure))
        lw, cw = c.link_width_mm / 2, c.clink_width_mm / 2
        shapes = [
            (_stadium(pts["C1A"], pts["C1B"], cw), _CLINK_BGR),
            (_stadium(pts["C2A"], pts["C2B"], cw), _CLINK_BGR),
            (_stadium(pts["J1"], pts["J2"], lw), _LINK_BGR),
            (_stadium(pts["J2"], pts["C2A"], lw * 0.6), _LINK_BGR),
            (_stadium(pts["J2"], pts["J3"], lw), _LINK_BGR),
            (_stadium(pts["J2"], pts["C1B"], lw * 0.6), _LINK_BGR),
            (_stadium(pts["J3"], pts["TIP"], lw), _LINK_BGR),
            (_stadium(pts["J3"], pts["C2B"], lw * 0.6), _LINK_BGR),
        ] + [(_circle(pts[n], c.pivot_diameter_mm / 2, 12), _PIVOT_BGR) for n in ("C1A", "C1B", "C2A", "C2B")]
        # One projection call for every outline of the frame.
        sizes = [len(s) for s, _ in shapes]
        r_mm = c.marker_diameter_mm / 2
        discs = [_circle(pts[n], r_mm * 1.05, 8) for n in MARKER_NAMES]
        proj = self._project(np.vstack([s for s, _ in shapes] + discs + [np.array([pts[n] for n in MARKER_NAMES])]))
        n_shape = sum(sizes)
        all_px, disc_px, marker_px = proj[:n_shape], proj[n_shape:-4].reshape(4, 8, 2), proj[-4:]
        visible = {n: bool(0 <= u < self.width and 0 <= v < self.height and n not in c.occlude)
                   for n, (u, v) in zip(MARKER_NAMES, marker_px)}
        # The moving parts go into a premultiplied colour layer C with coverage A over an ROI, which is blurred
        # (moving parts only: the stand stays sharp) and composited over the cached background: out = bg·(1−A) + C.
        margin = 4 + (self._blur_kernel.shape[0] if self._blur_kernel is not None else 0)
        x0, y0 = np.maximum(np.floor(all_px.min(axis=0)).astype(int) - margin, 0)
        x1, y1 = np.minimum(np.ceil(all_px.max(axis=0)).astype(int) + margin + 1, [self.width, self.height])
        if x1 > x0 and y1 > y0:
            self._draw_moving(img, (x0, y0, x1, y1), shapes, sizes, all_px, marker_px, disc_px, pts,
                              (float(theta1), float(theta2), float(theta3)), exposure, extra)
        if exposure is not None and any(g != 1.0 for g in exposure.gains_bgr):
            cv2.transform(img, np.diag(np.asarray(exposure.gains_bgr, np.float32)), dst=img)
        if self._noise_bank is not None:
            bank, pad = self._noise_bank
            pos, neg = bank[int(self.rng.integers(len(bank)))]
            oy, ox = (int(v) for v in self.rng.integers(0, pad, 2))
            sl = np.s_[oy:oy + self.height, ox:ox + self.width]
            cv2.add(img, pos[sl], dst=img)
            cv2.subtract(img, neg[sl], dst=img)
        truth = {n: (float(u), float(v)) for n, (u, v) in zip(MARKER_NAMES, marker_px)}
        if exposure is not None:
            H = float(self.height)
            extra["marker_time_offset_s"] = {n: (v + 0.5 - H / 2) / H * exposure.readout_s
                                             for n, (u, v) in truth.items()}
        return Frame(img, truth, visible, (float(theta1), float(theta2), float(theta3)), pts, extra)

    def _draw_moving(self, img, roi_box, shapes, sizes, all_px, marker_px, disc_px, pts, theta=None,
                     exposure: Exposure | None = None, extra: dict | None = None) -> None:
        c = self.conditions
        x0, y0, x1, y1 = roi_box
        h, w = y1 - y0, x1 - x0
        cx, cy = np.clip(marker_px.mean(axis=0), 0, [self.width - 1, self.height - 1]).astype(int)
        g = float(self._illum[cy, cx])
        origin = np.array([x0, y0], float)
        col8 = np.zeros((h, w, 3), np.uint8)
        cov8 = np.zeros((h, w), np.uint8)
        start = 0
        for (_, bgr), n in zip(shapes, sizes):
            poly = [np.round((all_px[start:start + n] - origin) * 16).astype(np.int32)]
            cv2.fillPoly(col8, poly, tuple(min(255.0, v * g) for v in bgr), cv2.LINE_AA, 4)
            cv2.fillPoly(cov8, poly, 255, cv2.LINE_AA, 4)
            start += n
        C = col8.astype(np.float32)
        A = cov8.astype(np.float32) * np.float32(1 / 255)
        moving = exposure is not None and (exposure.exposure_s > 0 or exposure.readout_s > 0)
        for name, outline in zip(MARKER_NAMES, disc_px):
            if exposure is not None:
                hit = self._exposed_marker(name, theta, exposure, outline, moving, extra)
            else:
                hit = self._disc_coverage(pts[name], c.marker_diameter_mm / 2, outline)
            if hit is None:
                continue
            if len(hit) == 3:      # a highlight: white over the marker where the spot lies
                (wx0, wy0, wx1, wy1), cover, spot = hit
                wx0, wy0, wx1, wy1 = max(wx0, x0), max(wy0, y0), min(wx1, x1), min(wy1, y1)
                if wx1 <= wx0 or wy1 <= wy0:
                    continue
                cut = np.s_[wy0 - hit[0][1]:wy1 - hit[0][1], wx0 - hit[0][0]:wx1 - hit[0][0]]
                cover, spot = cover[cut][..., None], spot[cut][..., None]
                sub = np.s_[wy0 - y0:wy1 - y0, wx0 - x0:wx1 - x0]
                colour = np.asarray(_MARKER_BGR, np.float32) * self._illum[wy0:wy1, wx0:wx1, None]
                colour = colour * (1 - spot) + np.float32(255.0) * spot   # premultiplied by the disc's coverage
                C[sub] = C[sub] * (1 - cover) + colour * cover
                A[sub] = A[sub] * (1 - cover[..., 0]) + cover[..., 0]
                continue
            (wx0, wy0, wx1, wy1), cover = hit
            wx0, wy0, wx1, wy1 = max(wx0, x0), max(wy0, y0), min(wx1, x1), min(wy1, y1)
            if wx1 <= wx0 or wy1 <= wy0:
                continue
            cover = cover[wy0 - hit[0][1]:wy1 - hit[0][1], wx0 - hit[0][0]:wx1 - hit[0][0], None]
            sub = np.s_[wy0 - y0:wy1 - y0, wx0 - x0:wx1 - x0]
            colour = np.asarray(_MARKER_BGR, np.float32) * self._illum[wy0:wy1, wx0:wx1, None]
            C[sub] = C[sub] * (1 - cover) + colour * cover
            A[sub] = A[sub] * (1 - cover[..., 0]) + cover[..., 0]
        if c.occlude:
            # A card in front of each hidden marker, over everything else.
            card8 = np.zeros((h, w, 3), np.uint8)
            cardA8 = np.zeros((h, w), np.uint8)
            square = np.array([[-1.0, -1.0], [1.0, -1.0], [1.0, 1.0], [-1.0, 1.0]]) * (c.marker_diameter_mm * 0.9)
            for name in c.occlude:
                poly = [np.round((self._project(square + pts[name]) - origin) * 16).astype(np.int32)]
                cv2.fillPoly(card8, poly, tuple(min(255.0, v * g) for v in _OCCLUDER_BGR), cv2.LINE_AA, 4)
                cv2.fillPoly(cardA8, poly, 255, cv2.LINE_AA, 4)
            a = cardA8.astype(np.float32) * np.float32(1 / 255)
            C = C * (1 - a[..., None]) + card8.astype(np.float32)
            A = A * (1 - a) + a
        if self._blur_kernel is not None:
            C = cv2.filter2D(C, -1, self._blur_kernel, borderType=cv2.BORDER_CONSTANT)
            A = cv2.filter2D(A, -1, self._blur_kernel, borderType=cv2.BORDER_CONSTANT)
        roi = img[y0:y1, x0:x1]
        out = roi.astype(np.float32)
        out *= (1 - A)[..., None]
        out += C
        out += 0.5
        np.clip(out, 0, 255, out=out)
        roi[:] = out

    def _exposed_marker(self, name: str, theta, exposure: Exposure, outline_px, moving: bool, extra: dict):
        """((x0, y0, x1, y1), coverage[, spot]) of a marker averaged over each row's exposure window.

        Row r at time t_r (rolling shutter) integrates the disc's exact coverage at N instants spread over the
        exposure; the disc's centre at each instant comes from the joint angles moving at ``theta_rate``.
        """
        c = self.conditions
        th0 = np.asarray(theta, float)
        rate = np.asarray(exposure.theta_rate, float)
        H = float(self.height)
        half_span = 0.5 * (exposure.exposure_s + exposure.readout_s)
        dt = 1e-3
        ends = _chain_points(self.design, th0 + rate * np.array([[-half_span], [0.0], [half_span], [-dt], [dt]]))[name]
        ends_px = self._project(ends)
        v_px = (ends_px[4] - ends_px[3]) / (2 * dt)                # image velocity (px/s)
        extra.setdefault("blur_px", {})[name] = float(np.hypot(*v_px) * exposure.exposure_s)
        lo = np.floor(np.minimum(outline_px.min(axis=0) + (ends_px[[0, 2]] - ends_px[1]).min(axis=0),
                                 outline_px.min(axis=0))).astype(int) - 2
        hi = np.ceil(np.maximum(outline_px.max(axis=0) + (ends_px[[0, 2]] - ends_px[1]).max(axis=0),
                                outline_px.max(axis=0))).astype(int) + 3
        x0, y0 = max(lo[0], 0), max(lo[1], 0)
        x1, y1 = min(hi[0], self.width), min(hi[1], self.height)
        if x1 - x0 < 3 or y1 - y0 < 3:
            return None
        if moving:
            n = max(3, int(np.ceil(2 * np.hypot(*v_px) * exposure.exposure_s))) if exposure.exposure_s > 0 else 1
            s = ((np.arange(n) + 0.5) / n - 0.5) * exposure.exposure_s
            t_row = (np.arange(y0, y1) + 0.5 - H / 2) / H * exposure.readout_s
            T = t_row[:, None] + s[None, :]                                      # (h, n)
        else:
            T = np.zeros((y1 - y0, 1))
        centres = _chain_points(self.design, th0 + rate * T[..., None])[name].astype(np.float32)   # (h, n, 2)
        P = self._plane_map[y0:y1, x0:x1]
        dx = P[:, None, :, 0] - centres[:, :, None, 0]                            # (h, n, w)
        dy = P[:, None, :, 1] - centres[:, :, None, 1]
        dist = np.sqrt(dx * dx + dy * dy)
        gy, gx = np.gradient(dist, axis=(0, 2))
        scale = np.sqrt(gx * gx + gy * gy)
        np.maximum(scale, 1e-6, out=scale)
        r_mm = c.marker_diameter_mm / 2
        cover = _edge_coverage((r_mm - dist) / scale, gx / scale, gy / scale).mean(axis=1)
        hl = exposure.highlight
        if hl is None or hl.marker != name:
            return (x0, y0, x1, y1), cover
        ox, oy = (np.float32(v) for v in hl.offset_mm)
        d2 = (dx - ox) ** 2 + (dy - oy) ** 2
        spot = np.clip(hl.peak * np.exp(-2.0 * d2 / np.float32(hl.radius_mm) ** 2), 0, 1).mean(axis=1)
        extra["highlight"] = {"marker": name, "offset_mm": [float(ox), float(oy)], "radius_mm": hl.radius_mm}
        return (x0, y0, x1, y1), cover, spot

    def _led_rows(self, exposure: Exposure):
        """The sync LED's coverage and the times its rows are exposed: (hit, row x sample times, centre time,
        centre px), or None when it is out of view. Times are from the frame's reference instant (s)."""
        led = exposure.led
        key = (tuple(led.position_mm), led.diameter_mm)   # the LED does not move: its coverage once
        if key not in self._led_hits:
            self._led_hits[key] = self._disc_coverage(np.asarray(led.position_mm, float), led.diameter_mm / 2)
        hit = self._led_hits[key]
        if hit is None:
            return None
        (x0, y0, x1, y1), _ = hit
        H = float(self.height)
        n = 16 if exposure.exposure_s > 0 else 1
        s = ((np.arange(n) + 0.5) / n - 0.5) * exposure.exposure_s
        t_row = (np.arange(y0, y1) + 0.5 - H / 2) / H * exposure.readout_s
        centre_px = self._project(np.asarray(led.position_mm, float)[None])[0]
        t_centre = (centre_px[1] + 0.5 - H / 2) / H * exposure.readout_s
        return hit, t_row[:, None] + s[None, :], float(t_centre), centre_px

    def led_times(self, exposure: Exposure) -> np.ndarray:
        """Every time (s from the reference instant) at which drawing this frame's LED asks ``exposure.led_on``."""
        rows = self._led_rows(exposure) if exposure.led is not None else None
        return np.empty(0) if rows is None else np.append(rows[1].ravel(), rows[2])

    def _draw_led(self, img: np.ndarray, exposure: Exposure) -> dict:
        """The sync LED, row by row: each row's brightness is the share of its exposure window the LED was on."""
        led = exposure.led
        rows = self._led_rows(exposure)
        if rows is None:
            return {"led_on": None, "led_fraction": None}
        ((x0, y0, x1, y1), cover), t_grid, t_centre, centre_px = rows
        on = np.asarray(exposure.led_on(t_grid.ravel()), bool).reshape(t_grid.shape)
        frac = on.mean(axis=1).astype(np.float32)
        off_c, on_c = np.asarray(led.off_bgr, np.float32), np.asarray(led.on_bgr, np.float32)
        colour = (off_c + (on_c - off_c) * frac[:, None])[:, None, :] * self._illum[y0:y1, x0:x1, None]
        roi = img[y0:y1, x0:x1]
        cov = cover[..., None]
        roi[:] = np.clip(roi * (1.0 - cov) + colour * cov + 0.5, 0, 255).astype(roi.dtype)
        weights = cover.sum(axis=1)
        return {"led_on": bool(np.asarray(exposure.led_on(np.array([t_centre])), bool)[0]),
                "led_fraction": float((frac * weights).sum() / max(weights.sum(), 1e-9)),
                "led_px": [float(centre_px[0]), float(centre_px[1])], "led_time_offset_s": float(t_centre)}

    def render_theta1(self, theta1: float) -> Frame:
        """A frame at the model's pose for joint-1 angle ``theta1`` (rad)."""
        from rig.model._kinematics import forward
        pose = forward(self.design, np.array([theta1]))
        return self.render(float(pose.theta1[0]), float(pose.theta2[0]), float(pose.theta3[0]))

    def _disc_coverage(self, centre_mm, radius_mm: float, outline_px=None):
        """((x0, y0, x1, y1), coverage) of a plane disc: exact box-filter area of each pixel inside its edge.

        ``outline_px``: the projection of an 8-point outline at 1.05 radius, if the caller has it (sets the ROI).
        """
        outline = self._project(_circle(centre_mm, radius_mm * 1.05, 8)) if outline_px is None else outline_px
        x0, y0 = np.floor(outline.min(axis=0)).astype(int) - 2
        x1, y1 = np.ceil(outline.max(axis=0)).astype(int) + 3
        x0, y0 = max(x0, 0), max(y0, 0)
        x1, y1 = min(x1, self.width), min(y1, self.height)
        if x1 - x0 < 3 or y1 - y0 < 3:
            return None
        P = self._plane_map[y0:y1, x0:x1]
        dx = P[..., 0] - np.float32(centre_mm[0])
        dy = P[..., 1] - np.float32(centre_mm[1])
        dist = np.sqrt(dx * dx + dy * dy)
        gy, gx = np.gradient(dist)
        scale = np.sqrt(gx * gx + gy * gy)           # mm per pixel along the radius
        np.maximum(scale, 1e-6, out=scale)
        return (x0, y0, x1, y1), _edge_coverage((radius_mm - dist) / scale, gx / scale, gy / scale)

    def _draw_disc(self, img: np.ndarray, centre_mm, radius_mm: float, centre_px, bgr) -> None:
        """Blend a plane disc of colour ``bgr`` (scaled by the illumination) into ``img``."""
        hit = self._disc_coverage(centre_mm, radius_mm)
        if hit is None:
            return
        (x0, y0, x1, y1), cover = hit
        cover = cover[..., None]
        colour = np.asarray(bgr, np.float32) * self._illum[y0:y1, x0:x1, None]
        roi = img[y0:y1, x0:x1]
        roi[:] = np.clip(roi * (1.0 - cover) + colour * cover + 0.5, 0, 255).astype(roi.dtype)
