"""What a real-time loop run is: its parameters (:class:`LoopParams`), its record
(:class:`LoopRun`) and the statuses it can end with (:data:`STATUSES`).

Re-exported by :mod:`sulpes.hw.runtime`, which runs the loop.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from sulpes.errors import ConfigError
from sulpes.hw.floor import FloorRun

__all__ = ["LoopParams", "LoopRun", "STATUSES", "STATUS_MEANINGS"]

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
    start_delay: float = 0.05
    """Time from the start of enabling the drive to the first deadline [s].  It must cover
    the enable itself: the CANopen backend walks each node's state machine by SDO (14 transfers
    for two nodes, 4-6 ms against the udp emulator on a shared 2-core machine), and with the
    former 5 ms the first cycles began late and often ran into the miss limit."""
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
    sample_tolerance: float = 0.01
    """How far [share of the period] the time between two samples the pipeline runs on may lie
    from its nominal value (the periods since the last one) and still be given to the cycle as
    nominal [ASSUMED].  A sample further off (the loop woke late, so the read and the SYNC came
    late) gives the cycle the time that really passed, so that the laws' differences and
    integrals span it: told the nominal period, UPPAC's time-delay estimate and the
    admittance's derivative took a sample 0.7 ms late at 1 kHz for a jump of ~100 N·m.  Only
    for a drive whose sample times are the sensors' own instants (:attr:`Drive.sample_times
    <sulpes.hw.drive.Drive.sample_times>`: the sim backend); over CANopen the time is the
    SYNC's send time, and a drive locked to the SYNC grid samples on that grid (a SYNC 195 µs
    late at 500 Hz, given 2.195 ms, kicked uppac_hw's funnel ratio from 0.02 to 0.37)."""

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
        if not (math.isfinite(self.sample_tolerance) and 0 <= self.sample_tolerance < 1):
            raise ConfigError("hw.sample_tolerance", self.sample_tolerance,
                              "must be a share of the period in [0, 1)")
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
