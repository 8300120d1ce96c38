"""The paper's tables as shipped CSV files (rig/paper/reference/), read with pandas."""

from __future__ import annotations

from importlib import resources

import pandas as pd

TABLES = ("design_variables", "scalar_results", "table1_cost_functions", "table2_object_size",
          "table3_sensitivity", "table4_grasp_time")


def reference_table(name: str) -> pd.DataFrame:
    """One of the paper's tables by name (see TABLES)."""
    if name not in TABLES:
        raise KeyError(f"unknown paper table {name!r}; expected one of {', '.join(TABLES)}")
    with resources.files("rig.paper").joinpath("reference", f"{name}.csv").open() as fh:
        return pd.read_csv(fh, comment="#")
