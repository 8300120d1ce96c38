"""The analytic model of the RML Glove index-finger linkage: pure numpy/scipy, no I/O beyond design files.

Lengths in mm; angles in radians inside (degrees in design files and at the CLI); flexion positive.
"""

from rig.model._actuator import SliderCrank
from rig.model._design import (
    BUILTIN_DESIGNS, DEFAULT_DESIGN, DESIGN_VARIABLES, Design, design_from_dict, load_design, save_design,
)
from rig.model._grasp import cylinder_diameter, cylinder_from_angles, grasp_time, theta1_for_theta3
from rig.model._kinematics import (
    POINT_NAMES, Pose, assembly_range, forward, joint_angles_from_points, palmar_normal, solve_kappa,
    theta3_from_theta12, tip_force, tip_jacobian, transmission_cosines, velocity_ratios,
)
from rig.model._optimize import COSTS, OptimizationResult, optimize_design, target_tip, transmission_angles

__all__ = [
    "BUILTIN_DESIGNS", "COSTS", "DEFAULT_DESIGN", "DESIGN_VARIABLES", "POINT_NAMES", "Design", "OptimizationResult",
    "Pose", "SliderCrank", "assembly_range", "cylinder_diameter", "cylinder_from_angles", "design_from_dict",
    "forward", "grasp_time", "joint_angles_from_points", "load_design", "optimize_design", "palmar_normal",
    "save_design", "solve_kappa", "target_tip", "theta1_for_theta3", "theta3_from_theta12", "tip_force", "tip_jacobian",
    "transmission_angles", "transmission_cosines", "velocity_ratios",
]
