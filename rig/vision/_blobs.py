"""Blue blobs: a coarse full-frame search, and the subpixel centroid of one blob inside each of a few small windows
(the windows of one call are refined together, on a mosaic of their pixels: the same values, fewer OpenCV calls;
or, when it is built, all in one call of the C extension rig.vision._refine, which follows this code's arithmetic).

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

import bisect
from dataclasses import dataclass

import cv2
import numpy as np

from rig.vision._config import MarkerConfig

try:
    from rig.vision import _refine
except ImportError:     # not built (setup.py: optional): refine_blobs runs its Python path, the same blobs
    _refine = None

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
    return refine_blobs(image, [(window, near)], cfg, axis)[0]


def refine_blobs(image: np.ndarray, requests: list[tuple[tuple[int, int, int, int], tuple[float, float] | None]],
                 cfg: MarkerConfig, axis: np.ndarray) -> list[Blob | None]:
    """:func:`refine_blob` of each ``(window, near)``. Only the windows' pixels are read.

    On a C-contiguous uint8 image, by the compiled rig.vision._refine when it is built (about a fifth of the CPU
    of the Python path, docs/run.md); otherwise by :func:`refine_blobs_py`, its spec: the same None results,
    components, diameters, aspects and highlight counts, the same floats to 1e-9 (bit for bit but the last bits
    of cov_px2; tests/test_vision_refine_c.py).
    """
    if _refine is not None:     # NotImplemented: not a C-contiguous uint8 BGR image, or not a 3-float axis
        blobs = _refine.refine(image, requests, cfg, axis, Blob)
        if blobs is not NotImplemented:
            return blobs
    return refine_blobs_py(image, requests, cfg, axis)


def refine_blobs_py(image: np.ndarray, requests: list[tuple[tuple[int, int, int, int], tuple[float, float] | None]],
                    cfg: MarkerConfig, axis: np.ndarray) -> list[Blob | None]:
    """:func:`refine_blob` of each ``(window, near)``, bit for bit, with the OpenCV work done once on a mosaic.

    The windows' pixels sit side by side in one image, one zero column apart (padded with zeros below the shorter
    ones), so each OpenCV call is made once instead of once a window. That changes no value: a zero column keeps
    8-connected components apart; a chosen component lies >= 3 px inside its tile (the edge check), so its
    support, ring and holes (dilations by 3 px at most) stay in its tile, and the tile's border, like the gaps,
    is background to the erosions and the outside's flood fill. Per tile: the choice of component, the levels,
    the weight and its moments.
    """
    out: list[Blob | None] = [None] * len(requests)
    tiles = []                                   # (request index, window origin, roi, mosaic column)
    width = 0
    for i, ((x0, y0, x1, y1), _) in enumerate(requests):
        roi = image[y0:y1, x0:x1]
        if roi.shape[0] >= 4 and roi.shape[1] >= 4:
            tiles.append((i, x0, y0, roi, width))
            width += roi.shape[1] + 1
    if not tiles:
        return out
    mosaic = np.zeros((max(t[3].shape[0] for t in tiles), width - 1, 3), np.uint8)
    for _, _, _, roi, ox in tiles:
        mosaic[:roi.shape[0], ox:ox + roi.shape[1]] = roi
    mask = _hsv_mask(mosaic, cfg)
    for _, _, _, roi, ox in tiles:              # black may pass the thresholds: gaps and padding are background
        mask[roi.shape[0]:, ox:ox + roi.shape[1]] = 0
        mask[:, ox + roi.shape[1]:ox + roi.shape[1] + 1] = 0
    n, labels, stats, cents = cv2.connectedComponentsWithStats(mask, connectivity=8)
    st = stats.tolist()
    starts = [t[4] for t in tiles]
    labels_of = [[] for _ in tiles]              # each tile's labels, in the order a call on its roi gives them
    for k in range(1, n):
        labels_of[bisect.bisect_right(starts, st[k][cv2.CC_STAT_LEFT]) - 1].append(k)
    chosen = []                                  # (tile, label, diameter, aspect)
    for j, (i, x0, y0, roi, ox) in enumerate(tiles):
        ks, near = labels_of[j], requests[i][1]
        if not ks:
            continue
        if len(ks) == 1:
            k = ks[0]
        elif near is not None:
            area = stats[ks, cv2.CC_STAT_AREA].astype(np.float64)
            # The roi's own centroids: OpenCV divides the integer sum of x by the area; recover that sum exactly.
            cx = (np.rint(cents[ks, 0] * area) - ox * area) / area
            k = ks[int(np.argmin(np.hypot(cx + x0 - near[0], cents[ks, 1] + y0 - near[1])))]
        else:
            k = max(ks, key=lambda k: st[k][cv2.CC_STAT_AREA])       # the first of the largest, as np.argmax
        bx, by, bw, bh, area = st[k]
        bx -= ox
        diameter = 0.5 * (bw + bh)
        aspect = max(bw, bh) / max(1, min(bw, bh))
        fill = area / (np.pi / 4 * bw * bh)
        if not (cfg.min_diameter_px <= diameter <= cfg.max_diameter_px) or aspect > cfg.max_aspect \
                or fill < cfg.min_fill:
            continue
        # The ring used for the background level must fit in the window; otherwise let the caller widen it.
        if bx < 3 or by < 3 or bx + bw > roi.shape[1] - 3 or by + bh > roi.shape[0] - 3:
            continue
        chosen.append((j, k, diameter, aspect))
    if not chosen:
        return out
    lut = np.zeros(n, np.uint8)
    lut[[k for _, k, _, _ in chosen]] = 1
    comp = lut.take(labels)                      # the chosen components (take: a third of lut[labels]'s time)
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
    c = cv2.transform(mosaic.astype(np.float32), axis.reshape(1, 3))      # chroma of every pixel
    for j, k, diameter, aspect in chosen:
        i, x0, y0, roi, ox = tiles[j]
        t = np.s_[:roi.shape[0], ox:ox + roi.shape[1]]
        ct, core_t = c[t], core[t]
        if not cv2.countNonZero(core_t):
            core_t = comp[t]
        c_bg = median(ct[ring[t] > 0])   # the median: a ring partly off the link (TIP) reads the link
        c_fg = cv2.mean(ct, core_t)[0]
        contrast = c_fg - c_bg
        if contrast <= 1e-3:
            continue
        wgt = np.zeros(ct.shape, np.float32)
        cv2.subtract(ct, c_bg, dst=wgt, mask=support[t])          # (c - c_bg) on the support, 0 elsewhere
        n_hl = 0
        if spot is not None:            # zero in a tile without holes: another tile's stays in that tile
            spot_t = spot[t]
            wgt[spot_t > 0] = np.maximum(wgt[spot_t > 0], contrast)
            n_hl = int(cv2.countNonZero(spot_t))
        m = cv2.moments(wgt)
        if m["m00"] <= 0:
            continue
        cx = m["m10"] / m["m00"] + x0
        cy = m["m01"] / m["m00"] + y0
        total = m["m00"] / contrast
        cov = (m["mu20"] / m["m00"] - 1 / 12, m["mu11"] / m["m00"], m["mu02"] / m["m00"] - 1 / 12)
        out[i] = Blob(cx, cy, float(diameter), float(aspect), contrast, total, cov, n_hl)
    return out


def _fill_holes(mask: np.ndarray) -> np.ndarray:
    """``mask`` (0/1 uint8) with every hole it encloses filled (flood fill of the outside from a padded border)."""
    h, w = mask.shape
    flood = np.zeros((h + 2, w + 2), np.uint8)
    flood[1:-1, 1:-1] = mask
    cv2.floodFill(flood, None, (0, 0), 1, flags=8)
    outside_or_mask = flood[1:-1, 1:-1]
    # flood holds 1 on the outside and on the mask; the holes stay 0
    return (mask | (outside_or_mask == 0)).astype(np.uint8)


def find_blobs(image: np.ndarray, cfg: MarkerConfig, axis: np.ndarray | None = None) -> list[Blob]:
    """Every marker-like blob of the frame (full-frame search)."""
    axis = cfg.chroma_axis() if axis is None else axis
    h, w = image.shape[:2]
    # near=centre: a window may also hold part of a neighbour; refine the component it was made for.
    requests = coarse_windows(image, cfg)
    blobs = refine_blobs(image, requests, cfg, axis)
    m = 8            # a blob that touched its window's edge: try once with a wider window
    retry = [k for k, b in enumerate(blobs) if b is None]
    wider = [((max(0, x0 - m), max(0, y0 - m), min(w, x1 + m), min(h, y1 + m)), centre)
             for (x0, y0, x1, y1), centre in (requests[k] for k in retry)]
    for k, b in zip(retry, refine_blobs(image, wider, cfg, axis)):
        blobs[k] = b
    out = []
    for b in blobs:
        if b is not None and not any(abs(b.x - o.x) < 1 and abs(b.y - o.y) < 1 for o in out):
            out.append(b)
    return out
