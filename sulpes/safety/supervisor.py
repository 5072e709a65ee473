"""The supervisor: a safety layer between the controller and the drive, apart from both.

Each control period it

1. checks the sensor samples for plausibility (``check``): a non-finite or implausibly large
   value, or a jump that the last good sample and its velocity cannot explain, is rejected and
   the last good value (extrapolated with its velocity) is held.  A run of rejected samples that
   agree with each other is a real step (a bias) and is accepted after ``reacquire_samples``;
   more than ``max_hold_samples`` rejections in a row trigger a protective stop.  An encoder that
   repeats the same value bit for bit for ``freeze_time`` while the motor is driven is frozen:
   protective stop;
2. monitors the link range, the link speed and the spring-torque rate (the paper's safety goal,
   invariant I3), each against its limit, and stops on a violation (a joint that an operator's
   reset finds outside its range is let back in, and stops only if it moves further out);
3. monitors the controller itself (``command``), each a protective stop of its own kind with a
   stated time to react: its own command beyond ``command_factor`` × the drive's limit for
   ``command_cycles`` cycles (``command_limit``); the spring torque the patient feels away from
   the controller's own assist reference τ_r by more than ``tracking_bound`` for
   ``tracking_cycles`` cycles (``tracking``: a controller that has lost its funnel, model-free:
   both are measured or reported); a command that keeps growing while the supervisor clips it,
   by ``windup_growth`` × the limit within ``windup_cycles`` clipped cycles (``windup``);
4. shapes the command (``command``): non-finite commands are rejected (the last safe command is
   held), the torque is saturated at the drive's limit and its rate of change is limited; a
   missed controller cycle makes the drive-side watchdog ramp the torque towards zero at
   ``stop_ramp_rate``, and ``watchdog_stop_cycles`` missed cycles in a row stop;
5. runs the protective stop, which ends with the arm held: the motor torque drops to the spring
   torque the patient feels, and the drive then holds its motor at the position where the stop
   began (a stiff, damped position loop on the motor encoder, ``hold_stiffness`` and
   ``hold_damping``, with the spring torque at the stop as its feedforward), so the spring
   carries the arm where it was.  This needs no model of the arm.  A spring wound further than
   ``tracking_bound`` from the torque that carried the arm (its low-pass over ``carry_time``
   while assisting) first relaxes: the torque ramps towards it at ``stop_ramp_rate``, the motor
   free, and the motor is then held where it came to; a motor encoder that is rejected or
   frozen holds the felt torque with damping only until it is back.  The stop is ``stopped``
   when the motor is at standstill and ``standstill`` when the link is too.  Restart is never
   automatic: :meth:`Supervisor.reset` must be called; the drive starts from the torque it held
   (the holding torque: nothing drops), and the spring torque the patient feels must then stay
   within ``ramp_in_rate`` × the time since the reset of the one at the reset (``ramp_in``, a
   monitored limit, + ``ramp_in_tolerance``).  A controller restarted by :class:`Rejoin`
   follows a reference that rejoins the task's from where the arm is held, so that it starts
   from the torque the spring holds.

Every limit is a parameter with units; :meth:`SupervisorParams.for_robot` takes the torque,
range and speed limits from the robot's URDF.  Every event is recorded with its time, joint and
reason.  The supervisor sees measurements only, like a controller.

The per-sample work runs compiled (:func:`supervisor_check`, :func:`supervisor_command`, numba
kernels over the state as arrays; about 7 µs for a check and a command of two joints, against
120–200 µs for the plain-NumPy version they replaced, with the same events and numbers bit for
bit: ``tests/test_supervisor_speed.py``).
"""

from __future__ import annotations

import math
from collections import namedtuple
from dataclasses import dataclass
from typing import Any

import numpy as np

from sulpes.controllers.base import Controller, per_joint
from sulpes.controllers.outer import AdmittanceParams
from sulpes.errors import ConfigError
from sulpes.jit import njit, pack_rows
from sulpes.signals import (
    DDTHETA_D,
    DTHETA_D,
    DTHETA_L,
    TAU_S,
    THETA_D,
    THETA_L,
    Command,
    Measurement,
    Reference,
)

__all__ = ["SupervisorParams", "Supervisor", "SafetyEvent", "Rejoin", "NORMAL", "STOPPING",
           "STOPPED", "REJOIN_TIME"]

NORMAL, STOPPING, STOPPED = 0, 1, 2
"""Supervisor states: assisting; stopping (the motor is being brought to its hold); stopped
(the motor held at standstill, the spring carrying the arm)."""
HOLD_BANDWIDTH = 50.0
"""Natural frequency of the drive's motor position hold that :meth:`SupervisorParams.for_robot`
sets [rad/s]."""
REJOIN_TIME = 2.0
"""Time in which the reference of a restarted controller rejoins the task's [s] [ASSUMED]
(:class:`Rejoin`)."""
MATCH_TIME = 0.5
"""Time in which the restarted reference takes up the task's velocity from the arm's [s]
[ASSUMED] (:class:`Rejoin`): short, so that the reference never runs far from both."""
REJOIN_SPEED = 0.15
"""Largest speed the rejoin adds to the task's reference [rad/s] [ASSUMED]: the rejoin lasts
at least the gap × 1.875 / REJOIN_SPEED (1.875 the quintic's peak slope), so that the task's
speed plus the rejoin's stays inside the motor-speed bound of UPPAC's lens (1.5 and 1.0 rad/s;
the case-1 circle's joints move at up to 0.8 rad/s).  Measured: a 2 s rejoin over 0.66 rad
added 0.6 rad/s to the elbow, which reached its lens and lost the funnel."""


