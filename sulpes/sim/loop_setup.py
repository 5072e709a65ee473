"""The grid and the runs of the simulation loop, prepared and checked (:mod:`sulpes.sim.loop`).

:class:`Timing` is the time grid the runs of one loop share (from a start time t_0 on, a
whole number of control periods), :func:`prepare_run` checks one run's inputs (:class:`Run`),
:func:`patient_grid` puts the patient's inputs (5) on RK4's half-step grid (the reference's
part of it, :func:`half_steps`, is also the hardware sim backend's), :class:`NoiseSource` draws
a run's sensor noise in blocks (from a :class:`NoiseStream` where a run continues another), and
:func:`stack_kernel_args` joins the kernel arguments of a batch's controllers.  Everything here
is also importable from :mod:`sulpes.sim.loop`.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from typing import Any

import numpy as np

from sulpes.controllers.base import SCRATCH, Controller
from sulpes.errors import ConfigError, TimeStepError
from sulpes.model.patient import Patient
from sulpes.model.plant import PATIENT_ROWS, PlantState, SeaPlant, SensorNoise, droop_equilibrium
from sulpes.model.robot import Robot
from sulpes.tasks import CircleTask, JointTrajectory, solve_joint_trajectory

__all__ = ["LOG_SIGNALS", "NoiseSource", "NoiseStream", "Run", "Timing", "grid_method",
           "half_step_times", "half_steps", "patient_grid", "prepare_run", "stack_kernel_args",
           "whole_multiple"]


LOG_SIGNALS = ("theta_link", "dtheta_link", "theta_motor", "dtheta_motor", "meas_theta_link",
               "meas_dtheta_link", "meas_theta_motor", "meas_dtheta_motor",
               "meas_spring_torque", "theta_d", "dtheta_d", "ddtheta_d", "motor_torque_cmd",
               "motor_torque", "assist_torque_ref", "patient_torque", "drive_command")
"""Rows of the loop's log array, then one row per controller diagnostic."""


def whole_multiple(key: str, value: float, step: float) -> int:
    """``value / step`` as a whole number ≥ 1.

    Raises:
        TimeStepError: ``value`` is not finite, or not a whole positive multiple of ``step``.
    """
    if not math.isfinite(value):
        raise TimeStepError(key, value, "must be finite")
    count = round(value / step)
    if count < 1 or abs(count * step - value) > 1e-9 * max(value, step):
        raise TimeStepError(key, value, f"must be a whole, positive multiple of the plant step "
                                        f"{step:g} s")
    return count


def half_steps(trajectory: JointTrajectory,
               out: tuple[np.ndarray, np.ndarray] | None = None) -> tuple[np.ndarray, np.ndarray]:
    """θ_d and θ̇_d on the half-step grid of RK4, each shape (2K − 1, n): the trajectory's
    samples at the plant steps and their cubic Hermite midpoints
    (:meth:`~sulpes.tasks.JointTrajectory.midpoints`) between them, written into ``out``
    where given (two arrays of that shape), else into new arrays.  The simulation loop's
    patient grid (:func:`patient_grid`) and the hardware sim backend's patient load take the
    reference from here, so that both see it to the last bit."""
    theta_mid, dtheta_mid = trajectory.midpoints()
    n = trajectory.theta.shape[1]
    half = 2 * len(trajectory) - 1
    theta, dtheta = out if out is not None else (np.empty((half, n)), np.empty((half, n)))
    theta[0::2], theta[1::2] = trajectory.theta, theta_mid
    dtheta[0::2], dtheta[1::2] = trajectory.dtheta, dtheta_mid
    return theta, dtheta


def half_step_times(trajectory: JointTrajectory, plant_dt: float) -> np.ndarray:
    """The times of the half-step grid [s], shape (2K − 1,): t_0 + k·h/2.  On a trajectory that
    starts on the plant grid (t_0 = m·h, as :func:`prepare_run` checks) they are
    (2m + k)·h/2, the same numbers a run started at 0 has at those instants, so that a run
    started at t_0 sees the patient's schedule to the last bit."""
    half = 2 * len(trajectory) - 1
    t0 = float(trajectory.t[0])
    first = round(t0 / plant_dt)
    if abs(first * plant_dt - t0) <= 1e-9 * max(abs(t0), plant_dt):
        return 0.5 * plant_dt * np.arange(2 * first, 2 * first + half)
    return t0 + 0.5 * plant_dt * np.arange(half)


