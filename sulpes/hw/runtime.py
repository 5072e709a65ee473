"""The real-time loop: a :class:`~sulpes.controllers.Controller` (and optionally the safety
supervisor) against a :class:`~sulpes.hw.drive.Drive` at a fixed period.

Each cycle k has the absolute deadline ``t0 + k·T``.  The loop sleeps until ``spin`` before it,
then waits actively on the clock to it (:func:`~sulpes.hw.floor.wait_until`), reads the drive,
runs the supervisor's check, the controller and the supervisor's command shaping, and writes the
torque; then it hands the drive the time to the next deadline (``Drive.idle``: the sim backend
steps its physics there, in the loop's own thread).  It records into arrays allocated before
the first cycle: the wake-up jitter (wake − deadline), the read→write latency (wake to write
returned), and whether the cycle missed its deadline.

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
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from sulpes.controllers.base import Controller
from sulpes.errors import ConfigError, DriveTimeoutError
from sulpes.hw.drive import Drive
from sulpes.hw.floor import (
    FloorRun,
    empty_loop,
    enter_realtime,
    percentiles,
    set_timer_slack,
    timing_figures,
    wait_until,
)
from sulpes.safety.supervisor import NORMAL, STOPPED
from sulpes.signals import Measurement, Reference
from sulpes.task import JointTrajectory

__all__ = ["LoopParams", "LoopRun", "RealTimeLoop", "enter_realtime", "timing_summary",
           "STATUSES", "STATUS_MEANINGS", "loop_held"]

STATUS_MEANINGS: dict[str, str] = {
    "completed": "every cycle ran, with no protective stop, no drive fault and no error",
    "protective_stop": "a protective stop: the supervisor's (its event kind, joint and reason; "
                       "the assist ramped to zero and was held there) or the loop's own "
                       "(miss_limit missed deadlines in a row: quick stop); `stop.by` says "
                       "which",
    "drive_fault": "the drive left OPERATION_ENABLED by itself (its watchdog, a fault); the "
                   "reason is the drive's",
    "controller_hang": "no cycle completed for the hang limit; the loop's watchdog "
                       "quick-stopped the drive",
    "operator_stop": "an operator's stop (RealTimeLoop.request_stop)",
    "interrupted": "Ctrl-C",
    "error": "an exception in the controller or the drive (kept in LoopRun.error)",
}
"""Every status a run can end with, and what it means."""
STATUSES = tuple(STATUS_MEANINGS)
"""How a run can end (the keys of :data:`STATUS_MEANINGS`)."""
_STOPPED_BY = {"protective_stop": "loop", "drive_fault": "drive", "controller_hang": "loop",
               "operator_stop": "operator", "interrupted": "operator", "error": "error"}
"""Who ended the loop, by loop status."""
_STOP_KIND = {"protective_stop": "missed_deadlines", "drive_fault": "drive_fault",
              "controller_hang": "controller_hang", "operator_stop": "operator_stop",
              "interrupted": "ctrl_c", "error": "error"}


@dataclass(frozen=True)
class LoopParams:
    """Timing of the loop."""

    rate_hz: float
    """Control rate 1/T [Hz]."""
    duration: float
    """Run length [s]; cycles = round(duration · rate)."""
    miss_limit: int = 3
    """Missed deadlines in a row that make a protective stop (N of the policy); 3 matches the
    drive watchdog's 3 periods, so the loop stops before the drive has to."""
    spin: float = 250e-6
    """Active wait before each deadline [s]: the OS sleep overshoots by its timer slack and by
    the scheduler's wake-up latency (tens to hundreds of µs on a loaded machine); a wake-up
    that late is still on time."""
    hang_periods: int = 10
    """Periods without a completed cycle after which the loop's watchdog thread quick-stops
    the drive (a hung controller).  The drive's own watchdog (3 periods) acts first; this one
    is the loop's second line, and it is longer so that a scheduler stall of a few ms on a
    shared machine is not taken for a hang."""
    hang_min: float = 0.05
    """... and at least this long [s]: bare sleep loops on a loaded shared machine stall for
    up to ~14 ms (``python -m sulpes.hw.floor``)."""
    hang_check: float = 2e-3
    """The least time the watchdog thread sleeps between two looks [s].  It sleeps until the
    loop's last heartbeat would be ``hang_limit`` old (at most this much later), so it wakes
    about once per hang limit while the loop runs, and it adds at most this to the detection
    time."""
    start_delay: float = 5e-3
    """Time from enabling the drive to the first deadline [s]."""
    switch_interval: float = 1e-4
    """The interpreter's thread switch interval during the run [s] (``sys.setswitchinterval``;
    Python's default is 5 ms): how long a thread that has data (a CAN frame, the watchdog) may
    wait for another that holds the GIL."""
    realtime: int = 0
    """SCHED_FIFO priority (1-99) for the loop's threads (and the drive's, which are started
    after it is set); 0 keeps the normal scheduler.  Needs root or CAP_SYS_NICE; where it is
    refused the run goes on and ``timing.json`` says so."""
    floor_duration: float = 10.0
    """Length of the empty loop measured just before the run [s] (at most the run's
    ``duration``; 0: none): the floor the run's misses are read against."""

    def __post_init__(self) -> None:
        for key in ("rate_hz", "duration"):
            value = getattr(self, key)
            if not (math.isfinite(value) and value > 0):
                raise ConfigError(f"hw.{key}", value, "must be finite and > 0")
        if self.rate_hz > 20000:
            raise ConfigError("hw.rate_hz", self.rate_hz, "above 20 kHz is not plausible for "
                              "a Python loop", "Use at most 20000 Hz.")
        for key in ("miss_limit", "hang_periods"):
            value = getattr(self, key)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ConfigError(f"hw.{key}", value, "must be a whole number >= 1")
        if isinstance(self.realtime, bool) or not isinstance(self.realtime, int) \
                or not 0 <= self.realtime <= 99:
            raise ConfigError("hw.realtime", self.realtime, "must be a whole number in 0 … 99")
        if not (math.isfinite(self.switch_interval) and self.switch_interval > 0):
            raise ConfigError("hw.switch_interval", self.switch_interval,
                              "must be finite and > 0")
        for key in ("spin", "hang_check", "start_delay", "hang_min", "floor_duration"):
            value = getattr(self, key)
            if not (math.isfinite(value) and value >= 0):
                raise ConfigError(f"hw.{key}", value, "must be finite and >= 0")

    @property
    def period(self) -> float:
        """T [s]."""
        return 1.0 / self.rate_hz

    @property
    def cycles(self) -> int:
        return max(round(self.duration * self.rate_hz), 1)

    def hang_detection_time(self) -> float:
        """Worst time from a controller hanging to the watchdog's quick stop [s]: the hang
        limit, one check interval, and one interpreter switch interval (the watchdog thread
        needs the GIL)."""
        return self.hang_limit + self.hang_check + self.switch_interval

    @property
    def hang_limit(self) -> float:
        """Time without a completed cycle that counts as a hang [s]."""
        return max(self.hang_periods * self.period, self.hang_min)

    @property
    def floor_cycles(self) -> int:
        """Cycles of the empty loop before the run (0: none)."""
        return round(min(self.floor_duration, self.duration) * self.rate_hz)


