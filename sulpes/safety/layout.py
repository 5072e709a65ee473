"""The compiled supervisor's layout: what its two kernels share.

The per-sample work of ``Supervisor.check`` and ``Supervisor.command`` runs in two numba
kernels over plain arrays (STYLE §15, sulpes/jit.py), ``supervisor_check``
(:mod:`sulpes.safety.sensors`) and ``supervisor_command`` (:mod:`sulpes.safety.stop`).  Their
arrays are laid out the way the controllers' are (:class:`~sulpes.controllers.layout.Layout`,
STYLE §20): each is declared once, here, by its named rows, and the kernels index them by name
through the layout's ``index`` (``g[L.speed, j]``, ``mem[M.carry, j]``, ``sc[S.state]``:
namedtuples of ints and slices that numba folds as constants); every size follows from the
declaration.  This module holds

* the supervisor's states (:data:`NORMAL`, :data:`STOPPING`, :data:`STOPPED`);
* :data:`LIMITS`, the rows of the limits of :class:`~sulpes.safety.params.SupervisorParams`
  (one column per joint; a scalar limit is read from column 0);
* :data:`MEMORY`, the per-joint memory (columns = joints), and :data:`SCALARS`, the memory
  that is one number (a vector);
* :data:`CHANNEL_ROWS`, the checked channels (:data:`CHANNELS`): the rows of ``check``'s
  output and of the per-channel blocks of memory (the position channels come first, so a
  position channel's row is its row in :data:`POSITION_ROWS` too);
* the event codes: the kinds (:data:`KINDS`; the first ones, :data:`REPORTED`, can stop and are
  the rows of the "reported once per stop" table, columns joint + 1), the reason templates
  (:data:`TEMPLATES`) and the columns of the event table (:data:`EVENT`);
* the helpers every kernel calls: ``_clip`` (``np.clip`` of one float), ``_emit`` (write one
  event code), ``_stop`` (begin a protective stop, reported once per stop) and ``_in_a_row``
  (a limit beyond its bound for N cycles in a row: the controller monitors' time to react;
  the spring-rate monitor measures its rate over a window of samples instead,
  :data:`SPRING_WINDOW_MAX`).

The kernels write what happened as event codes (kind, joint, reason template, channel,
number) into a preallocated table; ``Supervisor._record`` turns them into
:class:`~sulpes.safety.params.SafetyEvent` records with their reason strings, only when an
event occurred.  ``NUMBA_DISABLE_JIT=1`` runs the same code as plain Python.
"""

from __future__ import annotations

from sulpes.controllers.layout import Layout
from sulpes.jit import njit

__all__ = ["NORMAL", "STOPPING", "STOPPED", "SPRING_WINDOW_MAX", "SPRING_SLOTS", "LIMITS",
           "MEMORY", "SCALARS", "CHANNELS", "POSITION_CHANNELS", "CHANNEL_ROWS", "POSITION_ROWS",
           "EVENT_KINDS", "STOP_KINDS", "KINDS", "REPORTED", "TEMPLATES", "EVENT"]

NORMAL, STOPPING, STOPPED = 0, 1, 2
"""Supervisor states: assisting; stopping (the motor is being brought to its hold); stopped
(the motor held at standstill, the spring carrying the arm)."""

LIMITS = Layout(
    "supervisor limits",
    "torque_limit", "lower", "upper", "speed", "rate", "spring_rate", "stop_rate", "ramp_rate",
    "range_margin", "spike_threshold", "velocity_jump", "max_hold_samples", "reacquire_samples",
    "freeze_time", "freeze_torque", "watchdog_stop_cycles", "rate_violation_samples",
    "standstill_speed", "hold_stiffness", "hold_damping", "tracking_bound", "command_factor",
    "command_cycles", "tracking_cycles", "windup_cycles", "windup_growth", "carry_time",
    "ramp_in_tolerance")
"""The limits of :class:`~sulpes.safety.params.SupervisorParams` as rows (one column per joint,
scalars broadcast; units there): the per-joint limits under the names of
:func:`~sulpes.safety.params.validated_limits`, the others under their parameter's name.  A
kernel reads a scalar one from column 0 (``g[L.spike_threshold, 0]``).  One 2-D array costs
numba far less to pass to each helper than a namedtuple of row views (5.1 against 2.1 µs for a
check, measured)."""

POSITION_CHANNELS = ("theta_motor", "theta_link")
"""The encoder channels (held with their velocity, watched for a freeze)."""
CHANNELS = (*POSITION_CHANNELS, "dtheta_motor", "dtheta_link", "spring_torque")
"""Checked channels, in the order of the kernel's per-channel memory rows and of ``check``'s
output rows."""
CHANNEL_ROWS = Layout("supervisor channels", *CHANNELS)
"""One row per checked channel: ``check``'s output, and each per-channel block of memory."""
POSITION_ROWS = Layout("supervisor position channels", *POSITION_CHANNELS)
"""One row per encoder channel: the per-encoder blocks of memory."""

SPRING_WINDOW_MAX = 16
"""The longest spring-rate window (``rate_violation_samples``) the memory has room for."""
SPRING_SLOTS = SPRING_WINDOW_MAX + 1
"""The spring-rate window's ring of samples: the window's samples and the one before it."""

