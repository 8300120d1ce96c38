"""Example: how well does `rig analyze` recover injected backlash and as-built deviations from simulated runs?

    python analysis/sim_backlash_study.py [--out DIR] [--duration S]

For each backlash setting it records a `rig run --sim --fast` dataset (the default configuration with the given
play widths), analyses it with rig.analysis and prints the estimate next to the simulated truth, plus the
identified design variables that the data pin down. A report (HTML, plots, replay.rrd) is written per run.
"""

from __future__ import annotations

import argparse
import copy
from pathlib import Path

from rig.analysis import analyze_dataset
from rig.analysis._report import write_report
from rig.run import DEFAULTS, config_from_dict, run_experiment

SETTINGS = ([0.2, 0.5, 0.8], [0.6, 1.2, 1.6])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=Path("datasets/backlash-study"))
    ap.add_argument("--duration", type=float, default=10.0, help="seconds of each simulated run")
    args = ap.parse_args()
    for widths in SETTINGS:
        data = copy.deepcopy(DEFAULTS)
        data["sim"]["backlash_deg"] = widths
        cfg = config_from_dict(data, "backlash study")
        out = args.out / ("b-" + "-".join(f"{w:g}" for w in widths))
        if not (out / "manifest.json").exists():
            run_experiment(cfg, sim=True, fast=True, out_dir=out, duration_s=args.duration)
        a = analyze_dataset(out)
        write_report(a, out / "report")
        check = a.truth_check()
        print(f"\n{out}: {a.valid_frames} valid frames")
        for key, b in check["backlash"].items():
            est = b["estimate"]
            print(f"  backlash {key}: truth {b['truth']:.3f} deg, estimate "
                  f"{'n/a' if est is None else f'{est:.3f}'} deg, error {100 * (b['relative_error'] or 0):.1f} %")
        for name, v in check["variables"].items():
            if v["identified"] and not name.startswith("b"):
                print(f"  {name:9s} truth {v['truth']:9.4f}  identified {v['value']:9.4f}  "
                      f"95% CI [{v['ci95'][0]:.4f}, {v['ci95'][1]:.4f}]  {'in' if v['within_ci'] else 'OUT'}")


if __name__ == "__main__":
    main()
