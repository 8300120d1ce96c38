"""Reproduce the paper's Tables 1-4 and the 32 N tip force with the analytic model, and write the comparison plots.

    python analysis/reproduce_paper.py [--out out/reproduce]

Prints the tables (paper beside rig, with differences), writes `reproduce.json` and the PNG figures (θ2, θ3 over
θ1 for both designs; the end poses drawn like the paper's Figs. 3-5) into --out. The same as `rig model reproduce`.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from rig.model import load_design
from rig.paper import reproduce
from rig.paper._figures import write_figures


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("out/reproduce"))
    args = parser.parse_args()
    result = reproduce()
    result["figures"] = [str(p) for p in write_figures(load_design("paper-optimized"), load_design("paper-original"),
                                                         args.out)]
    (args.out / "reproduce.json").write_text(json.dumps(result, indent=2) + "\n")
    for row in result["table2"]:
        print(f"Table 2  theta1 {row['theta1_deg']:5.1f} deg: optimized {row['paper_optimized_mm']:6.1f} (paper) "
              f"{row['ours_optimized_mm']:7.2f} (rig) mm; original {row['paper_original_mm']:6.1f} "
              f"{row['ours_original_mm']:7.2f} mm; improvement {row['ours_improvement_percent']:.2f} %")
    for row in result["table4"]:
        print(f"Table 4  theta3 {row['theta3_deg']:5.1f} deg: {row['paper_optimized_s']:.1f} s (paper) "
              f"{row['ours_optimized_s']:.3f} s (rig); improvement {row['ours_improvement_percent']:.1f} %")
    tf = result["tip_force"]
    print(f"Tip force: 32 N at theta1 = 37 deg needs {tf['torque_for_32n_nm']:.2f} N m at joint 1")
    print(f"wrote {args.out / 'reproduce.json'} and {len(result['figures'])} figures")


if __name__ == "__main__":
    main()