@dataclass
class LoopRun:
    """What a run recorded; per-cycle arrays have one entry per scheduled cycle (N)."""

    params: LoopParams
    status: str
    """How the run ended, one of :data:`STATUSES`: a protective stop of the supervisor
    outranks what ended the loop (``loop_status``); an exception outranks both."""
    reason: str
    """What ended it, in words: the supervisor's stop kind, joint and reason, the missed
    deadlines, the drive's fault, the exception; ``all N cycles`` for a completed run."""
    cycles_run: int
    """Cycles scheduled before the loop ended (ran or skipped)."""
    deadline: np.ndarray
    """Scheduled instant of each cycle, relative to t0 [s], shape (N,)."""
    jitter: np.ndarray
    """Wake-up minus deadline [s] (NaN for skipped cycles)."""
    latency: np.ndarray
    """Wake-up to write returned [s] (NaN for skipped cycles)."""
    busy: np.ndarray
    """Wake-up to the end of the cycle's work, the drive's ``idle`` (the sim backend's physics)
    included [s]: the share of the period the loop used (NaN where the cycle did not run to
    its end)."""
    missed: np.ndarray
    """Whether the cycle missed its deadline, bool (N,)."""
    ran: np.ndarray
    """Whether the controller ran in this cycle, bool (N,)."""
    measurement: dict[str, np.ndarray]
    """What the drive reported: ``t``, ``theta_motor``, ``dtheta_motor``, ``theta_link``,
    ``dtheta_link``, ``spring_torque``, ``applied_torque``; (N, n) arrays."""
    command: np.ndarray
    """The controller's motor torque [N·m], (N, n)."""
    drive_command: np.ndarray
    """What was written to the drive (after the supervisor) [N·m], (N, n)."""
    reference: dict[str, np.ndarray]
    """θ_d, θ̇_d, θ̈_d of each cycle, (N, n)."""
    diagnostics: dict[str, np.ndarray] = field(default_factory=dict)
    """The controller's logged internal signals (first seen shape), (N, ...)."""
    events: list[dict[str, Any]] = field(default_factory=list)
    """Loop events: misses in a row, stops, with the clock time since t0 [s]."""
    stop_time: float = math.nan
    """When the loop asked the drive to stop, since t0 [s] (NaN: never)."""
    error: BaseException | None = None
    scheduler: str = "normal"
    """The scheduler the loop ran under (``SCHED_FIFO 50``, ``normal``, or why FIFO was
    refused)."""
    loop_status: str = ""
    """What ended the loop's cycles (one of :data:`STATUSES`; ``completed``: all of them)."""
    loop_reason: str = ""
    supervisor_state: np.ndarray | None = None
    """The supervisor's state after each cycle's command (0 normal, 1 stopping, 2 stopped;
    −1 where the controller did not run), (N,) int8; None without a supervisor."""
    supervisor_events: list[dict[str, Any]] = field(default_factory=list)
    """The supervisor's events (``t``, ``kind``, ``joint`` (index), ``reason``)."""
    stop: dict[str, Any] | None = None
    """The first stop: ``by`` (``supervisor``, ``loop``, ``drive``, ``operator``, ``error``),
    ``kind`` (the supervisor's event kind, or ``missed_deadlines``, ``drive_fault``,
    ``controller_hang``, ``operator_stop``, ``ctrl_c``, ``error``), ``t_s`` (since t0),
    ``reason``; for the supervisor also ``joint``, ``joint_name``, ``assist_zero_s`` (when the
    command reached zero) and ``reset_s``.  None for a completed run."""
    assist_held_s: float = 0.0
    """Of the planned duration, the time without assist [s]: from a protective stop of the
    supervisor (to its reset, if one came), and from an early end of the loop, to the planned
    end; one period's resolution."""
    controller_name: str = ""
    floor: FloorRun | None = None
    """The empty loop measured just before the run (same rate, wait and scheduler), or None
    (``floor_duration`` 0)."""
    threads: list[str] = field(default_factory=list)
    """The Python threads alive in this interpreter while the loop ran (names)."""
    watchdog_wakes: int = 0
    """How often the loop's watchdog thread woke (each wake-up takes the GIL once)."""

    @property
    def missed_count(self) -> int:
        return int(np.sum(self.missed[:self.cycles_run]))

    @property
    def held(self) -> bool:
        """The run held: every cycle ran, no protective stop, no drive fault, no error."""
        return (self.status == "completed" and self.loop_status == "completed"
                and self.stop is None and self.cycles_run == self.params.cycles
                and self.assist_held_s == 0.0)