def grid_method(schedule: Any) -> Any:
    """The ``at(t)`` of a patient's schedule (its activity or tremor) that evaluates a whole
    grid of times at once, where the class that defines the schedule's ``__call__`` defines
    it too (so a subclass that changes ``__call__`` alone is called at each time, as it
    asks); else None."""
    if schedule is None or not callable(getattr(schedule, "at", None)):
        return None
    owners = [next((c for c in type(schedule).__mro__ if name in vars(c)), None)
              for name in ("__call__", "at")]
    return schedule.at if owners[0] is not None and owners[0] is owners[1] else None


def _on_grid(schedule: Any, times: np.ndarray) -> np.ndarray:
    """A patient's schedule at every time of ``times``: through its :func:`grid_method` in
    one call where it has one, else called at each time."""
    at = grid_method(schedule)
    if at is not None:
        return np.asarray(at(times), dtype=float)
    return np.array([schedule(float(t)) for t in times], dtype=float)


def patient_grid(patient: Patient, trajectory: JointTrajectory, plant_dt: float) -> np.ndarray:
    """The patient's inputs on the half-step grid of RK4, shape (5, 2K − 1, n): θ_d, θ̇_d
    (:func:`half_steps`), τ_tremor, k_p (at :func:`half_step_times`, from the trajectory's
    first time on) and θ̈_d (at the plant steps; the midpoints hold the mean of their
    neighbours)."""
    n = trajectory.theta.shape[1]
    half = 2 * len(trajectory) - 1
    pat = np.empty((PATIENT_ROWS, half, n))
    half_steps(trajectory, (pat[0], pat[1]))
    t_half = half_step_times(trajectory, plant_dt)
    pat[2] = 0.0 if patient.tremor is None else _on_grid(patient.tremor, t_half)
    pat[3] = _on_grid(patient.activity, t_half)[:, None]
    pat[4, 0::2] = trajectory.ddtheta
    pat[4, 1::2] = 0.5 * (trajectory.ddtheta[1:] + trajectory.ddtheta[:-1])
    return pat


class NoiseStream(int):
    """A seed of the sensor noise (its value) that carries its stream: the generator, at the
    position a run continues from, and the samples the run draws.  A run that continues
    another (:class:`~sulpes.sim.resume.Resume`) continues its stream, and its end state is
    the state after exactly those samples (the last block is drawn short), so that the next
    run continues it in turn.  Anywhere a seed goes (:func:`prepare_run`), it is that seed.

    Args:
        seed: Seed of the stream (of the first run of a chain).
        samples: Control samples the run draws for.
        state: A state of the stream's bit generator (:meth:`state`) to continue from; None
            starts it from ``seed``.
    """

    generator: np.random.Generator
    remaining: int

    def __new__(cls, seed: int, samples: int, state: dict[str, Any] | None = None
                ) -> NoiseStream:
        stream = super().__new__(cls, seed)
        stream.generator = np.random.default_rng(int(seed))
        if state is not None:
            stream.generator.bit_generator.state = state
        stream.remaining = int(samples)
        return stream

    def state(self) -> dict[str, Any]:
        """The bit generator's state now (after the samples drawn so far)."""
        return dict(self.generator.bit_generator.state)


