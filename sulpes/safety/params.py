"""The supervisor's parameters: :class:`SupervisorParams` (every limit, with its units), their
validation (:func:`validated_limits`), and :class:`SafetyEvent`, one record of what the
supervisor did or saw.

The limits are read from the robot's URDF where it states them
(:meth:`SupervisorParams.for_robot`); the others are defaults marked [ASSUMED] with the
reason for their value.  :class:`~sulpes.safety.supervisor.Supervisor` validates them once,
when it is built, and refuses a bad value with a :class:`~sulpes.errors.ConfigError` that
names the key and what a good value is.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from sulpes.controllers.base import per_joint
from sulpes.errors import ConfigError
from sulpes.safety.layout import SPRING_WINDOW_MAX

__all__ = ["SupervisorParams", "SafetyEvent", "HOLD_BANDWIDTH", "unbounded_per_joint",
           "validated_limits"]

HOLD_BANDWIDTH = 50.0
"""Natural frequency of the drive's motor position hold that :meth:`SupervisorParams.for_robot`
sets [rad/s]."""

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
    """The spring-rate monitor's window [sample intervals], at most 16: the measured spring
    torque's change over its last ``rate_violation_samples`` intervals (from the sample that
    many before to the present one), over the window's length, is the rate checked against
    ``spring_torque_rate_limit``; beyond it in two windows in a row stops, so a rate is acted
    on ``rate_violation_samples`` + 1 samples after it began.  Samples the supervisor holds
    (a dropout) are not in the window; their time is.  Over
    a window, not sample to sample, which differentiates the sensor noise; two windows, so
    that a one-sample outlier (at the new end of one window and the old end of another, never
    two in a row for a window of 2 samples or more) is not taken for a rate."""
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
    """One of :data:`~sulpes.safety.layout.EVENT_KINDS` or ``reset``."""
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


def validated_limits(params: SupervisorParams, n: int) -> dict[str, np.ndarray]:
    """The per-joint limits of ``params`` for ``n`` joints, validated (scalars broadcast).

    Returns the arrays under the names the supervisor keeps them by (``torque_limit``,
    ``lower``, ``upper``, ``speed``, ``rate``, ``spring_rate``, ``stop_rate``, ``ramp_rate``,
    ``hold_stiffness``, ``hold_damping``, ``tracking_bound``), after checking the scalar
    parameters too: the counts whole numbers ≥ 1, the others finite and > 0, the range
    non-empty.

    Raises:
        ConfigError: a value of the wrong shape or type, NaN, out of its range, or a lower
            end of the range of motion not below its upper end.
    """
    limits = {
        "torque_limit": per_joint("supervisor.torque_limit", params.torque_limit, n,
                                  positive=True),
        "lower": unbounded_per_joint("supervisor.position_lower", params.position_lower, n,
                                     allow=-np.inf),
        "upper": unbounded_per_joint("supervisor.position_upper", params.position_upper, n,
                                     allow=np.inf),
        "speed": unbounded_per_joint("supervisor.velocity_limit", params.velocity_limit, n,
                                     allow=np.inf)}
    if np.any(limits["speed"] <= 0):
        raise ConfigError("supervisor.velocity_limit", params.velocity_limit, "must be > 0")
    limits["rate"] = per_joint("supervisor.torque_rate_limit", params.torque_rate_limit, n,
                               positive=True)
    limits["spring_rate"] = per_joint("supervisor.spring_torque_rate_limit",
                                      params.spring_torque_rate_limit, n, positive=True)
    limits["stop_rate"] = per_joint("supervisor.stop_ramp_rate", params.stop_ramp_rate, n,
                                    positive=True)
    limits["ramp_rate"] = per_joint("supervisor.ramp_in_rate", params.ramp_in_rate, n,
                                    positive=True)
    limits["hold_stiffness"] = per_joint("supervisor.hold_stiffness", params.hold_stiffness, n,
                                         positive=True)
    limits["hold_damping"] = per_joint("supervisor.hold_damping", params.hold_damping, n,
                                       nonnegative=True)
    limits["tracking_bound"] = unbounded_per_joint("supervisor.tracking_bound",
                                                   params.tracking_bound, n, allow=np.inf)
    if np.any(limits["tracking_bound"] <= 0):
        raise ConfigError("supervisor.tracking_bound", params.tracking_bound, "must be > 0")
    for key in ("max_hold_samples", "reacquire_samples", "watchdog_stop_cycles",
                "rate_violation_samples", "command_cycles", "tracking_cycles",
                "windup_cycles"):
        value = getattr(params, key)
        if isinstance(value, bool) or not isinstance(value, int) or value < 1:
            raise ConfigError(f"supervisor.{key}", value, "must be a whole number >= 1")
    if params.rate_violation_samples > SPRING_WINDOW_MAX:
        raise ConfigError("supervisor.rate_violation_samples", params.rate_violation_samples,
                          f"the spring-rate window holds at most {SPRING_WINDOW_MAX} samples",
                          f"Give 1 to {SPRING_WINDOW_MAX}.")
    for key in ("range_margin", "spike_threshold", "velocity_jump", "freeze_time",
                "freeze_torque", "standstill_speed", "command_factor", "windup_growth",
                "carry_time", "ramp_in_tolerance"):
        value = getattr(params, key)
        if not (math.isfinite(value) and value > 0):
            raise ConfigError(f"supervisor.{key}", value, "must be finite and > 0")
    if np.any(limits["lower"] >= limits["upper"]):
        raise ConfigError("supervisor.position_lower", limits["lower"].tolist(),
                          "must be below position_upper")
    return limits
