"""One control cycle, written once: the pipeline that :func:`~sulpes.sim.loop.simulate` (every
sample with Python stages), its batches, the soak, the fault campaign and the real-time loop
(:class:`~sulpes.hw.runtime.RealTimeLoop`) all run.

The stages, in order (SPEC §1's loop, with the safety layer of ``docs/FAULTS.md`` around it):

1. **fault injection, sensors** — the true sample as the faulty sensors deliver it
   (:meth:`~sulpes.safety.faults.FaultInjector.corrupt`);
2. **supervisor check** — the sensor monitors; what the controller is given
   (:meth:`~sulpes.safety.supervisor.Supervisor.check`); an operator's restart, due at this
   cycle, resets the supervisor and the controller first;
3. **controller** — :meth:`~sulpes.controllers.Controller.compute` on the I/O array (rows
   :data:`~sulpes.signals.IO_SIGNALS`), its one entry; a timing fault may skip it (and so
   may the real-time loop, for a period that was gone when it woke).  Its ``dt`` is the
   time since it last ran, in whole periods (the periods the cycle did not run it, and those
   the loop says it ``skipped``): the time over which its last command was held, which its
   differences and integrals (UPPAC's TDE (10), the admittance (7), the adaptive laws) span.
   With a ``sample_tolerance`` (the real-time loop's), a sample whose time since the one the
   controller last ran on is off that by more than the tolerance (the loop woke late, so the
   read and the SYNC came late) gives the time that really passed instead;
4. **supervisor command** — limits, monitors on the controller, protective stop and hold
   (:meth:`~sulpes.safety.supervisor.Supervisor.command`);
5. **fault injection, drive** — what the faulty drive makes of the command
   (:meth:`~sulpes.safety.faults.FaultInjector.actuate`);
6. **the guard** — one policy for a command that is not finite, everywhere: it never reaches a
   motor.  The run ends with :class:`~sulpes.model.plant.NonFiniteCommandError` (built by
   :func:`non_finite_command`): ``simulate`` raises it with the log up to the refused sample,
   the real-time loop quick-stops the drive and ends with status ``error``, the error kept.
   With a supervisor in front, a controller's NaN is the supervisor's to handle (it stops), so
   only a fault planted after the supervisor can reach the guard.

A cycle's input is the true measurement and the I/O array with its reference rows filled; its
output is what the supervisor (or the controller) sent, what reaches the drive, a plain
controller's diagnostics and whether the controller ran.  A compiled run with none of these
stages does the same in its kernel (:func:`~sulpes.sim.ticks.actuate` is the guard there).
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from typing import Any

import numpy as np

from sulpes.controllers.base import Controller
from sulpes.errors import ConfigError
from sulpes.model.plant import NonFiniteCommandError
from sulpes.signals import (
    APPLIED,
    ASSIST_TORQUE,
    DTHETA_L,
    DTHETA_M,
    MOTOR_TORQUE,
    SAMPLE_TIME,
    TAU_S,
    THETA_L,
    THETA_M,
    Measurement,
)

__all__ = ["Cycle", "non_finite_command"]


def non_finite_command(drive: Any, t: float, sent: Any = None) -> NonFiniteCommandError:
    """The error that ends a run whose command to the drive is NaN or infinite (the guard's
    one message, in simulation and on hardware).  It keeps the refused command (``drive``) and
    what the supervisor or controller sent (``sent``; the same without a fault injector), so
    that a loop can log the refused sample."""
    drive = np.array(drive, dtype=float)
    error = NonFiniteCommandError(
        f"Motor torque command {drive.tolist()} at t = {t:.6f} s is not finite; the drive "
        "refuses it. Check the controller (or put a supervisor in front of it).")
    error.drive = drive
    error.sent = drive if sent is None else np.array(sent, dtype=float)
    return error


def _write_sample(io: np.ndarray, m: Measurement) -> None:
    io[THETA_L], io[DTHETA_L] = m.theta_link, m.dtheta_link
    io[THETA_M], io[DTHETA_M] = m.theta_motor, m.dtheta_motor
    io[TAU_S] = m.spring_torque
    io[APPLIED] = math.nan if m.applied_torque is None else m.applied_torque
    io[SAMPLE_TIME] = m.taken


class Cycle:
    """The per-cycle pipeline for one controller, with an optional supervisor and fault
    injector (see the module's docstring for the stages).

    Args:
        controller: Any controller (its :meth:`~sulpes.controllers.Controller.compute` runs).
        supervisor: A :class:`~sulpes.safety.Supervisor`, an
            :class:`~sulpes.safety.Operator` (a supervisor with a scripted restart: its
            ``restart_due(t)``, asked before each check, restarts the controller's ``dt`` as a
            reset does), or None.
        faults: A :class:`~sulpes.safety.FaultInjector`, or None.
        resets: Times [s] of an operator's restart (each resets the supervisor and the
            controller at the first cycle at or after it); they need a supervisor.
        sample_tolerance: How far [share of the period] the time between the samples the
            controller runs on may lie from its whole periods and still count as those
            periods; beyond it the controller's ``dt`` is the time that passed.  None (in
            ``simulate``, whose samples lie on the grid): whole periods always.
    """

    def __init__(self, controller: Controller, *, supervisor: Any = None, faults: Any = None,
                 resets: Iterable[float] = (), sample_tolerance: float | None = None) -> None:
        self.controller = controller
        self.supervisor = supervisor
        self.faults = faults
        self.resets = sorted(float(r) for r in resets)
        if not all(math.isfinite(r) for r in self.resets):
            raise ConfigError("supervisor_resets", self.resets, "must be finite times [s]")
        self._idle = 0
        """Periods since the controller last ran, less one (those it was not run in)."""
        self.sample_tolerance = sample_tolerance
        self._ran_at = math.nan
        """When the sample the controller last ran on was taken [s] (NaN: none since the
        start or a restart)."""
        if self.resets and supervisor is None:
            raise ConfigError("supervisor_resets", self.resets, "a restart resets the "
                              "supervisor, and there is none", "Give a supervisor, or no "
                              "resets.")

    def _dt(self, t: float, period: float, skipped: int) -> float:
        """The controller's ``dt`` for a sample at ``t`` (and remember ``t``): the periods since
        it last ran, or the time that passed where that is off them by more than
        :attr:`sample_tolerance`."""
        dt = period * (1 + self._idle + skipped)
        last, self._ran_at = self._ran_at, t
        if self.sample_tolerance is not None and math.isfinite(last):
            elapsed = t - last
            if elapsed > 0.0 and abs(elapsed - dt) > self.sample_tolerance * period:
                dt = elapsed
        return dt

    def __call__(self, t: float, period: float, io: np.ndarray, true: Measurement | None,
                 held: np.ndarray, skipped: int = 0
                 ) -> tuple[np.ndarray, np.ndarray, dict[str, Any] | None, bool]:
        """Run one cycle at time ``t`` [s] for a period ``period`` [s].

        Args:
            io: The controller's I/O array; its reference rows are filled, and so are its
                measurement rows when ``true`` is None.
            true: The true sample, or None to take it from ``io``'s measurement rows.
            held: What the drive applies now (a skipped controller with no supervisor leaves
                it).
            skipped: Periods since the last call in which the loop ran no cycle at all (the
                real-time loop's skipped and timed-out cycles); with the periods in which this
                cycle did not run the controller they make its ``dt``: ``period`` × (1 + both).

        Returns:
            ``(sent, drive, diagnostics, ran)``: what the supervisor (or the controller) sent,
            what reaches the drive after the fault injector, a plain controller's diagnostics
            (None for a compiled one) and whether the controller ran.

        Raises:
            NonFiniteCommandError: The command reaching the drive is not finite (the guard).
        """
        controller, supervisor, faults = self.controller, self.supervisor, self.faults
        if supervisor is None and faults is None:
            if true is not None:
                _write_sample(io, true)
            diagnostics = controller.compute(io, t, self._dt(t, period, skipped))
            self._idle = 0
            sent = io[MOTOR_TORQUE].copy()
            if not np.isfinite(sent).all():
                raise non_finite_command(sent, t)
            return sent, sent, diagnostics, True
        if true is None:
            true = Measurement.of_io(io, t)
        seen = true if faults is None else faults.corrupt(true)
        if supervisor is not None:
            resets = self.resets
            while resets and resets[0] <= t + 1e-12:
                supervisor.reset(resets.pop(0))  # an operator's restart: both start afresh
                controller.reset()
                self._idle = skipped = 0
                self._ran_at = math.nan
            restart_due = getattr(supervisor, "restart_due", None)  # a scripted operator's
            if restart_due is not None and restart_due(t):
                self._idle = skipped = 0
                self._ran_at = math.nan
            seen = supervisor.check(seen, period)
        _write_sample(io, seen)
        runs = faults is None or faults.controller_runs(t)
        diagnostics = None
        assist: np.ndarray | None = None
        wanted: np.ndarray | None = None
        if runs:
            diagnostics = controller.compute(io, t, self._dt(t, period, skipped))
            self._idle = 0
            wanted = io[MOTOR_TORQUE].copy()
            if not np.all(np.isnan(io[ASSIST_TORQUE])):
                assist = io[ASSIST_TORQUE].copy()
        else:
            self._idle += 1 + skipped
            io[MOTOR_TORQUE] = math.nan
            io[ASSIST_TORQUE] = math.nan
        if supervisor is not None:
            sent = np.asarray(supervisor.command(t, period, wanted, seen, assist), dtype=float)
        else:
            sent = wanted if wanted is not None else np.array(held, dtype=float)
        drive = sent if faults is None else np.asarray(faults.actuate(t, sent), dtype=float)
        sent = np.ascontiguousarray(sent, dtype=float)
        drive = np.ascontiguousarray(drive, dtype=float)
        if not np.isfinite(drive).all():
            raise non_finite_command(drive, t, sent)
        return sent, drive, diagnostics, runs
