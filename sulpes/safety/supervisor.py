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
3. shapes the command (``command``): non-finite commands are rejected (the last safe command is
   held), the torque is saturated at the drive's limit and its rate of change is limited; a
   missed controller cycle makes the drive-side watchdog ramp the torque towards zero, and
   ``watchdog_stop_cycles`` missed cycles in a row stop;
4. runs the protective stop: the motor torque drops to the spring torque the patient feels and
   then ramps to zero at ``stop_ramp_rate``, is held there, and standstill is monitored.
   Restart is never automatic: :meth:`Supervisor.reset` must be called, and the assist then
   ramps in at ``ramp_in_rate`` from the torque the drive held (zero after a stop).

Every limit is a parameter with units; :meth:`SupervisorParams.for_robot` takes the torque,
range and speed limits from the robot's URDF.  Every event is recorded with its time, joint and
reason.  The supervisor sees measurements only, like a controller.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from sulpes.controllers.base import per_joint
from sulpes.errors import ConfigError
from sulpes.signals import Measurement

__all__ = ["SupervisorParams", "Supervisor", "SafetyEvent", "NORMAL", "STOPPING", "STOPPED"]

NORMAL, STOPPING, STOPPED = 0, 1, 2
"""Supervisor states."""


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
    """Rate at which a protective stop ramps the motor torque to zero [N·m/s]."""
    ramp_in_rate: Any = 50.0
    """Rate at which the assist ramps in after a reset [N·m/s]."""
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
    ramp_in_at_start: bool = False
    """Ramp the assist in at the start, as after a reset (a device switched on with the arm not
    yet where the task wants it): the command leaves the torque the spring holds at no more
    than ``ramp_in_rate``.  False lets the controller's first command through (rate-limited
    only by ``torque_rate_limit``)."""

    @classmethod
    def for_robot(cls, robot: Any, **overrides: Any) -> SupervisorParams:
        """Limits from a robot's URDF (torque, range, speed), other values defaulted."""
        return cls(torque_limit=tuple(robot.torque_limit.tolist()),
                   position_lower=tuple(robot.position_lower.tolist()),
                   position_upper=tuple(robot.position_upper.tolist()),
                   velocity_limit=tuple(robot.velocity_limit.tolist()), **overrides)


@dataclass(frozen=True)
class SafetyEvent:
    """One thing the supervisor did or saw."""

    t: float
    """Time [s]."""
    kind: str
    """e.g. ``spike``, ``dropout``, ``frozen``, ``overspeed``, ``range``, ``spring_rate``,
    ``nonfinite_command``, ``missed_cycle``, ``watchdog``, ``stop``, ``standstill``, ``reset``."""
    joint: int | None
    reason: str

    def as_dict(self) -> dict[str, Any]:
        return {"t": self.t, "kind": self.kind, "joint": self.joint, "reason": self.reason}