def timing_summary(run: LoopRun, bins: int = 40) -> dict[str, Any]:
    """The ``timing.json`` document: rate, cycles, misses, latency and jitter percentiles
    [µs] and their histograms (bin edges in µs, counts)."""
    count = run.cycles_run
    latency_us = run.latency[:count] * 1e6
    jitter_us = run.jitter[:count] * 1e6

    def histogram(values: np.ndarray) -> dict[str, list[float]]:
        finite = values[np.isfinite(values)]
        if finite.size == 0:
            return {"edges_us": [], "counts": []}
        counts, edges = np.histogram(finite, bins=bins)
        return {"edges_us": [float(e) for e in edges], "counts": [int(c) for c in counts]}

    p = run.params
    figures = timing_figures(run.jitter[:count], run.latency[:count], run.missed[:count],
                             p.miss_limit)
    floor: dict[str, Any] | None = None
    versus: dict[str, Any] | None = None
    if run.floor is not None:
        fl = run.floor
        floor = {"duration_s": len(fl.missed) / fl.rate_hz,
                 **timing_figures(fl.jitter, fl.latency, fl.missed, fl.miss_limit),
                 "histogram": {"latency": histogram(fl.latency * 1e6),
                               "jitter": histogram(fl.jitter * 1e6)}}
        if count and floor["cycles"]:
            extra = figures["missed_per_10k"] - floor["missed_per_10k"]
            versus = {"extra_missed_per_10k": extra,
                      "within_1_per_10k": bool(extra <= 1.0),
                      "extra_latency_p99_us": _difference(figures["latency_us"]["p99"],
                                                          floor["latency_us"]["p99"])}
    summary = {
        "rate_hz": p.rate_hz,
        "period_us": p.period * 1e6,
        "cycles": count,
        "cycles_planned": p.cycles,
        "missed": run.missed_count,
        "missed_per_10k": figures["missed_per_10k"],
        "longest_miss_run": figures["longest_miss_run"],
        "miss_runs_at_limit": figures["miss_runs_at_limit"],
        "controller_ran": int(np.sum(run.ran[:count])),
        "latency_us": figures["latency_us"],
        "jitter_us": figures["jitter_us"],
        "busy_us": percentiles(run.busy[:count] * 1e6),
        "watchdog_wakes": run.watchdog_wakes,
        "histogram": {"latency": histogram(latency_us), "jitter": histogram(jitter_us)},
        "floor": floor,
        "versus_floor": versus,
        "status": run.status,
        "reason": run.reason,
        "stop": run.stop,
        "loop_end": {"status": run.loop_status, "reason": run.loop_reason,
                     "t_s": _finite_or_none(run.stop_time)},
        "assist_held_s": run.assist_held_s,
        "supervisor": _supervisor_summary(run),
        "controller": controller_state(run),
        "scheduler": run.scheduler,
        "spin_us": p.spin * 1e6,
        "python_threads": run.threads,
    }
    summary["held"] = loop_held(summary)
    return summary


