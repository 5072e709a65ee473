"""Controllers: they see measurements and references, and return motor torques.

Nothing in this package imports Pinocchio, the plant or the robot model.
"""

from sulpes.controllers.base import Controller, per_joint
from sulpes.controllers.outer import AdmittanceParams, ImpedanceAdmittance, OuterLoopOutput
from sulpes.controllers.pd import MotorPD, MotorPDParams

__all__ = [
    "AdmittanceParams",
    "Controller",
    "ImpedanceAdmittance",
    "MotorPD",
    "MotorPDParams",
    "OuterLoopOutput",
    "per_joint",
]
