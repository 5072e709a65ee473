"""The simulation loop: plant, patient, task, controller and safety stages wired together, once.

:func:`simulate` runs the loop of SPEC §1 and returns a
:class:`~sulpes.sim.result.SimulationResult`.
There is one loop, for every controller and every entry point (``sulpes run``, ``reproduce``,
``faults``, sweeps, the soak).  Each control sample it

1. finishes the last RK4 step and senses: the true state is logged, the sensors read it (noise,
   measurement delay) into the controller's I/O array (:data:`~sulpes.signals.IO_SIGNALS`);
2. runs the optional stages, in Python: the fault injector's sensor faults, the supervisor's
   plausibility check, the observer (a live viewer, which only watches);
3. calls the controller: :meth:`~sulpes.controllers.Controller.compute`, which for a compiled
   controller is its kernel on the I/O array and for a plain Python one wraps its ``step``;
4. runs the optional command stages (supervisor shaping, drive faults), saturates, logs, and
   integrates the plant over the control period with :func:`~sulpes.model.plant.rk4_stage` around
   Pinocchio's ABA (the patient (5) evaluated inside the stage at every RK4 stage).

Steps 1 and 4 are compiled kernels; without optional stages a step of the paper's arm costs
about twice the four ``pin.aba`` calls it needs (``benchmarks/bench.py``).  :mod:`sulpes.sim.batch`
advances many runs in lockstep through the same kernels.

The loop's parts: :mod:`sulpes.sim.loop_setup` (the grid and the runs, checked),
:mod:`sulpes.sim.loop_advance` (the loop itself) and :mod:`sulpes.sim.loop_result` (the log as a
result, with its metadata); this module exports their names.  A run may start at t_0 > 0 and
continue another (:mod:`sulpes.sim.resume`), so that a long run goes in chunks.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Sequence
from typing import Any

from sulpes.controllers.base import Controller
from sulpes.errors import ConfigError
from sulpes.model.patient import Patient
from sulpes.model.plant import NonFiniteCommandError, PlantState, SensorNoise
from sulpes.model.robot import Robot
from sulpes.sim.loop_advance import NOISE_BLOCK, Logs, advance
from sulpes.sim.loop_result import assemble, endpoint_positions, run_metadata, versions
from sulpes.sim.loop_setup import (
    LOG_SIGNALS,
    NoiseSource,
    NoiseStream,
    Run,
    Timing,
    patient_grid,
    prepare_run,
    stack_kernel_args,
    whole_multiple,
)
from sulpes.sim.result import SimulationResult
from sulpes.sim.resume import Resume, end_record
from sulpes.tasks import JointTrajectory

__all__ = ["LOG_SIGNALS", "NOISE_BLOCK", "Logs", "Resume", "Run", "Timing", "advance",
           "assemble", "patient_grid", "prepare_run", "run_metadata", "simulate",
           "stack_kernel_args", "versions",
           # also importable from here as before: the parts' other names
           "NoiseSource", "endpoint_positions", "whole_multiple"]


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
    t0: float = 0.0,
    resume: Resume | None = None,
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

    A long run can go in consecutive chunks: ``simulate(..., resume=Resume.of(last))`` with
    the same controller (and supervisor and fault injector) continues where ``last`` ended,
    and the chunks give the numbers of one run (``tests/test_resume.py``).

    Args:
        robot: The plant's robot (the controller never sees it).
        controller: Any :class:`~sulpes.controllers.Controller`; it is reset first (not when
            the run continues another: ``resume``).
        task: The hand's task (anything with ``position(t)``); default SPEC §2's circle.
        patient: The patient torque (5); SPEC case-1 defaults (k_p = 0.1, no tremor).
        duration: Simulated time T [s], a whole number of control periods.
        plant_dt: RK4 step h [s]; SPEC §12: 1e-4.
        control_period: Controller period [s], a whole multiple of ``plant_dt``; default
            ``plant_dt``.
        measurement_delay: Transport delay of every sensor reading [s], a whole multiple of
            the control period (0: none).  The drive's applied-torque report is not delayed:
            it is the drive's own setpoint of the last period, which the controller knows.
        initial_state: True state at t_0; default the droop equilibrium of SPEC §11 with
            K_a = 3000 N·m/rad at the reference's first sample.
        t0: Start time t_0 [s], a whole multiple of the control period: the reference (solved
            on the plant grid t_0 … t_0 + T), the patient's activity and tremor, the times the
            controller, supervisor and faults are shown and the logged time axis run from
            t_0.
        resume: Continue an earlier run (:meth:`Resume.of` its result): start at its end time,
            from its end state, with the torque its drive applied last and its noise stream
            where it stopped; the controller is not reset.  Replaces ``initial_state`` and
            ``t0``.  Not with a measurement delay (its delay line is not carried over).
        noise: Sensor noise; default none.
        seed: Seed of the sensor noise.
        trajectory: A precomputed joint reference on the plant grid (from
            :func:`~sulpes.tasks.solve_joint_trajectory`), to reuse across runs.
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

    Returns:
        The result; its metadata's ``final_state`` and ``resume`` are where the run ended
        (:meth:`Resume.of`).

    Raises:
        TimeStepError: A step, period, delay, duration or start time is invalid.
        ConfigError: The patient or the trajectory does not fit the robot; ``resume`` with
            ``initial_state``, ``t0`` or a measurement delay.
        WorkspaceError: The task leaves the arm's workspace.
        NonFiniteCommandError: The command reaching the drive is NaN or infinite; its
            ``result`` holds the log up to and including the refused sample (its applied
            torque NaN: nothing was applied).
    """
    if resume is not None:
        if initial_state is not None or t0 != 0.0:
            raise ConfigError("resume", resume.t, "sets the start state and time itself",
                              "Give resume, or initial_state and t0, not both.")
        initial_state, t0 = resume.state, resume.t
    timing = Timing.of(duration, plant_dt, control_period, measurement_delay, log_every, t0)
    if resume is not None and timing.lag:
        raise ConfigError("resume", measurement_delay, "a run with a measurement delay cannot "
                          "continue another yet (its delay line is not carried over)",
                          "Run it in one piece, or without the delay.")
    stream = None
    if noise is not None and noise.enabled:
        stream = NoiseStream(seed, timing.samples,
                             None if resume is None else resume.noise_state)
    run = prepare_run(robot, controller, timing, task=task, patient=patient,
                      initial_state=initial_state, noise=noise,
                      seed=seed if stream is None else stream, trajectory=trajectory,
                      metadata=metadata,
                      applied=None if resume is None else resume.applied_torque)
    shown = dataclasses.replace(run, seed=seed)  # the seed, for the metadata
    try:
        logs = advance(robot, [run], timing, progress=progress, observer=observer,
                       supervisor=supervisor, faults=faults,
                       supervisor_resets=supervisor_resets)
    except NonFiniteCommandError as error:
        if error.logs is not None and error.logs.log.shape[1] > 0:
            # The log up to the refused sample (included), for the invariants (I1.drive).
            rows = error.logs.log.shape[1]
            partial = dataclasses.replace(timing, samples=rows * timing.log_every,
                                          duration=rows * timing.log_every * timing.period)
            error.result = assemble(robot, shown, partial, error.logs, 0,
                                    supervisor=supervisor, faults=faults)
        raise
    result = assemble(robot, shown, timing, logs, 0, supervisor=supervisor, faults=faults)
    result.metadata["resume"] = end_record(timing, logs.applied, seed,
                                           None if stream is None else stream.state())
    return result
