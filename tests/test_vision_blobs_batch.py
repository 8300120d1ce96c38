"""refine_blobs (every window of a call refined together, on one mosaic) against the per-window code it replaced:
the same Blob, float for float, on webcam-like and hard frames and on the cases where a mosaic could leak (windows
of other sizes, overlapping windows, two components in a window, a config under which black is marker-coloured).

This file pins the Python path (refine_blobs_py, the spec); the compiled one is pinned to it, to 1e-9, in
test_vision_refine_c.py."""

import cv2
import numpy as np
import pytest

import rig.vision._blobs as blobs_module
import rig.vision._detector as detector_module
from rig.model import forward, load_design
from rig.sim._render import Exposure, Highlight, Renderer, RenderConditions, default_sim_calibration
from rig.sim._webcam import WebcamSpec, deliver
from rig.vision import MarkerConfig, MarkerDetector, find_blobs
from rig.vision._blobs import Blob, _hsv_mask, coarse_windows, refine_blob, refine_blobs
from rig.vision._identify import NAMES

DESIGN = load_design("paper-optimized")
CAL = default_sim_calibration()
CFG = MarkerConfig()
AXIS = CFG.chroma_axis()


@pytest.fixture(autouse=True)
def python_path(monkeypatch):
    """refine_blobs, find_blobs and the detector run the Python path, as without the compiled rig.vision._refine."""
    monkeypatch.setattr(blobs_module, "_refine", None)


# -- the spec: the per-window code as it was before the mosaic, copied so that a drift of the batched code fails --
_K3 = np.ones((3, 3), np.uint8)


def _reference_median(values) -> float:
    a = np.asarray(values).ravel()
    n = len(a)
    if n == 0:
        return float("nan")
    k = n // 2
    if n % 2:
        return float(np.partition(a, k)[k])
    p = np.partition(a, (k - 1, k))
    return float((p[k - 1] + p[k]) / 2)


def _reference_hsv_mask(bgr, cfg):
    hsv = cv2.cvtColor(bgr, cv2.COLOR_BGR2HSV)
    return cv2.inRange(hsv, (cfg.hue_lo, cfg.sat_min, cfg.val_min), (cfg.hue_hi, 255, 255))


def _reference_fill_holes(mask):
    h, w = mask.shape
    pad = np.zeros((h + 2, w + 2), np.uint8)
    pad[1:-1, 1:-1] = mask
    flood = pad.copy()
    cv2.floodFill(flood, np.zeros((h + 4, w + 4), np.uint8), (0, 0), 1, flags=8)
    outside_or_mask = flood[1:-1, 1:-1]
    return (mask | (outside_or_mask == 0)).astype(np.uint8)


