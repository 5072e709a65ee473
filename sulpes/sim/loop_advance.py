"""The simulation loop itself: every run of a grid advanced in lockstep (:mod:`sulpes.sim.loop`).

:func:`advance` wires the plant's work array, the patient grid, the sensor noise, the
controller's kernel and the optional Python stages (observer, supervisor, faults) together and
runs the samples: on the compiled ABA (:mod:`sulpes.sim.runner`, :mod:`sulpes.model.dynamics`)
where the
robot's dynamics passed their check, else on ``pin.aba``.  It returns the raw :class:`Logs`,
which :func:`sulpes.sim.loop_result.assemble` turns into a result.  Everything here is also
importable from :mod:`sulpes.sim.loop`.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
import pinocchio as pin

from sulpes.controllers.base import check_guard_rows, guarded_io
from sulpes.errors import ConfigError
from sulpes.model.dynamics import CompiledDynamics, compiled_dynamics
from sulpes.model.plant import (
    ABA_CONVENTION,
    TAU_LINK,
    TAU_M,
    XS_ROW,
    NonFiniteCommandError,
    PlantState,
    plant_work,
    rk4_stage,
)
from sulpes.model.robot import Robot
from sulpes.safety.cycle import Cycle, non_finite_command
from sulpes.safety.faults import FaultInjector
from sulpes.signals import (
    ASSIST_TORQUE,
    IO_ROWS,
    MOTOR_TORQUE,
)
from sulpes.sim.loop_setup import (
    LOG_SIGNALS,
    NoiseSource,
    Run,
    Timing,
    patient_grid,
    stack_kernel_args,
)
from sulpes.sim.runner import integrate, run_for
from sulpes.sim.staged import (
    DRAWS,
    EVENTS,
    REFUSED,
    STATUS,
    StagedCycle,
    cycle_choice,
    integrate_with_link,
)
from sulpes.sim.ticks import actuate, sense, tick_for

__all__ = ["NOISE_BLOCK", "Logs", "advance"]

_ST = STATUS.index


NOISE_BLOCK = 4096
"""Samples of sensor noise drawn at a time (the draws equal one draw of the whole run)."""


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
    applied: np.ndarray | None = None
    """The drive's torque over the last period, shape (runs · n,)."""
    dynamics: str = "pinocchio"
    """The forward dynamics the plant ran on, each checked against ``pin.aba``
    (:mod:`sulpes.model.dynamics`): ``"native"`` (the generated C ABA), ``"numba"`` (the numba
    ABA) or ``"pinocchio"`` (``pin.aba`` itself)."""
    cycle: str = "kernel"
    """How the cycle's stages ran: ``"kernel"`` (none: the controller's kernel alone, compiled),
    ``"compiled"`` (the supervisor's and injector's stages in the compiled run,
    :mod:`sulpes.sim.staged`) or ``"python"`` (the Python cycle every sample)."""


