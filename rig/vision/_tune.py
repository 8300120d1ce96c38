"""Propose the marker colour range from one frame in which the markers' positions are known."""

from __future__ import annotations

import cv2
import numpy as np

from rig.errors import VisionError
from rig.vision._config import MarkerConfig


def propose_marker_config(image: np.ndarray, markers_px, radius_px: float, base: MarkerConfig | None = None,
                          hue_margin: int = 8) -> MarkerConfig:
    """A MarkerConfig whose HSV range covers the inner 60 % of each known marker, with margins for lab lighting.

    ``markers_px``: (x, y) marker centres; ``radius_px``: their apparent radius. Hue gets ± ``hue_margin``; the
    saturation and value floors sit well below the darkest marker pixel but above the surroundings' saturation.
    """
    base = base or MarkerConfig()
    pts = np.asarray(list(markers_px), float).reshape(-1, 2)
    if len(pts) == 0:
        raise VisionError("tune: no marker positions given; pass the centres of at least one marker")
    if not radius_px > 1.5:
        raise VisionError(f"tune: marker radius {radius_px!r} px is too small to sample; markers need >= 3 px across")
    h, w = image.shape[:2]
    hsv = cv2.cvtColor(image, cv2.COLOR_BGR2HSV)
    ys, xs = np.mgrid[0:h, 0:w]
    inner = np.zeros((h, w), bool)
    near = np.zeros((h, w), bool)
    for x, y in pts:
        r2 = (xs - x) ** 2 + (ys - y) ** 2
        inner |= r2 <= (0.6 * radius_px) ** 2
        near |= (r2 > (1.6 * radius_px) ** 2) & (r2 <= (3.0 * radius_px) ** 2)
    if not inner.any():
        raise VisionError("tune: the marker positions are outside the image")
    hue, sat, val = (hsv[..., k][inner].astype(float) for k in range(3))
    lo, hi = np.percentile(hue, [1, 99])
    # Saturation floor: halfway between the surroundings (high percentile) and the marker (low percentile).
    around = hsv[..., 1][near].astype(float) if near.any() else np.array([0.0])
    sat_floor = int(np.clip(0.5 * (np.percentile(sat, 2) + np.percentile(around, 98)), 30, 220))
    val_floor = int(np.clip(0.4 * np.percentile(val, 2), 15, 200))
    return base.replace(hue_lo=int(max(0, np.floor(lo) - hue_margin)), hue_hi=int(min(180, np.ceil(hi) + hue_margin)),
                        sat_min=sat_floor, val_min=val_floor,
                        min_diameter_px=float(max(3.0, 1.2 * radius_px)),
                        max_diameter_px=float(max(4 * radius_px, 1.2 * radius_px + 1)))
