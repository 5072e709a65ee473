"""The real-time loop: a :class:`~sulpes.controllers.Controller` (and optionally the safety
supervisor) against a :class:`~sulpes.hw.drive.Drive` at a fixed period.

Each cycle k has the absolute deadline ``t0 + k·T``.  The loop sleeps until ``spin`` before it,
then waits actively on the clock to it (:func:`~sulpes.hw.floor.wait_until`), reads the drive,
runs the cycle's pipeline (:class:`~sulpes.safety.cycle.Cycle`, the one that ``simulate`` runs:
fault injection, the supervisor's check, the controller, the supervisor's command, the guard)
and writes the torque; then it hands the drive the time to the next deadline (``Drive.idle``:
the sim backend steps its physics there, in the loop's own thread).  It records into arrays
allocated before the first cycle: the wake-up jitter (wake − deadline), the read→write latency
(wake to write returned), and whether the cycle missed its deadline.

The loop owns the cycle: in this interpreter only the loop's thread runs during a cycle, beside
a watchdog thread that sleeps until the loop's heartbeat could be ``hang_limit`` old (one
wake-up per hang limit, not a poll that takes the GIL every few ms); the timer slack of the
loop's thread is 1 ns during the run.  Just before the run, the same wait runs with nothing in
the cycle for ``floor_duration`` (:func:`~sulpes.hw.floor.empty_loop`), under the same
scheduler: the machine's floor at that moment, kept in :attr:`LoopRun.floor` and ``timing.json``
beside the run's own figures, so that a run's misses can be read against what the machine gave
an empty loop.

Missed-deadline policy (stated, tested):

* a cycle whose command is not written before the next deadline is a **miss**; so is a cycle
  whose read timed out (the drive's data did not come: the last command is written again) and
  a cycle the loop skipped because a whole period had already passed when it woke (the drive
  keeps the last command);
* the last command is held and the miss counted; ``miss_limit`` misses in a row make a
  **protective stop**: quick stop, and the run ends with status ``protective_stop``.

A command that is not finite never reaches the motor (the cycle's guard, the same policy as
``simulate``): the drive is quick-stopped and the run ends with status ``error``, its
:class:`~sulpes.model.plant.NonFiniteCommandError` kept in ``error``.  With a supervisor in
front, a controller's NaN is the supervisor's to handle (a protective stop).

How a run ended (:data:`STATUSES`, :attr:`LoopRun.status`) is decided once, after the loop: a
protective stop of the supervisor (the assist ramped to zero and held there) is the run's
status even when the loop went on to its last cycle or ended later for another reason (a drive
fault, Ctrl-C); only an exception outranks it.  What ended the loop itself is kept apart
(:attr:`LoopRun.loop_status`).

Ctrl-C (``KeyboardInterrupt``), an exception in the controller or the drive, an operator's
:meth:`RealTimeLoop.request_stop`, or a controller that hangs (a watchdog thread sees no cycle
complete for ``hang_periods`` periods) all end in ``drive.quick_stop()``; ``drive.close()``
always runs, and the drive is never left energised.
"""

from __future__ import annotations

import gc
import math
import sys
import threading
import time
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from sulpes.controllers.base import Controller, check_guard_rows, guarded_io
from sulpes.errors import ConfigError, DriveTimeoutError
from sulpes.hw.drive import Drive
from sulpes.hw.floor import (
    FloorRun,
    empty_loop,
    enter_realtime,
    set_timer_slack,
    wait_until,
)
from sulpes.hw.loop_types import STATUS_MEANINGS, STATUSES, LoopParams, LoopRun
from sulpes.hw.loop_work import record_sample, warm_up
from sulpes.hw.outcome import (
    _decide,
    controller_state,
    loop_held,
    timing_summary,
)
from sulpes.model.plant import NonFiniteCommandError
from sulpes.safety.cycle import Cycle
from sulpes.signals import (
    DDTHETA_D,
    DTHETA_D,
    IO_ROWS,
    MOTOR_TORQUE,
    THETA_D,
)
from sulpes.tasks import JointTrajectory

