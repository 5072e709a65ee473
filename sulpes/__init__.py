"""sulpes: model-driven control of SEA exoskeletons, from URDF to closed-loop simulation.

The public names are imported lazily, so that ``import sulpes.controllers`` does not pull in
Pinocchio: controllers must work without the model.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

__version__ = "0.1.0"

_EXPORTS = {
    "SeaDrive": "sulpes.model.robot",
    "Robot": "sulpes.model.robot",
    "load_robot": "sulpes.model.robot",
    "SULPES_NAMESPACE": "sulpes.model.robot",
    "PlantState": "sulpes.model.plant",
    "SensorNoise": "sulpes.model.plant",
    "SeaPlant": "sulpes.model.plant",
    "droop_equilibrium": "sulpes.model.plant",
    "max_stable_step": "sulpes.model.plant",
    "Patient": "sulpes.model.patient",
    "ConstantActivity": "sulpes.model.patient",
    "PiecewiseLinearActivity": "sulpes.model.patient",
    "SinusoidalTremor": "sulpes.model.patient",
    "case2_activity": "sulpes.model.patient",
    "case2_tremor": "sulpes.model.patient",
    "CircleTask": "sulpes.tasks",
    "JointTrajectory": "sulpes.tasks",
    "solve_joint_trajectory": "sulpes.tasks",
    "Measurement": "sulpes.signals",
    "Reference": "sulpes.signals",
    "Command": "sulpes.signals",
    "SimulationResult": "sulpes.sim.result",
    "simulate": "sulpes.sim.loop",
    "Resume": "sulpes.sim.resume",
    "PlantSetup": "sulpes.sim.setup",
}

__all__ = [*_EXPORTS, "__version__"]

if TYPE_CHECKING:
    from sulpes.model.patient import (
        ConstantActivity,
        Patient,
        PiecewiseLinearActivity,
        SinusoidalTremor,
        case2_activity,
        case2_tremor,
    )
    from sulpes.model.plant import (
        PlantState,
        SeaPlant,
        SensorNoise,
        droop_equilibrium,
        max_stable_step,
    )
    from sulpes.model.robot import SULPES_NAMESPACE, Robot, SeaDrive, load_robot
    from sulpes.signals import Command, Measurement, Reference
    from sulpes.sim.loop import simulate
    from sulpes.sim.result import SimulationResult
    from sulpes.sim.resume import Resume
    from sulpes.sim.setup import PlantSetup
    from sulpes.tasks import CircleTask, JointTrajectory, solve_joint_trajectory


def __getattr__(name: str) -> Any:
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module 'sulpes' has no attribute {name!r}")
    return getattr(importlib.import_module(module), name)
