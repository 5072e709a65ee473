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

This module holds :class:`Supervisor`, which composes the parts, and re-exports what it used to
define; each part lives in a module of its own in ``sulpes/safety/``:

* :mod:`sulpes.safety.params`: :class:`SupervisorParams` (every limit, with its units), their
  validation, and :class:`SafetyEvent`;
* :mod:`sulpes.safety.layout`: the states (:data:`NORMAL`, :data:`STOPPING`,
  :data:`STOPPED`), the layouts of the compiled kernels' arrays (limits, memory, scalars,
  channels, the event table: named rows, indexed by name) and event codes, and the helpers they
  share;
* :mod:`sulpes.safety.sensors`: the sensor checks and the monitors on the measurement (1 and
  2 above: :func:`supervisor_check`);
* :mod:`sulpes.safety.monitors`: the monitors on the controller (3);
* :mod:`sulpes.safety.stop`: the command shaping, the watchdog and the protective stop with
  its hold and ramp-in (4 and 5: :func:`supervisor_command`);
* :mod:`sulpes.safety.rejoin`: :class:`Rejoin`, the bumpless restart.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from sulpes.safety.layout import (
    CHANNEL_ROWS,
    CHANNELS,
    EVENT,
    EVENT_KINDS,
    LIMITS,
    MEMORY,
    NORMAL,
    REPORTED,
    SCALARS,
    STOPPED,
    STOPPING,
    TEMPLATES,
)
from sulpes.safety.params import HOLD_BANDWIDTH as HOLD_BANDWIDTH
from sulpes.safety.params import SafetyEvent, SupervisorParams, validated_limits
from sulpes.safety.params import unbounded_per_joint as unbounded_per_joint
from sulpes.safety.rejoin import MATCH_TIME as MATCH_TIME
from sulpes.safety.rejoin import REJOIN_SPEED as REJOIN_SPEED
from sulpes.safety.rejoin import REJOIN_TIME, Rejoin
from sulpes.safety.rejoin import impedance_gains as impedance_gains
from sulpes.safety.sensors import supervisor_check
from sulpes.safety.stop import supervisor_command
from sulpes.signals import Measurement

__all__ = ["SupervisorParams", "Supervisor", "SafetyEvent", "Rejoin", "NORMAL", "STOPPING",
           "STOPPED", "REJOIN_TIME"]
# Imported ``X as X`` above: re-exported from the modules that now define them, for code that
# imports them from here (HOLD_BANDWIDTH, unbounded_per_joint, MATCH_TIME, REJOIN_SPEED,
# impedance_gains; CHANNELS, EVENT_KINDS, supervisor_check and supervisor_command are used
# here).

M, S, C, E, T = MEMORY.index, SCALARS.index, CHANNEL_ROWS.index, EVENT.index, TEMPLATES.index


