"""Hysteresis between extension and retraction, and a backlash (play width) estimate per joint.

Both are the vertical gap between the retraction and the extension curve of some y against some x, estimated per
bin of x (median of each side, robust to outliers) and averaged over the bins both directions fill:

* hysteresis_deg (model-free, what Fig. 10's loops show): θ1 against the stroke, θ2 and θ3 against the measured θ1.
* backlash_deg: θj against its kinematic predictor (rig.analysis._predict): θ1 vs the slider-crank θ1(stroke), θ2 vs
  θ2(θ1 measured), θ3 vs θ3(θ1, θ2 measured). A play operator of width b lags its input by b/2 each way, so the gap
  is b; a smooth as-built deviation is a function of the predictor and cancels in each bin.
  Only frames whose input has travelled more than ``2·b`` (and at least ``MIN_TRAVEL_FRACTION`` of the range) since
  the last reversal count: right after a reversal the play is being taken up and the output does not move.

The 95 % interval is 1.96 × the standard deviation of the per-bin gaps / √(bins used).
"""

from __future__ import annotations

import numpy as np
import pandas as pd

BINS = 40
#: Part of the x range cut at each end (reversal transients, few frames).
TRIM_FRACTION = 0.08
MIN_TRAVEL_FRACTION = 0.05
MIN_FRAMES_PER_SIDE = 3


def curve_gap(x, y, direction, mask=None, bins: int = BINS, trim: float = TRIM_FRACTION) -> dict:
    """Gap (retraction − extension) of y against x, from per-bin medians; ``gap`` is None without both directions."""
    x, y, direction = (np.asarray(a, float) for a in (x, y, direction))
    m = np.isfinite(x) & np.isfinite(y) & (direction != 0)
    if mask is not None:
        m &= np.asarray(mask, bool)
    ext, ret = m & (direction > 0), m & (direction < 0)
    empty = {"gap": None, "ci95": None, "bins_used": 0, "frames_extension": int(ext.sum()),
             "frames_retraction": int(ret.sum())}
    if ext.sum() < MIN_FRAMES_PER_SIDE or ret.sum() < MIN_FRAMES_PER_SIDE:
        return empty
    lo = max(np.min(x[ext]), np.min(x[ret]))
    hi = min(np.max(x[ext]), np.max(x[ret]))
    span = hi - lo
    if not span > 0:
        return empty
    # Short runs: fewer, wider bins, so each still holds a few frames of each direction.
    bins = int(max(4, min(bins, min(ext.sum(), ret.sum()) // (3 * MIN_FRAMES_PER_SIDE))))
    edges = np.linspace(lo + trim * span, hi - trim * span, bins + 1)
    centres, gaps = [], []
    for a, b in zip(edges[:-1], edges[1:]):
        inside = (x >= a) & (x < b)
        ye, yr = y[ext & inside], y[ret & inside]
        if ye.size >= MIN_FRAMES_PER_SIDE and yr.size >= MIN_FRAMES_PER_SIDE:
            centres.append(0.5 * (a + b))
            gaps.append(np.median(yr) - np.median(ye))
    if not gaps:
        return empty
    gaps = np.asarray(gaps)
    ci = 1.96 * np.std(gaps, ddof=1) / np.sqrt(gaps.size) if gaps.size > 1 else None
    return {"gap": float(np.mean(gaps)), "ci95": None if ci is None else float(ci), "bins_used": int(gaps.size),
            "frames_extension": int(ext.sum()), "frames_retraction": int(ret.sum()),
            "bin_centres": np.asarray(centres), "bin_gaps": gaps}


def hysteresis(df: pd.DataFrame) -> dict:
    """Model-free gap between retraction and extension curves: θ1 vs stroke, θ2 and θ3 vs measured θ1 (degrees)."""
    d = df["direction"].to_numpy()
    out = {"theta1": curve_gap(df["stroke_mm"], df["theta1_deg"], d)}
    for j in (2, 3):
        out[f"theta{j}"] = curve_gap(df["theta1_deg"], df[f"theta{j}_deg"], d)
    return out


def engaged_mask(df: pd.DataFrame, joint: int, backlash_deg: float | None) -> np.ndarray:
    """Frames whose joint input has moved far enough since the last reversal for the play to be taken up."""
    pred = df[f"pred{joint}_deg"].to_numpy()
    finite = pred[np.isfinite(pred)]
    span = float(np.ptp(finite)) if finite.size else 0.0
    margin = max(MIN_TRAVEL_FRACTION * span, 2.0 * (backlash_deg or 0.0))
    if backlash_deg is None:
        margin = max(margin, 3 * MIN_TRAVEL_FRACTION * span)   # first pass: play unknown, be generous
    return df[f"travel{joint}_deg"].to_numpy() > margin


def backlash(df: pd.DataFrame, joints=(1, 2, 3)) -> dict:
    """Play width per joint (degrees) against its kinematic predictor, two passes (margin from the first estimate)."""
    d = df["direction"].to_numpy()
    out = {}
    for j in joints:
        x, y = df[f"pred{j}_deg"], df[f"resid{j}_deg"]
        first = curve_gap(x, y, d, engaged_mask(df, j, None))
        est = first["gap"]
        if est is not None:
            second = curve_gap(x, y, d, engaged_mask(df, j, max(est, 0.0)))
            if second["gap"] is not None:
                first = second
        first["engaged"] = engaged_mask(df, j, max(first["gap"] or 0.0, 0.0))
        out[f"theta{j}"] = first
    return out


def public(gap: dict) -> dict:
    """The JSON-safe part of a curve_gap result."""
    return {k: v for k, v in gap.items() if k not in ("bin_centres", "bin_gaps", "engaged")}