__all__ = ["LoopParams", "LoopRun", "RealTimeLoop", "enter_realtime", "timing_summary",
           "STATUSES", "STATUS_MEANINGS", "loop_held", "controller_state"]


def _stale_sample(t: float, last: float, events: list[dict[str, Any]]) -> None:
    """Record a ``stale_sample`` event where the drive's sample at ``t`` [s] is not newer than
    the last one (``last``; NaN: none): the drive's fault.  The cycle then keeps whole periods
    for the controller's ``dt``."""
    if math.isfinite(last) and t <= last:
        events.append({"t": t, "kind": "stale_sample", "reason": (
            f"the drive's sample is {(last - t) * 1e6:.0f} µs older than the last one; the "
            "controller's dt stays whole periods")})


class RealTimeLoop:
    """Runs ``controller`` against ``drive`` with absolute deadlines.

    Args:
        drive: The drive (opened, enabled and closed by :meth:`run`).
        controller: Any controller; it is reset before the first cycle.
        trajectory: The joint reference θ_d(t); cycle k uses its sample nearest to k·T (held
            after its end).
        params: Rate, duration and policy.
        supervisor: A :class:`~sulpes.safety.Supervisor` between controller and drive, or None.
        faults: A :class:`~sulpes.safety.FaultInjector` (planted faults on the sensors, the
            controller's timing and the drive command), or None.
        supervisor_resets: Times [s] of an operator's restart (they need a supervisor).
        clock: Monotonic clock [s].
        joint_names: The joints' names, for the stop reasons (default: numbered from 1).
        fault_reason: Says why the drive left OPERATION_ENABLED (its own fault record), or
            None; default the drive's ``fault_reason()`` where it has one.
    """

    def __init__(self, drive: Drive, controller: Controller, trajectory: JointTrajectory,
                 params: LoopParams, *, supervisor: Any = None, faults: Any = None,
                 supervisor_resets: Sequence[float] = (),
                 clock: Callable[[], float] = time.perf_counter,
                 joint_names: Sequence[str] | None = None,
                 fault_reason: Callable[[], str | None] | None = None) -> None:
        self.drive = drive
        self.controller = controller
        self.trajectory = trajectory
        self.params = params
        self.supervisor = supervisor
        if faults is not None and getattr(faults, "has_link_torque", False):
            raise ConfigError("faults", [f.kind for f in faults.faults],
                              "link faults (link_torque, resist) act in the plant, which the "
                              "hardware loop does not own",
                              "Plant them in simulation (sulpes.simulate), or leave them out.")
        self.faults = faults
        self.supervisor_resets = tuple(supervisor_resets)
        self.clock = clock
        self.joint_names = tuple(joint_names) if joint_names is not None else None
        self.fault_reason = fault_reason if fault_reason is not None else \
            getattr(drive, "fault_reason", None)
        self._stop_request = threading.Event()
        self._heartbeat = math.inf
        self._hung = threading.Event()
        self._hang_time = math.nan
        self._t0 = math.nan
        self._done = threading.Event()
        self.watchdog_wakes = 0
        """How often the watchdog thread woke during the last run (it sleeps until the loop's
        heartbeat could be ``hang_limit`` old)."""

    def request_stop(self) -> None:
        """An operator's stop: the drive is quick-stopped now, from the calling thread, and
        the loop ends at its next cycle.  Thread-safe."""
        self._stop_request.set()
        self.drive.quick_stop()

    # ----------------------------------------------------------------- watchdog
    def _watch(self) -> None:
        """Sleep until the loop's heartbeat would be ``hang_limit`` old; if it is, the loop
        hangs: quick-stop the drive.  While the loop runs this wakes about once per hang
        limit, so it takes the GIL from the loop that rarely."""
        limit, least = self.params.hang_limit, self.params.hang_check
        wait = limit
        while not self._done.wait(wait):
            self.watchdog_wakes += 1
            now = self.clock()
            age = now - self._heartbeat
            if age > limit:
                self._hang_time = now - self._t0
                self._hung.set()
                self.drive.quick_stop()
                return
            wait = max(limit - age, least)

    # ----------------------------------------------------------------- the loop
    def run(self) -> LoopRun:
        """Open the drive, run every cycle (or until a stop), close the drive.

        Returns the record; ``status`` says how it ended.  A controller or drive exception is
        kept in ``error`` (the drive is stopped and closed first), and Ctrl-C ends the run
        with status ``interrupted``.
        """
        p = self.params
        period, cycles, n = p.period, p.cycles, self.drive.n
        traj = self.trajectory
        traj_dt = float(traj.t[1] - traj.t[0]) if len(traj) > 1 else period
        last_index = len(traj) - 1
        # Everything the loop writes is allocated here, before the first cycle.
        deadline_rel = period * np.arange(cycles)
        # Cycle k's reference sample: the one nearest to k·T, held after the trajectory's end.
        ref_index = [min(round(k * period / traj_dt), last_index) for k in range(cycles)]
        jitter = np.full(cycles, np.nan)
        latency = np.full(cycles, np.nan)
        busy = np.full(cycles, np.nan)
        missed = np.zeros(cycles, dtype=bool)
        ran = np.zeros(cycles, dtype=bool)
        meas = {k: np.full((cycles, n), np.nan) for k in
                ("theta_motor", "dtheta_motor", "theta_link", "dtheta_link", "spring_torque",
                 "applied_torque", "sample_time")}
        meas_t = np.full(cycles, np.nan)
        command = np.full((cycles, n), np.nan)
        drive_command = np.full((cycles, n), np.nan)
        ref = {k: np.full((cycles, n), np.nan) for k in ("theta", "dtheta", "ddtheta")}
        sup_state = np.full(cycles, -1, dtype=np.int8)
        diagnostics: dict[str, np.ndarray] = {}
        controller = self.controller
        names = tuple(controller.diagnostic_names)
        io_rows = IO_ROWS + len(names)
        io_buffer, io = guarded_io(io_rows, n)
        cycle = Cycle(controller, supervisor=self.supervisor, faults=self.faults,
                      resets=self.supervisor_resets,
                      sample_tolerance=p.sample_tolerance if self.drive.sample_times else None)
        if self.faults is not None:
            diagnostics["controller_ran"] = np.full(cycles, np.nan)
        events: list[dict[str, Any]] = []
        status, reason = "completed", ""
        error: BaseException | None = None
        stop_time = math.nan
        k = 0
        scheduled = 0
        threads: list[str] = []
        next_index, next_reference = 0, traj.reference(ref_index[0])
        consecutive = 0
        skipped = 0   # periods since the last cycle that ran the pipeline (the controller's dt)
        last_cmd: np.ndarray | None = None
        taken = math.nan  # when the last sample the pipeline ran on was taken [s]
        held = np.zeros(n)
        clock = self.clock
        sup = self.supervisor
        watchdog = threading.Thread(target=self._watch, name="sulpes-hw-watchdog",
                                    daemon=True)
        scheduler, restore_scheduler = enter_realtime(p.realtime)
        switch = sys.getswitchinterval()
        sys.setswitchinterval(p.switch_interval)
        slack = set_timer_slack(1)

        def restore() -> None:
            if slack is not None:
                set_timer_slack(slack)
            sys.setswitchinterval(switch)
            restore_scheduler()

        gc_enabled = gc.isenabled()
        gc.collect()
        floor: FloorRun | None = None
        try:
            if p.floor_cycles:
                # The machine's floor at this moment: the same wait, nothing in the cycle.
                gc.disable()
                try:
                    floor = empty_loop(p.rate_hz, p.floor_cycles / p.rate_hz, spin=p.spin,
                                       miss_limit=p.miss_limit, clock=clock,
                                       start_delay=p.start_delay)
                finally:
                    if gc_enabled:
                        gc.enable()
            self.drive.open(period)
        except BaseException:
            restore()
            raise
        # No collector pauses inside the loop: everything it writes is preallocated.
        gc.disable()
        try:
            for key, value in warm_up(controller, traj, period, n, sup).items():
                # The diagnostics' arrays too: allocating them in the first cycle (MBs for a
                # long run) would make it late.
                diagnostics[key] = np.full((cycles, *np.shape(value)), np.nan)
            for key in names:
                diagnostics[key] = np.full((cycles, n), np.nan)
            controller.reset()
            self._t0 = t0 = clock() + p.start_delay
            self.drive.enable(t0)
            self._heartbeat = t0
            self.watchdog_wakes = 0
            watchdog.start()
            threads = [t.name for t in threading.enumerate()]
            spin = p.spin
            for k in range(cycles):
                deadline = t0 + k * period
                wake = wait_until(deadline, spin, clock)
                if self._stop_request.is_set():
                    status, reason = "operator_stop", "operator stop requested"
                    stop_time = wake - t0
                    break
                if self._hung.is_set():
                    status, reason = "controller_hang", (
                        f"no cycle completed for {p.hang_limit * 1e3:.0f} ms; the watchdog "
                        f"quick-stopped the drive at {self._hang_time:.4f} s")
                    stop_time = self._hang_time
                    break
                scheduled = k + 1
                if wake - deadline >= period:
                    # The whole period is gone: skip it, the drive holds its last command.
                    missed[k] = True
                    consecutive += 1
                    skipped += 1
                    self._heartbeat = clock()
                    if consecutive >= p.miss_limit:
                        status, reason = "protective_stop", (
                            f"{consecutive} missed deadlines in a row (the loop woke "
                            f"{(wake - deadline) * 1e3:.2f} ms late)")
                        stop_time = wake - t0
                        self.drive.quick_stop()
                        break
                    continue
                try:
                    m = self.drive.read()
                except DriveTimeoutError as err:
                    missed[k] = True
                    consecutive += 1
                    skipped += 1
                    jitter[k] = wake - deadline
                    if last_cmd is not None:
                        self.drive.write(last_cmd)
                    latency[k] = clock() - wake
                    self._heartbeat = clock()
                    events.append({"t": wake - t0, "kind": "read_timeout", "reason": str(err)})
                    if consecutive >= p.miss_limit:
                        status, reason = "protective_stop", (
                            f"{consecutive} missed deadlines in a row (drive not answering: "
                            f"{err})")
                        stop_time = clock() - t0
                        self.drive.quick_stop()
                        break
                    continue
                if not self.drive.operating:
                    status, reason = "drive_fault", self._fault_reason()
                    stop_time = clock() - t0
                    self.drive.quick_stop()
                    break
                # The reference at the instant the sample was taken: a read that came late
                # (the loop woke late, so the SYNC did) sees the arm later than k·T, and the
                # error against θ_d(k·T) would jump by θ̇_d times the lateness.
                j = min(max(round(m.t / traj_dt), 0), last_index)
                reference = next_reference if next_index == j else traj.reference(j)
                io[THETA_D], io[DTHETA_D], io[DDTHETA_D] = \
                    reference.theta, reference.dtheta, reference.ddtheta
                _stale_sample(m.t, taken, events)
                taken = m.t
                try:
                    out, drive_out, cdiag, ctrl_ran = cycle(m.t, period, io, m, held,
                                                            skipped)
                    skipped = 0
                except NonFiniteCommandError:
                    # The guard: nothing is written; the drive is quick-stopped below.
                    record_sample(k, m.t, io, meas, meas_t)
                    command[k] = io[MOTOR_TORQUE]
                    raise
                wanted = io[MOTOR_TORQUE].copy()
                if sup is not None:
                    sup_state[k] = sup.state
                # ``out`` is what the supervisor (or controller) sent, logged as the drive
                # command; ``drive_out`` is what a planted drive fault makes of it.
                held = drive_out
                self.drive.write(drive_out)
                done = clock()
                self._heartbeat = done
                last_cmd = drive_out
                ran[k] = True
                jitter[k] = wake - deadline
                latency[k] = done - wake
                late = done > deadline + period
                if late:
                    missed[k] = True
                if missed[k]:
                    consecutive += 1
                else:
                    consecutive = 0
                record_sample(k, m.t, io, meas, meas_t)
                command[k] = wanted
                drive_command[k] = out
                ref["theta"][k], ref["dtheta"][k], ref["ddtheta"][k] = \
                    reference.theta, reference.dtheta, reference.ddtheta
                for row, key in enumerate(names, start=IO_ROWS):
                    diagnostics[key][k] = io[row]
                if cdiag:
                    for key, value in cdiag.items():
                        if key not in diagnostics:
                            diagnostics[key] = np.full((cycles, *np.shape(value)), np.nan)
                        diagnostics[key][k] = value
                if self.faults is not None:
                    diagnostics["controller_ran"][k] = 1.0 if ctrl_ran else 0.0
                if consecutive >= p.miss_limit:
                    status, reason = "protective_stop", f"{consecutive} missed deadlines in a row"
                    stop_time = done - t0
                    self.drive.quick_stop()
                    break
                self.drive.idle(deadline + period)
                if k + 1 < cycles:
                    # The next cycle's reference, built in the slack rather than in its cycle.
                    next_index = ref_index[k + 1]
                    next_reference = traj.reference(next_index)
                self._heartbeat = idle_end = clock()
                busy[k] = idle_end - wake
        except KeyboardInterrupt:
            status, reason = "interrupted", "Ctrl-C"
            stop_time = clock() - self._t0
            self.drive.quick_stop()
        except BaseException as err:  # the drive is stopped whatever went wrong
            status, reason = "error", f"{type(err).__name__}: {err}"
            stop_time = clock() - self._t0
            error = err
            self.drive.quick_stop()
        finally:
            self._done.set()
            if watchdog.is_alive():
                watchdog.join(timeout=1.0)
            try:
                self.drive.close()
            finally:
                if gc_enabled:
                    gc.enable()
                restore()
        check_guard_rows(io_buffer, io_rows, controller)  # a kernel wrote only its own rows
        if status != "completed":
            events.append({"t": stop_time, "kind": status, "reason": reason})
        measurement = {"t": meas_t, **meas}
        run = LoopRun(params=p, status=status, reason=reason,
                      cycles_run=scheduled,
                      deadline=deadline_rel, jitter=jitter, latency=latency, busy=busy,
                      missed=missed,
                      ran=ran, measurement=measurement, command=command,
                      drive_command=drive_command, reference=ref, diagnostics=diagnostics,
                      events=events, stop_time=stop_time, error=error, scheduler=scheduler,
                      loop_status=status, loop_reason=reason,
                      supervisor_state=sup_state if sup is not None else None,
                      supervisor_events=[e.as_dict() for e in sup.events] if sup is not None
                      else [], controller_name=str(getattr(self.controller, "name", "")),
                      floor=floor, threads=threads, watchdog_wakes=self.watchdog_wakes)
        _decide(run, self.joint_names)
        return run

    def _fault_reason(self) -> str:
        """Why the drive left OPERATION_ENABLED, as the drive reports it."""
        told: str | None = None
        if self.fault_reason is not None:
            try:
                told = self.fault_reason()
            except Exception as err:  # the reason is a report; the stop must go on
                told = f"(its fault record could not be read: {err})"
        return "the drive left OPERATION_ENABLED" + (f": {told}" if told else "")