class Supervisor:
    """Safety supervisor for ``n`` joints; see the module text."""

    def __init__(self, params: SupervisorParams, n: int) -> None:
        self.params = params
        self.n = n
        limits = validated_limits(params, n)
        self.torque_limit = limits["torque_limit"]
        self.lower = limits["lower"]
        self.upper = limits["upper"]
        self.speed = limits["speed"]
        self.rate = limits["rate"]
        self.spring_rate = limits["spring_rate"]
        self.stop_rate = limits["stop_rate"]
        self.ramp_rate = limits["ramp_rate"]
        self.hold_stiffness = limits["hold_stiffness"]
        self.hold_damping = limits["hold_damping"]
        self.tracking_bound = limits["tracking_bound"]
        # The per-joint limits as validated, the others as given (scalars, broadcast).
        self._limits = LIMITS.pack({name: limits[name] if name in limits
                                    else getattr(params, name) for name in LIMITS.names}, n)
        self._memory = MEMORY.zeros(n)
        self._scalars = np.zeros(SCALARS.size)
        self._reported = REPORTED.zeros(n + 1)
        self._codes = np.zeros((32 * n + 16, EVENT.size))
        """Event codes written by the last kernel call (bounded per call: see the kernels)."""
        self._no_torque = np.zeros(n)
        self.events: list[SafetyEvent] = []
        self._stop_reason = ""
        self._start_fresh(ramp_in=params.ramp_in_at_start)

    # ----------------------------------------------------------------- state
    @property
    def state(self) -> int:
        """NORMAL, STOPPING or STOPPED."""
        return int(self._scalars[S.state])

    @state.setter
    def state(self, value: int) -> None:
        self._scalars[S.state] = value

    def _start_fresh(self, ramp_in: bool, after_reset: bool = False) -> None:
        """Every memory afresh, except the command the drive held (``M.held_cmd``)."""
        mem, sc = self._memory, self._scalars
        held, has_held = mem[M.held_cmd].copy(), sc[S.has_held_cmd]
        mem[:] = 0.0
        sc[:] = 0.0
        mem[M.held_cmd], sc[S.has_held_cmd] = held, has_held
        sc[S.state] = NORMAL
        sc[S.has_envelope] = 1.0 if ramp_in else 0.0  # ramp-in window, from zero half-width
        # Joints outside the range at the first sample after a reset, not yet back: unknown
        # until that sample after a reset, none at the start.
        sc[S.has_outside] = 0.0 if after_reset else 1.0
        self._reported[:] = 0.0
        self._stop_reason = ""

    def reset(self, t: float) -> None:
        """Explicit restart after a protective stop: the drive starts from the torque it held,
        and the felt spring torque is held to the ramp-in from the one at the reset."""
        self.events.append(SafetyEvent(t, "reset", None, "explicit reset; assist ramps in"))
        mem, sc = self._memory, self._scalars
        mem[M.held_cmd] = mem[M.last_cmd]
        sc[S.has_held_cmd] = sc[S.has_last_cmd]
        self._start_fresh(ramp_in=True, after_reset=True)

    @property
    def stopped(self) -> bool:
        """Whether a protective stop is in progress or holding."""
        return self.state != NORMAL

    def _reason(self, template: int, name: str, joint: int, number: Any,
                torque: np.ndarray | None) -> str:
        margin = self.params.range_margin
        if template == T.no_first:
            return f"{name} has no valid first sample"
        if template == T.reacquire:
            return f"{name} settled at a new level; accepted"
        if template == T.rejected_held:
            return f"{name} sample {number!r} rejected; held"
        if template == T.run:
            return f"{name}: {int(number)} bad samples in a row"
        if template == T.rejected:
            return f"{name} sample {number!r} rejected"
        if template == T.frozen:
            return f"{name} has not changed for {number:.3f} s while driven"
        if template == T.range:
            return (f"link angle {number:.4f} rad outside "
                    f"[{self.lower[joint]:g}, {self.upper[joint]:g}] ± {margin:g}")
        if template == T.speed:
            return f"link speed {number:.3f} rad/s beyond {self.speed[joint]:g} rad/s"
        if template == T.rate:
            return f"spring-torque rate {number:.1f} N·m/s beyond {self.spring_rate[joint]:g} N·m/s"
        if template == T.missed:
            return f"no command ({int(number)} in a row); ramping down"
        if template == T.watchdog:
            return f"{int(number)} missed cycles in a row"
        if template == T.nonfinite:
            return f"command {np.asarray(torque).tolist()} rejected; held"
        if template == T.stop:
            return f"protective stop ({EVENT_KINDS[int(number)]})"
        if template == T.stopped:
            return "motor held where the stop began; the spring carries the arm"
        if template == T.command:
            return (f"controller asks {number:.3g} × the drive's limit "
                    f"{self.torque_limit[joint]:g} N·m for {self.params.command_cycles} cycles "
                    f"(bound {self.params.command_factor:g} ×)")
        if template == T.tracking:
            return (f"felt spring torque {number:.3g} N·m away from the controller's assist "
                    f"reference for {self.params.tracking_cycles} cycles (bound "
                    f"{self.tracking_bound[joint]:g} N·m)")
        if template == T.windup:
            return (f"command grew by {number:.3g} N·m while clipped for "
                    f"{self.params.windup_cycles} cycles (bound {self.params.windup_growth:g} × "
                    f"{self.torque_limit[joint]:g} N·m)")
        if template == T.ramp_in:
            return (f"felt spring torque {number:.3g} N·m away from the one at the restart, "
                    f"beyond the ramp-in of {self.ramp_rate[joint]:g} N·m/s "
                    f"(+ {self.params.ramp_in_tolerance:g} N·m)")
        return "arm at standstill, held"

    def _record(self, t: float, count: int, torque: np.ndarray | None = None) -> None:
        """Turn the kernel's ``count`` event codes into :class:`SafetyEvent`s at time ``t``."""
        if count > self._codes.shape[0]:
            raise RuntimeError(f"supervisor: {count} events in one sample overflow the table "
                               f"of {self._codes.shape[0]}")
        for code in self._codes[:count]:
            kind = EVENT_KINDS[int(code[E.kind])]
            joint_code = int(code[E.joint])
            joint = None if joint_code < 0 else joint_code
            reason = self._reason(int(code[E.template]), CHANNELS[int(code[E.channel])],
                                  joint_code, code[E.number], torque)
            if kind == "stop":
                previous = self.events[-1]
                self._stop_reason = f"{previous.kind}: {previous.reason}"
            self.events.append(SafetyEvent(t, kind, joint, reason))

    # ----------------------------------------------------------------- sensors
    def check(self, m: Measurement, dt: float) -> Measurement:
        """A plausible measurement: bad samples replaced by the held prediction."""
        out = np.empty((CHANNEL_ROWS.size, self.n))
        count = supervisor_check(
            self._limits, self._memory, self._scalars, self._reported, self._codes,
            np.asarray(m.theta_motor, dtype=float), np.asarray(m.theta_link, dtype=float),
            np.asarray(m.dtheta_motor, dtype=float), np.asarray(m.dtheta_link, dtype=float),
            np.asarray(m.spring_torque, dtype=float), float(m.t), float(dt), out)
        if count:
            self._record(m.t, count)
        return Measurement(t=m.t, theta_motor=out[C.theta_motor],
                           dtheta_motor=out[C.dtheta_motor], theta_link=out[C.theta_link],
                           dtheta_link=out[C.dtheta_link], spring_torque=out[C.spring_torque],
                           applied_torque=m.applied_torque, sample_time=m.sample_time)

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
