"""The future-work trainers as named controllers: ``uppac_kf``, ``uppac_aan``, ``uppac_speed``
and ``uppac_hw`` (docs/future-work.md).

Importing this module (``import sulpes.future`` does) registers them in
:mod:`sulpes.controllers.registry`, so that a run config,
:func:`sulpes.studies.scenarios.make_controller`
and :func:`sulpes.studies.scenarios.run_scenario` build them by name without importing this floor.
Each takes UPPAC's gains of the scenario (:func:`~sulpes.future.setup.make_trainer`).
"""

from __future__ import annotations

from typing import Any

from sulpes.controllers.base import Controller
from sulpes.controllers.registry import ControllerEntry, register_controller
from sulpes.controllers.trainer import SpeedParams, Trainer
from sulpes.errors import ConfigError
from sulpes.future.setup import CueLoad, make_trainer, phase_table
from sulpes.future.study import SPEED_HISTORY
from sulpes.model.patient import Patient
from sulpes.model.robot import Robot
from sulpes.studies.scenarios import Scenario
from sulpes.tasks import JointTrajectory

__all__ = ["FUTURE_CONTROLLERS", "speed_trainer"]

FUTURE_CONTROLLERS = ("uppac_kf", "uppac_aan", "uppac_speed", "uppac_hw")
"""The paper's future work built around UPPAC: noise filters, ability-adaptive assistance,
adaptive training speed, and the 1 kHz hardware-timing variant."""


def speed_trainer(scenario: Scenario, robot: Robot) -> Trainer:
    """``uppac_speed`` as a named run builds it: the nominal period is the task's, the phase
    table covers the run at the fastest period, and the trainer keeps the diagnostics the
    metrics read (:data:`~sulpes.future.study.SPEED_HISTORY`: the loop does not log them with
    a patient cue)."""
    speed = SpeedParams(nominal_period=scenario.task.cycle)
    horizon = scenario.duration * speed.nominal_period / speed.period_min + 3.0
    table = phase_table(robot, scenario.task, horizon,
                        velocity_bound=scenario.uppac.lens.amplitude,
                        spring_stiffness=scenario.admittance.spring_stiffness)
    trainer = make_trainer("uppac_speed", scenario, robot.nq, speed=speed, table=table,
                           history=SPEED_HISTORY)
    assert isinstance(trainer, Trainer)  # a time warp keeps Python stages
    return trainer


def _preset(name: str) -> Any:
    def build(scenario: Scenario, n: int, robot: Robot | None) -> Controller:
        return make_trainer(name, scenario, n, delay=scenario.measurement_delay, robot=robot)

    build.__qualname__ = f"build_{name}"
    return build


def _speed(scenario: Scenario, n: int, robot: Robot | None) -> Controller:
    if robot is None:
        raise ConfigError("controller", "uppac_speed", "needs the robot: its phase table is "
                          "the task's inverse kinematics on it", "Pass robot=... to "
                          "make_controller, or give the name to run_scenario.")
    return speed_trainer(scenario, robot)


def _cue_load(controller: Controller, patient: Patient, trajectory: JointTrajectory,
              plant_dt: float) -> CueLoad:
    if not isinstance(controller, Trainer):
        raise ConfigError("controller", type(controller).__name__, "uppac_speed's patient "
                          "follows a Trainer's cue", "Give run_scenario the name "
                          "'uppac_speed', or the Trainer that make_controller built for it.")
    return CueLoad(controller, patient, trajectory, plant_dt)


for _name in FUTURE_CONTROLLERS:
    register_controller(
        ControllerEntry(_name, _speed, gains="uppac", needs_robot=True, cue_load=_cue_load,
                        keeps_history=True) if _name == "uppac_speed"
        # uppac_hw takes the robot: its link inertia (predictor, B_a cap) and torque limit
        else ControllerEntry(_name, _preset(_name), gains="uppac",
                             needs_robot=_name == "uppac_hw"))
