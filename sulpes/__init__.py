"""sulpes: model-driven control of SEA exoskeletons, from URDF to closed-loop simulation.

The public names are imported lazily, so that ``import sulpes.controllers`` does not pull in
Pinocchio: controllers must work without the model.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

__version__ = "0.1.0"

_EXPORTS = {
    "SeaDrive": "sulpes.robot",
    "Robot": "sulpes.robot",
    "load_robot": "sulpes.robot",
    "SULPES_NAMESPACE": "sulpes.robot",
    "PlantState": "sulpes.plant",
    "SensorNoise": "sulpes.plant",
    "SeaPlant": "sulpes.plant",
    "droop_equilibrium": "sulpes.plant",
    "max_stable_step": "sulpes.plant",
    "Patient": "sulpes.patient",
    "ConstantActivity": "sulpes.patient",
    "PiecewiseLinearActivity": "sulpes.patient",
    "SinusoidalTremor": "sulpes.patient",
    "case2_activity": "sulpes.patient",
    "case2_tremor": "sulpes.patient",
    "CircleTask": "sulpes.task",
    "JointTrajectory": "sulpes.task",
    "solve_joint_trajectory": "sulpes.task",
    "Measurement": "sulpes.signals",
    "Reference": "sulpes.signals",
    "Command": "sulpes.signals",
    "SimulationResult": "sulpes.result",
    "simulate": "sulpes.loop",
}

__all__ = [*_EXPORTS, "__version__"]

if TYPE_CHECKING:
    from sulpes.loop import simulate
    from sulpes.patient import (
        ConstantActivity,
        Patient,
        PiecewiseLinearActivity,
        SinusoidalTremor,
        case2_activity,
        case2_tremor,
    )
    from sulpes.plant import PlantState, SeaPlant, SensorNoise, droop_equilibrium, max_stable_step
    from sulpes.result import SimulationResult
    from sulpes.robot import SULPES_NAMESPACE, Robot, SeaDrive, load_robot
    from sulpes.signals import Command, Measurement, Reference
    from sulpes.task import CircleTask, JointTrajectory, solve_joint_trajectory


def __getattr__(name: str) -> Any:
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module 'sulpes' has no attribute {name!r}")
    return getattr(importlib.import_module(module), name)