class NoiseSource:
    """Sensor noise for one run, drawn in blocks in the order :meth:`SeaPlant.measure` draws
    it (θ_l, θ_m, then θ̇_l, θ̇_m if on velocities), so a run's noise does not depend on the
    block size or on the loop that consumes it.  A :class:`NoiseStream` as the seed is drawn
    from where it stands (and for no more samples than it holds)."""

    def __init__(self, noise: SensorNoise | None, seed: int, n: int) -> None:
        self.noise = noise if noise is not None and noise.enabled else None
        self.stream = seed if isinstance(seed, NoiseStream) else None
        self.rng = seed.generator if isinstance(seed, NoiseStream) else \
            np.random.default_rng(seed)
        self.n = n

    def block(self, out: np.ndarray) -> None:
        """Fill ``out`` (shape (B, 4, n)) with the next B samples of draws (past the end of a
        :class:`NoiseStream`, zeros)."""
        if self.noise is None:
            out[:] = 0.0
            return
        rows = out.shape[0]
        if self.stream is not None:
            rows = min(rows, self.stream.remaining)
            self.stream.remaining -= rows
        count = 4 if self.noise.on_velocity else 2
        draws = self.rng.normal(0.0, self.noise.angle_std, (rows, count, self.n))
        out[:rows, :count] = np.clip(draws, -self.noise.clip, self.noise.clip)
        out[rows:, :count] = 0.0
        out[:, count:] = 0.0


@dataclasses.dataclass(frozen=True)
class Timing:
    """The time grid shared by the runs of one loop (checked)."""

    duration: float
    plant_dt: float
    period: float
    substeps: int
    """Plant steps per control period."""
    samples: int
    """Control samples."""
    lag: int
    """Measurement delay in control samples."""
    log_every: int
    measurement_delay: float
    first: int = 0
    """Control samples before the run's first: it starts at t_0 = first · period (0: at 0)."""

    @classmethod
    def of(cls, duration: float, plant_dt: float, control_period: float | None,
           measurement_delay: float, log_every: int, t0: float = 0.0) -> Timing:
        """Check and build the grid (see :func:`simulate` for the arguments).

        Raises:
            TimeStepError: A step, period, delay, duration or start time is invalid.
            ConfigError: ``log_every`` is not a whole number >= 1.
        """
        for key, value in (("plant_dt", plant_dt), ("duration", duration)):
            if isinstance(value, bool) or not isinstance(value, (int, float)) or \
                    not math.isfinite(value) or value <= 0:
                raise TimeStepError(key, value, f"the {key.replace('_', ' ')} must be finite "
                                                "and > 0")
        period = plant_dt if control_period is None else control_period
        if isinstance(period, bool) or not isinstance(period, (int, float)) or \
                not math.isfinite(period) or period <= 0:
            raise TimeStepError("control_period", period,
                                "the control period must be finite and > 0")
        if isinstance(measurement_delay, bool) or not isinstance(measurement_delay, (int, float)) \
                or not math.isfinite(measurement_delay) or measurement_delay < 0:
            raise TimeStepError("measurement_delay", measurement_delay,
                                "the measurement delay must be finite and >= 0")
        if isinstance(t0, bool) or not isinstance(t0, (int, float)) or not math.isfinite(t0) \
                or t0 < 0:
            raise TimeStepError("t0", t0, "the start time must be finite and >= 0")
        substeps = whole_multiple("control_period", period, plant_dt)
        samples = whole_multiple("duration", duration, period)
        lag = 0 if measurement_delay == 0 else whole_multiple("measurement_delay",
                                                              measurement_delay, period)
        first = 0 if t0 == 0 else round(t0 / period)
        if abs(first * period - t0) > 1e-9 * max(t0, period):
            raise TimeStepError("t0", t0, f"the start time must be a whole multiple of the "
                                          f"control period {period:g} s")
        if isinstance(log_every, bool) or not isinstance(log_every, (int, np.integer)) \
                or log_every < 1:
            raise ConfigError("log_every", log_every, "must be a whole number >= 1")
        return cls(float(duration), float(plant_dt), float(period), substeps, samples, lag,
                   int(log_every), float(measurement_delay), int(first))

    @property
    def t0(self) -> float:
        """The start time t_0 [s]."""
        return self.first * self.period

    @property
    def end(self) -> float:
        """The time after the last sample [s]: where a run that continues this one starts."""
        return (self.first + self.samples) * self.period

    @property
    def plant_times(self) -> np.ndarray:
        """The plant grid t_0, t_0 + h, …, t_0 + T [s] (step numbers times h: the same numbers
        as the grid of a run started at 0 that reaches these instants)."""
        start = self.first * self.substeps
        return self.plant_dt * np.arange(start, start + self.samples * self.substeps + 1)

    @property
    def log_times(self) -> np.ndarray:
        """The logged samples' times [s]."""
        return (self.period * np.arange(self.first, self.first + self.samples))[::self.log_every]

    @property
    def logged(self) -> int:
        """Logged samples."""
        return (self.samples + self.log_every - 1) // self.log_every


