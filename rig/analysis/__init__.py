"""Offline analysis of recorded datasets: measured vs model, hysteresis and backlash, as-built identification,
truth errors (sim), re-detection, batch runs, comparison of two datasets and reports."""

from rig.analysis._analyze import Analysis, analyze_dataset, analyze_frames
from rig.analysis._backlash import curve_gap
from rig.analysis._compare import PERCENT_FLOOR_DEG, percent_errors
from rig.analysis._identify import TOLERANCES, Identification, identify
from rig.analysis._predict import theta1_from_stroke, theta2_from_theta1, theta3_from_theta12

__all__ = [
    "Analysis", "Identification", "PERCENT_FLOOR_DEG", "TOLERANCES", "percent_errors", "analyze_dataset", "analyze_frames", "curve_gap",
    "identify", "theta1_from_stroke", "theta2_from_theta1", "theta3_from_theta12",
]
