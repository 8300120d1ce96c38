"""Benchmark: vectorised closed-form poses (θ2, θ3 for an array of θ1) against per-point numerical root finding.

Run: `rig bench model --json` or `python -m benchmarks.model`. Targets: >= 1e6 poses/s on one core, >= 1000x the
baseline; measured in the same run, best of several repeats. `poses_per_s` is θ2, θ3 (the closed form);
`full_poses_per_s` adds the assembly check and all eight points (`rig.model.forward`).
"""

from __future__ import annotations

import json
import time

import numpy as np


def run_model_benchmark(poses: int = 1_000_000, baseline_poses: int = 300, repeats: int = 5) -> dict:
    from rig.model import forward, load_design, solve_kappa
    from rig.model._numeric import solve_numeric
    design = load_design()
    th = np.radians(np.random.default_rng(0).uniform(0.0, 37.0, poses))
    best = np.inf
    for _ in range(repeats):
        t0 = time.perf_counter()
        th2, th3, _, _ = solve_kappa(design, th)
        best = min(best, time.perf_counter() - t0)
    assert np.all(np.isfinite(th3))
    full = np.inf       # the whole pose: assembly check and all eight joint and pivot points
    for _ in range(repeats):
        t0 = time.perf_counter()
        forward(design, th)
        full = min(full, time.perf_counter() - t0)
    thb = th[:baseline_poses]
    t0 = time.perf_counter()
    for t in thb:
        solve_numeric(design, float(t))
    base = time.perf_counter() - t0
    pps, bpps = poses / best, baseline_poses / base
    return {"poses_per_s": pps, "baseline_poses_per_s": bpps, "speedup": pps / bpps,
            "full_poses_per_s": poses / full, "full_speedup": poses / full / bpps, "poses": poses,
            "baseline_poses": baseline_poses, "baseline": "scipy brentq per point on the raw loop-closure distances"}


if __name__ == "__main__":
    print(json.dumps(run_model_benchmark()))