def _reference_refine_blob(image, window, cfg, axis, near=None):
    x0, y0, x1, y1 = window
    roi = image[y0:y1, x0:x1]
    if roi.shape[0] < 4 or roi.shape[1] < 4:
        return None
    mask = _reference_hsv_mask(roi, cfg)
    n, labels, stats, cents = cv2.connectedComponentsWithStats(mask, connectivity=8)
    if n < 2:
        return None
    if near is not None:
        d = np.hypot(cents[1:, 0] + x0 - near[0], cents[1:, 1] + y0 - near[1])
        k = int(np.argmin(d)) + 1
    else:
        k = int(np.argmax(stats[1:, cv2.CC_STAT_AREA])) + 1
    bx, by, bw, bh, area = (int(v) for v in stats[k])
    diameter = 0.5 * (bw + bh)
    aspect = max(bw, bh) / max(1, min(bw, bh))
    fill = area / (np.pi / 4 * bw * bh)
    if not (cfg.min_diameter_px <= diameter <= cfg.max_diameter_px) or aspect > cfg.max_aspect or fill < cfg.min_fill:
        return None
    if bx < 3 or by < 3 or bx + bw > roi.shape[1] - 3 or by + bh > roi.shape[0] - 3:
        return None
    comp = (labels == k).astype(np.uint8)
    support = cv2.dilate(comp, _K3)
    outer = cv2.dilate(support, _K3, iterations=2)
    ring = cv2.subtract(outer, support)
    filled = _reference_fill_holes(comp)
    holes = cv2.subtract(filled, comp)
    spot = None
    core = cv2.erode(comp, _K3)
    if cv2.countNonZero(holes):
        spot = cv2.bitwise_or(cv2.bitwise_and(cv2.dilate(holes, _K3, iterations=2), cv2.erode(filled, _K3)), holes)
        core = cv2.subtract(core, spot)
    if not cv2.countNonZero(core):
        core = comp
    c = cv2.transform(roi.astype(np.float32), axis.reshape(1, 3))
    c_bg = _reference_median(c[ring > 0])
    c_fg = cv2.mean(c, core)[0]
    contrast = c_fg - c_bg
    if contrast <= 1e-3:
        return None
    wgt = np.zeros_like(c)
    cv2.subtract(c, c_bg, dst=wgt, mask=support)
    n_hl = 0
    if spot is not None:
        wgt[spot > 0] = np.maximum(wgt[spot > 0], contrast)
        n_hl = int(cv2.countNonZero(spot))
    m = cv2.moments(wgt)
    if m["m00"] <= 0:
        return None
    cx = m["m10"] / m["m00"] + x0
    cy = m["m01"] / m["m00"] + y0
    total = m["m00"] / contrast
    cov = (m["mu20"] / m["m00"] - 1 / 12, m["mu11"] / m["m00"], m["mu02"] / m["m00"] - 1 / 12)
    return Blob(cx, cy, float(diameter), float(aspect), contrast, total, cov, n_hl)


def _reference_find_blobs(image, cfg, axis=None):
    axis = cfg.chroma_axis() if axis is None else axis
    blobs = []
    for win, centre in coarse_windows(image, cfg):
        b = _reference_refine_blob(image, win, cfg, axis, near=centre)
        if b is None:
            x0, y0, x1, y1 = win
            m = 8
            b = _reference_refine_blob(image, (max(0, x0 - m), max(0, y0 - m), min(image.shape[1], x1 + m),
                                               min(image.shape[0], y1 + m)), cfg, axis, near=centre)
        if b is not None and not any(abs(b.x - o.x) < 1 and abs(b.y - o.y) < 1 for o in blobs):
            blobs.append(b)
    return blobs


def _reference_tracked(self, image):      # MarkerDetector._tracked
    cfg, tr = self.config, self._track
    h, w = image.shape[:2]
    found = {}
    for name in NAMES:
        pred = tr.pos[name] + tr.vel[name]
        speed = float(np.hypot(*tr.vel[name]))
        half = tr.diameter[name] / 2 + cfg.track_margin_px + 0.5 * speed
        x0, y0 = int(pred[0] - half), int(pred[1] - half)
        x1, y1 = int(pred[0] + half) + 2, int(pred[1] + half) + 2
        if x0 < 0 or y0 < 0 or x1 > w or y1 > h:
            return None
        b = _reference_refine_blob(image, (x0, y0, x1, y1), cfg, self._axis, near=(pred[0], pred[1]))
        if b is None or np.hypot(b.x - pred[0], b.y - pred[1]) > half:
            return None
        found[name] = b
    pts = self._to_plane(np.array([[found[n].x, found[n].y] for n in NAMES]))
    tol = cfg.identity_tol_mm if self._planar else cfg.uncalibrated_tol * np.asarray(self._lengths)
    links = np.hypot(*(pts[1:] - pts[:-1]).T)
    if np.any(np.abs(links - self._lengths) > tol):
        return None
    return found, pts


def _reference_refine_blobs(image, requests, cfg, axis):
    return [_reference_refine_blob(image, window, cfg, axis, near) for window, near in requests]