def advance(robot: Robot, runs: Sequence[Run], timing: Timing, *,
            progress: Callable[[float], None] | None = None,
            observer: Callable[[int, PlantState], None] | None = None, supervisor: Any = None,
            faults: Any = None, supervisor_resets: Sequence[float] = ()) -> Logs:
    """The loop itself: advance every run of ``runs`` over the grid, in lockstep.

    The plant runs on the compiled ABA (:mod:`sulpes.model.dynamics`) where the robot's dynamics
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
    for r in runs:
        if r.applied is None:  # a run that continues another keeps its controller
            r.controller.reset()
    w = np.hstack([plant_work(robot, r.initial_state, 1,
                              np.asarray(r.patient.stiffness, dtype=float),
                              np.asarray(r.patient.damping, dtype=float)) for r in runs])
    for index, r in enumerate(runs):
        if r.applied is not None:
            w[TAU_M, index * n:(index + 1) * n] = r.applied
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
    io_rows = IO_ROWS + len(diag_names)
    # the I/O array is the start of a buffer with guard rows: a kernel that writes a row it did
    # not declare is a typed error, never another array's memory
    io_buffer, io = guarded_io(io_rows, m)
    extra_diag: dict[str, np.ndarray] = {}
    supervisor_state = np.zeros(logged) if supervisor is not None else None
    if faults is not None:  # a timing fault may skip the controller: say when it ran
        extra_diag["controller_ran"] = np.zeros(logged)

    model, data = robot.model, robot.model.createData()
    link_fault = faults is not None and faults.has_link_torque
    cycle = Cycle(first, supervisor=supervisor, faults=faults, resets=supervisor_resets)
    # The cycle's stages compiled (sulpes.sim.staged) where its parts are compiled kernels;
    # else the Python cycle for every sample.
    staged = (observer is None and (supervisor is not None or faults is not None)
              and cycle_choice() == "compiled" and StagedCycle.eligible(cycle))
    # The compiled ABA where the robot's dynamics passed their check against pin.aba (and a
    # link fault, if any, is the package injector's compiled hook, not Python at every RK4
    # stage); otherwise Pinocchio's ABA.
    dynamics = None if link_fault and type(faults) is not FaultInjector \
        else compiled_dynamics(model, label=robot.name)
    aba, world = pin.aba, ABA_CONVENTION
    q_stage, v_stage, tau_link = w[XS_ROW], w[XS_ROW + 1], w[TAU_LINK]
    plain = count == 1 and not link_fault
    kernel = getattr(first, "kernel", None)
    tick = None
    kernel_args: tuple[np.ndarray, ...] = ()
    if kernel is not None and supervisor is None and faults is None and observer is None:
        kernel_args = stack_kernel_args(controllers)
        tick = tick_for(kernel, len(kernel_args))
    elif count > 1:
        raise ConfigError("controller", first.name, "a batch needs compiled controllers "
                                                    "(KernelController)")
    log = new_log((len(LOG_SIGNALS) + len(diag_names), logged, m),
                  every_row_written=tick is not None and dynamics is not None)
    accel = np.zeros(m)
    report_every = max(samples // 100, 1)
    used = "pinocchio" if dynamics is None else dynamics.kind
    how = ("compiled" if staged and dynamics is not None else "python") if tick is None \
        else "kernel"
    wall_start = time.perf_counter()
    try:
        if dynamics is not None and staged:
            accel = _staged_loop(timing, noise_block, sources, run_block, n, w, pat, ring, io,
                                 log, accel, cycle, extra_diag, supervisor_state,
                                 dynamics.copy(), progress, report_every)
        elif dynamics is not None:
            accel = _compiled_loop(timing, noise_block, sources, run_block, n, tick, w, pat,
                                   ring, io, log, accel, kernel_args, cycle, observer,
                                   extra_diag, supervisor_state,
                                   dynamics.copy(), progress, report_every)
        else:
            accel = _loop(timing.first, samples, substeps, period, log_every, noise_block, sources,
                          run_block, n, tick, w, pat, ring, lag, io, log, h, accel, kernel_args,
                          cycle, observer, extra_diag, logged,
                          supervisor_state, plain, model, data, aba, world, q_stage, v_stage,
                          tau_link, link_fault, count, progress, report_every)
    except NonFiniteCommandError as error:
        check_guard_rows(io_buffer, io_rows, first)
        rows = error.logged if error.logged is not None else 0
        error.logs = Logs(log[:, :rows].copy(), diag_names,
                          {key: value[:rows].copy() for key, value in extra_diag.items()},
                          None if supervisor_state is None else supervisor_state[:rows].copy(),
                          time.perf_counter() - wall_start, w[0:4].copy(), None, used, how)
        raise
    check_guard_rows(io_buffer, io_rows, first)
    rk4_stage(4, h, w, accel, pat, 0)
    return Logs(log, diag_names, extra_diag, supervisor_state, time.perf_counter() - wall_start,
                w[0:4].copy(), w[TAU_M].copy(), used, how)


def new_log(shape: tuple[int, int, int], *, every_row_written: bool) -> np.ndarray:
    """The loop's log array.  The compiled run writes every row of every logged sample (sense
    and actuate, or the refusal's own row, after which the log ends), so its log is not filled
    first (a fifth of a 20 s run's fixed cost); on the other paths a row may stay unwritten,
    and reads NaN."""
    return np.empty(shape) if every_row_written else np.full(shape, np.nan)


def _compiled_loop(timing: Timing, noise_block: np.ndarray, sources: list[NoiseSource],
                   run_block: np.ndarray, n: int, tick: Any, w: np.ndarray, pat: np.ndarray,
                   ring: np.ndarray, io: np.ndarray, log: np.ndarray, accel: np.ndarray,
                   kernel_args: tuple[np.ndarray, ...], cycle: Cycle,
                   observer: Callable[[int, PlantState], None] | None,
                   extra_diag: dict[str, np.ndarray], supervisor_state: np.ndarray | None,
                   dynamics: CompiledDynamics, progress: Callable[[float], None] | None,
                   report_every: int) -> np.ndarray:
    """The samples of :func:`advance` with the compiled ABA (:mod:`sulpes.sim.runner`).

    A compiled tick runs a whole block of samples per call (a block of sensor noise, or the
    samples between two progress reports); with Python stages (observer, supervisor, faults)
    each sample runs its stages and then :func:`~sulpes.sim.runner.integrate` in one call."""
    h, period, substeps, lag = timing.plant_dt, timing.period, timing.substeps, timing.lag
    samples, log_every, first = timing.samples, timing.log_every, timing.first
    const, work, entry = dynamics.const, dynamics.work, dynamics.entry
    buf = np.zeros((4, n))
    block = noise_block.shape[0]
    run = run_for(getattr(cycle.controller, "kernel", None)) if tick is not None else None
    i = 0
    while i < samples:
        if i % block == 0:
            for r, source in enumerate(sources):
                source.block(run_block)
                noise_block[:, :, r * n:(r + 1) * n] = run_block
        if run is not None:
            end = min(samples, (i // block + 1) * block,
                      (i // report_every + 1) * report_every)
            stopped = run(i, end, first, substeps, period, log_every, noise_block, w, pat, ring,
                          lag, io, log, h, accel, const, work, entry, n, buf, kernel_args)
            if stopped < end:
                _refuse(io[MOTOR_TORQUE], (first + stopped) * period, stopped, log_every, io,
                        log)
            i = end
        else:
            _python_sample(i, timing, noise_block, w, pat, ring, io, log, accel, cycle,
                           observer, extra_diag, supervisor_state, dynamics, buf)
            i += 1
        if progress is not None and (i % report_every == 0 or i == samples):
            progress(i / samples)
    return accel


def _staged_loop(timing: Timing, noise_block: np.ndarray, sources: list[NoiseSource],
                 run_block: np.ndarray, n: int, w: np.ndarray, pat: np.ndarray, ring: np.ndarray,
                 io: np.ndarray, log: np.ndarray, accel: np.ndarray, cycle: Cycle,
                 extra_diag: dict[str, np.ndarray], supervisor_state: np.ndarray | None,
                 dynamics: CompiledDynamics, progress: Callable[[float], None] | None,
                 report_every: int) -> np.ndarray:
    """The samples of :func:`advance` through the compiled cycle (:mod:`sulpes.sim.staged`):
    blocks of samples in one call each, back in Python for what only Python does (the
    supervisor's event records, the guard's error, the injector's draws, an operator's restart:
    that sample runs the Python cycle)."""
    h, period, substeps, lag = timing.plant_dt, timing.period, timing.substeps, timing.lag
    samples, log_every, first = timing.samples, timing.log_every, timing.first
    const, work, entry = dynamics.const, dynamics.work, dynamics.entry
    buf = np.zeros((4, n))
    block = noise_block.shape[0]
    parts = StagedCycle(cycle, n, supervisor_state, extra_diag.get("controller_ran"))
    status, run, faults = parts.status, parts.run, cycle.faults
    status[_ST.idle] = cycle._idle
    drawn = -1  # the last noise block drawn
    reported = 0
    i = 0
    while i < samples:
        if i // block != drawn:
            drawn = i // block
            for r, source in enumerate(sources):
                source.block(run_block)
                noise_block[:, :, r * n:(r + 1) * n] = run_block
        end = min(samples, (i // block + 1) * block, (i // report_every + 1) * report_every)
        due = parts.next_restart()
        if due is not None:
            restart = _first_sample_at(due, first, period, i)
            if restart == i:  # the Python cycle resets the supervisor and the controller
                cycle._idle = int(status[_ST.idle])
                _python_sample(i, timing, noise_block, w, pat, ring, io, log, accel, cycle,
                               None, extra_diag, supervisor_state, dynamics, buf)
                status[_ST.idle] = cycle._idle
                i += 1
                if progress is not None and (i % report_every == 0 or i == samples):
                    progress(i / samples)
                    reported = i
                continue
            end = min(end, restart)
        parts.refresh()  # a reset may have given the controller new arrays
        stopped = run(i, end, first, substeps, period, log_every, noise_block, w, pat, ring,
                      lag, io, log, h, accel, const, work, entry, n, buf, parts.kernel_args,
                      parts.flags, parts.sup, parts.inj, parts.rejoin_arrays, parts.scratch,
                      parts.codes, status, parts.sup_log, parts.ran_log)
        reason = int(status[_ST.reason])
        if reason == EVENTS:
            parts.record((first + stopped - 1) * period)
        elif reason == REFUSED:
            t = (first + stopped) * period
            parts.record(t)
            drive, sent = parts.refused()
            _refuse(drive, t, stopped, log_every, io, log, sent)
        elif reason == DRAWS:
            faults.refill()
        i = stopped
        if progress is not None and i != reported and (i % report_every == 0 or i == samples):
            progress(i / samples)
            reported = i
    cycle._idle = int(status[_ST.idle])
    return accel


def _python_sample(i: int, timing: Timing, noise_block: np.ndarray, w: np.ndarray,
                   pat: np.ndarray, ring: np.ndarray, io: np.ndarray, log: np.ndarray,
                   accel: np.ndarray, cycle: Cycle,
                   observer: Callable[[int, PlantState], None] | None,
                   extra_diag: dict[str, np.ndarray], supervisor_state: np.ndarray | None,
                   dynamics: CompiledDynamics, buf: np.ndarray) -> None:
    """Sample ``i`` through the Python cycle (:func:`_tick_with_stages`), then the plant over
    its period on the compiled ABA (:func:`_integrate`)."""
    substeps, period, log_every, first = (timing.substeps, timing.period, timing.log_every,
                                          timing.first)
    j = i * substeps
    k = i // log_every if i % log_every == 0 else -1
    _tick_with_stages(i, j, i % noise_block.shape[0], k, (first + i) * period, period, w, pat,
                      noise_block, ring, timing.lag, io, log, timing.plant_dt, accel, cycle,
                      observer, extra_diag, timing.logged, supervisor_state, log_every)
    _integrate(substeps, j, timing.plant_dt, w, pat, accel, dynamics.const, dynamics.work,
               dynamics.entry, buf.shape[1], buf, first, cycle.faults)


def _integrate(substeps: int, j: int, h: float, w: np.ndarray, pat: np.ndarray,
               accel: np.ndarray, const: np.ndarray, work: np.ndarray, entry: int, n: int,
               buf: np.ndarray, first: int, faults: FaultInjector | None) -> None:
    """The plant over one control period on the compiled ABA, with the injector's link
    torque at every RK4 stage where it has link faults."""
    if faults is not None and faults.has_link_torque:
        integrate_with_link(substeps, j, h, w, pat, accel, const, work, entry, n, buf,
                            first * substeps, faults.table, faults.memory, faults.order,
                            faults.bounds, np.zeros(n))
    else:
        integrate(substeps, j, h, w, pat, accel, const, work, entry, n, buf)


def _first_sample_at(when: float, first: int, period: float, start: int) -> int:
    """The first sample ``i`` ≥ ``start`` whose time (``first`` + i) · ``period`` is at or
    after ``when`` [s] (the cycle's test of a restart's time, to 1e-12 s)."""
    i = max(start, math.floor(when / period) - first - 2)
    while when > (first + i) * period + 1e-12:
        i += 1
    return i


def _loop(first: int, samples: int, substeps: int, period: float, log_every: int,
          noise_block: np.ndarray, sources: list[NoiseSource], run_block: np.ndarray, n: int,
          tick: Any, w: np.ndarray,
          pat: np.ndarray, ring: np.ndarray, lag: int, io: np.ndarray, log: np.ndarray, h: float,
          accel: np.ndarray, kernel_args: tuple[np.ndarray, ...], cycle: Cycle,
          observer: Callable[[int, PlantState], None] | None,
          extra_diag: dict[str, np.ndarray], logged: int, supervisor_state: np.ndarray | None,
          plain: bool, model: Any, data: Any, aba: Any, world: Any, q_stage: np.ndarray,
          v_stage: np.ndarray, tau_link: np.ndarray, link_fault: bool, count: int,
          progress: Callable[[float], None] | None, report_every: int) -> np.ndarray:
    """The samples of :func:`advance` on ``pin.aba`` (its arguments, unpacked once); returns
    the link acceleration of the last RK4 stage, which finishes the last step."""
    accel_runs = np.zeros(count * n)
    faults = cycle.faults
    for i in range(samples):
        j = i * substeps
        t = (first + i) * period
        k = i // log_every if i % log_every == 0 else -1
        b = i % noise_block.shape[0]
        if b == 0:
            for r, source in enumerate(sources):
                source.block(run_block)
                noise_block[:, :, r * n:(r + 1) * n] = run_block
        if tick is not None:
            if not tick(i, j, b, k, w, pat, noise_block, ring, lag, io, log, h, accel, t, period,
                        *kernel_args):
                _refuse(io[MOTOR_TORQUE], t, i, log_every, io, log)
        else:
            _tick_with_stages(i, j, b, k, t, period, w, pat, noise_block, ring, lag, io, log, h,
                              accel, cycle, observer, extra_diag, logged, supervisor_state,
                              log_every)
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
                    tau_link += faults.link_torque((first * substeps + j + sub + offset) * h,
                                                   q_stage, v_stage)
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


def _refuse(drive: np.ndarray, t: float, i: int, log_every: int, io: np.ndarray,
            log: np.ndarray, sent: np.ndarray | None = None) -> None:
    """Log the refused sample ``i`` (if it is a logged one; the applied torque is NaN: nothing
    was applied) and raise the guard's error (:func:`~sulpes.safety.cycle.non_finite_command`);
    :func:`advance` attaches the log up to that sample (every row logged before it, and its
    own)."""
    k = i // log_every if i % log_every == 0 else -1
    if k >= 0:
        log[4:9, k] = io[0:5]
        log[9:12, k] = io[5:8]
        log[12, k] = io[MOTOR_TORQUE]
        log[13, k] = math.nan
        log[14, k] = io[ASSIST_TORQUE]
        log[15, k] = math.nan
        log[16, k] = drive if sent is None else sent
        log[len(LOG_SIGNALS):, k] = io[IO_ROWS:]
    error = non_finite_command(drive, t, sent)
    error.logged = k + 1 if k >= 0 else -(-i // log_every)
    raise error


def _tick_with_stages(i: int, j: int, b: int, k: int, t: float, period: float, w: np.ndarray,
                      pat: np.ndarray, noise: np.ndarray, ring: np.ndarray, lag: int,
                      io: np.ndarray, log: np.ndarray, h: float, accel: np.ndarray,
                      cycle: Cycle, observer: Callable[[int, PlantState], None] | None,
                      extra_diag: dict[str, np.ndarray], logged: int,
                      supervisor_state: np.ndarray | None, log_every: int) -> None:
    """One sample with Python stages: the sensors (compiled), the observer, the cycle's
    pipeline (:class:`~sulpes.safety.cycle.Cycle`), then the drive (compiled)."""
    sense(i, j, w, pat, noise, b, ring, lag, io, log, k, h, accel, t, period)
    if observer is not None:
        observer(round(t / period), PlantState.from_vector(w[0:4].ravel()))
    refused: NonFiniteCommandError | None = None
    try:
        sent, drive, diagnostics, ran = cycle(t, period, io, None, w[TAU_M])
    except NonFiniteCommandError as error:  # the guard: log the refused sample, then raise
        refused = error
    if supervisor_state is not None and k >= 0:
        supervisor_state[k] = cycle.supervisor.state
    if refused is not None:
        _refuse(refused.drive, t, i, log_every, io, log, refused.sent)
    if diagnostics:
        _log_python_diagnostics(extra_diag, diagnostics, k, logged)
    if cycle.faults is not None and k >= 0:
        extra_diag["controller_ran"][k] = 1.0 if ran else 0.0
    if not actuate(k, j, w, io, drive, pat, log, h, accel):
        _refuse(drive, t, i, log_every, io, log, sent)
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
