"""Two datasets side by side (e.g. the original vs the optimized linkage): the paper's Tables 2 and 4, measured.

* Object size (Table 2): the smallest cylinder tangent to all three links (rig.model.cylinder_from_angles) from the
  *measured* θ1, θ2, θ3 of the extension frames within ±``THETA1_WINDOW_DEG`` of each of the paper's θ1 values
  (median), next to the model's (rig.model.cylinder_diameter of each dataset's nominal design).
* Grasp time (Table 4): the paper's t = θ1/ω with ω = 0.32 rad/s, where θ1 is where the *measured* θ3 first reaches
  the target on each extension (interpolated, median over cycles), next to rig.model.grasp_time.
  The elapsed time in the run (from the start of the extension) is given too: it depends on the actuator speed.
Improvement = 100·(1 − second/first) for both, like the paper (first = existing/original, second = optimized).
"""

from __future__ import annotations

import math

import numpy as np

from rig.analysis._analyze import Analysis
from rig.model import cylinder_diameter, cylinder_from_angles, grasp_time

THETA1_WINDOW_DEG = 0.75
JOINT1_SPEED_RAD_S = 0.32


def _paper_targets():
    from rig.paper import reference_table
    t2 = reference_table("table2_object_size")["theta1_deg"].astype(float).tolist()
    t4 = [abs(float(v)) for v in reference_table("table4_grasp_time")["theta3_deg"]]
    return t2, t4


def measured_object_size(a: Analysis, theta1_deg: float) -> float | None:
    f = a.frames
    m = (f["direction"] > 0) & ((f["theta1_deg"] - theta1_deg).abs() <= THETA1_WINDOW_DEG)
    m &= f[["theta1_deg", "theta2_deg", "theta3_deg"]].notna().all(axis=1)
    if not m.any():
        return None
    d = a.design
    sizes = [cylinder_from_angles(*np.radians([r.theta1_deg, r.theta2_deg, r.theta3_deg]), d.l1, d.l2, d.l3)[0]
             for r in f.loc[m, ["theta1_deg", "theta2_deg", "theta3_deg"]].itertuples()]
    sizes = [s for s in sizes if math.isfinite(s)]
    return float(np.median(sizes)) if sizes else None


def _extensions(f):
    """Index arrays of each extension segment (consecutive frames with direction > 0), in time order."""
    ext = (f["direction"].to_numpy() > 0)
    idx = np.flatnonzero(ext)
    if idx.size == 0:
        return []
    return np.split(idx, np.flatnonzero(np.diff(idx) > 1) + 1)


def measured_grasp(a: Analysis, theta3_deg: float) -> tuple[float | None, float | None]:
    """(θ1 in rad where the measured θ3 first reaches the target, elapsed s from the extension's start), medians."""
    f = a.frames
    th1s, times = [], []
    for seg in _extensions(f):
        s = f.iloc[seg]
        th3, th1, t = s["theta3_deg"].to_numpy(), s["theta1_deg"].to_numpy(), s["t_s"].to_numpy()
        ok = np.isfinite(th3) & np.isfinite(th1)
        if ok.sum() < 2 or th3[ok][0] > theta3_deg:
            continue
        th3, th1, t = th3[ok], th1[ok], t[ok]
        above = np.flatnonzero(th3 >= theta3_deg)
        if above.size == 0 or above[0] == 0:
            continue
        i = above[0]
        w = (theta3_deg - th3[i - 1]) / (th3[i] - th3[i - 1])
        th1s.append(math.radians(th1[i - 1] + w * (th1[i] - th1[i - 1])))
        times.append(t[i - 1] + w * (t[i] - t[i - 1]) - t[0])
    if not th1s:
        return None, None
    return float(np.median(th1s)), float(np.median(times))


def _improvement(first, second):
    if first is None or second is None or not first:
        return None
    return 100.0 * (1.0 - second / first)


def compare_analyses(first: Analysis, second: Analysis) -> dict:
    """Object size and grasp time of two analysed datasets (first = original, second = optimized)."""
    t2, t4 = _paper_targets()
    size_rows = []
    for th1 in t2:
        row = {"theta1_deg": th1}
        for key, a in (("first", first), ("second", second)):
            row[f"{key}_measured_mm"] = measured_object_size(a, th1)
            try:
                row[f"{key}_model_mm"] = float(cylinder_diameter(a.design, math.radians(th1)))
            except Exception:  # noqa: BLE001 - a design that cannot reach this θ1
                row[f"{key}_model_mm"] = None
        row["improvement_measured_percent"] = _improvement(row["first_measured_mm"], row["second_measured_mm"])
        row["improvement_model_percent"] = _improvement(row["first_model_mm"], row["second_model_mm"])
        size_rows.append(row)
    time_rows = []
    for th3 in t4:
        row = {"theta3_deg": th3}
        for key, a in (("first", first), ("second", second)):
            th1, elapsed = measured_grasp(a, th3)
            row[f"{key}_measured_s"] = None if th1 is None else th1 / JOINT1_SPEED_RAD_S
            row[f"{key}_elapsed_s"] = elapsed
            try:
                row[f"{key}_model_s"] = float(grasp_time(a.design, math.radians(th3), JOINT1_SPEED_RAD_S))
            except Exception:  # noqa: BLE001
                row[f"{key}_model_s"] = None
        row["improvement_measured_percent"] = _improvement(row["first_measured_s"], row["second_measured_s"])
        row["improvement_model_percent"] = _improvement(row["first_model_s"], row["second_model_s"])
        time_rows.append(row)
    return {
        "first": {"dataset": first.source, "design": first.design.name},
        "second": {"dataset": second.source, "design": second.design.name},
        "object_size": size_rows,
        "grasp_time": time_rows,
        "definition": f"object size: median over extension frames within +-{THETA1_WINDOW_DEG} deg of theta1 of the "
                      f"cylinder tangent to the three measured links; grasp time: theta1 where the measured theta3 "
                      f"reaches the target / {JOINT1_SPEED_RAD_S} rad/s (paper Table 4); improvement = "
                      "100*(1 - second/first)",
    }
