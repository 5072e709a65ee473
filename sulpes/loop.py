"""The simulation loop: plant, patient, task, controller and safety stages wired together, once.

:func:`simulate` runs the loop of SPEC §1 and returns a :class:`~sulpes.result.SimulationResult`.
There is one loop, for every controller and every entry point (``sulpes run``, ``reproduce``,
``faults``, sweeps, the soak).  Each control sample it

1. finishes the last RK4 step and senses: the true state is logged, the sensors read it (noise,
   measurement delay) into the controller's I/O array (:data:`~sulpes.signals.IO_SIGNALS`);
2. runs the optional stages, in Python: the fault injector's sensor faults, the supervisor's
   plausibility check, the observer (a live viewer, which only watches);
3. calls the controller: :meth:`~sulpes.controllers.Controller.compute`, which for a compiled
   controller is its kernel on the I/O array and for a plain Python one wraps its ``step``;
4. runs the optional command stages (supervisor shaping, drive faults), saturates, logs, and
   integrates the plant over the control period with :func:`~sulpes.plant.rk4_stage` around
   Pinocchio's ABA (the patient (5) evaluated inside the stage at every RK4 stage).

Steps 1 and 4 are compiled kernels; without optional stages a step of the paper's arm costs
about twice the four ``pin.aba`` calls it needs (``benchmarks/bench.py``).  :mod:`sulpes.batch`
advances many runs in lockstep through the same kernels.
"""

from __future__ import annotations

import dataclasses
import math
import platform
import time
from collections.abc import Callable, Sequence
from importlib import metadata as importlib_metadata
from typing import Any

import numpy as np
import pinocchio as pin

from sulpes.controllers.base import Controller, jsonable
from sulpes.dynamics import CompiledDynamics, compiled_dynamics
from sulpes.errors import ConfigError, TimeStepError
from sulpes.patient import Patient
from sulpes.plant import (
    ABA_CONVENTION,
    PATIENT_ROWS,
    TAU_LINK,
    TAU_M,
    XS_ROW,
    NonFiniteCommandError,
    PlantState,
    SeaPlant,
    SensorNoise,
    droop_equilibrium,
    plant_work,
    rk4_stage,
)
from sulpes.result import SimulationResult
from sulpes.robot import Robot
from sulpes.runner import integrate, run_for
from sulpes.signals import (
    APPLIED,
    ASSIST_TORQUE,
    DTHETA_L,
    DTHETA_M,
    IO_ROWS,
    MOTOR_TORQUE,
    TAU_S,
    THETA_L,
    THETA_M,
    Measurement,
)
from sulpes.task import CircleTask, JointTrajectory, solve_joint_trajectory
from sulpes.ticks import actuate, sense, tick_for

__all__ = ["LOG_SIGNALS", "NOISE_BLOCK", "Logs", "Run", "Timing", "advance", "assemble",
           "patient_grid", "prepare_run", "run_metadata", "simulate", "stack_kernel_args",
           "versions"]

LOG_SIGNALS = ("theta_link", "dtheta_link", "theta_motor", "dtheta_motor", "meas_theta_link",
               "meas_dtheta_link", "meas_theta_motor", "meas_dtheta_motor",
               "meas_spring_torque", "theta_d", "dtheta_d", "ddtheta_d", "motor_torque_cmd",
               "motor_torque", "assist_torque_ref", "patient_torque", "drive_command")
"""Rows of the loop's log array, then one row per controller diagnostic."""
NOISE_BLOCK = 4096
"""Samples of sensor noise drawn at a time (the draws equal one draw of the whole run)."""


def versions() -> dict[str, str]:
    """Versions of sulpes and the packages that shape its numbers."""
    out = {"python": platform.python_version()}
    for dist in ("sulpes", "pin", "numpy", "numba"):
        try:
            out[dist] = importlib_metadata.version(dist)
        except importlib_metadata.PackageNotFoundError:
            out[dist] = "not installed"
    return out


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