@dataclass(frozen=True)
class SupervisorParams:
    """Limits of the supervisor; per joint where it matters (scalars broadcast)."""

    torque_limit: Any
    """|τ_m| ≤ torque_limit [N·m] (the drive's, from the URDF)."""
    position_lower: Any
    """Lower end of the range of motion [rad] (URDF); −inf for a continuous joint."""
    position_upper: Any
    """Upper end of the range of motion [rad] (URDF); +inf for a continuous joint."""
    velocity_limit: Any
    """Link speed limit [rad/s] (URDF); +inf where there is none."""
    torque_rate_limit: Any = 1.0e6
    """Largest |dτ_m/dt| the drive is commanded [N·m/s], i.e. 100 N·m per 0.1 ms sample
    [ASSUMED].  UPPAC's case-1 command changes at up to ~1.3e5 N·m/s (its start-up transient)
    and a limit of 1e4 N·m/s already destabilises it (it leaves its funnel within 0.1 s), so
    this limit only catches gross steps; the assist itself is guarded by
    ``spring_torque_rate_limit``."""
    spring_torque_rate_limit: Any = 500.0
    """Invariant I3: largest |dτ_s/dt| [N·m/s] [ASSUMED; case 1 peaks at ~80 N·m/s, case 2's
    sensor noise drives ~400 N·m/s]."""
    range_margin: float = 0.05
    """Tolerance beyond the range of motion before a stop [rad]."""
    stop_ramp_rate: Any = 50.0
    """Rate at which the drive-side watchdog ramps the motor torque towards zero while the
    controller misses cycles [N·m/s]."""
    ramp_in_rate: Any = 50.0
    """Rate at which the assist ramps in after a reset [N·m/s]: the spring torque the patient
    feels stays within ramp_in_rate × (t − t_reset) of the one at the reset (a monitored
    limit, ``ramp_in``)."""
    ramp_in_tolerance: float = 0.5
    """Margin of the ramp-in monitor over its envelope [N·m] [ASSUMED: 8 × the largest
    spring-torque measurement noise of the campaign (0.06 N·m at 10 × the nominal noise), far
    below what a patient notices]."""
    spike_threshold: float = 0.05
    """Largest jump of an encoder beyond its prediction [rad] (or velocity jump [rad/s])."""
    velocity_jump: float = 5.0
    """Largest change of a measured velocity in one sample [rad/s]."""
    max_hold_samples: int = 5
    """Rejected samples in a row that are held before a protective stop."""
    reacquire_samples: int = 3
    """Consecutive rejected samples that agree with each other and are then accepted (a step)."""
    freeze_time: float = 0.05
    """An encoder repeating one value this long while driven is frozen [s]."""
    freeze_torque: float = 1.0
    """Spring torque above which the motor counts as driven for freeze detection [N·m]."""
    watchdog_stop_cycles: int = 20
    """Missed controller cycles in a row that stop (libfranka: 20)."""
    rate_violation_samples: int = 3
    """Samples in a row above the spring-torque rate limit that stop."""
    standstill_speed: float = 0.05
    """Motor speed below which a stopped drive is at standstill [rad/s]."""
    hold_stiffness: Any = 2500.0
    """Stiffness of the drive's motor position hold during a protective stop [N·m/rad]
    [ASSUMED]; :meth:`for_robot` sets (50 rad/s)² × J_m, a 8 Hz loop on the motor alone."""
    hold_damping: Any = 100.0
    """Damping of the motor position hold [N·m·s/rad] [ASSUMED]; :meth:`for_robot` sets
    2 × 50 rad/s × J_m (critically damped on the motor alone)."""
    carry_time: float = 1.0
    """Time constant of the low-pass of the felt spring torque while assisting, the torque
    that carried the arm [s] [ASSUMED].  A stop that begins with the spring further than
    ``tracking_bound`` from it relaxes the spring towards it at ``stop_ramp_rate`` before it
    holds the motor."""
    command_factor: float = 1.5
    """The controller's own command beyond this × the drive's limit ... [ASSUMED: a command 50 %
    beyond what the drive can give is no transient clip]."""
    command_cycles: int = 50
    """... for this many control cycles in a row stops (``command_limit``; 5 ms at 10 kHz)."""
    tracking_bound: Any = 10.0
    """|measured τ_s − the controller's τ_r| beyond this [N·m] ... [ASSUMED: the weight of the
    whole arm at the shoulder, 9.4 N·m; 50 × the fault-free error of every paper controller,
    ≤ 0.19 N·m]."""
    tracking_cycles: int = 100
    """... for this many control cycles in a row stops (``tracking``; 10 ms at 10 kHz)."""
    windup_cycles: int = 100
    """A command clipped by the supervisor this many cycles in a row ... (10 ms at 10 kHz)."""
    windup_growth: float = 0.5
    """... that has grown by this × the drive's limit since the clip began stops (``windup``)
    [ASSUMED]."""
    ramp_in_at_start: bool = False
    """Ramp the assist in at the start, as after a reset (a device switched on with the arm not
    yet where the task wants it): the command leaves the torque the spring holds at no more
    than ``ramp_in_rate``.  False lets the controller's first command through (rate-limited
    only by ``torque_rate_limit``)."""

    @classmethod
    def for_robot(cls, robot: Any, **overrides: Any) -> SupervisorParams:
        """Limits from a robot's URDF (torque, range, speed), the motor hold from its drives'
        motor inertia (the drive's own parameter, not a model of the arm), other values
        defaulted."""
        inertia = np.asarray(robot.motor_inertia, dtype=float)
        values: dict[str, Any] = {
            "torque_limit": tuple(robot.torque_limit.tolist()),
            "position_lower": tuple(robot.position_lower.tolist()),
            "position_upper": tuple(robot.position_upper.tolist()),
            "velocity_limit": tuple(robot.velocity_limit.tolist()),
            "hold_stiffness": tuple((HOLD_BANDWIDTH ** 2 * inertia).tolist()),
            "hold_damping": tuple((2.0 * HOLD_BANDWIDTH * inertia).tolist())}
        return cls(**{**values, **overrides})


@dataclass(frozen=True)
class SafetyEvent:
    """One thing the supervisor did or saw."""

    t: float
    """Time [s]."""
    kind: str
    """One of :data:`EVENT_KINDS` or ``reset``."""
    joint: int | None
    reason: str

    def as_dict(self) -> dict[str, Any]:
        return {"t": self.t, "kind": self.kind, "joint": self.joint, "reason": self.reason}


def unbounded_per_joint(key: str, value: Any, n: int, *, allow: float) -> np.ndarray:
    """A per-joint limit that may be ``allow`` (−inf or +inf: a continuous joint has no range,
    an unlimited one no speed bound; its monitor then never fires), else finite; never NaN."""
    try:
        arr = np.array(value, dtype=float)
    except (TypeError, ValueError):
        raise ConfigError(key, value, "must be a number or a list of numbers") from None
    if arr.ndim == 0:
        arr = np.full(n, float(arr))
    finite = np.where(arr == allow, 0.0, arr)
    per_joint(key, finite, n)  # shape, type, NaN and the other infinity are refused here
    return arr



# ------------------------------------------------------------------ compiled per-sample logic
# The per-sample work of ``check`` and ``command`` runs in two numba kernels over plain arrays
# (STYLE §15, sulpes/jit.py): the limits as the rows of ``SupervisorLimits`` (one column per
# joint), the per-joint memory as the rows below, the scalar memory as one vector, and the
# "reported once per stop" set as a (kind, joint + 1) table.  The kernels write what happened
# as event codes (kind, joint, reason template, channel, number) into a preallocated table;
# :meth:`Supervisor._record` turns them into :class:`SafetyEvent`s with their reason strings,
# only when an event occurred.  ``NUMBA_DISABLE_JIT=1`` runs the same code as plain Python.

SupervisorLimits = namedtuple(
    "SupervisorLimits",
    "torque_limit lower upper speed rate spring_rate stop_rate ramp_rate range_margin "
    "spike_threshold velocity_jump max_hold_samples reacquire_samples freeze_time "
    "freeze_torque watchdog_stop_cycles rate_violation_samples standstill_speed "
    "hold_stiffness hold_damping tracking_bound command_factor command_cycles "
    "tracking_cycles windup_cycles windup_growth carry_time ramp_in_tolerance")
"""The limits of :class:`SupervisorParams` as rows (m,), scalars broadcast; units there."""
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
# Reason templates (see Supervisor._reason).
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


