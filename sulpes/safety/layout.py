"""The compiled supervisor's layout: what its two kernels share.

The per-sample work of ``Supervisor.check`` and ``Supervisor.command`` runs in two numba
kernels over plain arrays (STYLE §15, sulpes/jit.py), ``supervisor_check``
(:mod:`sulpes.safety.sensors`) and ``supervisor_command`` (:mod:`sulpes.safety.stop`).  This
module holds what both read and write:

* the supervisor's states (:data:`NORMAL`, :data:`STOPPING`, :data:`STOPPED`);
* the limits as the rows of :data:`SupervisorLimits` (one column per joint) and their row
  numbers ``_G_*``;
* the per-joint memory rows (columns = joints), the scalar memory (one vector) and the
  checked channels (:data:`CHANNELS`);
* the event codes: the kinds (:data:`EVENT_KINDS`), the reason templates and the columns of
  the event table;
* the three helpers every kernel calls: ``_clip`` (``np.clip`` of one float), ``_emit`` (write
  one event code) and ``_stop`` (begin a protective stop, reported once per stop).

The "reported once per stop" set is a (kind, joint + 1) table.  The kernels write what
happened as event codes (kind, joint, reason template, channel, number) into a preallocated
table; ``Supervisor._record`` turns them into :class:`~sulpes.safety.params.SafetyEvent`
records with their reason strings, only when an event occurred.  ``NUMBA_DISABLE_JIT=1`` runs
the same code as plain Python.
"""

from __future__ import annotations

from collections import namedtuple

from sulpes.jit import njit

__all__ = ["NORMAL", "STOPPING", "STOPPED", "SupervisorLimits", "CHANNELS", "EVENT_KINDS"]

NORMAL, STOPPING, STOPPED = 0, 1, 2
"""Supervisor states: assisting; stopping (the motor is being brought to its hold); stopped
(the motor held at standstill, the spring carrying the arm)."""

SupervisorLimits = namedtuple(
    "SupervisorLimits",
    "torque_limit lower upper speed rate spring_rate stop_rate ramp_rate range_margin "
    "spike_threshold velocity_jump max_hold_samples reacquire_samples freeze_time "
    "freeze_torque watchdog_stop_cycles rate_violation_samples standstill_speed "
    "hold_stiffness hold_damping tracking_bound command_factor command_cycles "
    "tracking_cycles windup_cycles windup_growth carry_time ramp_in_tolerance")
"""The limits of :class:`~sulpes.safety.params.SupervisorParams` as rows (m,), scalars
broadcast; units there."""
# Their rows (the order of ``SupervisorLimits._fields``), read inside the kernels as
# ``g[_G_SPEED, j]``: numba passes one 2-D array to each helper far more cheaply than a
# namedtuple of 18 row views (5.1 against 2.1 µs for a check, measured).
_G_TORQUE_LIMIT = 0
_G_LOWER = 1
_G_UPPER = 2
_G_SPEED = 3
_G_RATE = 4
_G_SPRING_RATE = 5
_G_STOP_RATE = 6
_G_RAMP_RATE = 7
_G_RANGE_MARGIN = 8
_G_SPIKE_THRESHOLD = 9
_G_VELOCITY_JUMP = 10
_G_MAX_HOLD_SAMPLES = 11
_G_REACQUIRE_SAMPLES = 12
_G_FREEZE_TIME = 13
_G_FREEZE_TORQUE = 14
_G_WATCHDOG_STOP_CYCLES = 15
_G_RATE_VIOLATION_SAMPLES = 16
_G_STANDSTILL_SPEED = 17
_G_HOLD_STIFFNESS = 18
_G_HOLD_DAMPING = 19
_G_TRACKING_BOUND = 20
_G_COMMAND_FACTOR = 21
_G_COMMAND_CYCLES = 22
_G_TRACKING_CYCLES = 23
_G_WINDUP_CYCLES = 24
_G_WINDUP_GROWTH = 25
_G_CARRY_TIME = 26
_G_RAMP_IN_TOLERANCE = 27

CHANNELS = ("theta_motor", "theta_link", "dtheta_motor", "dtheta_link", "spring_torque")
"""Checked channels, in the order of the kernel's memory rows and of ``check``'s output rows."""
_TM, _TL, _DTM, _DTL, _TS = range(5)