def _difference(a: float | None, b: float | None) -> float | None:
    return None if a is None or b is None else a - b


def loop_held(timing: dict[str, Any]) -> bool:
    """Whether a run (its ``timing.json`` document) held: it completed every planned cycle
    with no protective stop, no drive fault and no error, and the assist was never held at
    zero.  A document that lacks any of the keys this needs did not prove it: False."""
    try:
        return bool(timing["status"] == "completed"
                    and timing["loop_end"]["status"] == "completed"
                    and timing["stop"] is None
                    and timing["cycles"] == timing["cycles_planned"]
                    and timing["assist_held_s"] == 0)
    except (KeyError, TypeError):
        return False


def _finite_or_none(value: float) -> float | None:
    return float(value) if math.isfinite(value) else None


def _supervisor_summary(run: LoopRun) -> dict[str, Any] | None:
    if run.supervisor_state is None:
        return None
    ran = run.supervisor_state[:run.cycles_run]
    ran = ran[ran >= 0]
    names = ("normal", "stopping", "stopped")
    kinds = [e["kind"] for e in run.supervisor_events]
    return {"state_at_end": names[int(ran[-1])] if ran.size else None,
            "stops": kinds.count("stop"), "resets": kinds.count("reset"),
            "events": len(kinds)}


def controller_state(run: LoopRun) -> dict[str, Any]:
    """The controller at the end of the run: whether it ran, its last command, and what it
    reports of its constraints (the funnel ratio from ``z1``, ``mu_zl``, ``mu_zu``; its
    cumulative ``guard_events``), over the cycles where it ran."""
    rows = np.nonzero(run.ran[:run.cycles_run])[0]
    state: dict[str, Any] = {"name": run.controller_name, "ran": bool(rows.size),
                             "cycles_ran": int(rows.size)}
    if not rows.size:
        state.update(last_command=None, last_command_finite=None, nonfinite_commands=0)
        return state
    commands = run.command[rows]
    last = commands[-1]
    finite = np.all(np.isfinite(commands), axis=1)
    state.update(last_command=[_finite_or_none(float(v)) for v in last],
                 last_command_finite=bool(finite[-1]),
                 nonfinite_commands=int(np.sum(~finite)))
    d = run.diagnostics
    if all(key in d for key in ("z1", "mu_zl", "mu_zu")) \
            and d["z1"].ndim == 2 and d["z1"].shape == d["mu_zl"].shape == d["mu_zu"].shape:
        z1, lower, upper = d["z1"][rows], d["mu_zl"][rows], d["mu_zu"][rows]
        with np.errstate(divide="ignore", invalid="ignore"):
            ratio = np.where(z1 >= 0, z1 / upper, -z1 / lower)
        outside = np.nonzero(np.any(ratio >= 1, axis=1))[0]

        def joints(values: np.ndarray) -> list[float | None]:
            return [_finite_or_none(float(v)) for v in values]

        peak = np.max(np.where(np.isnan(ratio), -np.inf, ratio), axis=0)
        state["funnel"] = {
            "ratio_last": joints(ratio[-1]), "ratio_max": joints(peak),
            "first_exit_s": float(run.deadline[rows[outside[0]]]) if outside.size else None}
    if "guard_events" in d:
        last_guards = np.asarray(d["guard_events"][rows[-1]], dtype=float)
        state["guard_events"] = int(np.nansum(last_guards))
    return state