def patient_grid(patient: Patient, trajectory: JointTrajectory, plant_dt: float) -> np.ndarray:
    """The patient's inputs on the half-step grid of RK4, shape (5, 2K − 1, n): θ_d, θ̇_d (cubic
    Hermite at the midpoints, :meth:`~sulpes.task.JointTrajectory.midpoints`), τ_tremor, k_p and
    θ̈_d (at the plant steps; the midpoints hold the mean of their neighbours)."""
    theta_mid, dtheta_mid = trajectory.midpoints()
    n = trajectory.theta.shape[1]
    half = 2 * len(trajectory) - 1
    pat = np.empty((PATIENT_ROWS, half, n))
    pat[0, 0::2], pat[0, 1::2] = trajectory.theta, theta_mid
    pat[1, 0::2], pat[1, 1::2] = trajectory.dtheta, dtheta_mid
    t_half = float(trajectory.t[0]) + 0.5 * plant_dt * np.arange(half)
    pat[2] = 0.0 if patient.tremor is None else np.array([patient.tremor(float(t))
                                                          for t in t_half])
    pat[3] = np.array([patient.activity(float(t)) for t in t_half])[:, None]
    pat[4, 0::2] = trajectory.ddtheta
    pat[4, 1::2] = 0.5 * (trajectory.ddtheta[1:] + trajectory.ddtheta[:-1])
    return pat


class NoiseSource:
    """Sensor noise for one run, drawn in blocks in the order :meth:`SeaPlant.measure` draws
    it (θ_l, θ_m, then θ̇_l, θ̇_m if on velocities), so a run's noise does not depend on the
    block size or on the loop that consumes it."""

    def __init__(self, noise: SensorNoise | None, seed: int, n: int) -> None:
        self.noise = noise if noise is not None and noise.enabled else None
        self.rng = np.random.default_rng(seed)
        self.n = n

    def block(self, out: np.ndarray) -> None:
        """Fill ``out`` (shape (B, 4, n)) with the next B samples of draws."""
        if self.noise is None:
            out[:] = 0.0
            return
        count = 4 if self.noise.on_velocity else 2
        draws = self.rng.normal(0.0, self.noise.angle_std, (out.shape[0], count, self.n))
        out[:, :count] = np.clip(draws, -self.noise.clip, self.noise.clip)
        out[:, count:] = 0.0


