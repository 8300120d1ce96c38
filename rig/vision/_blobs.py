"""Blue blobs: a coarse full-frame search, and the subpixel centroid of one blob inside a small window.

The centroid is the moment of a weight that is *linear in the marker's coverage* of each pixel: the pixel colour
projected on the marker's chroma axis (grey removed), rescaled so that the surroundings read 0 and the marker 1.
An anti-aliased edge pixel half covered by the marker then weighs 0.5, which makes the moments subpixel-exact;
noise enters linearly (zero mean), so it adds scatter, not bias.

A glossy highlight (a near-white spot on the sticker) is not marker-coloured: it leaves a hole in the marker's
mask and a whitened rim around it. Holes enclosed by the marker, and the two pixels around them, are full
coverage by construction, so they get the full marker weight: the centroid is not pulled away from the spot and
the area stays whole (the full-coverage level, the core's mean chroma, is taken without them). The background
level is the ring's median (a ring partly off the link, at the TIP, reads the link). ``cov_px2``: the weight's
second moments (px², the pixel box removed), from which the detector takes the motion-blur length.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from rig.vision._config import MarkerConfig

_K3 = np.ones((3, 3), np.uint8)


@dataclass(frozen=True)
class Blob:
    """One marker-coloured blob: centroid (distorted image px), size, shape and contrast."""

    x: float
    y: float
    diameter_px: float
    aspect: float
    contrast: float
    area_px: float          # covered area (sum of coverage weights): blur and noise leave it unbiased
    cov_px2: tuple[float, float, float] = (0.0, 0.0, 0.0)   # second central moments xx, xy, yy (px²)
    highlight_px: int = 0   # pixels filled as a highlight (hole in the marker, and its rim)

    @property
    def equiv_diameter_px(self) -> float:
        """Diameter of the disc with the blob's covered area (subpixel; unchanged by motion blur)."""
        return float(2.0 * np.sqrt(max(self.area_px, 0.0) / np.pi))


def median(values) -> float:
    """``float(np.median(values))`` of a 1-D array or sequence (the same value, NaN when empty) by one partition:
    np.median's generality costs ~30 µs a call, and the tracked path takes six a frame."""
    a = np.asarray(values).ravel()
    n = len(a)
    if n == 0:
        return float("nan")
    k = n // 2
    if n % 2:
        return float(np.partition(a, k)[k])
    p = np.partition(a, (k - 1, k))
    return float((p[k - 1] + p[k]) / 2)


def _hsv_mask(bgr: np.ndarray, cfg: MarkerConfig) -> np.ndarray:
    hsv = cv2.cvtColor(bgr, cv2.COLOR_BGR2HSV)
    return cv2.inRange(hsv, (cfg.hue_lo, cfg.sat_min, cfg.val_min), (cfg.hue_hi, 255, 255))


def coarse_windows(image: np.ndarray, cfg: MarkerConfig) -> list[tuple[tuple[int, int, int, int], tuple[float, float]]]:
    """Windows (x0, y0, x1, y1) and rough centres around every marker-coloured component of a decimated copy."""
    s = cfg.step
    h, w = image.shape[:2]
    small = cv2.resize(image, (w // s, h // s), interpolation=cv2.INTER_NEAREST) if s > 1 else image
    mask = _hsv_mask(small, cfg)
    n, _, stats, cents = cv2.connectedComponentsWithStats(mask, connectivity=8)
    pad = s + 4
    out = []
    for i in range(1, n):
        x, y, bw, bh, area = (int(v) for v in stats[i])
        size = max(bw, bh) * s
        if size < cfg.min_diameter_px * 0.5 or size > cfg.max_diameter_px * 1.5 + 2 * s:
            continue
        window = (max(0, x * s - pad), max(0, y * s - pad), min(w, (x + bw) * s + pad), min(h, (y + bh) * s + pad))
        out.append((window, (float(cents[i][0] * s), float(cents[i][1] * s))))
    return out


def refine_blob(image: np.ndarray, window: tuple[int, int, int, int], cfg: MarkerConfig, axis: np.ndarray,
                near: tuple[float, float] | None = None) -> Blob | None:
    """The marker blob in ``window`` (the one nearest ``near``, else the largest), or None if none passes."""
    x0, y0, x1, y1 = window
    roi = image[y0:y1, x0:x1]
    if roi.shape[0] < 4 or roi.shape[1] < 4:
        return None
    mask = _hsv_mask(roi, cfg)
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
    # The ring used for the background level must fit in the window; otherwise let the caller widen it.
    if bx < 3 or by < 3 or bx + bw > roi.shape[1] - 3 or by + bh > roi.shape[0] - 3:
        return None
    comp = (labels == k).astype(np.uint8)
    support = cv2.dilate(comp, _K3)                       # every partly covered pixel
    outer = cv2.dilate(support, _K3, iterations=2)
    ring = cv2.subtract(outer, support)
    filled = _fill_holes(comp)
    holes = cv2.subtract(filled, comp)
    spot = None
    core = cv2.erode(comp, _K3)
    if cv2.countNonZero(holes):
        spot = cv2.bitwise_or(cv2.bitwise_and(cv2.dilate(holes, _K3, iterations=2), cv2.erode(filled, _K3)), holes)
        core = cv2.subtract(core, spot)
    if not cv2.countNonZero(core):
        core = comp
    c = cv2.transform(roi.astype(np.float32), axis.reshape(1, 3))      # chroma of every pixel
    c_bg = median(c[ring > 0])   # the median: a ring partly off the link (TIP) reads the link
    c_fg = cv2.mean(c, core)[0]
    contrast = c_fg - c_bg
    if contrast <= 1e-3:
        return None
    wgt = np.zeros_like(c)
    cv2.subtract(c, c_bg, dst=wgt, mask=support)          # (c - c_bg) on the support, 0 elsewhere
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


def _fill_holes(mask: np.ndarray) -> np.ndarray:
    """``mask`` (0/1 uint8) with every hole it encloses filled (flood fill of the outside from a padded border)."""
    h, w = mask.shape
    pad = np.zeros((h + 2, w + 2), np.uint8)
    pad[1:-1, 1:-1] = mask
    flood = pad.copy()
    cv2.floodFill(flood, np.zeros((h + 4, w + 4), np.uint8), (0, 0), 1, flags=8)
    outside_or_mask = flood[1:-1, 1:-1]
    # flood holds 1 on the outside and on the mask; the holes stay 0
    return (mask | (outside_or_mask == 0)).astype(np.uint8)


def find_blobs(image: np.ndarray, cfg: MarkerConfig, axis: np.ndarray | None = None) -> list[Blob]:
    """Every marker-like blob of the frame (full-frame search)."""
    axis = cfg.chroma_axis() if axis is None else axis
    blobs = []
    for win, centre in coarse_windows(image, cfg):
        # near=centre: a window may also hold part of a neighbour; refine the component it was made for.
        b = refine_blob(image, win, cfg, axis, near=centre)
        if b is None:        # the blob touched the window edge: try once with a wider window
            x0, y0, x1, y1 = win
            m = 8
            b = refine_blob(image, (max(0, x0 - m), max(0, y0 - m), min(image.shape[1], x1 + m),
                                    min(image.shape[0], y1 + m)), cfg, axis, near=centre)
        if b is not None and not any(abs(b.x - o.x) < 1 and abs(b.y - o.y) < 1 for o in blobs):
            blobs.append(b)
    return blobs
