"""Our model's numbers beside the paper's: Tables 1-4 and the 32 N tip force (the `rig model reproduce` report).

The paper prints flexion-negative θ3 in Table 4 and magnitudes elsewhere; everything here is flexion-positive.
"""

from __future__ import annotations

import math

import numpy as np

from rig.model import (
    Design, cylinder_diameter, forward, grasp_time, load_design, target_tip, tip_force, tip_jacobian,
    velocity_ratios,
)
from rig.model._kinematics import palmar_normal
from rig.paper._reference import reference_table


def _r(x, nd=3):
    return None if x is None or not math.isfinite(x) else round(float(x), nd)


def reproduce(optimized: Design | None = None, original: Design | None = None) -> dict:
    """Every reproducible figure of the paper with ours and the difference."""
    opt = optimized or load_design("paper-optimized")
    org = original or load_design("paper-original")
    out: dict = {"designs": {"optimized": opt.name, "original": org.name}}

    # Table 1: end-pose angles. Only the cost-G row names a design (the paper's optimized one); see MODEL.md.
    t1 = reference_table("table1_cost_functions").set_index("row")
    end = forward(opt, math.radians(opt.theta1_end))
    th2, th3 = math.degrees(float(end.theta2)), math.degrees(float(end.theta3))
    tip_err = float(np.linalg.norm(end.points["TIP"] - target_tip(opt)))
    out["table1"] = {
        "theta1_end_deg": opt.theta1_end,
        "target": {"theta2": t1.loc["target", "theta2_deg"], "theta3": t1.loc["target", "theta3_deg"]},
        "cost_G_design": {"paper_theta2": t1.loc["cost_G_tip_distance", "theta2_deg"],
                          "paper_theta3": t1.loc["cost_G_tip_distance", "theta3_deg"],
                          "ours_theta2": _r(th2), "ours_theta3": _r(th3),
                          "diff_theta2": _r(th2 - t1.loc["cost_G_tip_distance", "theta2_deg"]),
                          "diff_theta3": _r(th3 - t1.loc["cost_G_tip_distance", "theta3_deg"]),
                          "cost_F_paper_form_deg": _r(abs(th2 - opt.target_theta2) + abs(th3 - opt.target_theta3)),
                          "cost_G_mm": _r(tip_err)},
        "note": "the cost-F design is not given in the paper; `rig model optimize --cost angles` reaches F = 0 "
                "(the problem is underdetermined)",
    }

    # Table 2: smallest cylinder over θ1, both designs.
    t2 = reference_table("table2_object_size")
    th = np.radians(t2["theta1_deg"].to_numpy())
    d_opt, d_org = cylinder_diameter(opt, th), cylinder_diameter(org, th)
    out["table2"] = [
        {"theta1_deg": float(a), "paper_optimized_mm": float(po), "ours_optimized_mm": _r(o, 2),
         "diff_optimized_mm": _r(o - po, 2), "paper_original_mm": float(pn), "ours_original_mm": _r(n, 2),
         "diff_original_mm": _r(n - pn, 2), "paper_improvement_percent": float(pi),
         "ours_improvement_percent": _r(100 * (1 - o / n), 2)}
        for a, po, pn, pi, o, n in zip(t2["theta1_deg"], t2["diameter_optimized_mm"], t2["diameter_non_optimized_mm"],
                                       t2["improvement_percent"], d_opt, d_org)]

    # Table 3: +10° in θ2 alone or θ3 alone; cases 1-2 original at 33.5/27.9°, 3-4 optimized at 33.5/27.9°.
    t3 = reference_table("table3_sensitivity")
    cases = {1: (org, 33.5), 2: (org, 27.9), 3: (opt, 33.5), 4: (opt, 27.9)}
    rows = []
    for _, row in t3.iterrows():
        design, a = cases[int(row["case"])]
        t = math.radians(a)
        ours = [cylinder_diameter(design, t), cylinder_diameter(design, t, dtheta2_rad=math.radians(10)),
                cylinder_diameter(design, t, dtheta3_rad=math.radians(10))]
        paper = [row["original_mm"], row["theta2_plus10_mm"], row["theta3_plus10_mm"]]
        rows.append({"case": int(row["case"]), "design": design.name, "theta1_deg": a,
                     "paper_mm": [float(p) for p in paper], "ours_mm": [_r(o, 2) for o in ours],
                     "diff_mm": [_r(o - p, 2) for o, p in zip(ours, paper)]})
    out["table3"] = rows

    # Table 4: time to reach θ3 at 0.32 rad/s on joint 1.
    t4 = reference_table("table4_grasp_time")
    rows = []
    for _, row in t4.iterrows():
        target = math.radians(abs(row["theta3_deg"]))
        to, tn = grasp_time(opt, target), grasp_time(org, target)
        rows.append({"theta3_deg": abs(float(row["theta3_deg"])), "paper_optimized_s": float(row["optimized_s"]),
                     "ours_optimized_s": _r(to), "paper_original_s": float(row["existing_s"]),
                     "ours_original_s": _r(tn), "paper_improvement_percent": float(row["improvement_percent"]),
                     "ours_improvement_percent": _r(100 * (1 - to / tn), 1)})
    out["table4"] = rows

    # Tip force: 32 N at θ1 = 37° (Section 4).
    t = math.radians(37.0)
    k2, k3 = velocity_ratios(opt, t)
    lever = float(np.sum(palmar_normal(forward(opt, t).theta3) * tip_jacobian(opt, t)))
    out["tip_force"] = {"theta1_deg": 37.0, "paper_tip_force_n": 32.0, "velocity_ratio_2": _r(float(k2)),
                        "velocity_ratio_3": _r(float(k3)), "lever_mm_per_rad": _r(lever, 2),
                        "torque_for_32n_nm": _r(32.0 * lever * 1e-3), "tip_force_per_nm_n": _r(1e3 / lever, 2),
                        "tip_force_per_nm_at_10deg_n": _r(float(tip_force(opt, math.radians(10.0), 1.0)), 2)}
    return out
