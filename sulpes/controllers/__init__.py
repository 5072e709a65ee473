"""Controllers: they see measurements and references, and return motor torques.

Nothing in this package imports Pinocchio, the plant or the robot model.
"""

from sulpes.controllers.base import (
    Controller,
    KernelController,
    UndeclaredRowError,
    io_layout,
    jsonable,
    per_joint,
)
from sulpes.controllers.blftc import Blftc, BlftcParams
from sulpes.controllers.feedforward import FEEDFORWARD_MODES, AccelerationFeedforward
from sulpes.controllers.funnels import Funnel, FunnelParams, FunnelSample, Lens, LensParams
from sulpes.controllers.layout import Gain, Layout, StaleKernelError, gain
from sulpes.controllers.nnsmc import NnSmc, NnSmcParams
from sulpes.controllers.outer import AdmittanceParams, ImpedanceAdmittance, OuterLoopOutput
from sulpes.controllers.pd import MotorPD, MotorPDParams
from sulpes.controllers.rbf import GaussianRbf
from sulpes.controllers.trainer import (
    TRAINER_PRESETS,
    AngleFilterParams,
    AssistParams,
    CompiledTrainer,
    LimitParams,
    PhaseTable,
    PredictorParams,
    SpeedParams,
    Trainer,
    TrainerParams,
    build_trainer,
)
from sulpes.controllers.ulm import TimeDelayEstimator
from sulpes.controllers.uppac import GUARD_KINDS, Uppac, UppacParams

__all__ = [
    "Controller",
    "KernelController",
    "UndeclaredRowError",
    "StaleKernelError",
    "Layout",
    "Gain",
    "gain",
    "io_layout",
    "jsonable",
    "per_joint",
    "AdmittanceParams",
    "ImpedanceAdmittance",
    "OuterLoopOutput",
    "Funnel",
    "FunnelParams",
    "FunnelSample",
    "Lens",
    "LensParams",
    "GaussianRbf",
    "TimeDelayEstimator",
    "AccelerationFeedforward",
    "FEEDFORWARD_MODES",
    "Uppac",
    "UppacParams",
    "GUARD_KINDS",
    "NnSmc",
    "NnSmcParams",
    "Blftc",
    "BlftcParams",
    "MotorPD",
    "MotorPDParams",
    "Trainer",
    "CompiledTrainer",
    "build_trainer",
    "TrainerParams",
    "AngleFilterParams",
    "AssistParams",
    "SpeedParams",
    "PredictorParams",
    "LimitParams",
    "PhaseTable",
    "TRAINER_PRESETS",
]