def simulate(
    robot: Robot,
    controller: Controller,
    *,
    task: Any = None,
    patient: Patient | None = None,
    duration: float = 20.0,
    plant_dt: float = 1e-4,
    control_period: float | None = None,
    measurement_delay: float = 0.0,
    initial_state: PlantState | None = None,
    noise: SensorNoise | None = None,
    seed: int = 0,
    trajectory: JointTrajectory | None = None,
    progress: Callable[[float], None] | None = None,
    observer: Callable[[int, PlantState], None] | None = None,
    supervisor: Any = None,
    faults: Any = None,
    supervisor_resets: Sequence[float] = (),
    log_every: int = 1,
    metadata: dict[str, Any] | None = None,
) -> SimulationResult:
    """Simulate the SEA arm with the patient in the loop, tracking the task.

    Args:
        robot: The plant's robot (the controller never sees it).
        controller: Any :class:`~sulpes.controllers.Controller`; it is reset first.
        task: The hand's task (anything with ``position(t)``); default SPEC §2's circle.
        patient: The patient torque (5); SPEC case-1 defaults (k_p = 0.1, no tremor).
        duration: Simulated time T [s], a whole number of control periods.
        plant_dt: RK4 step h [s]; SPEC §12: 1e-4.
        control_period: Controller period [s], a whole multiple of ``plant_dt``; default
            ``plant_dt``.
        measurement_delay: Transport delay of every sensor reading [s], a whole multiple of
            the control period (0: none).  The drive's applied-torque report is not delayed:
            it is the drive's own setpoint of the last period, which the controller knows.
        initial_state: True state at t = 0; default the droop equilibrium of SPEC §11 with
            K_a = 3000 N·m/rad.
        noise: Sensor noise; default none.
        seed: Seed of the sensor noise.
        trajectory: A precomputed joint reference on the plant grid (from
            :func:`~sulpes.task.solve_joint_trajectory`), to reuse across runs.
        progress: Called with the fraction done, about a hundred times per run.
        observer: Called as ``observer(i, state)`` with each sample's true state (a copy), e.g.
            by a live viewer.  It only watches: nothing it does reaches the loop.
        supervisor: A :class:`~sulpes.safety.Supervisor` between controller and drive: it
            checks each measurement and shapes each command.  Its events go into the result's
            metadata.
        faults: A :class:`~sulpes.safety.FaultInjector` acting on sensors, timing, drive and
            links.
        supervisor_resets: Times [s] at which an operator restarts: the supervisor and the
            controller are reset (the only way out of a protective stop).
        log_every: Log every N-th control sample (the controller still runs at every one).
        metadata: Extra entries for the result's metadata (e.g. the scenario's name).

    Raises:
        TimeStepError: A step, period, delay or duration is invalid.
        ConfigError: The patient or the trajectory does not fit the robot.
        WorkspaceError: The task leaves the arm's workspace.
        NonFiniteCommandError: The command reaching the drive is NaN or infinite; its
            ``result`` holds the log up to and including the refused sample (its applied
            torque NaN: nothing was applied).
    """
    timing = Timing.of(duration, plant_dt, control_period, measurement_delay, log_every)
    run = prepare_run(robot, controller, timing, task=task, patient=patient,
                      initial_state=initial_state, noise=noise, seed=seed,
                      trajectory=trajectory, metadata=metadata)
    try:
        logs = advance(robot, [run], timing, progress=progress, observer=observer,
                       supervisor=supervisor, faults=faults, supervisor_resets=supervisor_resets)
    except NonFiniteCommandError as error:
        if error.logs is not None and error.logs.log.shape[1] > 0:
            # The log up to the refused sample (included), for the invariants (I1.drive).
            rows = error.logs.log.shape[1]
            partial = dataclasses.replace(timing, samples=rows * timing.log_every,
                                          duration=rows * timing.log_every * timing.period)
            error.result = assemble(robot, run, partial, error.logs, 0, supervisor=supervisor,
                                    faults=faults)
        raise
    return assemble(robot, run, timing, logs, 0, supervisor=supervisor, faults=faults)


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

    @classmethod
    def of(cls, duration: float, plant_dt: float, control_period: float | None,
           measurement_delay: float, log_every: int) -> Timing:
        """Check and build the grid (see :func:`simulate` for the arguments).

        Raises:
            TimeStepError: A step, period, delay or duration is invalid.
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
        substeps = whole_multiple("control_period", period, plant_dt)
        samples = whole_multiple("duration", duration, period)
        lag = 0 if measurement_delay == 0 else whole_multiple("measurement_delay",
                                                              measurement_delay, period)
        if isinstance(log_every, bool) or not isinstance(log_every, (int, np.integer)) \
                or log_every < 1:
            raise ConfigError("log_every", log_every, "must be a whole number >= 1")
        return cls(float(duration), float(plant_dt), float(period), substeps, samples, lag,
                   int(log_every), float(measurement_delay))

    @property
    def plant_times(self) -> np.ndarray:
        """The plant grid 0, h, …, T [s]."""
        return self.plant_dt * np.arange(self.samples * self.substeps + 1)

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
    metadata: dict[str, Any] | None


def prepare_run(robot: Robot, controller: Controller, timing: Timing, *, task: Any = None,
                patient: Patient | None = None, initial_state: PlantState | None = None,
                noise: SensorNoise | None = None, seed: int = 0,
                trajectory: JointTrajectory | None = None,
                metadata: dict[str, Any] | None = None) -> Run:
    """Check one run's inputs against the robot and the grid, solving its joint reference if
    none is given (see :func:`simulate` for the arguments and errors)."""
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
    return Run(controller, task, patient, trajectory, initial_state, noise, seed, metadata)


@dataclasses.dataclass
class Logs:
    """What :func:`advance` logged, for all runs (columns run-major)."""

    log: np.ndarray
    """Shape (len(LOG_SIGNALS) + diagnostics, logged samples, runs · n)."""
    diagnostic_names: tuple[str, ...]
    extra: dict[str, np.ndarray]
    """A plain controller's diagnostics (single runs only)."""
    supervisor_state: np.ndarray | None
    wall_time: float
    final_state: np.ndarray
    """The true state after the last step, rows θ_l, θ̇_l, θ_m, θ̇_m, shape (4, runs · n)."""
    dynamics: str = "pinocchio"
    """The forward dynamics the plant ran on: ``"compiled"`` (:mod:`sulpes.dynamics`, checked
    against ``pin.aba``) or ``"pinocchio"`` (``pin.aba`` itself)."""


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
        shapes = {tuple(np.delete(p.shape, axis)) if axis is not None else p.shape
                  for p in parts}
        if len(shapes) != 1 or (axis is None and not all(np.array_equal(p, parts[0])
                                                          for p in parts)):
            raise ConfigError("controller", first.name,
                              f"kernel argument {position} differs between the runs (e.g. "
                              "the RBF layout); such runs cannot share a batch")
        stacked.append(parts[0] if axis is None
                       else np.ascontiguousarray(np.concatenate(parts, axis=axis)))
    return tuple(stacked)