class RealTimeLoop:
    """Runs ``controller`` against ``drive`` with absolute deadlines.

    Args:
        drive: The drive (opened, enabled and closed by :meth:`run`).
        controller: Any controller; it is reset before the first cycle.
        trajectory: The joint reference θ_d(t); cycle k uses its sample nearest to k·T (held
            after its end).
        params: Rate, duration and policy.
        supervisor: A :class:`~sulpes.safety.Supervisor` between controller and drive, or None.
        clock: Monotonic clock [s].
        joint_names: The joints' names, for the stop reasons (default: numbered from 1).
        fault_reason: Says why the drive left OPERATION_ENABLED (its own fault record), or
            None; default the drive's ``fault_reason()`` where it has one.
    """

    def __init__(self, drive: Drive, controller: Controller, trajectory: JointTrajectory,
                 params: LoopParams, *, supervisor: Any = None,
                 clock: Callable[[], float] = time.perf_counter,
                 joint_names: Sequence[str] | None = None,
                 fault_reason: Callable[[], str | None] | None = None) -> None:
        self.drive = drive
        self.controller = controller
        self.trajectory = trajectory
        self.params = params
        self.supervisor = supervisor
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
                 "applied_torque")}
        meas_t = np.full(cycles, np.nan)
        command = np.full((cycles, n), np.nan)
        drive_command = np.full((cycles, n), np.nan)
        ref = {k: np.full((cycles, n), np.nan) for k in ("theta", "dtheta", "ddtheta")}
        sup_state = np.full(cycles, -1, dtype=np.int8)
        diagnostics: dict[str, np.ndarray] = {}
        events: list[dict[str, Any]] = []
        status, reason = "completed", ""
        error: BaseException | None = None
        stop_time = math.nan
        k = 0
        scheduled = 0
        threads: list[str] = []
        next_index, next_reference = 0, traj.reference(ref_index[0])
        consecutive = 0
        last_cmd: np.ndarray | None = None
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
            for key, value in _warm_up(self.controller, traj, period, n, sup).items():
                # The diagnostics' arrays too: allocating them in the first cycle (MBs for a
                # long run) would make it late.
                diagnostics[key] = np.full((cycles, *np.shape(value)), np.nan)
            self.controller.reset()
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
                j = ref_index[k]
                reference = next_reference if next_index == j else traj.reference(j)
                seen = sup.check(m, period) if sup is not None else m
                cmd = self.controller.step(seen, reference, period)
                wanted = np.asarray(cmd.motor_torque, dtype=float)
                if sup is not None:
                    assist = (None if cmd.assist_torque_ref is None
                              else np.asarray(cmd.assist_torque_ref, dtype=float))
                    out = sup.command(m.t, period, wanted, seen, assist)
                    sup_state[k] = sup.state
                elif np.all(np.isfinite(wanted)):
                    out = wanted
                else:
                    # Never a NaN to a motor: hold the last command and count it as a miss.
                    out = last_cmd if last_cmd is not None else np.zeros(n)
                    missed[k] = True
                self.drive.write(out)
                done = clock()
                self._heartbeat = done
                last_cmd = out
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
                _record(k, m, meas, meas_t)
                command[k] = wanted
                drive_command[k] = out
                ref["theta"][k], ref["dtheta"][k], ref["ddtheta"][k] = \
                    reference.theta, reference.dtheta, reference.ddtheta
                for key, value in cmd.diagnostics.items():
                    if key not in diagnostics:
                        diagnostics[key] = np.full((cycles, *np.shape(value)), np.nan)
                    diagnostics[key][k] = value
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


