"""The compiled run with the safety stages: the cycle of :mod:`sulpes.safety.cycle`, compiled.

A run with a supervisor and a fault injector (the fault campaign, the soak) goes through the
cycle's stages every sample: the injector's sensor faults, the supervisor's check, the
controller, the supervisor's command, the injector's drive faults, the guard.  Each stage is a
compiled kernel over its owner's arrays (:func:`~sulpes.safety.faults.fault_corrupt`,
:func:`~sulpes.safety.sensors.supervisor_check`, the controller's kernel with the
:class:`~sulpes.safety.rejoin.Rejoin` around it, :func:`~sulpes.safety.stop.supervisor_command`,
:func:`~sulpes.safety.faults.fault_actuate`), and :class:`~sulpes.safety.cycle.Cycle` calls them
one by one from Python.  The function :func:`staged_run_for` builds calls the same kernels in the
same order for a whole block of samples, with the plant's period between them
(:func:`~sulpes.sim.runner.integrate`, or :func:`integrate_with_link` where a fault adds a
link torque at every RK4 stage): no Python frame per sample.

The block stops and hands back to Python where Python has something to do, so nothing is lost
or done differently:

* a sample whose supervisor wrote events (they become :class:`~sulpes.safety.SafetyEvent`
  records with their reasons, at that sample's time);
* a command that is not finite (the guard: the loop raises with the log up to that sample);
* a sample before which the injector must draw random numbers (its own generator, in blocks);
* an operator's restart, scheduled or by an :class:`~sulpes.safety.operator.Operator` (the loop
  runs that sample through the Python cycle, which resets).

Where the controller is not a compiled one (a plain Python law, a trainer), or an observer is
given, the loop runs the Python cycle for every sample instead (:mod:`sulpes.sim.loop_advance`).
``SULPES_CYCLE=python`` chooses that path for every run (to compare: the tests hold the two to
the same numbers and events).
"""

from __future__ import annotations

import math
import os
from typing import Any

import numpy as np

from sulpes.controllers.base import KernelController
from sulpes.controllers.layout import Layout
from sulpes.errors import ConfigError
from sulpes.jit import njit
from sulpes.model.plant_kernel import STAGE, TAU_LINK, TAU_M, XS_ROW, rk4_stage
from sulpes.safety.faults import STATE as _INJECTOR
from sulpes.safety.faults import (
    FaultInjector,
    draws_short,
    fault_actuate,
    fault_controller_runs,
    fault_corrupt,
    fault_link_torque,
)
from sulpes.safety.layout import CHANNEL_ROWS as _CHANNELS
from sulpes.safety.layout import EVENT, SCALARS
from sulpes.safety.operator import Operator
from sulpes.safety.rejoin import Rejoin, rejoin_enter, rejoin_leave
from sulpes.safety.sensors import supervisor_check
from sulpes.safety.stop import supervisor_command
from sulpes.safety.supervisor import Supervisor
from sulpes.signals import (
    ASSIST_TORQUE,
    DTHETA_L,
    DTHETA_M,
    MOTOR_TORQUE,
    TAU_S,
    THETA_L,
    THETA_M,
)
from sulpes.sim.runner import aba_columns, integrate, kernel_copy
from sulpes.sim.ticks import LOG, actuate, sense

__all__ = ["DONE", "EVENTS", "REFUSED", "DRAWS", "STATUS", "StagedCycle", "cycle_choice",
           "integrate_with_link", "staged_run_for"]

DONE, EVENTS, REFUSED, DRAWS = range(4)
"""Why a block ended: its last sample ran; a sample ran whose supervisor wrote events; a
sample's command was not finite (nothing applied); the injector must draw before a sample."""
STATUS = Layout("staged status", "reason", "check_events", "command_events", "ran", "idle")
"""The entries of a block's status array: why it ended (:data:`DONE` …), the events the
supervisor's check and command wrote in its last sample, whether the controller ran in it, and
the periods since the controller last ran, less one (the cycle's count, for its ``dt``)."""
SCRATCH_ROWS = _CHANNELS.size + 4
"""Rows of a staged run's scratch: the checked channels, then the torque the controller wanted,
the one sent, the one driven, and the link faults' torque."""
_SS, _C, _ST = SCALARS.index, _CHANNELS.index, STATUS.index
_WANTED, _SENT, _DRIVE, _EXTRA = range(_CHANNELS.size, _CHANNELS.size + 4)
_DRIVE_COMMAND = LOG.index.drive_command