def _same(image, requests, cfg=CFG, axis=AXIS):
    """refine_blobs of the requests, asserted equal (dataclass equality: the same floats) to the reference."""
    got = refine_blobs(image, requests, cfg, axis)
    assert got == _reference_refine_blobs(image, requests, cfg, axis)
    return got


# -- frames ----------------------------------------------------------------------------------------------------------
def _webcam_frames(n=8, seed=3):
    """The webcam twin's picture (rolling shutter, motion blur over a whole-period exposure, a glossy highlight on
    every other frame, MJPEG 4:2:0 at quality 65-90), decoded as a reader would."""
    r = Renderer(CAL, DESIGN, RenderConditions(noise_sigma=1.5, distractors=6), seed=seed)
    pose = forward(DESIGN, np.radians(np.linspace(3.0, 34.0, n)))
    out = []
    for i in range(n):
        ang = 2.0 * i
        hl = Highlight(NAMES[i // 2 % 4], (0.9 * np.cos(ang), 0.9 * np.sin(ang))) if i % 2 == 0 else None
        exposure = Exposure(theta_rate=(0.6, 1.0, 1.6), exposure_s=0.0166, readout_s=0.015, highlight=hl)
        f = r.render(pose.theta1[i], pose.theta2[i], pose.theta3[i], exposure=exposure)
        jpeg = deliver(WebcamSpec(jpeg_quality=(65, 80, 90)[i % 3]), f.image)
        out.append((f, cv2.imdecode(np.frombuffer(jpeg, np.uint8), cv2.IMREAD_COLOR)))
    return out


@pytest.fixture(scope="module")
def webcam_frames():
    return _webcam_frames()


@pytest.fixture(scope="module")
def hard_frames():     # as test_vision_replay's: noise, a 4 px blur, distractors
    r = Renderer(CAL, DESIGN, RenderConditions(noise_sigma=3.0, blur_px=4.0, blur_angle_deg=60, distractors=10), seed=7)
    pose = forward(DESIGN, np.radians(np.linspace(0.0, 37.0, 12)))
    return [r.render(pose.theta1[i], pose.theta2[i], pose.theta3[i]) for i in range(12)]


def _window(centre, half):
    x, y = centre
    return int(x - half), int(y - half), int(x + half) + 2, int(y + half) + 2


# -- tests -----------------------------------------------------------------------------------------------------------
def test_tracking_windows_of_different_sizes_on_webcam_frames_give_the_per_window_blobs(webcam_frames):
    rng = np.random.default_rng(0)
    highlighted = 0
    for f, image in webcam_frames:
        halves = rng.permutation([17.0, 19.5, 22.0, 26.5])        # different sizes in one call
        requests = [(_window(f.markers_px[n], h), tuple(np.add(f.markers_px[n], rng.normal(0, 1.5, 2))))
                    for n, h in zip(NAMES, halves)]
        got = _same(image, requests)
        assert all(b is not None for b in got)
        highlighted += any(b.highlight_px > 0 for b in got)
        assert all(b is not None for b in _same(image, [(w, None) for w, _ in requests]))   # near=None: the largest
    assert highlighted >= 3                       # the holes of the highlights were filled (not only plain discs)


def test_overlapping_windows_and_each_way_of_failing_in_one_call(webcam_frames):
    f, image = webcam_frames[1]
    j2, j3, tip = (f.markers_px[n] for n in ("J2", "J3", "TIP"))
    x, y = j2
    requests = [
        (_window(j2, 16), j2),
        (_window((x + 5, y - 4), 18), j2),                       # overlaps the first: the same blob again
        (_window((x + 2, y + 3), 17), None),                     # and a third, without near
        ((20, 20, 70, 60), None),                                # nothing marker-coloured
        ((int(x) - 20, int(y) - 20, int(x), int(y) + 20), j2),   # cuts the marker: touches the window's edge
        ((int(x) - 1, int(y) - 1, int(x) + 2, int(y) + 20), j2),  # 3 px wide
        (_window(tip, 20), tip),
        (_window(j3, 15), j3),
    ]
    got = _same(image, requests)
    assert [b is None for b in got] == [False, False, False, True, True, True, False, False]
    assert got[1].x == pytest.approx(got[0].x, abs=1e-9) and got[2].y == pytest.approx(got[0].y, abs=1e-9)
    assert refine_blob(image, requests[0][0], CFG, AXIS, near=j2) == got[0]     # refine_blob: the one-window call


def _discs(background_bgr, discs, shape=(120, 260), noise=2.0, seed=0):
    """A synthetic picture: anti-aliased blue discs (x, y, r) on a plain background, with sensor noise."""
    image = np.zeros((*shape, 3), np.float32)
    image[:] = background_bgr
    for x, y, r in discs:
        cv2.circle(image, (int(x * 16), int(y * 16)), int(r * 16), (215, 95, 25), -1, cv2.LINE_AA, 4)
    image += np.random.default_rng(seed).normal(0, noise, image.shape)
    return np.clip(image, 0, 255).round().astype(np.uint8)


def test_a_window_holding_two_components_refines_the_one_nearest_near_else_the_largest():
    image = _discs((120, 125, 118), [(40, 40, 8), (72, 46, 11)])
    yy, xx = np.mgrid[:image.shape[0], :image.shape[1]]
    for cx in (150, 186):        # two equal sharp discs, symmetric: their centroids are exactly (cx, 60)
        image[(xx - cx) ** 2 + (yy - 60) ** 2 <= 81] = (215, 95, 25)
    pair, twins = (24, 22, 92, 66), (132, 42, 206, 80)       # a small and a large disc; the two equal discs
    lead = ((4, 80, 60, 118), None)                        # an empty first tile: the others are not at column 0
    got = _same(image, [lead, (pair, (38.0, 41.0)), (pair, (70.0, 50.0)), (pair, None), (twins, None),
                        (twins, (168.0, 60.0)), (twins, (160.0, 55.0)), (twins, (190.0, 70.0))])
    assert got[0] is None
    small, large, largest = got[1:4]
    assert abs(small.x - 40) < 0.5 and abs(large.x - 72) < 0.5 and largest == large
    # Equal discs: near=None, and a near exactly between them, take the first in the labelling order, as a call
    # on the window alone does (the mosaic keeps each window's labels in their order and its centroids exact).
    n, _, _, cents = cv2.connectedComponentsWithStats(_hsv_mask(image[42:80, 132:206], CFG), connectivity=8)
    assert n == 3 and cents[1:].tolist() == [[18.0, 18.0], [54.0, 18.0]]       # near=(168, 60): a tie
    first, tie, left, right = got[4:]
    assert first == tie == left and abs(left.x - 150) < 0.05 and abs(right.x - 186) < 0.05


def test_a_config_under_which_black_is_marker_coloured_gives_the_same_blobs():
    # hue 0..130 with no saturation or value floor: black is marker-coloured; the magenta background is not
    cfg = MarkerConfig(hue_lo=0, sat_min=0, val_min=0)
    assert _hsv_mask(np.zeros((1, 1, 3), np.uint8), cfg)[0, 0] == 255
    image = _discs((190, 40, 200), [(30, 30, 6), (80, 50, 10), (140, 40, 7), (200, 120, 12)], shape=(200, 260))
    requests = [((16, 16, 44, 44), None), ((60, 30, 102, 74), None), ((126, 26, 154, 54), None),
                ((184, 20, 216, 190), None), ((60, 30, 102, 74), (80.0, 50.0)), ((16, 16, 44, 44), (30.0, 30.0))]
    got = _same(image, requests, cfg, AXIS)
    # A gap column as tall as the tallest window (170 px) outweighs the small disc (~113 px), and so would the
    # padding under the shorter windows: they stayed background.
    assert all(b is not None for b in got)


def test_a_disc_cut_between_two_adjacent_windows_stays_cut_in_the_mosaic():
    # The left window holds a whole disc and half of a larger one; next to it in the mosaic, the right window holds
    # the other half. Joined, the halves would outweigh the whole disc: the zero column keeps them apart.
    image = _discs((120, 125, 118), [(40, 50, 10), (80, 50, 11)])
    left, right = (20, 25, 80, 75), (80, 25, 130, 75)
    got = _same(image, [(left, None), (right, None), (right, (80.0, 50.0))])
    assert got[0] is not None and abs(got[0].x - 40) < 0.5 and got[1] is None and got[2] is None


def test_random_batches_of_windows_on_real_frames_give_the_per_window_blobs(webcam_frames, hard_frames):
    rng = np.random.default_rng(42)
    cfgs = [CFG, MarkerConfig(hue_lo=0, sat_min=0, val_min=0), MarkerConfig(min_diameter_px=2.0, min_fill=0.1)]
    images = [im for _, im in webcam_frames] + [f.image for f in hard_frames]
    found = tried = 0
    for it in range(60):
        image, cfg = images[it % len(images)], cfgs[it % len(cfgs)]
        h, w = image.shape[:2]
        requests = []
        for (x0, y0, x1, y1), centre in coarse_windows(image, cfg):
            j = rng.integers(-6, 7, 4)
            near = centre if rng.random() < 0.6 else (None if rng.random() < 0.5 else tuple(rng.normal(centre, 4)))
            requests.append(((max(0, x0 + j[0]), max(0, y0 + j[1]), min(w, x1 + j[2]), min(h, y1 + j[3])), near))
        for _ in range(3):
            bw, bh = rng.integers(2, 70, 2)
            x0, y0 = rng.integers(0, w - bw), rng.integers(0, h - bh)
            requests.append(((int(x0), int(y0), int(x0 + bw), int(y0 + bh)), None))
        requests = [requests[k] for k in rng.permutation(len(requests))[:rng.integers(1, len(requests) + 1)]]
        got = _same(image, requests, cfg, cfg.chroma_axis() if it % 2 else AXIS)
        found += sum(b is not None for b in got)
        tried += len(got)
    assert found >= 40 and tried > 200


def test_find_blobs_gives_the_same_list_as_the_per_window_code(webcam_frames, hard_frames):
    # a disc with a thin spur the decimated search does not see: its first window is too tight, the retry fits
    spur = _discs((120, 125, 118), [(60, 61, 10), (150, 60, 9)], noise=1.0)
    cv2.line(spur, (70, 61), (78, 61), (215, 95, 25), 1)
    assert [b is None for b in refine_blobs(spur, coarse_windows(spur, CFG), CFG, AXIS)] == [True, False]
    images = [im for _, im in webcam_frames] + [f.image for f in hard_frames] + [spur]
    got = [find_blobs(im, CFG) for im in images]
    assert got == [_reference_find_blobs(im, CFG) for im in images]
    assert len(got[-1]) == 2 and sum(len(b) for b in got) > 4 * len(images)     # the distractors are there too


@pytest.mark.parametrize("calibrated", [True, False])
def test_the_detector_on_a_replay_gives_the_same_detections_as_the_per_window_code(hard_frames, monkeypatch,
                                                                                   calibrated):
    images = [im for _, im in _webcam_frames(n=16, seed=5)] + [f.image for f in hard_frames]

    def replay():
        det = MarkerDetector(CAL if calibrated else None, DESIGN, readout_s=0.015)
        out = []
        for k, im in enumerate(images):
            if k == 16:
                det.reset()        # the hard frames are another sequence
            out.append(det.detect(im, t_s=k / 60))
        return out
    got = replay()
    monkeypatch.setattr(detector_module, "find_blobs", _reference_find_blobs)
    monkeypatch.setattr(detector_module.MarkerDetector, "_tracked", _reference_tracked)
    assert got == replay()
    assert sum(d.tracked for d in got) >= len(got) - 4      # the tracked path, mostly
    assert sum(not d.missing for d in got) >= len(got) - 2
