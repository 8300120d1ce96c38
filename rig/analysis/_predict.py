"""Kinematic predictors of each joint from the joints before it: what backlash and the as-built fit compare against.

DATASET.md's plant chains three play operators: θ1 follows the slider-crank θ1(stroke), θ2 follows the kinematic
θ2(θ1), θ3 follows the kinematic θ3(θ1, θ2) computed with the *actual* θ1 and θ2. So the predictor of θ3 takes the
measured θ2, not the model's θ2(θ1): that keeps joint 2's play out of joint 3's estimate.
"""

from __future__ import annotations

import numpy as np

from rig.model._design import Design
from rig.model._kinematics import HALF_PI, e, solve_kappa


def theta1_from_stroke(geometry, stroke_mm):
    """θ1 (rad) from actuator position(s) through a SliderCrank; NaN where it cannot reach (never raises)."""
    u = np.asarray(stroke_mm, float)
    out = np.full(u.shape, np.nan)
    ok = np.isfinite(u)
    if not ok.any():
        return out
    try:
        out[ok] = geometry.theta1_from_stroke(u[ok])
    except Exception:  # noqa: BLE001 - UnreachablePoseError for a whole batch: fall back to one by one
        for i in np.flatnonzero(ok):
            try:
                out[i] = geometry.theta1_from_stroke(u[i])
            except Exception:  # noqa: BLE001
                pass
    return out


def theta2_from_theta1(design: Design, theta1_rad):
    """Kinematic θ2 (rad) of loop 1 at θ1 (rad); NaN where the loop cannot close."""
    th2, _, _, _ = solve_kappa(design, np.asarray(theta1_rad, float))
    return th2


def theta3_from_theta12(design: Design, theta1_rad, theta2_rad):
    """Kinematic θ3 (rad) of loop 2 with link 2 at the given θ2 (not necessarily the loop-1 solution)."""
    th1 = np.asarray(theta1_rad, float)
    th2 = np.asarray(theta2_rad, float)
    p3, p4 = np.radians([design.phi3, design.phi4])
    j2 = design.l1 * e(th1)
    j3 = j2 + design.l2 * e(th2)
    c2a = j2 + design.d3 * e(th1 - p3 + HALF_PI)
    w = j3 - c2a
    nw = np.hypot(w[..., 0], w[..., 1])
    k2 = (design.c2**2 - nw**2 - design.d4**2) / (2 * design.d4 * nw)
    with np.errstate(invalid="ignore"):
        # Same branch as rig.model._kinematics.solve_kappa (the physical assembly mode).
        return np.arctan2(w[..., 1], w[..., 0]) - np.arccos(k2) + p4 + HALF_PI