@njit(counted=False)
def integrate_with_link(substeps, j, h, w, pat, accel, const, work, entry, n, buf, step0, tab,  # type: ignore[no-untyped-def]
                        mem, order, bounds, extra):
    """:func:`~sulpes.sim.runner.integrate` with the link torque of the injector's
    ``link_torque`` and ``resist`` faults (:func:`~sulpes.safety.faults.fault_link_torque`)
    added at every RK4 stage, at the stage's time (plant step ``step0`` is step 0) and link
    angle, as the loop on ``pin.aba`` adds it.  One run (``n`` columns); ``extra`` is (n,)
    scratch."""
    for sub in range(substeps):
        jj = 2 * (j + sub)
        if sub > 0:
            rk4_stage(STAGE[4], h, w, accel, pat, jj)
            rk4_stage(STAGE[0], h, w, accel, pat, jj)
        for stage in range(4):
            offset = 0.0 if stage == 0 else (0.5 if stage < 3 else 1.0)
            for c in range(n):
                extra[c] = 0.0
            fault_link_torque(tab, mem, order, bounds, (step0 + j + sub + offset) * h,
                              w[XS_ROW], extra)
            for c in range(n):
                w[TAU_LINK, c] += extra[c]
            aba_columns(const, work, entry, w, accel, n, buf)
            if stage == 0:
                rk4_stage(STAGE[1], h, w, accel, pat, jj + 1)
            elif stage == 1:
                rk4_stage(STAGE[2], h, w, accel, pat, jj + 1)
            elif stage == 2:
                rk4_stage(STAGE[3], h, w, accel, pat, jj + 2)


def _staged(i0, i1, first, substeps, period, log_every, noise, w, pat, ring, lag, io, log, h,  # type: ignore[no-untyped-def]
            accel, const, work, entry, n, buf, kernel_args, flags, sup, inj, rejoin, scratch,
            codes, status, sup_log, ran_log):
    """The body of every staged run (:func:`staged_run_for`): per sample, the sensors, the
    cycle's stages and the plant's period.  ``_KERNEL`` is the controller's kernel, a global of
    each copy of this function.

    ``flags``: has a supervisor, an injector, a rejoin, link faults; ``sup``: the
    supervisor's limits, memory, scalars and reported table; ``inj``: the injector's table,
    memory, order, bounds, state, draws and ring; ``rejoin``: its state and rows; ``scratch``:
    :data:`SCRATCH_ROWS` rows; ``codes``: (2, rows, columns) event tables of the check and the
    command; ``status``: :data:`STATUS`; ``sup_log`` and ``ran_log``: the supervisor's state
    and whether the controller ran, per logged sample (length 0 where not logged)."""
    has_sup, has_inj, has_rejoin, has_link = flags[0] != 0, flags[1] != 0, flags[2] != 0, \
        flags[3] != 0
    g, mem, sc, rep = sup
    tab, fmem, order, bounds, fstate, draws, fring = inj
    rst, rjt = rejoin
    checked, wanted = scratch[0:_WANTED], scratch[_WANTED]
    sent, drive, extra = scratch[_SENT], scratch[_DRIVE], scratch[_EXTRA]
    for i in range(i0, i1):
        status[_ST.check_events] = 0.0
        status[_ST.command_events] = 0.0
        if has_inj and (draws_short(fstate, draws.shape[1], 0)
                        or draws_short(fstate, draws.shape[1], 1)):
            status[_ST.reason] = DRAWS
            return i
        j = i * substeps
        k = i // log_every if i % log_every == 0 else -1
        t = (first + i) * period
        sense(i, j, w, pat, noise, i % noise.shape[0], ring, lag, io, log, k, h, accel, t,
              period)
        # 1. the sensors as the faulty sensors deliver them
        if has_inj:
            fault_corrupt(tab, fmem, order, bounds, fstate, draws, fring, t, io)
        # 2. the supervisor's check: what the controller is given
        if has_sup:
            status[_ST.check_events] = supervisor_check(
                g, mem, sc, rep, codes[0], io[THETA_M], io[THETA_L], io[DTHETA_M], io[DTHETA_L],
                io[TAU_S], t, period, checked)
            for c in range(n):
                io[THETA_M, c] = checked[_C.theta_motor, c]
                io[DTHETA_M, c] = checked[_C.dtheta_motor, c]
                io[THETA_L, c] = checked[_C.theta_link, c]
                io[DTHETA_L, c] = checked[_C.dtheta_link, c]
                io[TAU_S, c] = checked[_C.spring_torque, c]
        # 3. the controller, unless a timing fault skips it
        runs = True
        if has_inj:
            runs = fault_controller_runs(tab, fmem, order, bounds, t)
        has_assist = False
        if runs:
            dt = period * (1.0 + status[_ST.idle])
            entered = has_rejoin and rejoin_enter(rst, rjt, io, t)
            _KERNEL(*kernel_args, io, t, dt)  # type: ignore[name-defined]  # noqa: F821
            if entered:
                rejoin_leave(rjt, io)
            status[_ST.idle] = 0.0
            for c in range(n):
                wanted[c] = io[MOTOR_TORQUE, c]
                if not math.isnan(io[ASSIST_TORQUE, c]):
                    has_assist = True
        else:
            status[_ST.idle] += 1.0
            for c in range(n):
                io[MOTOR_TORQUE, c] = math.nan
                io[ASSIST_TORQUE, c] = math.nan
                wanted[c] = 0.0
        status[_ST.ran] = 1.0 if runs else 0.0
        # 4. the supervisor's command
        if has_sup:
            status[_ST.command_events] = supervisor_command(
                g, mem, sc, rep, codes[1], wanted, runs, io[ASSIST_TORQUE], has_assist,
                io[TAU_S], io[THETA_M], io[DTHETA_M], io[DTHETA_L], t, period, sent)
        else:
            for c in range(n):
                sent[c] = wanted[c] if runs else w[TAU_M, c]
        # 5. what the faulty drive makes of it
        for c in range(n):
            drive[c] = sent[c]
        if has_inj:
            fault_actuate(tab, fmem, order, bounds, t, drive)
        if k >= 0 and sup_log.shape[0]:
            sup_log[k] = sc[_SS.state]
        # 6. the guard, the drive and the plant
        if not actuate(k, j, w, io, drive, pat, log, h, accel):
            status[_ST.reason] = REFUSED
            return i
        if k >= 0:
            if ran_log.shape[0]:
                ran_log[k] = status[_ST.ran]
            for c in range(n):
                log[_DRIVE_COMMAND, k, c] = sent[c]
        if has_link:
            integrate_with_link(substeps, j, h, w, pat, accel, const, work, entry, n, buf,
                                first * substeps, tab, fmem, order, bounds, extra)
        else:
            integrate(substeps, j, h, w, pat, accel, const, work, entry, n, buf)
        if status[_ST.check_events] != 0.0 or status[_ST.command_events] != 0.0:
            status[_ST.reason] = EVENTS
            return i + 1
    status[_ST.reason] = DONE
    return i1


