"""`rig bench run`: the experiment runner's throughput on this machine (figures and ratios, not a test).

1. Real time: the simulated rig at 60 fps, 1280x720, with detection, recording (lossless PNG) and Rerun logging,
   for ``seconds``: achieved fps, dropped frames, per-frame processing time (detect + compare + record + log) vs the
   16.7 ms budget. Baseline in the same run: marker detection alone on the same kind of frames (the irreducible
   per-frame work of the loop; rendering is the simulated camera's, in its own thread), so
   ``processing_vs_detect`` says what comparison, recording and logging cost on top.
2. ``rig run --sim --fast``: wall time of a ``fast_seconds`` profile (VirtualClock), and its speed-up.
3. Dataset size per frame; θ2/θ3 max % error of the default sim run (the fast one, default configuration).
"""

from __future__ import annotations

import math
import shutil
import tempfile
import time
from pathlib import Path

import numpy as np


def _bare_ms(frames: int = 60) -> tuple[float, float]:
    """(render ms, detect ms) per 720p frame, nothing else (the baseline)."""
    from rig.model import load_design
    from rig.sim._render import Renderer, RenderConditions, default_sim_calibration
    from rig.vision._detector import MarkerDetector
    cal, design = default_sim_calibration(), load_design()
    r = Renderer(cal, design, RenderConditions(noise_sigma=1.5), seed=0)
    det = MarkerDetector(cal, design)
    th = np.radians(np.linspace(0, 37, frames))
    det.detect(r.render_theta1(0.0).image)
    t = time.perf_counter()
    images = [r.render_theta1(float(a)).image for a in th]
    render_ms = (time.perf_counter() - t) / frames * 1000
    t = time.perf_counter()
    for img in images:
        det.detect(img)
    return render_ms, (time.perf_counter() - t) / frames * 1000


def run_benchmark(seconds: float = 5.0, fast_seconds: float = 10.0) -> dict:
    from rig.run import load_config, run_experiment
    tmp = Path(tempfile.mkdtemp(prefix="rig-bench-run-"))
    try:
        cfg = load_config()
        render_ms, detect_ms = _bare_ms()
        t = time.perf_counter()
        rt = run_experiment(cfg, sim=True, fast=False, out_dir=tmp / "realtime", duration_s=seconds)
        rt_wall = time.perf_counter() - t
        size = sum(p.stat().st_size for p in (tmp / "realtime").rglob("*") if p.is_file())
        shutil.rmtree(tmp / "realtime")
        t = time.perf_counter()
        fast = run_experiment(cfg, sim=True, fast=True, out_dir=tmp / "fast", duration_s=fast_seconds)
        fast_wall = time.perf_counter() - t
        s = rt.summary
        fps_target = float(cfg["sim"]["fps"])
        expected = math.ceil(seconds * fps_target - 1e-9)   # frames at t in [0, seconds)
        return {
            "width": 1280, "height": 720, "fps_target": fps_target,
            "realtime_seconds": seconds, "realtime_frames": rt.frames, "realtime_expected_frames": expected,
            "achieved_fps": rt.frames / seconds, "dropped_frames": rt.dropped_frames,
            "processing_ms_median": s.get("processing_ms_median"), "processing_ms_p95": s.get("processing_ms_p95"),
            "budget_ms": 1000.0 / fps_target,
            "headroom_p95": (1000.0 / fps_target) / s["processing_ms_p95"] if s.get("processing_ms_p95") else None,
            "baseline_detect_ms": detect_ms, "sim_render_ms": render_ms,
            "processing_vs_detect": s["processing_ms_median"] / detect_ms if s.get("processing_ms_median") else None,
            "realtime_wall_s": rt_wall,
            "fast_simulated_s": fast_seconds, "fast_wall_s": fast_wall, "fast_speedup": fast_seconds / fast_wall,
            "fast_frames": fast.frames,
            "dataset_bytes_per_frame": size / max(rt.frames, 1),
            "theta2_max_error_percent": fast.summary.get("theta2_max_error_percent"),
            "theta3_max_error_percent": fast.summary.get("theta3_max_error_percent"),
            "theta2_max_error_percent_extend": fast.summary.get("theta2_max_error_percent_extend"),
            "theta3_max_error_percent_extend": fast.summary.get("theta3_max_error_percent_extend"),
            "status": [rt.status, fast.status],
        }
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    import json
    print(json.dumps(run_benchmark(), indent=2))
