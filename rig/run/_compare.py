"""Measured vs model, per frame and for the run: the paper's figure of merit.

Per frame: θ1_model from the actuator stroke through the (nominal) slider-crank; θ2_model, θ3_model from the
nominal design at the *measured* θ1 (so the comparison isolates the linkage from the actuator side).
For the run: the max % error of θ2 and θ3, % error = 100·|measured − model| / |model|, taken only over frames with
|model| ≥ ``min_model_deg`` (θ2 starts near 1° at the straight pose, where any % is meaningless).
"""

from __future__ import annotations

import math

import numpy as np

from rig.analysis._compare import percent_errors
from rig.errors import UnreachablePoseError
from rig.model import solve_kappa


def model_angles_deg(design, geometry, stroke_mm: float, theta1_measured_deg: float | None):
    """(θ1_model from stroke, θ2_model, θ3_model at measured θ1) in degrees; NaN where undefined, plus flags."""
    flags = []
    th1_model = math.nan
    if stroke_mm is not None and math.isfinite(stroke_mm):
        try:
            th1_model = math.degrees(float(geometry.theta1_from_stroke(stroke_mm)))
        except UnreachablePoseError:
            flags.append("stroke_unreachable")
    th2_model = th3_model = math.nan
    if theta1_measured_deg is not None and math.isfinite(theta1_measured_deg):
        th2, th3, _, _ = solve_kappa(design, math.radians(theta1_measured_deg))
        th2_model, th3_model = math.degrees(float(th2)), math.degrees(float(th3))
        if not (math.isfinite(th2_model) and math.isfinite(th3_model)):
            flags.append("model_unassemblable")
    return th1_model, th2_model, th3_model, flags


def max_percent_error(measured_deg, model_deg, min_model_deg: float = 10.0) -> float | None:
    pe = percent_errors(measured_deg, model_deg, min_model_deg)
    return float(np.nanmax(pe)) if np.isfinite(pe).any() else None


def run_summary(frames, min_model_deg: float = 10.0) -> dict:
    """Figures of merit of a frame table (docs/dataset.md columns)."""
    out = {"frames": int(len(frames))}
    if len(frames) == 0:
        return {**out, "valid_frames": 0, "theta2_max_error_percent": None, "theta3_max_error_percent": None}
    valid = np.isfinite(frames["theta1_deg"].to_numpy(float)) & np.isfinite(frames["theta3_deg"].to_numpy(float))
    out["valid_frames"] = int(valid.sum())
    for j in (2, 3):
        meas, model = frames[f"theta{j}_deg"].to_numpy(float), frames[f"theta{j}_model_deg"].to_numpy(float)
        err = meas - model
        ok = np.isfinite(err)
        out[f"theta{j}_max_error_percent"] = max_percent_error(meas, model, min_model_deg)
        out[f"theta{j}_max_abs_error_deg"] = float(np.max(np.abs(err[ok]))) if ok.any() else None
        out[f"theta{j}_rms_error_deg"] = float(np.sqrt(np.mean(err[ok] ** 2))) if ok.any() else None
        if "phase" in frames:
            for phase in ("extend", "retract"):
                sel = (frames["phase"] == phase).fillna(False).to_numpy(bool)   # a "string" column's <NA>: no phase
                out[f"theta{j}_max_error_percent_{phase}"] = max_percent_error(meas[sel], model[sel], min_model_deg)
    return out