_RUNS: dict[Any, Any] = {}


def staged_run_for(kernel: Any) -> Any:
    """The compiled staged run of a controller's ``kernel`` (``kernel(*kernel_args, io, t,
    dt)``): ``run(i0, i1, first, substeps, period, log_every, noise, w, pat, ring, lag, io, log,
    h, accel, const, work, entry, n, buf, kernel_args, flags, sup, inj, rejoin, scratch, codes,
    status, sup_log, ran_log) -> int`` advances samples ``i0`` … ``i1`` − 1 through the cycle's
    stages and returns the sample it stopped before (its ``reason`` says why: :data:`DONE`,
    :data:`EVENTS`, :data:`REFUSED`, :data:`DRAWS`).  Cached on disk as
    :func:`~sulpes.sim.runner.run_for` is: for a kernel of this package, named by the stamp of
    its module; without numba's reference counting where the kernel is compiled so
    (:func:`~sulpes.sim.runner.counted`), which every stage of the cycle allows (none
    allocates)."""
    if kernel not in _RUNS:
        _RUNS[kernel] = kernel_copy(_staged, kernel, "_staged")
    return _RUNS[kernel]


class StagedCycle:
    """A :class:`~sulpes.safety.cycle.Cycle`'s stages as the arrays of a staged run: the
    supervisor's, the injector's and the rejoin's own (the run updates them in place, so
    their Python methods see what it did), with placeholders for an absent stage."""

    def __init__(self, cycle: Any, n: int, supervisor_state: np.ndarray | None,
                 controller_ran: np.ndarray | None) -> None:
        controller, supervisor, faults = cycle.controller, cycle.supervisor, cycle.faults
        self.cycle = cycle
        self.operator = supervisor if type(supervisor) is Operator else None
        if self.operator is not None:
            supervisor = self.operator.supervisor
        self.rejoin = controller if type(controller) is Rejoin else None
        inner = controller if self.rejoin is None else controller.inner
        self.inner = inner
        self.kernel = inner.kernel
        self.supervisor = supervisor
        self.faults = faults
        # placeholders for an absent supervisor or rejoin; refresh() takes the present ones'
        self.sup = (np.zeros((1, n)), np.zeros((1, n)), np.zeros(SCALARS.size),
                    np.zeros((1, n + 1)))
        self.codes = np.zeros((2, *supervisor._codes.shape)) if supervisor is not None \
            else np.zeros((2, 1, EVENT.size))
        if faults is not None:
            self.inj = (faults.table, faults.memory, faults.order, faults.bounds, faults.state,
                        faults.draws, faults.ring)
        else:
            self.inj = (np.zeros((0, 1)), np.zeros((0, 1)), np.zeros(0, dtype=np.int64),
                        np.zeros(6, dtype=np.int64), np.zeros(_INJECTOR.size), np.zeros((2, 1)),
                        np.zeros((1, 1, n)))
        self.rejoin_arrays = (np.zeros(1), np.zeros((1, n)))
        if self.rejoin is not None:
            self.rejoin.prepare(n)
        self.refresh()
        self.flags = np.array([supervisor is not None, faults is not None,
                               self.rejoin is not None,
                               faults is not None and faults.has_link_torque], dtype=np.int64)
        self.scratch = np.zeros((SCRATCH_ROWS, n))
        self.status = np.zeros(STATUS.size)
        self.sup_log = supervisor_state if supervisor_state is not None else np.zeros(0)
        self.ran_log = controller_ran if controller_ran is not None else np.zeros(0)
        self.run = staged_run_for(self.kernel)

    @staticmethod
    def eligible(cycle: Any) -> bool:
        """Whether a staged run can run ``cycle``: its controller (or the one a
        :class:`~sulpes.safety.rejoin.Rejoin` wraps) is a compiled one whose ``compute`` is its
        kernel, and its supervisor and injector are the package's own (a subclass may do
        anything in Python); an :class:`~sulpes.safety.operator.Operator` of the package's
        supervisor is its supervisor's arrays and a rule the loop applies between blocks."""
        controller = cycle.controller
        inner = controller.inner if type(controller) is Rejoin else controller
        return (isinstance(inner, KernelController)
                and type(inner).compute is KernelController.compute
                and (cycle.supervisor is None or type(cycle.supervisor) is Supervisor
                     or (type(cycle.supervisor) is Operator
                         and type(cycle.supervisor.supervisor) is Supervisor))
                and (cycle.faults is None or type(cycle.faults) is FaultInjector))

    def refresh(self) -> None:
        """Take the controller's, the rejoin's and the supervisor's arrays again (a reset may
        replace them rather than clear them: a user's controller may)."""
        self.kernel_args = tuple(self.inner.kernel_args)
        if self.rejoin is not None:
            self.rejoin_arrays = (self.rejoin.state, self.rejoin.joints)
        supervisor = self.supervisor
        if supervisor is not None:
            self.sup = (supervisor._limits, supervisor._memory, supervisor._scalars,
                        supervisor._reported)

    def record(self, t: float) -> None:
        """Turn the events the last sample's supervisor wrote into its records at ``t`` (and
        let the operator, if any, notice what they did)."""
        supervisor, status = self.supervisor, self.status
        if supervisor is None:
            return
        for table, count, torque in ((0, int(status[_ST.check_events]), None),
                                     (1, int(status[_ST.command_events]),
                                      self.scratch[_WANTED].copy())):
            if count:
                supervisor._codes[:count] = self.codes[table, :count]
                supervisor._record(t, count, torque)
        if self.operator is not None:
            self.operator.noticed(t)

    def next_restart(self) -> float | None:
        """When the next restart is due [s]: the cycle's scheduled one or the operator's."""
        due = [r for r in (self.cycle.resets[0] if self.cycle.resets else None,
                           None if self.operator is None else self.operator.due)
               if r is not None]
        return min(due) if due else None

    def refused(self) -> tuple[np.ndarray, np.ndarray]:
        """The refused sample's (drive, sent) torques."""
        return self.scratch[_DRIVE].copy(), self.scratch[_SENT].copy()


CYCLE_CHOICES = ("compiled", "python")


def cycle_choice() -> str:
    """``SULPES_CYCLE``: ``compiled`` (the default: the staged run where it can run) or
    ``python`` (the Python cycle for every sample).

    Raises:
        ConfigError: Another value.
    """
    value = os.environ.get("SULPES_CYCLE", "").strip().lower() or "compiled"
    if value not in CYCLE_CHOICES:
        raise ConfigError("SULPES_CYCLE", value, f"must be one of {', '.join(CYCLE_CHOICES)}")
    return value