@njit
def _check_position(g, mem, sc, rep, ev, ch, value, velocity, dt, out):  # type: ignore[no-untyped-def]
    n = value.shape[0]
    if sc[_HAS_LAST + ch] == 0.0:
        sc[_HAS_LAST + ch] = 1.0
        finite = True
        for j in range(n):
            if not math.isfinite(value[j]):
                finite = False
        if not finite:
            _stop(sc, rep, ev, _K_DROPOUT, -1, _T_NO_FIRST, ch, 0.0)
            for j in range(n):
                mem[_LAST + ch, j] = 0.0
                mem[_HELD + ch, j] = 0.0
                out[j] = 0.0
            return
        for j in range(n):
            mem[_LAST + ch, j] = value[j]
            mem[_HELD + ch, j] = value[j]
            out[j] = value[j]
        return
    threshold = g[_G_SPIKE_THRESHOLD, 0]
    for j in range(n):
        v = velocity[j]
        if not math.isfinite(v):
            v = 0.0
        bound = 10.0 * g[_G_SPEED, j]
        prediction = mem[_HELD + ch, j] + _clip(v, -bound, bound) * dt
        x = value[j]
        finite = math.isfinite(x) and abs(x) < 1e3
        plausible = finite and abs(x - prediction) <= threshold
        o = x if plausible else prediction
        if plausible:
            mem[_BAD + ch, j] = 0.0
        else:
            mem[_BAD + ch, j] += 1.0
            bad = mem[_BAD + ch, j]
            last = mem[_LAST + ch, j]
            # A small step that the following samples confirm is a real change of the signal
            # (a bias); a large one (a stuck-at-zero encoder) never is.
            consistent = (finite and math.isfinite(last) and abs(x - last) <= threshold
                          and abs(x - prediction) <= 4.0 * threshold)
            kind = _K_DROPOUT if not finite else _K_SPIKE
            if consistent and bad >= g[_G_REACQUIRE_SAMPLES, 0]:
                o = x  # a step the sensor really made (bias): accept it
                mem[_BAD + ch, j] = 0.0
                _emit(sc, ev, _K_REACQUIRE, j, _T_REACQUIRE, ch, 0.0)
            else:
                if bad == 1.0:
                    _emit(sc, ev, kind, j, _T_REJECTED_HELD, ch, x)
                if bad > g[_G_MAX_HOLD_SAMPLES, 0]:
                    _stop(sc, rep, ev, kind, j, _T_RUN, ch, bad)
        if finite:
            mem[_LAST + ch, j] = x
        mem[_HELD + ch, j] = o
        out[j] = o


@njit
def _check_velocity(g, mem, sc, rep, ev, ch, value, out):  # type: ignore[no-untyped-def]
    n = value.shape[0]
    if sc[_HAS_LAST + ch] == 0.0:
        sc[_HAS_LAST + ch] = 1.0
        for j in range(n):
            x = value[j]
            o = x if (math.isfinite(x) and abs(x) < 1e3) else 0.0
            mem[_LAST + ch, j] = o
            out[j] = o
        return
    for j in range(n):
        x = value[j]
        last = mem[_LAST + ch, j]
        finite = math.isfinite(x) and abs(x) < 1e3
        plausible = finite and abs(x - last) <= g[_G_VELOCITY_JUMP, 0]
        o = x if plausible else last
        if plausible:
            mem[_BAD + ch, j] = 0.0
        else:
            mem[_BAD + ch, j] += 1.0
            bad = mem[_BAD + ch, j]
            kind = _K_DROPOUT if not finite else _K_SPIKE
            if bad == 1.0:
                _emit(sc, ev, kind, j, _T_REJECTED, ch, x)
            if bad > g[_G_MAX_HOLD_SAMPLES, 0]:
                _stop(sc, rep, ev, kind, j, _T_RUN, ch, bad)
        mem[_LAST + ch, j] = o
        out[j] = o


@njit
def _check_spring(g, mem, sc, rep, ev, value, out):  # type: ignore[no-untyped-def]
    has_last = sc[_HAS_LAST + _TS] != 0.0
    for j in range(value.shape[0]):
        x = value[j]
        o = x
        if not math.isfinite(x) or abs(x) > 1e6:
            mem[_BAD + _TS, j] += 1.0
            bad = mem[_BAD + _TS, j]
            _emit(sc, ev, _K_DROPOUT, j, _T_REJECTED, _TS, x)
            if bad > g[_G_MAX_HOLD_SAMPLES, 0]:
                _stop(sc, rep, ev, _K_DROPOUT, j, _T_RUN, _TS, bad)
            o = mem[_LAST + _TS, j] if has_last else 0.0
        else:
            mem[_BAD + _TS, j] = 0.0
        mem[_LAST + _TS, j] = o
        out[j] = o
    sc[_HAS_LAST + _TS] = 1.0


@njit
def _monitor(g, mem, sc, rep, ev, theta_l, dtheta_l, spring, dt):  # type: ignore[no-untyped-def]
    n = theta_l.shape[0]
    margin = g[_G_RANGE_MARGIN, 0]
    still = g[_G_STANDSTILL_SPEED, 0]
    # Outside the range a joint stops, except one that a reset found outside (the arm fell,
    # unassisted, during the stop): the ramping-in assist may lift it back in, and it stops
    # only if it moves further out (faster than standstill).
    first = sc[_STATE] == NORMAL and sc[_HAS_OUTSIDE] == 0.0
    known = sc[_HAS_OUTSIDE] != 0.0
    sc[_HAS_OUTSIDE] = 1.0
    for j in range(n):
        below = theta_l[j] < g[_G_LOWER, j] - margin
        above = theta_l[j] > g[_G_UPPER, j] + margin
        outside = below or above
        leaving = (below and dtheta_l[j] < -still) or (above and dtheta_l[j] > still)
        if first:
            returning = outside
        elif known:
            returning = mem[_OUTSIDE, j] != 0.0
        else:
            returning = False
        mem[_OUTSIDE, j] = 1.0 if (returning and outside) else 0.0  # back in once: normal
        if outside and (leaving or not returning):
            _stop(sc, rep, ev, _K_RANGE, j, _T_RANGE, 0, theta_l[j])
    for j in range(n):
        if abs(dtheta_l[j]) > g[_G_SPEED, j]:
            _stop(sc, rep, ev, _K_OVERSPEED, j, _T_SPEED, 0, dtheta_l[j])
    if sc[_HAS_LAST_SPRING] != 0.0:
        for j in range(n):
            rate = abs(spring[j] - mem[_LAST_SPRING, j]) / dt
            if rate > g[_G_SPRING_RATE, j]:
                mem[_RATE_VIOL, j] += 1.0
            else:
                mem[_RATE_VIOL, j] = 0.0
            if mem[_RATE_VIOL, j] >= g[_G_RATE_VIOLATION_SAMPLES, 0]:
                _stop(sc, rep, ev, _K_SPRING_RATE, j, _T_RATE, 0, rate)
                mem[_RATE_VIOL, j] = 0.0
    for j in range(n):
        mem[_LAST_SPRING, j] = spring[j]
    sc[_HAS_LAST_SPRING] = 1.0


