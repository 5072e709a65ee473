"""A run's start, in one recipe: the reference on the plant grid, the droop-equilibrium start of
SPEC §11 and the plant's setup (patient, sensor noise, seed, start state).

:func:`~sulpes.studies.scenarios.run_scenario` (and through it ``sulpes run``, ``reproduce``,
the fault campaign and the soak), the sweep's batched points and the hardware sim backend
(:class:`~sulpes.hw.sim.SimDrive`) all start a run from here, so that they start the same run
the same way.  The patient's inputs on RK4's half-step grid are
:func:`sulpes.sim.loop_setup.patient_grid` (the reference's part of it,
:func:`~sulpes.sim.loop_setup.half_steps`, is also the sim backend's).

A run definition is anything with the fields this recipe reads (:class:`StartDefinition`): a
:class:`~sulpes.studies.scenarios.Scenario` is one; this floor does not import it.
"""

from __future__ import annotations

import dataclasses
from typing import Any, Protocol

import numpy as np

from sulpes.controllers import AdmittanceParams
from sulpes.errors import ConfigError
from sulpes.model.patient import Patient
from sulpes.model.plant import PlantState, SensorNoise, droop_equilibrium
from sulpes.model.robot import Robot
from sulpes.tasks import JointTrajectory, solve_joint_trajectory
from sulpes.tasks.ik import cycle_steps

__all__ = ["PlantSetup", "StartDefinition", "droop_start", "plant_grid", "plant_setup",
           "run_reference"]


class StartDefinition(Protocol):
    """What the recipe reads of a run definition (a
    :class:`~sulpes.studies.scenarios.Scenario` has it all)."""

    @property
    def task(self) -> Any:
        """The hand's task (anything with ``position(t)``)."""

    @property
    def dt(self) -> float:
        """The plant step h [s]."""

    @property
    def duration(self) -> float:
        """The run's length [s]."""

    @property
    def patient(self) -> Patient:
        """The patient (5)."""

    @property
    def noise(self) -> SensorNoise | None:
        """The sensor noise (None: exact sensors)."""

    @property
    def seed(self) -> int:
        """The sensor noise's seed."""

    @property
    def initial_offset(self) -> float | tuple[float, ...]:
        """ε_0 of the droop-equilibrium start [rad]."""

    @property
    def admittance(self) -> AdmittanceParams:
        """The outer loop; its K_a sets the droop."""


@dataclasses.dataclass(frozen=True)
class PlantSetup:
    """What a plant needs of a run besides the robot and the reference: the patient on the
    links, the sensor noise and its seed, and the true start state."""

    patient: Patient
    noise: SensorNoise | None
    seed: int
    initial_state: PlantState


def plant_grid(duration: float, plant_dt: float, t0: float = 0.0) -> np.ndarray:
    """The plant grid t_0, t_0 + h, …, t_0 + T [s] (step numbers times h, so a grid from t_0
    holds the same numbers as one from 0 at those instants; t_0 is rounded to a plant step)."""
    first = round(t0 / plant_dt)
    steps = round(duration / plant_dt)
    return plant_dt * np.arange(first, first + steps + 1)


def run_reference(robot: Robot, definition: StartDefinition, *, duration: float | None = None,
                  t0: float = 0.0, plant_dt: float | None = None,
                  repeat: bool = False) -> JointTrajectory:
    """The joint reference of a run: the task's IK on the plant grid (:func:`plant_grid`) from
    ``t0`` over ``duration``, of step ``plant_dt`` (defaults: the definition's duration and
    step).

    With ``repeat``, a task that repeats (:attr:`~sulpes.tasks.Task.repeats`) with a cycle of
    whole plant steps gives from ``t0`` the reference it gives from ``t0`` modulo its cycle,
    on this run's times: the IK of the same content, which its cache serves (a soak's chunks
    solve one reference between them instead of one each).  The IK solves each reference's
    first point afresh, from the same starts, so the two are the same IK at the same task
    points; they differ by the rounding of the task's phase at a large ``t0`` (1e-13 rad after
    an hour)."""
    length = definition.duration if duration is None else duration
    step = definition.dt if plant_dt is None else plant_dt
    times = plant_grid(length, step, t0)
    task = definition.task
    steps = cycle_steps(task, step) if repeat else 0
    if steps:
        start = round(t0 / step) % steps
        if start != round(t0 / step):
            same = solve_joint_trajectory(robot, task, plant_grid(length, step, start * step))
            return JointTrajectory(t=times, theta=same.theta, dtheta=same.dtheta,
                                   ddtheta=same.ddtheta)
    return solve_joint_trajectory(robot, task, times)


def droop_start(robot: Robot, definition: StartDefinition, trajectory: JointTrajectory, *,
                relief: float | np.ndarray = 0.0) -> PlantState:
    """SPEC §11's droop-equilibrium start (:func:`~sulpes.model.plant.droop_equilibrium`) at
    the reference's first sample, with the outer loop's K_a and the definition's offset ε_0.

    Args:
        robot: The plant's robot.
        definition: Gives K_a (``admittance.impedance_stiffness``) and ε_0
            (``initial_offset``).
        trajectory: The run's joint reference.
        relief: τ_a, the torque an acting patient adds at the start
            (:meth:`~sulpes.model.patient.PatientStage.initial_torque`; 0 for the paper's).
    """
    return droop_equilibrium(robot, trajectory.reference(0),
                             impedance_stiffness=definition.admittance.impedance_stiffness,
                             offset=np.asarray(definition.initial_offset, dtype=float),
                             relief=relief)


def plant_setup(robot: Robot, definition: StartDefinition, trajectory: JointTrajectory, *,
                relief: float | np.ndarray = 0.0,
                initial_state: PlantState | None = None) -> PlantSetup:
    """The plant of a run of ``definition``: its patient, noise and seed, started at
    ``initial_state`` or else at the droop equilibrium (:func:`droop_start`).

    Raises:
        ConfigError: ``initial_state`` is not a :class:`~sulpes.model.plant.PlantState`.
    """
    if initial_state is not None and not isinstance(initial_state, PlantState):
        raise ConfigError("initial_state", type(initial_state).__name__,
                          "must be a PlantState", "Build one with sulpes.PlantState(...).")
    start = initial_state if initial_state is not None else droop_start(
        robot, definition, trajectory, relief=relief)
    return PlantSetup(definition.patient, definition.noise, int(definition.seed), start)