def _joint_label(joint: int | None, names: tuple[str, ...] | None) -> str:
    if joint is None:
        return ""
    if names is not None and 0 <= joint < len(names):
        return f"joint {joint + 1} ({names[joint]})"
    return f"joint {joint + 1}"


def _supervisor_stop(run: LoopRun, names: tuple[str, ...] | None) -> dict[str, Any] | None:
    """The supervisor's first protective stop, from its events and its state per cycle."""
    if run.supervisor_state is None:
        return None
    events = run.supervisor_events
    first = next((i for i, e in enumerate(events) if e["kind"] == "stop"), None)
    if first is None:
        return None
    cause = events[first - 1] if first > 0 and events[first - 1]["kind"] != "stop" \
        else events[first]
    states = run.supervisor_state[:run.cycles_run]
    stopped = np.nonzero((states != NORMAL) & (states >= 0))[0]
    t_stop = float(run.deadline[stopped[0]]) if stopped.size else float(events[first]["t"])
    zero = np.nonzero(states == STOPPED)[0]
    reset = next((float(e["t"]) for e in events[first:] if e["kind"] == "reset"), None)
    joint = cause["joint"]
    label = _joint_label(joint, names)
    where = f" on {label}" if label else ""
    return {"by": "supervisor", "kind": cause["kind"], "t_s": t_stop,
            "reason": f"{cause['kind']}{where}: {cause['reason']}",
            "joint": joint, "joint_name": names[joint] if names is not None and joint is not
            None and 0 <= joint < len(names) else None,
            "assist_zero_s": float(run.deadline[zero[0]]) if zero.size else None,
            "reset_s": reset}


