"""Benchmark: `rig analyze --redetect` of a 10,000-frame simulated dataset (target: under 60 s on this machine).

Run: `rig bench analyze --json` or `python -m benchmarks.analyze`.

The dataset: a real `rig run --sim --fast` recording (``source_s`` seconds: renderer, sim actuator, plant, writer),
extended to ``frames`` frames by repeating its frames (hard links, so 10,000 distinct files but ~2.7 MB x the
source's frames on disk instead of 27 GB; a periodic extend/retract profile repeats its poses anyway). The files
come from the page cache: the figure is the CPU cost of decoding + detection + analysis, not disk throughput
(lossless 720p frames are 2.7 MB: 10,000 of them need ~450 MB/s from disk to be read in 60 s).

Figures, all in the same run: the full re-detection + analysis with ``jobs`` processes (the target), the same on a
slice with one process (the baseline: per-frame cost and the speedup of the pool), and the analysis of the recorded
table alone (no re-detection).
"""

from __future__ import annotations

import copy
import json
import os
import shutil
import tempfile
import time
from pathlib import Path


def make_source(path: Path, duration_s: float) -> Path:
    from rig.run import DEFAULTS, config_from_dict, run_experiment
    cfg = config_from_dict(copy.deepcopy(DEFAULTS), "benchmark")
    run_experiment(cfg, sim=True, fast=True, out_dir=path, duration_s=duration_s)
    return path


def make_bench_dataset(source: Path, path: Path, frames: int) -> Path:
    """``frames`` frames cycling through the source's frames (hard links), through rig.data's own writer."""
    from rig.data import DatasetWriter, open_dataset
    src = open_dataset(source)
    table = src.frames[src.frames["image"].fillna("") != ""].reset_index(drop=True)
    manifest = {k: v for k, v in src.manifest.items()
                if k not in ("schema", "schema_version", "uid", "start_time", "end_time", "status", "reason")}
    manifest["benchmark"] = {"source": str(source), "note": "frames repeat the source's (hard links)"}
    writer = DatasetWriter(path, manifest)
    period = float(table["t_s"].diff().median())
    tel = src.telemetry
    span = float(table["t_s"].iloc[-1] + period)
    n_src = len(table)
    for i in range(frames):
        row = table.iloc[i % n_src].to_dict()
        rep = i // n_src
        rel = f"frames/{i:06d}.png"
        os.link(source / row["image"], path / rel)
        row.update(frame=i, t_s=float(row["t_s"]) + rep * span, image=rel)
        writer.add_frame(row, None)
    for rep in range(frames // n_src + 1):
        rows = tel.to_dict("records")
        for r in rows:
            r["t_s"] = float(r["t_s"]) + rep * span
        writer.add_telemetry(rows)
    writer.close("complete", "benchmark dataset")
    return path


def run_analyze_benchmark(frames: int = 10000, jobs: int | None = None, workdir: str | Path | None = None,
                          source_s: float = 10.0, baseline_frames: int = 600) -> dict:
    from rig.analysis._batch import Options, analyze_one
    jobs = jobs or os.cpu_count() or 1
    root = Path(workdir) if workdir else Path(tempfile.mkdtemp(prefix="rig-bench-analyze-"))
    root.mkdir(parents=True, exist_ok=True)
    try:
        t0 = time.perf_counter()
        source = root / "source"
        if not (source / "manifest.json").exists():
            make_source(source, source_s)
        bench = root / f"bench-{frames}"
        if bench.exists():
            shutil.rmtree(bench)
        make_bench_dataset(source, bench, frames)
        base = root / f"bench-{baseline_frames}"
        if base.exists():
            shutil.rmtree(base)
        make_bench_dataset(source, base, baseline_frames)
        setup_s = time.perf_counter() - t0

        # warm the page cache once (the figure is CPU, not disk; see the module docstring)
        for p in sorted((source / "frames").glob("*.png")):
            p.read_bytes()
        t = time.perf_counter()
        table_only = analyze_one(bench, Options())
        analysis_only_s = time.perf_counter() - t
        t = time.perf_counter()
        analyze_one(base, Options(redetect=True, jobs=1))
        baseline_s = time.perf_counter() - t
        t = time.perf_counter()
        a = analyze_one(bench, Options(redetect=True, jobs=jobs))
        total_s = time.perf_counter() - t
        s = a.summary()
        per_frame_single_ms = 1e3 * baseline_s / baseline_frames
        return {
            "frames": frames, "jobs": jobs, "width": 1280, "height": 720,
            "total_s": round(total_s, 2), "target_s": 60.0, "meets_target": bool(total_s < 60.0),
            "frames_per_s": round(frames / total_s, 1),
            "baseline_one_process_frames": baseline_frames,
            "baseline_one_process_s": round(baseline_s, 2),
            "baseline_ms_per_frame": round(per_frame_single_ms, 2),
            "speedup_vs_one_process": round((per_frame_single_ms * frames / 1e3) / total_s, 2),
            "analysis_without_redetect_s": round(analysis_only_s, 2),
            "redetect_share": round(1 - analysis_only_s / total_s, 3),
            "valid_frames": s["valid_frames"], "table_valid_frames": table_only.valid_frames,
            "setup_s": round(setup_s, 1), "cpu_count": os.cpu_count(),
            "load_average_1min": round(os.getloadavg()[0], 2),
        }
    finally:
        if workdir is None:
            shutil.rmtree(root, ignore_errors=True)


if __name__ == "__main__":
    print(json.dumps(run_analyze_benchmark()))
