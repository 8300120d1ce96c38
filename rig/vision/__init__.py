"""Marker vision: calibration file, blue-marker detection and identity, pixels → plane → joint angles."""

from rig.vision._calibration_file import Calibration, PlanePose, calibration_from_dict, load_calibration

__all__ = ["Calibration", "PlanePose", "calibration_from_dict", "load_calibration"]

# calibration helper: exports below