def _decide(run: LoopRun, names: tuple[str, ...] | None) -> None:
    """Set the run's status, reason, first stop and the time without assist."""
    p = run.params
    period, cycles = p.period, p.cycles
    loop_status, loop_reason = run.loop_status, run.loop_reason
    stop = _supervisor_stop(run, names)
    ended_at = _finite_or_none(run.stop_time)
    if loop_status == "completed":
        status, reason = "completed", f"all {cycles} cycles"
        run.loop_reason = loop_reason = loop_reason or reason
    else:
        status, reason = loop_status, loop_reason
    if stop is not None:
        at = f" at {ended_at:.3f} s" if ended_at is not None else ""
        then = "" if loop_status == "completed" else (
            f"; then{at} the loop ended with {loop_status}: {loop_reason}")
        held = (f"; assist at zero from {stop['assist_zero_s']:.3f} s"
                if stop["assist_zero_s"] is not None else "")
        if stop["reset_s"] is not None:
            held += f"; reset at {stop['reset_s']:.3f} s"
        summary = f"{stop['reason']} (supervisor, at {stop['t_s']:.3f} s){held}{then}"
        if loop_status == "error":
            reason = f"{loop_reason}; before it, a protective stop: {summary}"
        else:
            status, reason = "protective_stop", summary
    elif loop_status != "completed":
        stop = {"by": _STOPPED_BY[loop_status], "kind": _STOP_KIND[loop_status],
                "t_s": ended_at, "reason": loop_reason}
    # Time with assist: the cycles before the loop's end in which no supervisor stop held.
    end = run.cycles_run
    if loop_status != "completed" and end > 0 and not run.ran[end - 1]:
        end -= 1  # the cycle that saw the stop did not run
    if run.supervisor_state is None:
        assisted = end
    else:
        states = run.supervisor_state[:end].astype(int)
        known = np.where(states >= 0, np.arange(end), -1)
        np.maximum.accumulate(known, out=known)  # the state a skipped cycle inherits
        filled = np.where(known >= 0, states[np.maximum(known, 0)], NORMAL)
        assisted = int(np.sum(filled == NORMAL))
    run.status, run.reason, run.stop = status, reason, stop
    run.assist_held_s = float(max(cycles - assisted, 0) * period)


def _warm_up(controller: Controller, traj: JointTrajectory, period: float, n: int,
             supervisor: Any) -> dict[str, Any]:
    """A few steps on a made-up sample before the clock starts: a compiled controller compiles
    on its first call, which must not be a cycle.  The controller is reset afterwards; the
    supervisor's first calls are taken by a throwaway copy (same parameters).  Returns the
    last command's diagnostics (their names and shapes)."""
    controller.reset()
    theta = np.asarray(traj.theta[0], dtype=float)
    zero = np.zeros(n)
    sample = Measurement(t=0.0, theta_motor=theta.copy(), dtheta_motor=zero.copy(),
                         theta_link=theta.copy(), dtheta_link=zero.copy(),
                         spring_torque=zero.copy(), applied_torque=zero.copy())
    reference = Reference(t=0.0, theta=theta, dtheta=np.asarray(traj.dtheta[0]),
                          ddtheta=np.asarray(traj.ddtheta[0]))
    spare = type(supervisor)(supervisor.params, supervisor.n) if supervisor is not None \
        else None
    diagnostics: dict[str, Any] = {}
    for _ in range(3):
        command = controller.step(sample, reference, period)
        diagnostics = dict(command.diagnostics)
        if spare is not None:
            seen = spare.check(sample, period)
            spare.command(0.0, period, np.asarray(command.motor_torque, dtype=float), seen)
    return diagnostics


def _record(k: int, m: Measurement, meas: dict[str, np.ndarray], meas_t: np.ndarray) -> None:
    meas_t[k] = m.t
    meas["theta_motor"][k] = m.theta_motor
    meas["dtheta_motor"][k] = m.dtheta_motor
    meas["theta_link"][k] = m.theta_link
    meas["dtheta_link"][k] = m.dtheta_link
    meas["spring_torque"][k] = m.spring_torque
    if m.applied_torque is not None:
        meas["applied_torque"][k] = m.applied_torque