@dataclasses.dataclass
class Run:
    """One run's inputs, prepared for :func:`advance`."""

    controller: Controller
    task: Any
    patient: Patient
    trajectory: JointTrajectory
    initial_state: PlantState
    noise: SensorNoise | None
    seed: int
    """The noise's seed (a :class:`NoiseStream`: the stream to draw it from)."""
    metadata: dict[str, Any] | None
    applied: np.ndarray | None = None
    """The drive's torque over the period before the first sample, for a run that continues
    another (its controller is not reset); None: a fresh run (zero torque, the controller
    reset)."""


def prepare_run(robot: Robot, controller: Controller, timing: Timing, *, task: Any = None,
                patient: Patient | None = None, initial_state: PlantState | None = None,
                noise: SensorNoise | None = None, seed: int = 0,
                trajectory: JointTrajectory | None = None,
                metadata: dict[str, Any] | None = None,
                applied: np.ndarray | None = None) -> Run:
    """Check one run's inputs against the robot and the grid (from its start time t_0 on),
    solving its joint reference if none is given (see :func:`simulate` for the arguments and
    errors); the default start is the droop equilibrium at the reference's first sample."""
    task = task if task is not None else CircleTask()
    patient = patient if patient is not None else Patient()
    if patient.n != robot.nq:
        raise ConfigError("patient.stiffness", patient.n,
                          f"the patient has {patient.n} joints, the robot {robot.nq}")
    times = timing.plant_times
    if trajectory is None:
        trajectory = solve_joint_trajectory(robot, task, times)
    elif len(trajectory) != len(times) or not np.allclose(trajectory.t, times, atol=1e-12):
        raise ConfigError("trajectory", len(trajectory),
                          f"must be sampled on the plant grid ({len(times)} points, step "
                          f"{timing.plant_dt:g} s)")
    if initial_state is None:
        initial_state = droop_equilibrium(robot, trajectory.reference(0))
    SeaPlant(robot, initial_state, timing.plant_dt)  # validates the state and the step (RK4)
    if applied is not None:
        applied = np.array(applied, dtype=float).reshape(robot.nq)
    return Run(controller, task, patient, trajectory, initial_state, noise, seed, metadata,
               applied)


def stack_kernel_args(controllers: Sequence[Controller]) -> tuple[np.ndarray, ...]:
    """The kernel arguments of several controllers of one class, joined along their joint
    axes (:attr:`~sulpes.controllers.KernelController.joint_axes`), so one call of the kernel
    steps every run: R runs of an n-joint arm are R·n joints.

    Raises:
        ConfigError: The controllers differ in class or in a shared (non-joint) argument.
    """
    first = controllers[0]
    kinds = {type(c) for c in controllers}
    if len(kinds) != 1:
        raise ConfigError("controller", sorted(k.__name__ for k in kinds),
                          "a batch runs one controller class")
    if len(controllers) == 1:
        return tuple(first.kernel_args)  # type: ignore[attr-defined]
    stacked = []
    for position, axis in enumerate(first.joint_axes):  # type: ignore[attr-defined]
        parts = [c.kernel_args[position] for c in controllers]  # type: ignore[attr-defined]
        shapes = {tuple(np.delete(p.shape, axis)) if isinstance(axis, int) else p.shape
                  for p in parts}
        if len(shapes) != 1 or (axis is None and not all(np.array_equal(p, parts[0])
                                                          for p in parts)):
            raise ConfigError("controller", first.name,
                              f"kernel argument {position} differs between the runs (e.g. "
                              "the RBF layout); such runs cannot share a batch")
        if axis == SCRATCH:
            stacked.append(np.zeros_like(parts[0]))  # the batch's own room
        elif axis is None:
            stacked.append(parts[0])
        else:
            stacked.append(np.ascontiguousarray(np.concatenate(parts, axis=axis)))
    return tuple(stacked)