MEMORY = Layout(
    "supervisor memory",
    ("last", CHANNEL_ROWS),        # last good value of each channel
    ("held", POSITION_ROWS),       # held (output) value of the position channels
    ("bad", CHANNEL_ROWS),         # rejected samples in a row
    ("unchanged", POSITION_ROWS),  # since when theta_motor / theta_link repeat [s]
    ("raw_prev", POSITION_ROWS),   # previous raw theta_motor / theta_link
    ("spring_window", SPRING_SLOTS),  # the last checked spring torques, a ring [N·m]
    "rate_viol",    # spring-rate windows in a row beyond the limit
    "envelope",     # ramp-in half-width [N·m]
    "center",       # ramp-in centre: the felt spring torque at the (re)start [N·m]
    "outside",      # joint outside its range at the first sample after a reset (1/0)
    "last_cmd",     # last command sent [N·m]
    "held_cmd",     # command the drive held at the reset [N·m]
    "hold_pos",     # motor position the stop holds [rad]
    "hold_ff",      # feedforward of the hold: the spring torque when the stop began [N·m]
    "cmd_over",     # cycles in a row the controller's command is beyond command_factor × limit
    "track_over",   # cycles in a row |τ_s − τ_r| is beyond tracking_bound
    "wind_count",   # cycles in a row the command is clipped
    "wind_start",   # |command| when the clip began [N·m]
    "hold_trust",   # the hold trusts the motor encoder (1/0)
    "alive",        # samples in a row the motor encoder has changed and been accepted
    "carry",        # the spring torque that carried the arm: its low-pass while assisting [N·m]
    "relax")        # the stop is relaxing a wound spring towards carry (1/0)
"""The supervisor's per-joint memory (columns = joints)."""

SCALARS = Layout(
    "supervisor scalars",
    "state",                            # NORMAL, STOPPING or STOPPED
    "missed",                           # missed controller cycles in a row
    ("has_last", CHANNEL_ROWS),         # the channel has a last value (1/0)
    ("has_unchanged", POSITION_ROWS),   # the encoder has a time since it repeats
    ("has_raw_prev", POSITION_ROWS),    # the encoder has a previous raw value
    "spring_unknown",                   # this sample's spring torque is held or a placeholder
    "spring_gap",                       # time since the ring's last sample, skipped ones [s]
    "spring_count",                     # spring torques in the ring (up to the window)
    "spring_head",                      # the ring's slot of the present sample
    ("spring_dt", SPRING_SLOTS),        # the ring's sample intervals [s]
    "has_envelope", "has_center", "has_outside", "has_last_cmd",
    "has_held_cmd",
    "stop_started",                     # the stop's hold has begun (1/0)
    "standstill",                       # standstill reported (1/0)
    "events")                           # events written by the last kernel call
"""The supervisor's memory that is one number (a vector)."""

STOP_KINDS = ("dropout", "spike", "frozen", "range", "overspeed", "spring_rate", "watchdog",
              "command_limit", "tracking", "windup", "ramp_in")
"""The event kinds that can stop."""
EVENT_KINDS = (*STOP_KINDS, "reacquire", "missed_cycle", "nonfinite_command", "stop", "stopped",
               "standstill")
"""Event kinds by code; the first ones, :data:`STOP_KINDS`, can stop."""
KINDS = Layout("supervisor event kinds", *EVENT_KINDS)
"""The code of each event kind (``K.spike``), as the kernels write it."""
REPORTED = Layout("supervisor reported stops", *STOP_KINDS)
"""The rows of the "reported once per stop" table (columns: joint + 1, column 0 for none):
the kinds that can stop, each at the row of its code (they come first in :data:`KINDS`)."""
TEMPLATES = Layout(
    "supervisor reason templates",
    "no_first", "reacquire", "rejected_held", "run", "rejected", "frozen", "range", "speed",
    "rate", "missed", "watchdog", "nonfinite", "stop", "stopped", "standstill", "command",
    "tracking", "windup", "ramp_in")
"""The code of each reason template (see ``Supervisor._reason``)."""
EVENT = Layout("supervisor event", "kind", "joint", "template", "channel", "number")
"""The columns of the event table: the kind's code, the joint (−1: none), the reason
template, the channel (a row of :data:`CHANNEL_ROWS`) and a number for the reason."""

S, E, K, T = SCALARS.index, EVENT.index, KINDS.index, TEMPLATES.index


@njit(counted=False)
def _clip(x, low, high):  # type: ignore[no-untyped-def]
    """``np.clip`` of one float: NaN stays NaN, ``high`` wins over ``low``."""
    if x != x:
        return x
    y = x if x > low else low
    if y != y:
        return y
    return y if y < high else high


@njit(counted=False)
def _emit(sc, ev, kind, joint, template, channel, number):  # type: ignore[no-untyped-def]
    r = int(sc[S.events])
    if r < ev.shape[0]:
        ev[r, E.kind] = kind
        ev[r, E.joint] = joint
        ev[r, E.template] = template
        ev[r, E.channel] = channel
        ev[r, E.number] = number
    sc[S.events] = r + 1


@njit(counted=False)
def _stop(sc, rep, ev, kind, joint, template, channel, number):  # type: ignore[no-untyped-def]
    """A protective stop for ``kind`` on ``joint`` (−1: none), reported once per stop."""
    if sc[S.state] != NORMAL and rep[kind, joint + 1] != 0.0:
        return
    rep[kind, joint + 1] = 1.0
    _emit(sc, ev, kind, joint, template, channel, number)
    if sc[S.state] == NORMAL:
        sc[S.state] = STOPPING
        _emit(sc, ev, K.stop, joint, T.stop, channel, kind)


@njit(counted=False)
def _in_a_row(mem, row, j, beyond, cycles):  # type: ignore[no-untyped-def]
    """A monitored limit's time to react: count in ``mem[row, j]`` the cycles in a row that
    ``beyond`` holds (a cycle within the bound starts it again); True when the count reaches
    ``cycles``, which starts it again too (the caller then stops)."""
    if beyond:
        mem[row, j] += 1.0
    else:
        mem[row, j] = 0.0
    if mem[row, j] >= cycles:
        mem[row, j] = 0.0
        return True
    return False
