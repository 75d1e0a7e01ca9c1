"""ROS-free beam model of the flexible manipulator (the one home of its physics).

Clamped–tip-mass modes, assumed-mode dynamics of the arm, static equilibrium,
a fixed-step integrator and a batched one. See docs/model.md.
"""

from .arm import DEFAULT_DT, DEFAULT_N_MODES, ArmModel, ArmOutputs, BatchArmModel, arm_matrices
from .modes import Modes, clamped_tip_mass_modes
from .params import RIG_PARAMS_PATH, ArmParams, ParameterError, load_params, perturbed

__all__ = [
    "ArmModel",
    "ArmOutputs",
    "ArmParams",
    "BatchArmModel",
    "DEFAULT_DT",
    "DEFAULT_N_MODES",
    "Modes",
    "ParameterError",
    "RIG_PARAMS_PATH",
    "arm_matrices",
    "clamped_tip_mass_modes",
    "load_params",
    "perturbed",
]