@njit
def _freeze(g, mem, sc, rep, ev, ch, raw, spring, t):  # type: ignore[no-untyped-def]
    n = raw.shape[0]
    if sc[_HAS_UNCHANGED + ch] == 0.0:
        sc[_HAS_UNCHANGED + ch] = 1.0
        for j in range(n):
            mem[_UNCHANGED + ch, j] = t
    if sc[_HAS_RAW_PREV + ch] != 0.0:
        for j in range(n):
            if not (raw[j] == mem[_RAW_PREV + ch, j] and math.isfinite(raw[j])):
                mem[_UNCHANGED + ch, j] = t
    sc[_HAS_RAW_PREV + ch] = 1.0
    window = g[_G_FREEZE_TIME, 0]
    for j in range(n):
        mem[_RAW_PREV + ch, j] = raw[j]
        since = t - mem[_UNCHANGED + ch, j]
        if since >= window and abs(spring[j]) > g[_G_FREEZE_TORQUE, 0]:
            _stop(sc, rep, ev, _K_FROZEN, j, _T_FROZEN, ch, since)
            mem[_UNCHANGED + ch, j] = t  # report once per window


@njit
def supervisor_check(g, mem, sc, rep, ev, theta_m, theta_l, dtheta_m, dtheta_l, spring, t,  # type: ignore[no-untyped-def]
                     dt, out):
    """One plausibility check and monitor pass (``Supervisor.check``): the raw channels in,
    the checked ones written to the rows of ``out`` (order of :data:`CHANNELS`); returns the
    number of events written to ``ev``."""
    sc[_EVENTS] = 0.0
    _check_position(g, mem, sc, rep, ev, _TM, theta_m, dtheta_m, dt, out[_TM])
    _check_position(g, mem, sc, rep, ev, _TL, theta_l, dtheta_l, dt, out[_TL])
    _check_velocity(g, mem, sc, rep, ev, _DTM, dtheta_m, out[_DTM])
    _check_velocity(g, mem, sc, rep, ev, _DTL, dtheta_l, out[_DTL])
    _check_spring(g, mem, sc, rep, ev, spring, out[_TS])
    _monitor(g, mem, sc, rep, ev, out[_TL], out[_DTL], out[_TS], dt)
    _freeze(g, mem, sc, rep, ev, _TM, theta_m, out[_TS], t)
    _freeze(g, mem, sc, rep, ev, _TL, theta_l, out[_TS], t)
    return int(sc[_EVENTS])


@njit
def _monitor_controller(g, mem, sc, rep, ev, torque, assist, has_assist, spring):  # type: ignore[no-untyped-def]
    """The monitors on the controller's own output, before any shaping: its command beyond
    ``command_factor`` × the limit, and the felt spring torque away from its τ_r."""
    n = torque.shape[0]
    for j in range(n):
        limit = g[_G_TORQUE_LIMIT, j]
        ratio = abs(torque[j]) / limit
        if ratio > g[_G_COMMAND_FACTOR, 0]:
            mem[_CMD_OVER, j] += 1.0
        else:
            mem[_CMD_OVER, j] = 0.0
        if mem[_CMD_OVER, j] >= g[_G_COMMAND_CYCLES, 0]:
            _stop(sc, rep, ev, _K_COMMAND, j, _T_COMMAND, 0, ratio)
            mem[_CMD_OVER, j] = 0.0
    if not has_assist:
        return
    for j in range(n):
        error = abs(spring[j] - assist[j])
        if not math.isfinite(assist[j]):
            mem[_TRACK_OVER, j] = 0.0
            continue
        if error > g[_G_TRACKING_BOUND, j]:
            mem[_TRACK_OVER, j] += 1.0
        else:
            mem[_TRACK_OVER, j] = 0.0
        if mem[_TRACK_OVER, j] >= g[_G_TRACKING_CYCLES, 0]:
            _stop(sc, rep, ev, _K_TRACKING, j, _T_TRACKING, 0, error)
            mem[_TRACK_OVER, j] = 0.0


