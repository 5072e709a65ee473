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
result, with its metadata); this module exports their names.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Sequence
from typing import Any

from sulpes.controllers.base import Controller
from sulpes.model.patient import Patient
from sulpes.model.plant import NonFiniteCommandError, PlantState, SensorNoise
from sulpes.model.robot import Robot
from sulpes.sim.loop_advance import NOISE_BLOCK, Logs, advance
from sulpes.sim.loop_result import assemble, endpoint_positions, run_metadata, versions
from sulpes.sim.loop_setup import (
    LOG_SIGNALS,
    NoiseSource,
    Run,
    Timing,
    patient_grid,
    prepare_run,
    stack_kernel_args,
    whole_multiple,
)
from sulpes.sim.result import SimulationResult
from sulpes.tasks import JointTrajectory

__all__ = ["LOG_SIGNALS", "NOISE_BLOCK", "Logs", "Run", "Timing", "advance", "assemble",
           "patient_grid", "prepare_run", "run_metadata", "simulate", "stack_kernel_args",
           "versions",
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