def advance(robot: Robot, runs: Sequence[Run], timing: Timing, *,
            progress: Callable[[float], None] | None = None,
            observer: Callable[[int, PlantState], None] | None = None, supervisor: Any = None,
            faults: Any = None, supervisor_resets: Sequence[float] = ()) -> Logs:
    """The loop itself: advance every run of ``runs`` over the grid, in lockstep.

    The plant runs on the compiled ABA (:mod:`sulpes.dynamics`) where the robot's dynamics
    passed their check against ``pin.aba``, and on ``pin.aba`` otherwise (and while a fault
    adds a link torque from Python at every RK4 stage): one call per run and stage, the runs
    of a batch one after another.  The optional stages (observer, supervisor, faults, resets)
    need a single run.
    """
    count = len(runs)
    if count > 1 and (observer is not None or supervisor is not None or faults is not None):
        raise ConfigError("batch", count, "observers, supervisors and faults need one run per "
                                          "loop")
    n = robot.nq
    m = count * n
    h, period, substeps, lag = timing.plant_dt, timing.period, timing.substeps, timing.lag
    samples, log_every, logged = timing.samples, timing.log_every, timing.logged
    controllers = [r.controller for r in runs]
    for c in controllers:
        c.reset()
    w = np.hstack([plant_work(robot, r.initial_state, 1,
                              np.asarray(r.patient.stiffness, dtype=float),
                              np.asarray(r.patient.damping, dtype=float)) for r in runs])
    shared = all(r.trajectory is runs[0].trajectory and r.patient == runs[0].patient
                 for r in runs)
    pat = patient_grid(runs[0].patient, runs[0].trajectory, h) if shared else \
        np.concatenate([patient_grid(r.patient, r.trajectory, h) for r in runs], axis=2)
    sources = [NoiseSource(r.noise, r.seed, n) for r in runs]
    noise_block = np.zeros((min(NOISE_BLOCK, samples), 4, m))
    run_block = np.zeros((noise_block.shape[0], 4, n))
    ring = np.zeros((lag + 1, 5, m))
    first = controllers[0]
    diag_names = tuple(first.diagnostic_names)
    io = np.zeros((IO_ROWS + len(diag_names), m))
    log = np.full((len(LOG_SIGNALS) + len(diag_names), logged, m), np.nan)
    extra_diag: dict[str, np.ndarray] = {}
    supervisor_state = np.zeros(logged) if supervisor is not None else None
    if faults is not None:  # a timing fault may skip the controller: say when it ran
        extra_diag["controller_ran"] = np.zeros(logged)

    model, data = robot.model, robot.model.createData()
    link_fault = faults is not None and faults.has_link_torque
    # The compiled ABA where the robot's dynamics passed their check against pin.aba (and no
    # link fault needs Python at every RK4 stage); otherwise Pinocchio's ABA.
    dynamics = None if link_fault else compiled_dynamics(model, label=robot.name)
    aba, world = pin.aba, ABA_CONVENTION
    q_stage, v_stage, tau_link = w[XS_ROW], w[XS_ROW + 1], w[TAU_LINK]
    plain = count == 1 and not link_fault
    resets = sorted(float(r) for r in supervisor_resets)
    kernel = getattr(first, "kernel", None)
    tick = None
    kernel_args: tuple[np.ndarray, ...] = ()
    if kernel is not None and supervisor is None and faults is None and observer is None:
        kernel_args = stack_kernel_args(controllers)
        tick = tick_for(kernel, len(kernel_args))
    elif count > 1:
        raise ConfigError("controller", first.name, "a batch needs compiled controllers "
                                                    "(KernelController)")
    accel = np.zeros(m)
    report_every = max(samples // 100, 1)
    used = "compiled" if dynamics is not None else "pinocchio"
    wall_start = time.perf_counter()
    try:
        if dynamics is not None:
            accel = _compiled_loop(timing, noise_block, sources, run_block, n, tick, w, pat,
                                   ring, io, log, accel, kernel_args, first, supervisor, faults,
                                   resets, observer, extra_diag, supervisor_state,
                                   dynamics.copy(), progress, report_every)
        else:
            accel = _loop(samples, substeps, period, log_every, noise_block, sources,
                          run_block, n, tick, w, pat, ring, lag, io, log, h, accel, kernel_args,
                          first, supervisor, faults, resets, observer, extra_diag, logged,
                          supervisor_state, plain, model, data, aba, world, q_stage, v_stage,
                          tau_link, link_fault, count, progress, report_every)
    except NonFiniteCommandError as error:
        rows = error.logged if error.logged is not None else 0
        error.logs = Logs(log[:, :rows].copy(), diag_names,
                          {key: value[:rows].copy() for key, value in extra_diag.items()},
                          None if supervisor_state is None else supervisor_state[:rows].copy(),
                          time.perf_counter() - wall_start, w[0:4].copy(), used)
        raise
    rk4_stage(4, h, w, accel, pat, 0)
    return Logs(log, diag_names, extra_diag, supervisor_state, time.perf_counter() - wall_start,
                w[0:4].copy(), used)


def _compiled_loop(timing: Timing, noise_block: np.ndarray, sources: list[NoiseSource],
                   run_block: np.ndarray, n: int, tick: Any, w: np.ndarray, pat: np.ndarray,
                   ring: np.ndarray, io: np.ndarray, log: np.ndarray, accel: np.ndarray,
                   kernel_args: tuple[np.ndarray, ...], first: Controller, supervisor: Any,
                   faults: Any, resets: list[float],
                   observer: Callable[[int, PlantState], None] | None,
                   extra_diag: dict[str, np.ndarray], supervisor_state: np.ndarray | None,
                   dynamics: CompiledDynamics, progress: Callable[[float], None] | None,
                   report_every: int) -> np.ndarray:
    """The samples of :func:`advance` with the compiled ABA (:mod:`sulpes.runner`).

    A compiled tick runs a whole block of samples per call (a block of sensor noise, or the
    samples between two progress reports); with Python stages (observer, supervisor, faults)
    each sample runs its stages and then :func:`~sulpes.runner.integrate` in one call."""
    h, period, substeps, lag = timing.plant_dt, timing.period, timing.substeps, timing.lag
    samples, log_every = timing.samples, timing.log_every
    const, work = dynamics.const, dynamics.work
    buf = np.zeros((4, n))
    block = noise_block.shape[0]
    run = run_for(getattr(first, "kernel", None)) if tick is not None else None
    i = 0
    while i < samples:
        if i % block == 0:
            for r, source in enumerate(sources):
                source.block(run_block)
                noise_block[:, :, r * n:(r + 1) * n] = run_block
        if run is not None:
            end = min(samples, (i // block + 1) * block,
                      (i // report_every + 1) * report_every)
            stopped = run(i, end, substeps, period, log_every, noise_block, w, pat, ring, lag,
                          io, log, h, accel, const, work, n, buf, kernel_args)
            if stopped < end:
                k = stopped // log_every if stopped % log_every == 0 else -1
                _refuse(io[MOTOR_TORQUE], stopped * period, k, io, log)
            i = end
        else:
            j = i * substeps
            k = i // log_every if i % log_every == 0 else -1
            _tick_with_stages(i, j, i % block, k, i * period, period, w, pat, noise_block, ring,
                              lag, io, log, h, accel, first, supervisor, faults, resets,
                              observer, extra_diag, timing.logged, supervisor_state)
            integrate(substeps, j, h, w, pat, accel, const, work, n, buf)
            i += 1
        if progress is not None and (i % report_every == 0 or i == samples):
            progress(i / samples)
    return accel


def _loop(samples: int, substeps: int, period: float, log_every: int, noise_block: np.ndarray,
          sources: list[NoiseSource], run_block: np.ndarray, n: int, tick: Any, w: np.ndarray,
          pat: np.ndarray, ring: np.ndarray, lag: int, io: np.ndarray, log: np.ndarray, h: float,
          accel: np.ndarray, kernel_args: tuple[np.ndarray, ...], first: Controller,
          supervisor: Any, faults: Any, resets: list[float],
          observer: Callable[[int, PlantState], None] | None,
          extra_diag: dict[str, np.ndarray], logged: int, supervisor_state: np.ndarray | None,
          plain: bool, model: Any, data: Any, aba: Any, world: Any, q_stage: np.ndarray,
          v_stage: np.ndarray, tau_link: np.ndarray, link_fault: bool, count: int,
          progress: Callable[[float], None] | None, report_every: int) -> np.ndarray:
    """The samples of :func:`advance` on ``pin.aba`` (its arguments, unpacked once); returns
    the link acceleration of the last RK4 stage, which finishes the last step."""
    accel_runs = np.zeros(count * n)
    for i in range(samples):
        j = i * substeps
        t = i * period
        k = i // log_every if i % log_every == 0 else -1
        b = i % noise_block.shape[0]
        if b == 0:
            for r, source in enumerate(sources):
                source.block(run_block)
                noise_block[:, :, r * n:(r + 1) * n] = run_block
        if tick is not None:
            if not tick(i, j, b, k, w, pat, noise_block, ring, lag, io, log, h, accel, t, period,
                        *kernel_args):
                _refuse(io[MOTOR_TORQUE], t, k, io, log)
        else:
            _tick_with_stages(i, j, b, k, t, period, w, pat, noise_block, ring, lag, io, log, h,
                              accel, first, supervisor, faults, resets, observer,
                              extra_diag, logged, supervisor_state)
        for sub in range(substeps):
            jj = 2 * (j + sub)
            if sub > 0:
                rk4_stage(4, h, w, accel, pat, 0)
                rk4_stage(0, h, w, accel, pat, jj)
            if plain:  # one run, no link faults: the four ABA calls RK4 needs, unrolled
                accel = aba(model, data, q_stage, v_stage, tau_link, world)
                rk4_stage(1, h, w, accel, pat, jj + 1)
                accel = aba(model, data, q_stage, v_stage, tau_link, world)
                rk4_stage(2, h, w, accel, pat, jj + 1)
                accel = aba(model, data, q_stage, v_stage, tau_link, world)
                rk4_stage(3, h, w, accel, pat, jj + 2)
                accel = aba(model, data, q_stage, v_stage, tau_link, world)
                continue
            for stage, index, offset in ((1, jj + 1, 0.0), (2, jj + 1, 0.5), (3, jj + 2, 0.5),
                                         (4, 0, 1.0)):
                if link_fault:
                    tau_link += faults.link_torque((j + sub + offset) * h, q_stage, v_stage)
                if count == 1:
                    accel = aba(model, data, q_stage, v_stage, tau_link, world)
                else:
                    for r in range(count):
                        cols = slice(r * n, (r + 1) * n)
                        accel_runs[cols] = aba(model, data, q_stage[cols], v_stage[cols],
                                               tau_link[cols], world)
                    accel = accel_runs
                if stage < 4:
                    rk4_stage(stage, h, w, accel, pat, index)
        if progress is not None and (i % report_every == 0 or i == samples - 1):
            progress((i + 1) / samples)
    return accel


def assemble(robot: Robot, run: Run, timing: Timing, logs: Logs, index: int, *,
             supervisor: Any = None, faults: Any = None) -> SimulationResult:
    """Run ``index`` of ``logs`` as a :class:`~sulpes.result.SimulationResult`."""
    n = robot.nq
    columns = slice(index * n, (index + 1) * n)
    log = logs.log[:, :, columns]
    signals = {name: log[r].copy() for r, name in enumerate(LOG_SIGNALS)}
    diagnostics = {name: log[len(LOG_SIGNALS) + r].copy()
                   for r, name in enumerate(logs.diagnostic_names)}
    diagnostics.update(logs.extra)
    diagnostics["drive_command"] = signals.pop("drive_command")
    if "guard_events" in diagnostics and diagnostics["guard_events"].ndim == 2:
        diagnostics["guard_events"] = diagnostics["guard_events"].sum(axis=1)
    if logs.supervisor_state is not None:
        diagnostics["supervisor_state"] = logs.supervisor_state
    t_log = (timing.period * np.arange(timing.samples))[::timing.log_every]
    signals["spring_torque"] = (
        robot.spring_stiffness * (signals["theta_motor"] - signals["theta_link"])
        + robot.spring_damping * (signals["dtheta_motor"] - signals["dtheta_link"]))
    p_endpoint = endpoint_positions(robot, signals["theta_link"])
    meta = run_metadata(robot, run.controller, task=run.task, patient=run.patient,
                        noise=run.noise, seed=run.seed, duration=timing.duration,
                        plant_dt=timing.plant_dt, control_period=timing.period,
                        initial_state=run.initial_state, wall_time=logs.wall_time,
                        events=[e.as_dict() for e in supervisor.events]
                        if supervisor is not None else [],
                        faults=[f.as_dict() for f in faults.faults] if faults is not None
                        else [],
                        extra={"measurement_delay_s": timing.measurement_delay,
                               "log_every": timing.log_every, "dynamics": logs.dynamics,
                               "final_state": jsonable(dataclasses.asdict(PlantState(
                                   *logs.final_state[:, columns].copy()))),
                               **(run.metadata or {})})
    return SimulationResult(t=t_log, p_desired=run.task.position(t_log), p_endpoint=p_endpoint,
                            diagnostics=diagnostics, metadata=meta, **signals)


def _refuse(drive: np.ndarray, t: float, k: int, io: np.ndarray, log: np.ndarray,
            sent: np.ndarray | None = None) -> None:
    """Log the refused sample at row ``k`` (if logged; the applied torque is NaN: nothing was
    applied) and raise; :func:`advance` attaches the log up to that sample."""
    if k >= 0:
        log[4:9, k] = io[0:5]
        log[9:12, k] = io[5:8]
        log[12, k] = io[MOTOR_TORQUE]
        log[13, k] = math.nan
        log[14, k] = io[ASSIST_TORQUE]
        log[15, k] = math.nan
        log[16, k] = drive if sent is None else sent
        log[len(LOG_SIGNALS):, k] = io[IO_ROWS:]
    error = NonFiniteCommandError(
        f"Motor torque command {np.asarray(drive).tolist()} at t = {t:.6f} s is not finite; the "
        "plant refuses it. Check the controller (or put a supervisor in front of it).")
    error.logged = k + 1 if k >= 0 else None
    raise error


def _tick_with_stages(i: int, j: int, b: int, k: int, t: float, period: float, w: np.ndarray,
                      pat: np.ndarray, noise: np.ndarray, ring: np.ndarray, lag: int,
                      io: np.ndarray, log: np.ndarray, h: float, accel: np.ndarray,
                      controller: Controller, supervisor: Any, faults: Any, resets: list[float],
                      observer: Callable[[int, PlantState], None] | None,
                      extra_diag: dict[str, np.ndarray], logged: int,
                      supervisor_state: np.ndarray | None) -> None:
    """Steps 1–4 of one sample, with the optional Python stages between the kernels."""
    sense(i, j, w, pat, noise, b, ring, lag, io, log, k, h, accel)
    if observer is not None:
        observer(i, PlantState.from_vector(w[0:4].ravel()))
    if supervisor is not None or faults is not None:
        sent, drive, diagnostics, ran = _safety_stages(t, period, io, w, controller, supervisor,
                                                       faults, resets)
        if diagnostics:
            _log_python_diagnostics(extra_diag, diagnostics, k, logged)
        if faults is not None and k >= 0:
            extra_diag["controller_ran"][k] = 1.0 if ran else 0.0
    else:
        diagnostics = controller.compute(io, t, period)
        if diagnostics:
            _log_python_diagnostics(extra_diag, diagnostics, k, logged)
        drive = sent = io[MOTOR_TORQUE]
    if supervisor_state is not None and k >= 0:
        supervisor_state[k] = supervisor.state
    if not actuate(k, j, w, io, drive, pat, log, h, accel):
        _refuse(drive, t, k, io, log, sent)
    if k >= 0 and sent is not drive:
        log[LOG_SIGNALS.index("drive_command"), k] = sent  # before the injector's drive faults


def _log_python_diagnostics(store: dict[str, np.ndarray], diagnostics: dict[str, Any], k: int,
                            logged: int) -> None:
    """Log a plain controller's diagnostics dict at row ``k``."""
    if k < 0:
        return
    for key, value in diagnostics.items():
        if key not in store:
            store[key] = np.full((logged, *np.shape(value)), np.nan)
        store[key][k] = value


def _measurement(t: float, io: np.ndarray) -> Measurement:
    applied = io[APPLIED]
    return Measurement(t=t, theta_motor=io[THETA_M].copy(), dtheta_motor=io[DTHETA_M].copy(),
                       theta_link=io[THETA_L].copy(), dtheta_link=io[DTHETA_L].copy(),
                       spring_torque=io[TAU_S].copy(), applied_torque=applied.copy())


def _safety_stages(t: float, period: float, io: np.ndarray, w: np.ndarray,
                   controller: Controller, supervisor: Any, faults: Any,
                   resets: list[float]
                   ) -> tuple[np.ndarray, np.ndarray, dict[str, Any] | None, bool]:
    """Steps 2–4 of the loop with the fault injector and/or the supervisor in it: corrupt and
    check the measurement, run the controller (unless a timing fault skips it), shape the
    command.  Returns what the supervisor (or the controller) sent to the drive, what reaches
    the drive after the fault injector (both before saturation), a plain controller's
    diagnostics, and whether the controller ran; the controller's assist reference τ_r goes to
    the supervisor's tracking monitor."""
    true_measurement = _measurement(t, io)
    seen = true_measurement if faults is None else faults.corrupt(true_measurement)
    if supervisor is not None:
        while resets and resets[0] <= t + 1e-12:
            supervisor.reset(resets.pop(0))  # an operator's restart: both start afresh
            controller.reset()
        seen = supervisor.check(seen, period)
    io[THETA_L], io[DTHETA_L] = seen.theta_link, seen.dtheta_link
    io[THETA_M], io[DTHETA_M] = seen.theta_motor, seen.dtheta_motor
    io[TAU_S] = seen.spring_torque
    io[APPLIED] = math.nan if seen.applied_torque is None else seen.applied_torque
    runs = faults is None or faults.controller_runs(t)
    diagnostics = None
    assist: np.ndarray | None = None
    if runs:
        diagnostics = controller.compute(io, t, period)
        wanted: np.ndarray | None = io[MOTOR_TORQUE].copy()
        if not np.all(np.isnan(io[ASSIST_TORQUE])):
            assist = io[ASSIST_TORQUE].copy()
    else:
        io[MOTOR_TORQUE] = math.nan
        io[ASSIST_TORQUE] = math.nan
        wanted = None
    if supervisor is not None:
        sent = np.asarray(supervisor.command(t, period, wanted, seen, assist), dtype=float)
    else:
        sent = wanted if wanted is not None else w[TAU_M].copy()
    drive = sent if faults is None else np.asarray(faults.actuate(t, sent), dtype=float)
    return (np.ascontiguousarray(sent, dtype=float), np.ascontiguousarray(drive, dtype=float),
            diagnostics, runs)


def endpoint_positions(robot: Robot, theta_link: np.ndarray) -> np.ndarray:
    """FK of the task point for every row of ``theta_link`` (N, n), shape (N, 3) [m] in the
    world frame: :meth:`~sulpes.robot.Robot.end_effector_position` in a tight loop."""
    model, data = robot.model, robot.model.createData()
    frame = robot.end_effector_frame_id
    forward, update = pin.forwardKinematics, pin.updateFramePlacement
    out = np.empty((theta_link.shape[0], 3))
    for k, q in enumerate(np.ascontiguousarray(theta_link, dtype=float)):
        forward(model, data, q)
        out[k] = update(model, data, frame).translation
    return out


def run_metadata(robot: Robot, controller: Controller, *, task: Any, patient: Patient,
                 noise: SensorNoise | None, seed: int, duration: float, plant_dt: float,
                 control_period: float, initial_state: PlantState, wall_time: float,
                 events: list[dict[str, Any]] | None = None,
                 faults: list[dict[str, Any]] | None = None,
                 extra: dict[str, Any] | None = None) -> dict[str, Any]:
    """The metadata of a run: versions, robot, controller and its parameters, task, patient,
    noise, seed, timing, initial state, wall time, safety events and faults."""
    return {
        "versions": versions(),
        "robot": {"path": str(robot.path), "name": robot.name,
                  "joint_names": list(robot.joint_names),
                  "drives": [dataclasses.asdict(d) for d in robot.drives],
                  "end_effector": {"frame": robot.end_effector_frame,
                                   "offset": robot.end_effector_offset.tolist()}},
        "controller": {"name": controller.name, "parameters": controller.parameters()},
        "task": jsonable(dataclasses.asdict(task))
        if dataclasses.is_dataclass(task) and not isinstance(task, type) else repr(task),
        "patient": {"stiffness": list(patient.stiffness), "damping": list(patient.damping),
                    "activity": repr(patient.activity), "tremor": repr(patient.tremor)},
        "noise": jsonable(dataclasses.asdict(noise)) if noise is not None else None,
        "seed": seed,
        "duration_s": duration,
        "plant_dt_s": plant_dt,
        "control_period_s": control_period,
        "initial_state": jsonable(dataclasses.asdict(initial_state)),
        "wall_time_s": wall_time,
        "events": events or [],
        "faults": faults or [],
        **(extra or {}),
    }