@njit
def supervisor_command(g, mem, sc, rep, ev, torque, has_torque, assist, has_assist, spring,  # type: ignore[no-untyped-def]
                       theta_m, dtheta_m, dtheta_l, t, dt, out):
    """One command shaping (``Supervisor.command``): ``torque`` (ignored unless
    ``has_torque``), the controller's assist reference ``assist`` (ignored unless
    ``has_assist``), the checked spring torque, motor position and speed and link speed in,
    the drive command written to ``out``; returns the number of events written to ``ev``."""
    sc[_EVENTS] = 0.0
    n = out.shape[0]
    if sc[_HAS_LAST_CMD] == 0.0:
        # The drive already holds a torque: after a reset the one it held (the holding torque
        # after a stop), at the start the spring's.  Start from it, never with a step.
        for j in range(n):
            if sc[_HAS_HELD_CMD] != 0.0:
                mem[_LAST_CMD, j] = mem[_HELD_CMD, j]
            else:
                x = spring[j] if math.isfinite(spring[j]) else 0.0
                mem[_LAST_CMD, j] = _clip(x, -g[_G_TORQUE_LIMIT, j], g[_G_TORQUE_LIMIT, j])
            if sc[_HAS_ENVELOPE] != 0.0:
                # The ramp-in is judged on the torque the patient feels: the spring's now.
                mem[_CENTER, j] = spring[j] if math.isfinite(spring[j]) else mem[_LAST_CMD, j]
            mem[_CARRY, j] = spring[j] if math.isfinite(spring[j]) else 0.0
        sc[_HAS_LAST_CMD] = 1.0
        sc[_HAS_HELD_CMD] = 0.0
        if sc[_HAS_ENVELOPE] != 0.0:
            sc[_HAS_CENTER] = 1.0
    finite = True
    if not has_torque:
        sc[_MISSED] += 1.0
        _emit(sc, ev, _K_MISSED, -1, _T_MISSED, 0, sc[_MISSED])
        if sc[_MISSED] >= g[_G_WATCHDOG_STOP_CYCLES, 0]:
            _stop(sc, rep, ev, _K_WATCHDOG, -1, _T_WATCHDOG, 0, sc[_MISSED])
    else:
        sc[_MISSED] = 0.0
        for j in range(n):
            if not math.isfinite(torque[j]):
                finite = False
        if not finite:
            _emit(sc, ev, _K_NONFINITE, -1, _T_NONFINITE, 0, 0.0)
        elif sc[_STATE] == NORMAL:
            _monitor_controller(g, mem, sc, rep, ev, torque, assist, has_assist, spring)
    if sc[_STATE] == NORMAL:
        # The torque that carried the arm: the felt spring torque, low-passed over
        # carry_time while assisting (model-free: what the spring held recently).
        for j in range(n):
            if math.isfinite(spring[j]):
                mem[_CARRY, j] += (spring[j] - mem[_CARRY, j]) * min(dt / g[_G_CARRY_TIME, 0],
                                                                     1.0)
    begin_hold = sc[_STATE] == STOPPING and sc[_STOP_STARTED] == 0.0
    if begin_hold:
        # The stop begins from the torque the patient feels (the spring's), not from what the
        # controller last asked for, and holds the motor where it is now.
        sc[_STOP_STARTED] = 1.0
        for j in range(n):
            x = spring[j] if math.isfinite(spring[j]) else 0.0
            mem[_HOLD_FF, j] = _clip(x, -g[_G_TORQUE_LIMIT, j], g[_G_TORQUE_LIMIT, j])
            mem[_HOLD_POS, j] = theta_m[j]
            mem[_HOLD_TRUST, j] = 1.0
            # A spring wound beyond what carried the arm (against a patient who locks the
            # joint, say) is not held wound: the drive first ramps its torque towards the
            # carrying torque at stop_ramp_rate (the motor free to unwind the spring, as a
            # torque-mode stop does), and then holds the motor where it came to.
            far = abs(mem[_HOLD_FF, j] - mem[_CARRY, j]) > g[_G_TRACKING_BOUND, j]
            mem[_RELAX, j] = 1.0 if far else 0.0
    if sc[_STATE] != NORMAL:
        for j in range(n):
            # A motor encoder that is rejected, or that was found frozen and has not changed
            # in this sample, cannot anchor the hold: the drive then holds the felt torque
            # with damping only, until the encoder has changed and been accepted for
            # ``reacquire_samples`` samples in a row; the hold then anchors where the motor
            # is, from the torque it sends (no step).
            alive = mem[_BAD + _TM, j] == 0.0 and mem[_UNCHANGED + _TM, j] == t
            mem[_ALIVE, j] = mem[_ALIVE, j] + 1.0 if alive else 0.0
            if mem[_BAD + _TM, j] != 0.0 or (rep[_K_FROZEN, j + 1] != 0.0 and not alive) or \
                    not math.isfinite(mem[_HOLD_POS, j]):
                mem[_HOLD_TRUST, j] = 0.0
            if mem[_RELAX, j] != 0.0 and not begin_hold:
                step = g[_G_STOP_RATE, j] * dt
                gap = mem[_CARRY, j] - mem[_HOLD_FF, j]
                mem[_HOLD_FF, j] += _clip(gap, -step, step)
                if abs(gap) <= step:
                    mem[_RELAX, j] = 0.0   # relaxed: anchor the hold where the motor is
                    mem[_HOLD_POS, j] = theta_m[j]
                continue
            if mem[_HOLD_TRUST, j] == 0.0 and mem[_ALIVE, j] >= g[_G_REACQUIRE_SAMPLES, 0] \
                    and math.isfinite(theta_m[j]) and not begin_hold:
                mem[_HOLD_TRUST, j] = 1.0
                mem[_HOLD_POS, j] = theta_m[j]
                damping = g[_G_HOLD_DAMPING, j] * dtheta_m[j] if math.isfinite(dtheta_m[j]) \
                    else 0.0
                mem[_HOLD_FF, j] = mem[_LAST_CMD, j] + damping
    holding = sc[_STATE] != NORMAL
    assisting = not holding and has_torque
    ramping = sc[_HAS_ENVELOPE] != 0.0 and sc[_HAS_CENTER] != 0.0
    envelope_done = True
    for j in range(n):
        last = mem[_LAST_CMD, j]
        limit = g[_G_TORQUE_LIMIT, j]
        if holding:
            # The drive's motor position hold (feedforward, stiffness on the motor encoder,
            # damping on the motor speed).
            target = mem[_HOLD_FF, j]
            if mem[_HOLD_TRUST, j] != 0.0 and mem[_RELAX, j] == 0.0 and \
                    math.isfinite(theta_m[j]):
                target += g[_G_HOLD_STIFFNESS, j] * (mem[_HOLD_POS, j] - theta_m[j])
            if math.isfinite(dtheta_m[j]) and mem[_RELAX, j] == 0.0:
                target -= g[_G_HOLD_DAMPING, j] * dtheta_m[j]
            if begin_hold:
                last = mem[_HOLD_FF, j]
            step = g[_G_RATE, j] * dt
        elif not has_torque:
            target = 0.0  # the drive-side watchdog ramps down
            step = g[_G_STOP_RATE, j] * dt
        else:
            target = torque[j] if math.isfinite(torque[j]) else last
            step = g[_G_RATE, j] * dt
        o = last + _clip(target - last, -step, step)
        if ramping:
            # Ramp-in: the spring torque the patient feels leaves the one at the (re)start by
            # no more than ramp_in_rate, |τ_s − τ_s(t₀)| ≤ ramp_in_rate·(t − t₀ + dt), a
            # monitored limit.  The motor torque itself is not held to it: it also
            # accelerates the motor's own inertia, which the patient never feels.
            envelope = mem[_ENVELOPE, j] + g[_G_RAMP_RATE, j] * dt
            mem[_ENVELOPE, j] = envelope
            if assisting and math.isfinite(spring[j]):
                away = abs(spring[j] - mem[_CENTER, j])
                if away > envelope + g[_G_RAMP_IN_TOLERANCE, 0]:
                    _stop(sc, rep, ev, _K_RAMP_IN, j, _T_RAMP_IN, 0, away)
            if not envelope >= 2.0 * limit:
                envelope_done = False
        o = _clip(o, -limit, limit)
        if assisting and finite:
            # Wind-up: a command that the supervisor clips and that keeps growing.
            if abs(torque[j] - o) > 1e-9 * limit:
                if mem[_WIND_COUNT, j] == 0.0:
                    mem[_WIND_START, j] = abs(torque[j])
                mem[_WIND_COUNT, j] += 1.0
                grown = abs(torque[j]) - mem[_WIND_START, j]
                if mem[_WIND_COUNT, j] >= g[_G_WINDUP_CYCLES, 0] and \
                        grown >= g[_G_WINDUP_GROWTH, 0] * limit:
                    _stop(sc, rep, ev, _K_WINDUP, j, _T_WINDUP, 0, grown)
                    mem[_WIND_COUNT, j] = 0.0
            else:
                mem[_WIND_COUNT, j] = 0.0
        mem[_LAST_CMD, j] = o
        out[j] = o
    if ramping and envelope_done:
        sc[_HAS_ENVELOPE] = 0.0
    if sc[_STATE] == STOPPING and not begin_hold:
        still = True
        for j in range(n):
            if not abs(dtheta_m[j]) < g[_G_STANDSTILL_SPEED, 0]:
                still = False
        if still:
            sc[_STATE] = STOPPED
            _emit(sc, ev, _K_STOPPED, -1, _T_STOPPED, 0, 0.0)
    if sc[_STATE] == STOPPED and sc[_STANDSTILL] == 0.0:
        standstill = True
        for j in range(n):
            if not abs(dtheta_l[j]) < g[_G_STANDSTILL_SPEED, 0]:
                standstill = False
        if standstill:
            sc[_STANDSTILL] = 1.0
            _emit(sc, ev, _K_STANDSTILL, -1, _T_STANDSTILL, 0, 0.0)
    return int(sc[_EVENTS])