# Per-joint memory rows (columns = joints).
_LAST = 0          # 5 rows: last good value of each channel
_HELD = 5          # 5 rows: held (output) value of the position channels
_BAD = 10          # 5 rows: rejected samples in a row
_UNCHANGED = 15    # 2 rows: since when theta_motor / theta_link repeat [s]
_RAW_PREV = 17     # 2 rows: previous raw theta_motor / theta_link
_RATE_VIOL = 19    # spring-rate violations in a row
_LAST_SPRING = 20  # last checked spring torque [N·m]
_ENVELOPE = 21     # ramp-in half-width [N·m]
_CENTER = 22       # ramp-in centre: the felt spring torque at the (re)start [N·m]
_OUTSIDE = 23      # joint outside its range at the first sample after a reset (1/0)
_LAST_CMD = 24     # last command sent [N·m]
_HELD_CMD = 25     # command the drive held at the reset [N·m]
_HOLD_POS = 26     # motor position the stop holds [rad]
_HOLD_FF = 27      # feedforward of the hold: the spring torque when the stop began [N·m]
_CMD_OVER = 28     # cycles in a row the controller's command is beyond command_factor × limit
_TRACK_OVER = 29   # cycles in a row |τ_s − τ_r| is beyond tracking_bound
_WIND_COUNT = 30   # cycles in a row the command is clipped
_WIND_START = 31   # |command| when the clip began [N·m]
_HOLD_TRUST = 32   # the hold trusts the motor encoder (1/0)
_ALIVE = 33        # samples in a row the motor encoder has changed and been accepted
_CARRY = 34        # the spring torque that carried the arm: its low-pass while assisting [N·m]
_RELAX = 35        # the stop is relaxing a wound spring towards _CARRY (1/0)
_MEMORY_ROWS = 36

# Scalar memory (one vector).
_STATE = 0
_MISSED = 1
_HAS_LAST = 2          # 5 flags: the channel has a last value
_HAS_UNCHANGED = 7     # 2 flags
_HAS_RAW_PREV = 9      # 2 flags
_HAS_LAST_SPRING = 11
_HAS_ENVELOPE = 12
_HAS_CENTER = 13
_HAS_OUTSIDE = 14
_HAS_LAST_CMD = 15
_HAS_HELD_CMD = 16
_STOP_STARTED = 17
_STANDSTILL = 18
_EVENTS = 19           # events written by the last kernel call
_SCALARS = 20

EVENT_KINDS = ("dropout", "spike", "frozen", "range", "overspeed", "spring_rate", "watchdog",
               "command_limit", "tracking", "windup", "ramp_in",
               "reacquire", "missed_cycle", "nonfinite_command", "stop", "stopped",
               "standstill")
"""Event kinds by code; the first eleven can stop (rows of the reported table)."""
(_K_DROPOUT, _K_SPIKE, _K_FROZEN, _K_RANGE, _K_OVERSPEED, _K_SPRING_RATE, _K_WATCHDOG,
 _K_COMMAND, _K_TRACKING, _K_WINDUP, _K_RAMP_IN,
 _K_REACQUIRE, _K_MISSED, _K_NONFINITE, _K_STOP, _K_STOPPED, _K_STANDSTILL) = range(17)
_STOP_KINDS = 11
# Reason templates (see sulpes.safety.supervisor.Supervisor._reason).
(_T_NO_FIRST, _T_REACQUIRE, _T_REJECTED_HELD, _T_RUN, _T_REJECTED, _T_FROZEN, _T_RANGE,
 _T_SPEED, _T_RATE, _T_MISSED, _T_WATCHDOG, _T_NONFINITE, _T_STOP, _T_STOPPED,
 _T_STANDSTILL, _T_COMMAND, _T_TRACKING, _T_WINDUP, _T_RAMP_IN) = range(19)
_EVENT_COLUMNS = 5  # kind, joint (−1: none), template, channel, number


@njit
def _clip(x, low, high):  # type: ignore[no-untyped-def]
    """``np.clip`` of one float: NaN stays NaN, ``high`` wins over ``low``."""
    if x != x:
        return x
    y = x if x > low else low
    if y != y:
        return y
    return y if y < high else high


@njit
def _emit(sc, ev, kind, joint, template, channel, number):  # type: ignore[no-untyped-def]
    r = int(sc[_EVENTS])
    if r < ev.shape[0]:
        ev[r, 0] = kind
        ev[r, 1] = joint
        ev[r, 2] = template
        ev[r, 3] = channel
        ev[r, 4] = number
    sc[_EVENTS] = r + 1


@njit
def _stop(sc, rep, ev, kind, joint, template, channel, number):  # type: ignore[no-untyped-def]
    """A protective stop for ``kind`` on ``joint`` (−1: none), reported once per stop."""
    if sc[_STATE] != NORMAL and rep[kind, joint + 1] != 0.0:
        return
    rep[kind, joint + 1] = 1.0
    _emit(sc, ev, kind, joint, template, channel, number)
    if sc[_STATE] == NORMAL:
        sc[_STATE] = STOPPING
        _emit(sc, ev, _K_STOP, joint, _T_STOP, channel, kind)

