"""Example: the paper's Tables 2 and 4 measured on the simulated rig, original vs optimized linkage.

    python analysis/compare_original_optimized.py [--out DIR] [--duration S]

Records one `rig run --sim --fast` dataset per design (default configuration otherwise), then runs the same
comparison as `rig analyze ORIGINAL --compare OPTIMIZED` and prints measured and model object sizes and grasp
times with the improvement. Equivalent shell:

    rig run --sim --fast --config original.toml --out DIR/original   # design = "paper-original"
    rig run --sim --fast --out DIR/optimized
    rig analyze DIR/original --compare DIR/optimized --report DIR/report
"""

from __future__ import annotations

import argparse
import copy
from pathlib import Path

from rig.analysis import analyze_dataset
from rig.analysis._compare_runs import compare_analyses
from rig.run import DEFAULTS, config_from_dict, run_experiment


def record(design: str, out: Path, duration_s: float) -> Path:
    if not (out / "manifest.json").exists():
        data = copy.deepcopy(DEFAULTS)
        data["design"] = design
        run_experiment(config_from_dict(data, design), sim=True, fast=True, out_dir=out, duration_s=duration_s)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=Path("datasets/compare"))
    ap.add_argument("--duration", type=float, default=10.0)
    args = ap.parse_args()
    first = analyze_dataset(record("paper-original", args.out / "original", args.duration), identify_design=False)
    second = analyze_dataset(record("paper-optimized", args.out / "optimized", args.duration), identify_design=False)
    c = compare_analyses(first, second)
    fmt = lambda v, d=1: "   –  " if v is None else f"{v:6.{d}f}"  # noqa: E731
    print("object size (mm): theta1 | original measured / model | optimized measured / model | improvement %")
    for r in c["object_size"]:
        print(f"  {r['theta1_deg']:5.1f} | {fmt(r['first_measured_mm'])} / {fmt(r['first_model_mm'])} | "
              f"{fmt(r['second_measured_mm'])} / {fmt(r['second_model_mm'])} | {fmt(r['improvement_measured_percent'])}")
    print("grasp time (s at 0.32 rad/s): theta3 | original measured / model | optimized measured / model | improvement %")
    for r in c["grasp_time"]:
        print(f"  {r['theta3_deg']:5.1f} | {fmt(r['first_measured_s'], 2)} / {fmt(r['first_model_s'], 2)} | "
              f"{fmt(r['second_measured_s'], 2)} / {fmt(r['second_model_s'], 2)} | "
              f"{fmt(r['improvement_measured_percent'])}")


if __name__ == "__main__":
    main()