class Supervisor:
    """Safety supervisor for ``n`` joints; see the module text."""

    def __init__(self, params: SupervisorParams, n: int) -> None:
        self.params = params
        self.n = n
        self.torque_limit = per_joint("supervisor.torque_limit", params.torque_limit, n,
                                      positive=True)
        self.lower = unbounded_per_joint("supervisor.position_lower", params.position_lower, n,
                                         allow=-np.inf)
        self.upper = unbounded_per_joint("supervisor.position_upper", params.position_upper, n,
                                         allow=np.inf)
        self.speed = unbounded_per_joint("supervisor.velocity_limit", params.velocity_limit, n,
                                         allow=np.inf)
        if np.any(self.speed <= 0):
            raise ConfigError("supervisor.velocity_limit", params.velocity_limit, "must be > 0")
        self.rate = per_joint("supervisor.torque_rate_limit", params.torque_rate_limit, n,
                              positive=True)
        self.spring_rate = per_joint("supervisor.spring_torque_rate_limit",
                                     params.spring_torque_rate_limit, n, positive=True)
        self.stop_rate = per_joint("supervisor.stop_ramp_rate", params.stop_ramp_rate, n,
                                   positive=True)
        self.ramp_rate = per_joint("supervisor.ramp_in_rate", params.ramp_in_rate, n,
                                   positive=True)
        self.hold_stiffness = per_joint("supervisor.hold_stiffness", params.hold_stiffness, n,
                                        positive=True)
        self.hold_damping = per_joint("supervisor.hold_damping", params.hold_damping, n,
                                      nonnegative=True)
        self.tracking_bound = unbounded_per_joint("supervisor.tracking_bound",
                                                  params.tracking_bound, n, allow=np.inf)
        if np.any(self.tracking_bound <= 0):
            raise ConfigError("supervisor.tracking_bound", params.tracking_bound, "must be > 0")
        for key in ("max_hold_samples", "reacquire_samples", "watchdog_stop_cycles",
                    "rate_violation_samples", "command_cycles", "tracking_cycles",
                    "windup_cycles"):
            value = getattr(params, key)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ConfigError(f"supervisor.{key}", value, "must be a whole number >= 1")
        for key in ("range_margin", "spike_threshold", "velocity_jump", "freeze_time",
                    "freeze_torque", "standstill_speed", "command_factor", "windup_growth",
                    "carry_time", "ramp_in_tolerance"):
            value = getattr(params, key)
            if not (math.isfinite(value) and value > 0):
                raise ConfigError(f"supervisor.{key}", value, "must be finite and > 0")
        if np.any(self.lower >= self.upper):
            raise ConfigError("supervisor.position_lower", self.lower.tolist(),
                              "must be below position_upper")
        self._limits = pack_rows(SupervisorLimits._fields, {
            "torque_limit": self.torque_limit, "lower": self.lower, "upper": self.upper,
            "speed": self.speed, "rate": self.rate, "spring_rate": self.spring_rate,
            "stop_rate": self.stop_rate, "ramp_rate": self.ramp_rate,
            "hold_stiffness": self.hold_stiffness, "hold_damping": self.hold_damping,
            "tracking_bound": self.tracking_bound,
            **{key: getattr(params, key) for key in SupervisorLimits._fields[8:18]},
            **{key: getattr(params, key) for key in SupervisorLimits._fields[21:]}}, n)
        self._memory = np.zeros((_MEMORY_ROWS, n))
        self._scalars = np.zeros(_SCALARS)
        self._reported = np.zeros((_STOP_KINDS, n + 1))
        self._codes = np.zeros((32 * n + 16, _EVENT_COLUMNS))
        """Event codes written by the last kernel call (bounded per call: see the kernels)."""
        self._no_torque = np.zeros(n)
        self.events: list[SafetyEvent] = []
        self._stop_reason = ""
        self._start_fresh(ramp_in=params.ramp_in_at_start)

    # ----------------------------------------------------------------- state
    @property
    def state(self) -> int:
        """NORMAL, STOPPING or STOPPED."""
        return int(self._scalars[_STATE])

    @state.setter
    def state(self, value: int) -> None:
        self._scalars[_STATE] = value

    def _start_fresh(self, ramp_in: bool, after_reset: bool = False) -> None:
        """Every memory afresh, except the command the drive held (``_HELD_CMD``)."""
        mem, sc = self._memory, self._scalars
        held, has_held = mem[_HELD_CMD].copy(), sc[_HAS_HELD_CMD]
        mem[:] = 0.0
        sc[:] = 0.0
        mem[_HELD_CMD], sc[_HAS_HELD_CMD] = held, has_held
        sc[_STATE] = NORMAL
        sc[_HAS_ENVELOPE] = 1.0 if ramp_in else 0.0  # ramp-in window, from zero half-width
        # Joints outside the range at the first sample after a reset, not yet back: unknown
        # until that sample after a reset, none at the start.
        sc[_HAS_OUTSIDE] = 0.0 if after_reset else 1.0
        self._reported[:] = 0.0
        self._stop_reason = ""

    def reset(self, t: float) -> None:
        """Explicit restart after a protective stop: the drive starts from the torque it held,
        and the felt spring torque is held to the ramp-in from the one at the reset."""
        self.events.append(SafetyEvent(t, "reset", None, "explicit reset; assist ramps in"))
        mem, sc = self._memory, self._scalars
        mem[_HELD_CMD] = mem[_LAST_CMD]
        sc[_HAS_HELD_CMD] = sc[_HAS_LAST_CMD]
        self._start_fresh(ramp_in=True, after_reset=True)

    @property
    def stopped(self) -> bool:
        """Whether a protective stop is in progress or holding."""
        return self.state != NORMAL

    def _reason(self, template: int, name: str, joint: int, number: Any,
                torque: np.ndarray | None) -> str:
        margin = self.params.range_margin
        if template == _T_NO_FIRST:
            return f"{name} has no valid first sample"
        if template == _T_REACQUIRE:
            return f"{name} settled at a new level; accepted"
        if template == _T_REJECTED_HELD:
            return f"{name} sample {number!r} rejected; held"
        if template == _T_RUN:
            return f"{name}: {int(number)} bad samples in a row"
        if template == _T_REJECTED:
            return f"{name} sample {number!r} rejected"
        if template == _T_FROZEN:
            return f"{name} has not changed for {number:.3f} s while driven"
        if template == _T_RANGE:
            return (f"link angle {number:.4f} rad outside "
                    f"[{self.lower[joint]:g}, {self.upper[joint]:g}] ± {margin:g}")
        if template == _T_SPEED:
            return f"link speed {number:.3f} rad/s beyond {self.speed[joint]:g} rad/s"
        if template == _T_RATE:
            return f"spring-torque rate {number:.1f} N·m/s beyond {self.spring_rate[joint]:g} N·m/s"
        if template == _T_MISSED:
            return f"no command ({int(number)} in a row); ramping down"
        if template == _T_WATCHDOG:
            return f"{int(number)} missed cycles in a row"
        if template == _T_NONFINITE:
            return f"command {np.asarray(torque).tolist()} rejected; held"
        if template == _T_STOP:
            return f"protective stop ({EVENT_KINDS[int(number)]})"
        if template == _T_STOPPED:
            return "motor held where the stop began; the spring carries the arm"
        if template == _T_COMMAND:
            return (f"controller asks {number:.3g} × the drive's limit "
                    f"{self.torque_limit[joint]:g} N·m for {self.params.command_cycles} cycles "
                    f"(bound {self.params.command_factor:g} ×)")
        if template == _T_TRACKING:
            return (f"felt spring torque {number:.3g} N·m away from the controller's assist "
                    f"reference for {self.params.tracking_cycles} cycles (bound "
                    f"{self.tracking_bound[joint]:g} N·m)")
        if template == _T_WINDUP:
            return (f"command grew by {number:.3g} N·m while clipped for "
                    f"{self.params.windup_cycles} cycles (bound {self.params.windup_growth:g} × "
                    f"{self.torque_limit[joint]:g} N·m)")
        if template == _T_RAMP_IN:
            return (f"felt spring torque {number:.3g} N·m away from the one at the restart, "
                    f"beyond the ramp-in of {self.ramp_rate[joint]:g} N·m/s "
                    f"(+ {self.params.ramp_in_tolerance:g} N·m)")
        return "arm at standstill, held"

    def _record(self, t: float, count: int, torque: np.ndarray | None = None) -> None:
        """Turn the kernel's ``count`` event codes into :class:`SafetyEvent`s at time ``t``."""
        if count > self._codes.shape[0]:
            raise RuntimeError(f"supervisor: {count} events in one sample overflow the table "
                               f"of {self._codes.shape[0]}")
        for kind_code, joint_code, template, channel, number in self._codes[:count]:
            kind = EVENT_KINDS[int(kind_code)]
            joint = None if joint_code < 0 else int(joint_code)
            reason = self._reason(int(template), CHANNELS[int(channel)], int(joint_code),
                                  number, torque)
            if kind == "stop":
                previous = self.events[-1]
                self._stop_reason = f"{previous.kind}: {previous.reason}"
            self.events.append(SafetyEvent(t, kind, joint, reason))

    # ----------------------------------------------------------------- sensors
    def check(self, m: Measurement, dt: float) -> Measurement:
        """A plausible measurement: bad samples replaced by the held prediction."""
        out = np.empty((5, self.n))
        count = supervisor_check(
            self._limits, self._memory, self._scalars, self._reported, self._codes,
            np.asarray(m.theta_motor, dtype=float), np.asarray(m.theta_link, dtype=float),
            np.asarray(m.dtheta_motor, dtype=float), np.asarray(m.dtheta_link, dtype=float),
            np.asarray(m.spring_torque, dtype=float), float(m.t), float(dt), out)
        if count:
            self._record(m.t, count)
        return Measurement(t=m.t, theta_motor=out[_TM], dtheta_motor=out[_DTM],
                           theta_link=out[_TL], dtheta_link=out[_DTL], spring_torque=out[_TS],
                           applied_torque=m.applied_torque)

    # ----------------------------------------------------------------- command
    def command(self, t: float, dt: float, torque: np.ndarray | None,
                measurement: Measurement, assist: np.ndarray | None = None) -> np.ndarray:
        """The torque to send to the drive for the coming period [N·m].

        Args:
            t: Time [s].
            dt: Control period [s].
            torque: The controller's command, or ``None`` for a missed cycle.
            measurement: The checked measurement of this period.
            assist: The controller's assistive-torque reference τ_r [N·m] for the tracking
                monitor, or ``None`` (a controller without one: no tracking monitor).
        """
        out = np.empty(self.n)
        wanted = self._no_torque if torque is None else np.asarray(torque, dtype=float)
        ref = self._no_torque if assist is None else np.asarray(assist, dtype=float)
        count = supervisor_command(
            self._limits, self._memory, self._scalars, self._reported, self._codes, wanted,
            torque is not None, ref, assist is not None,
            np.asarray(measurement.spring_torque, dtype=float),
            np.asarray(measurement.theta_motor, dtype=float),
            np.asarray(measurement.dtheta_motor, dtype=float),
            np.asarray(measurement.dtheta_link, dtype=float), float(measurement.t), float(dt),
            out)
        if count:
            self._record(t, count, wanted)
        return out