@dataclass
class _Channel:
    """Plausibility state of one measured channel (all joints)."""

    last: np.ndarray | None = None
    held: np.ndarray | None = None
    bad_run: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=int))
    unchanged_since: np.ndarray | None = None
    raw_previous: np.ndarray | None = None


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
        for key in ("max_hold_samples", "reacquire_samples", "watchdog_stop_cycles",
                    "rate_violation_samples"):
            value = getattr(params, key)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ConfigError(f"supervisor.{key}", value, "must be a whole number >= 1")
        for key in ("range_margin", "spike_threshold", "velocity_jump", "freeze_time",
                    "freeze_torque", "standstill_speed"):
            value = getattr(params, key)
            if not (math.isfinite(value) and value > 0):
                raise ConfigError(f"supervisor.{key}", value, "must be finite and > 0")
        if np.any(self.lower >= self.upper):
            raise ConfigError("supervisor.position_lower", self.lower.tolist(),
                              "must be below position_upper")
        self.events: list[SafetyEvent] = []
        self._held: np.ndarray | None = None
        self._start_fresh(ramp_in=params.ramp_in_at_start)

    # ----------------------------------------------------------------- state
    def _start_fresh(self, ramp_in: bool, after_reset: bool = False) -> None:
        self.state = NORMAL
        self._channels = {name: _Channel(bad_run=np.zeros(self.n, dtype=int))
                          for name in ("theta_motor", "theta_link", "dtheta_motor",
                                       "dtheta_link", "spring_torque")}
        self._last_command: np.ndarray | None = None
        self._missed = 0
        self._rate_violations = np.zeros(self.n, dtype=int)
        self._last_spring: np.ndarray | None = None
        self._envelope: np.ndarray | None = None if not ramp_in else np.zeros(self.n)
        """Half-width of the ramp-in window about ``_center`` [N·m]; None: no ramp-in."""
        self._center: np.ndarray | None = None
        self._stop_reason = ""
        self._reported: set[tuple[str, int | None]] = set()
        self._restarted_outside: np.ndarray | None = None if after_reset else \
            np.zeros(self.n, dtype=bool)
        """Joints outside the range at the first sample after a reset, not yet back."""
        self._stop_started = False
        self._standstill_reported = False

    def reset(self, t: float) -> None:
        """Explicit restart after a protective stop: the assist ramps in from the torque the
        drive held (zero after a completed stop)."""
        self.events.append(SafetyEvent(t, "reset", None, "explicit reset; assist ramps in"))
        self._held = None if self._last_command is None else self._last_command.copy()
        self._start_fresh(ramp_in=True, after_reset=True)

    @property
    def stopped(self) -> bool:
        """Whether a protective stop is in progress or holding."""
        return self.state != NORMAL

    def _stop(self, t: float, kind: str, joint: int | None, reason: str) -> None:
        if self.state != NORMAL and (kind, joint) in self._reported:
            return  # already stopping for this: once per stop, so the record stays bounded
        self._reported.add((kind, joint))
        self.events.append(SafetyEvent(t, kind, joint, reason))
        if self.state == NORMAL:
            self.state = STOPPING
            self._stop_reason = f"{kind}: {reason}"
            self.events.append(SafetyEvent(t, "stop", joint, f"protective stop ({kind})"))

    # ----------------------------------------------------------------- sensors
    def check(self, m: Measurement, dt: float) -> Measurement:
        """A plausible measurement: bad samples replaced by the held prediction."""
        p = self.params
        theta_m = self._position("theta_motor", m.theta_motor, m.dtheta_motor, m.t, dt)
        theta_l = self._position("theta_link", m.theta_link, m.dtheta_link, m.t, dt)
        dtheta_m = self._velocity("dtheta_motor", m.dtheta_motor, m.t)
        dtheta_l = self._velocity("dtheta_link", m.dtheta_link, m.t)
        spring = np.asarray(m.spring_torque, dtype=float)
        chan = self._channels["spring_torque"]
        bad = ~np.isfinite(spring) | (np.abs(np.nan_to_num(spring)) > 1e6)
        if np.any(bad):
            for j in np.flatnonzero(bad):
                chan.bad_run[j] += 1
                self.events.append(SafetyEvent(m.t, "dropout", int(j),
                                               f"spring_torque sample {spring[j]!r} rejected"))
                if chan.bad_run[j] > p.max_hold_samples:
                    self._stop(m.t, "dropout", int(j),
                               f"spring_torque: {chan.bad_run[j]} bad samples in a row")
            held = chan.last if chan.last is not None else np.zeros(self.n)
            spring = np.where(bad, held, spring)
        chan.bad_run[~bad] = 0
        chan.last = spring.copy()
        self._monitor(m.t, dt, theta_l, dtheta_l, spring)
        self._freeze(m.t, "theta_motor", m.theta_motor, spring, p.freeze_time)
        self._freeze(m.t, "theta_link", m.theta_link, spring, p.freeze_time)
        return Measurement(t=m.t, theta_motor=theta_m, dtheta_motor=dtheta_m, theta_link=theta_l,
                           dtheta_link=dtheta_l, spring_torque=spring,
                           applied_torque=m.applied_torque)

    def _position(self, name: str, value: np.ndarray, velocity: np.ndarray, t: float,
                  dt: float) -> np.ndarray:
        chan = self._channels[name]
        value = np.asarray(value, dtype=float)
        if chan.last is None:
            if not np.all(np.isfinite(value)):
                self._stop(t, "dropout", None, f"{name} has no valid first sample")
                chan.last = np.zeros(self.n)
                chan.held = chan.last.copy()
                return chan.last.copy()
            chan.last = value.copy()
            chan.held = value.copy()
            return value.copy()
        held = chan.held if chan.held is not None else chan.last
        v = np.where(np.isfinite(velocity), velocity, 0.0)
        prediction = held + np.clip(v, -10 * self.speed, 10 * self.speed) * dt
        finite = np.isfinite(value) & (np.abs(value) < 1e3)
        plausible = finite & (np.abs(np.where(finite, value, 0.0) - prediction)
                              <= self.params.spike_threshold)
        out = np.where(plausible, value, prediction)
        for j in np.flatnonzero(~plausible):
            chan.bad_run[j] += 1
            # A small step that the following samples confirm is a real change of the signal
            # (a bias); a large one (a stuck-at-zero encoder) never is.
            consistent = (finite[j] and chan.last is not None and np.isfinite(chan.last[j])
                          and abs(value[j] - chan.last[j]) <= self.params.spike_threshold
                          and abs(value[j] - prediction[j]) <= 4 * self.params.spike_threshold)
            kind = "dropout" if not finite[j] else "spike"
            if consistent and chan.bad_run[j] >= self.params.reacquire_samples:
                out[j] = value[j]  # a step the sensor really made (bias): accept it
                chan.bad_run[j] = 0
                self.events.append(SafetyEvent(t, "reacquire", int(j),
                                               f"{name} settled at a new level; accepted"))
                continue
            if chan.bad_run[j] == 1:
                self.events.append(SafetyEvent(t, kind, int(j),
                                               f"{name} sample {value[j]!r} rejected; held"))
            if chan.bad_run[j] > self.params.max_hold_samples:
                self._stop(t, kind, int(j), f"{name}: {chan.bad_run[j]} bad samples in a row")
        chan.bad_run[plausible] = 0
        chan.last = np.where(finite, value, chan.last)
        chan.held = out.copy()
        return out

    def _velocity(self, name: str, value: np.ndarray, t: float) -> np.ndarray:
        chan = self._channels[name]
        value = np.asarray(value, dtype=float)
        finite = np.isfinite(value) & (np.abs(value) < 1e3)
        if chan.last is None:
            chan.last = np.where(finite, value, 0.0)
            return chan.last.copy()
        plausible = finite & (np.abs(np.where(finite, value, 0.0) - chan.last)
                              <= self.params.velocity_jump)
        out = np.where(plausible, value, chan.last)
        for j in np.flatnonzero(~plausible):
            chan.bad_run[j] += 1
            if chan.bad_run[j] == 1:
                self.events.append(SafetyEvent(t, "dropout" if not finite[j] else "spike",
                                               int(j), f"{name} sample {value[j]!r} rejected"))
            if chan.bad_run[j] > self.params.max_hold_samples:
                self._stop(t, "dropout" if not finite[j] else "spike", int(j),
                           f"{name}: {chan.bad_run[j]} bad samples in a row")
        chan.bad_run[plausible] = 0
        chan.last = out.copy()
        return out

    def _freeze(self, t: float, name: str, raw: np.ndarray, spring: np.ndarray,
                window: float) -> None:
        chan = self._channels[name]
        raw = np.asarray(raw, dtype=float)
        previous = chan.raw_previous
        if chan.unchanged_since is None:
            chan.unchanged_since = np.full(self.n, t)
        if previous is not None:
            same = (raw == previous) & np.isfinite(raw)
            chan.unchanged_since = np.where(same, chan.unchanged_since, t)
        chan.raw_previous = raw.copy()
        driven = np.abs(spring) > self.params.freeze_torque
        frozen = (t - chan.unchanged_since >= window) & driven
        for j in np.flatnonzero(frozen):
            self._stop(t, "frozen", int(j), f"{name} has not changed for "
                       f"{t - chan.unchanged_since[j]:.3f} s while driven")
            chan.unchanged_since[j] = t  # report once per window

    def _monitor(self, t: float, dt: float, theta_l: np.ndarray, dtheta_l: np.ndarray,
                 spring: np.ndarray) -> None:
        margin = self.params.range_margin
        below, above = theta_l < self.lower - margin, theta_l > self.upper + margin
        # Outside the range a joint stops, except one that a reset found outside (the arm fell,
        # unassisted, during the stop): the ramping-in assist may lift it back in, and it stops
        # only if it moves further out (faster than standstill).
        still = self.params.standstill_speed
        leaving = (below & (dtheta_l < -still)) | (above & (dtheta_l > still))
        if self.state == NORMAL and self._restarted_outside is None:
            self._restarted_outside = below | above
        outside = below | above
        returning = self._restarted_outside if self._restarted_outside is not None else \
            np.zeros(self.n, dtype=bool)
        self._restarted_outside = returning & outside  # back in range once: normal rules
        for j in np.flatnonzero(outside & (leaving | ~returning)):
            self._stop(t, "range", int(j), f"link angle {theta_l[j]:.4f} rad outside "
                       f"[{self.lower[j]:g}, {self.upper[j]:g}] ± {margin:g}")
        for j in np.flatnonzero(np.abs(dtheta_l) > self.speed):
            self._stop(t, "overspeed", int(j), f"link speed {dtheta_l[j]:.3f} rad/s beyond "
                       f"{self.speed[j]:g} rad/s")
        if self._last_spring is not None:
            rate = np.abs(spring - self._last_spring) / dt
            over = rate > self.spring_rate
            self._rate_violations = np.where(over, self._rate_violations + 1, 0)
            for j in np.flatnonzero(self._rate_violations >= self.params.rate_violation_samples):
                self._stop(t, "spring_rate", int(j), f"spring-torque rate {rate[j]:.1f} N·m/s "
                           f"beyond {self.spring_rate[j]:g} N·m/s")
                self._rate_violations[j] = 0
        self._last_spring = spring.copy()

    # ----------------------------------------------------------------- command
    def command(self, t: float, dt: float, torque: np.ndarray | None,
                measurement: Measurement) -> np.ndarray:
        """The torque to send to the drive for the coming period [N·m].

        Args:
            t: Time [s].
            dt: Control period [s].
            torque: The controller's command, or ``None`` for a missed cycle.
            measurement: The checked measurement of this period.
        """
        if self._last_command is None:
            # The drive already holds a torque: after a reset the one it held (zero after a
            # stop), at the start the spring's.  Start from it, never with a step.
            start = np.asarray(measurement.spring_torque, dtype=float)
            start = np.clip(np.where(np.isfinite(start), start, 0.0), -self.torque_limit,
                            self.torque_limit)
            self._last_command = start if self._held is None else self._held
            self._held = None
            if self._envelope is not None:
                self._center = self._last_command.copy()
        last = self._last_command
        if torque is None:
            self._missed += 1
            self.events.append(SafetyEvent(t, "missed_cycle", None,
                                           f"no command ({self._missed} in a row); ramping down"))
            if self._missed >= self.params.watchdog_stop_cycles:
                self._stop(t, "watchdog", None, f"{self._missed} missed cycles in a row")
            target = np.zeros(self.n)
            step = self.stop_rate * dt
        else:
            self._missed = 0
            torque = np.asarray(torque, dtype=float)
            if not np.all(np.isfinite(torque)):
                self.events.append(SafetyEvent(t, "nonfinite_command", None,
                                               f"command {torque.tolist()} rejected; held"))
                torque = np.where(np.isfinite(torque), torque, last)
            target, step = torque, self.rate * dt
        if self.state == STOPPING and not self._stop_started:
            # Start the ramp from the torque the patient feels (the spring's), not from what the
            # controller last asked for: the assist is continuous, the motor stops pushing.
            self._stop_started = True
            spring = np.asarray(measurement.spring_torque, dtype=float)
            last = np.where(np.isfinite(spring), np.clip(spring, -self.torque_limit,
                                                         self.torque_limit), 0.0)
        if self.state != NORMAL:
            target, step = np.zeros(self.n), self.stop_rate * dt
        out = last + np.clip(target - last, -step, step)
        limit = self.torque_limit
        low, high = -limit, limit
        if self._envelope is not None and self._center is not None:
            # Ramp-in: the command leaves the torque the drive held at no more than
            # ramp_in_rate, |τ − τ_held| ≤ ramp_in_rate·(t − t_start + dt).
            self._envelope = self._envelope + self.ramp_rate * dt
            low = np.maximum(low, self._center - self._envelope)
            high = np.minimum(high, self._center + self._envelope)
            if np.all(self._envelope >= 2 * self.torque_limit):
                self._envelope = None
        out = np.clip(out, low, high)
        if self.state == STOPPING and np.all(out == 0):
            self.state = STOPPED
            self.events.append(SafetyEvent(t, "stopped", None, "assist at zero; holding"))
        if self.state == STOPPED and not self._standstill_reported and \
                np.all(np.abs(measurement.dtheta_motor) < self.params.standstill_speed):
            self._standstill_reported = True
            self.events.append(SafetyEvent(t, "standstill", None, "motors at standstill"))
        self._last_command = out
        return out