# ------------------------------------------------------------------ the restart, bumpless
def impedance_gains(controller: Controller, n: int) -> tuple[np.ndarray, np.ndarray]:
    """The controller's own impedance gains K_a, B_a of (6) [N·m/rad, N·m·s/rad], per joint:
    the first :class:`~sulpes.controllers.AdmittanceParams` in its ``params`` (UPPAC's,
    NN-SMC's and BLFTC's ``outer``, a trainer's ``uppac.outer``), zeros for a controller
    without one (its reference then rejoins from the posture alone)."""
    pending = [getattr(controller, "params", None)]
    while pending:
        params = pending.pop(0)
        if isinstance(params, AdmittanceParams):
            return (per_joint("impedance_stiffness", params.impedance_stiffness, n),
                    per_joint("impedance_damping", params.impedance_damping, n))
        if params is not None and hasattr(params, "__dataclass_fields__"):
            pending += [getattr(params, name) for name in params.__dataclass_fields__]
    return np.zeros(n), np.zeros(n)


class Rejoin(Controller):
    """A controller whose restart after an operator's reset is bumpless (the same for every
    controller): after a reset it follows a reference that starts where the arm is held and
    rejoins the task's reference within ``rejoin_time``.

    While the arm is held by a protective stop the task's reference moves on (a second of
    the circle is 0.3–0.5 rad at the joints).  A controller restarted against it would see
    the whole gap at once: the impedance law (6) asks K_a × the gap (3000 N·m/rad × 0.5 rad,
    many times the drive's limit), the admittance (7) turns it into a motor reference running
    at tens of rad/s, and the command-limit monitor stops it again within 5 ms (measured,
    FAULTS.md).  So from the first sample after a reset, t₀, the reference the controller is
    given is the task's θ_d offset by

        δ(τ) = m(τ) + w(τ/T) δ₀ − (1 − w(τ/T)) m(∞) + T_v² h₂(τ/T_v) δ̈₀,   τ = t − t₀,

    δ₀ = θ_l + τ_s/K_a − θ_d, δ̇₀ = θ̇_l − θ̇_d and δ̈₀ = −θ̈_d at t₀ (checked measurements;
    K_a the controller's own impedance stiffness, :func:`impedance_gains`).  m takes up the
    velocity: ṁ = δ̇₀ (1 − 3v² + 2v³), v = τ/T_v ≤ 1, monotone from δ̇₀ to 0 within T_v =
    ``match_time`` (so the reference's speed stays between the arm's and the task's), m(∞) =
    δ̇₀ T_v/2; w(s) = 1 − 10s³ + 15s⁴ − 6s⁵ takes the position gap out over T = max(
    ``rejoin_time``, 1.875 max|δ₀ + m(∞)| / ``rejoin_speed``), never faster than
    ``rejoin_speed``; h₂(v) = ½v²(1 − v)³ takes up the acceleration.  At t₀ the reference is
    where the arm is, offset by τ_s/K_a, moving with it and not accelerating: the impedance
    law gives exactly the spring torque that holds the arm, τ_r = K_a τ_s/K_a + B_a·0 = τ_s,
    as at a run's start in the droop equilibrium (SPEC §11).  Value, velocity and
    acceleration have no step; from t₀ + T on the reference is the task's.  The patient still
    pulls towards the task's reference (the plant's), and the log records the task's.

    The controller's first reset (before its first sample: the start of a run) is no
    restart: nothing changes there, so every run without a reset gives the same numbers;
    ``at_start`` rejoins at the start too (a device switched on with the arm away from where
    the task begins, the supervisor's ``ramp_in_at_start``).
    """

    def __init__(self, controller: Controller, rejoin_time: float = REJOIN_TIME, *,
                 match_time: float = MATCH_TIME, rejoin_speed: float = REJOIN_SPEED,
                 at_start: bool = False) -> None:
        for key, value in (("rejoin_time", rejoin_time), ("match_time", match_time),
                           ("rejoin_speed", rejoin_speed)):
            if isinstance(value, bool) or not (isinstance(value, (int, float))
                                               and math.isfinite(value) and value > 0):
                raise ConfigError(key, value, "must be finite and > 0 [s]")
        if match_time > rejoin_time:
            raise ConfigError("match_time", match_time,
                              f"must not exceed rejoin_time ({rejoin_time:g} s)")
        self.match_time = float(match_time)
        self.rejoin_speed = float(rejoin_speed)
        self._length = float(rejoin_time)
        self.inner = controller
        self.rejoin_time = float(rejoin_time)
        self.name = controller.name
        self.diagnostic_names = controller.diagnostic_names
        self.at_start = bool(at_start)
        self._ran = False
        self._armed = False
        self._start: float | None = None
        self._offset: np.ndarray | None = None
        self._rate: np.ndarray | None = None
        self._accel = np.zeros(0)
        self._gains: tuple[np.ndarray, np.ndarray] | None = None

    @property
    def params(self) -> Any:
        return getattr(self.inner, "params", None)

    def parameters(self) -> dict[str, Any]:
        return {**self.inner.parameters(), "rejoin_time": self.rejoin_time,
                "match_time": self.match_time, "rejoin_speed": self.rejoin_speed}

    @property
    def length(self) -> float:
        """T of the current (or last) rejoin [s]: ``rejoin_time``, longer for a larger gap."""
        return self._length

    def reset(self) -> None:
        """Reset the controller; after its first sample a reset is a restart, and the next
        sample starts the rejoin."""
        self.inner.reset()
        self._armed = self._ran or self.at_start
        self._start = None

    def offset(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
        """δ, δ̇, δ̈ at time ``t`` [rad, rad/s, rad/s²], or None outside a rejoin."""
        if self._start is None or self._offset is None or self._rate is None:
            return None
        tau = t - self._start
        if tau >= self._length:
            self._start = None
            return None
        tau = max(tau, 0.0)
        T, Tv = self._length, self.match_time
        s = tau / T
        w = 1.0 - s ** 3 * (10.0 - 15.0 * s + 6.0 * s * s)
        dw = -30.0 * s * s * (1.0 - s) ** 2 / T
        ddw = -60.0 * s * (1.0 - s) * (1.0 - 2.0 * s) / (T * T)
        final = 0.5 * Tv * self._rate                       # m(∞)
        gap = self._offset + final
        shift = w * gap - final
        rate = dw * gap
        accel = ddw * gap
        if tau < Tv:
            v = tau / Tv
            shift = shift + Tv * self._rate * (v - v ** 3 + 0.5 * v ** 4) \
                + Tv * Tv * 0.5 * v * v * (1.0 - v) ** 3 * self._accel
            rate = rate + self._rate * (1.0 - 3.0 * v * v + 2.0 * v ** 3) \
                + Tv * 0.5 * (2.0 * v - 9.0 * v ** 2 + 12.0 * v ** 3 - 5.0 * v ** 4) * self._accel
            accel = accel - self._rate * (6.0 * v - 6.0 * v * v) / Tv \
                + 0.5 * (2.0 - 18.0 * v + 36.0 * v ** 2 - 20.0 * v ** 3) * self._accel
        else:
            shift = shift + final
        return shift, rate, accel

    def _arm(self, t: float, theta_l: np.ndarray, dtheta_l: np.ndarray, tau_s: np.ndarray,
             theta_d: np.ndarray, dtheta_d: np.ndarray, ddtheta_d: np.ndarray) -> None:
        """Start the rejoin at ``t`` from the checked measurement and the task's reference."""
        self._armed = False
        n = len(theta_l)
        if self._gains is None:
            self._gains = impedance_gains(self.inner, n)
        k_a = self._gains[0]
        relief = np.divide(tau_s, k_a, out=np.zeros(n), where=k_a > 0)
        offset = theta_l + relief - theta_d
        rate = dtheta_l - dtheta_d
        accel = -ddtheta_d
        ok = np.isfinite(offset) & np.isfinite(rate) & np.isfinite(accel)
        self._offset = np.where(ok, offset, 0.0)
        self._rate = np.where(ok, rate, 0.0)
        self._accel = np.where(ok, accel, 0.0)
        gap = float(np.max(np.abs(self._offset + 0.5 * self.match_time * self._rate),
                           initial=0.0))
        self._length = max(self.rejoin_time, 1.875 * gap / self.rejoin_speed)
        self._start = t

    def compute(self, io: np.ndarray, t: float, dt: float) -> dict[str, Any] | None:
        if self._armed:
            self._arm(t, io[THETA_L], io[DTHETA_L], io[TAU_S], io[THETA_D], io[DTHETA_D],
                      io[DDTHETA_D])
        self._ran = True
        shift = self.offset(t)
        if shift is None:
            return self.inner.compute(io, t, dt)
        task = io[THETA_D:DDTHETA_D + 1].copy()
        io[THETA_D] += shift[0]
        io[DTHETA_D] += shift[1]
        io[DDTHETA_D] += shift[2]
        try:
            return self.inner.compute(io, t, dt)
        finally:
            io[THETA_D:DDTHETA_D + 1] = task  # the log keeps the task's reference

    def step(self, measurement: Measurement, reference: Reference, dt: float) -> Command:
        """One sample through the wrapped controller's :meth:`step`, with the rejoin's
        reference (for a loop that does not call :meth:`compute`)."""
        t = measurement.t
        if self._armed:
            self._arm(t, np.asarray(measurement.theta_link, dtype=float),
                      np.asarray(measurement.dtheta_link, dtype=float),
                      np.asarray(measurement.spring_torque, dtype=float),
                      np.asarray(reference.theta, dtype=float),
                      np.asarray(reference.dtheta, dtype=float),
                      np.asarray(reference.ddtheta, dtype=float))
        self._ran = True
        shift = self.offset(t)
        if shift is not None:
            reference = Reference(t=reference.t, theta=reference.theta + shift[0],
                                  dtheta=reference.dtheta + shift[1],
                                  ddtheta=reference.ddtheta + shift[2])
        return self.inner.step(measurement, reference, dt)
