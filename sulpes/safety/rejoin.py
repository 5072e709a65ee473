"""The bumpless restart: :class:`Rejoin`, a wrapper that gives a controller restarted by an
operator's reset a reference rejoining the task's from where the arm is held, so that it
starts from the torque the spring holds; :func:`impedance_gains` reads the controller's own
impedance gains for it.  Its time constants are :data:`REJOIN_TIME`, :data:`MATCH_TIME` and
:data:`REJOIN_SPEED`.

It needs no model of the arm and works with every controller; the supervisor's ramp-in
(:mod:`sulpes.safety.stop`) judges what the patient then feels.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from sulpes.controllers.base import Controller, per_joint
from sulpes.controllers.layout import Layout
from sulpes.controllers.outer import AdmittanceParams
from sulpes.errors import ConfigError
from sulpes.jit import njit
from sulpes.signals import (
    DDTHETA_D,
    DTHETA_D,
    DTHETA_L,
    IO_ROWS,
    TAU_S,
    THETA_D,
    THETA_L,
    Command,
    Measurement,
    Reference,
)

__all__ = ["Rejoin", "REJOIN_TIME", "MATCH_TIME", "REJOIN_SPEED", "RANGE_MARGIN",
           "impedance_gains", "rejoin_enter", "rejoin_gap", "rejoin_leave", "rejoin_length",
           "rejoin_offset", "soft_limit"]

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


STATE = Layout("rejoin state", "armed", "ran", "active", "start", "length", "rejoin_time",
               "match_time", "rejoin_speed", "margin")
"""The rejoin's scalars: whether the next sample starts a rejoin, whether the controller has
run, whether a rejoin is under way, its start t₀ and length T [s], and the times, speed and
range margin it was built with."""
JOINTS = Layout("rejoin joints", "offset", "rate", "accel", "stiffness", "theta_d", "dtheta_d",
                "ddtheta_d", "lower", "upper", "lower_zone", "upper_zone", "shift", "shift_rate",
                "shift_accel")
"""The rejoin's rows per joint: δ₀, δ̇₀, δ̈₀, the controller's K_a, the task's reference of the
current sample (put back after the controller ran), the range of motion [rad] (±inf: none),
where the current rejoin's soft limit begins below and above (:func:`soft_limit`), and the
current sample's δ, δ̇, δ̈ (:func:`rejoin_offset`, written by :func:`rejoin_enter`)."""
RANGE_MARGIN = 0.1
"""Width of the band inside each end of the range of motion in which a rejoining reference is
bent towards the end instead of crossing it [rad] [ASSUMED] (:class:`Rejoin`)."""
_S, _J = STATE.index, JOINTS.index


@njit(counted=False)
def rejoin_offset(st, jt, t, out):  # type: ignore[no-untyped-def]
    """δ, δ̇, δ̈ at ``t`` [s] into the rows of ``out`` (shape (3, n)); False (and the rejoin
    over) outside a rejoin.  ``st``/``jt``: :data:`STATE`, :data:`JOINTS`."""
    if st[_S.active] == 0.0:
        return False
    tau = t - st[_S.start]
    big_t = st[_S.length]
    if tau >= big_t:
        st[_S.active] = 0.0
        return False
    tau = max(tau, 0.0)
    tv = st[_S.match_time]
    s = tau / big_t
    w = 1.0 - s ** 3 * (10.0 - 15.0 * s + 6.0 * s * s)
    dw = -30.0 * s * s * (1.0 - s) ** 2 / big_t
    ddw = -60.0 * s * (1.0 - s) * (1.0 - 2.0 * s) / (big_t * big_t)
    v = tau / tv
    for j in range(out.shape[1]):
        rate0, accel0 = jt[_J.rate, j], jt[_J.accel, j]
        final = 0.5 * tv * rate0                       # m(∞)
        gap = jt[_J.offset, j] + final
        shift = w * gap - final
        rate = dw * gap
        accel = ddw * gap
        if tau < tv:
            shift = shift + tv * rate0 * (v - v ** 3 + 0.5 * v ** 4) \
                + tv * tv * 0.5 * v * v * (1.0 - v) ** 3 * accel0
            rate = rate + rate0 * (1.0 - 3.0 * v * v + 2.0 * v ** 3) \
                + tv * 0.5 * (2.0 * v - 9.0 * v ** 2 + 12.0 * v ** 3 - 5.0 * v ** 4) * accel0
            accel = accel - rate0 * (6.0 * v - 6.0 * v * v) / tv \
                + 0.5 * (2.0 - 18.0 * v + 36.0 * v ** 2 - 20.0 * v ** 3) * accel0
        else:
            shift = shift + final
        out[0, j], out[1, j], out[2, j] = shift, rate, accel
    return True


@njit(counted=False)
def soft_limit(r, dr, ddr, begin, end):  # type: ignore[no-untyped-def]
    """A reference (value ``r``, rate ``dr``, acceleration ``ddr``) bent smoothly towards
    ``end`` beyond ``begin`` instead of crossing it: r' = end − s·exp(−(r − begin)/s), s = end −
    begin, for r beyond ``begin`` (either side: ``end`` < ``begin`` bends downwards), r itself
    before it.  Value and rate are continuous at ``begin`` (slope one), the value never
    reaches ``end``, and rate and acceleration follow by the chain rule."""
    s = end - begin
    if s == 0.0 or not math.isfinite(s) or (r - begin) * s <= 0.0:
        return r, dr, ddr
    e = math.exp(-(r - begin) / s)
    return end - s * e, e * dr, e * (ddr - dr * dr / s)


@njit(counted=False)
def rejoin_gap(offset, rate, match_time):  # type: ignore[no-untyped-def]
    """The gap a rejoin closes on one joint [rad]: its position gap δ₀ (``offset``) and what
    taking up its velocity gap δ̇₀ (``rate``) over ``match_time`` adds, |δ₀ + m(∞)| with
    m(∞) = δ̇₀ T_v/2 (:class:`Rejoin`)."""
    return abs(offset + 0.5 * match_time * rate)


@njit(counted=False)
def rejoin_length(rejoin_time, rejoin_speed, gap):  # type: ignore[no-untyped-def]
    """How long a rejoin over ``gap`` [rad] (the largest of the joints') lasts [s]: at least
    ``rejoin_time``, and never faster than ``rejoin_speed`` [rad/s] at the quintic's peak
    slope (1.875 × its mean) — :class:`Rejoin`'s T."""
    return max(rejoin_time, 1.875 * gap / rejoin_speed)


@njit(counted=False)
def rejoin_enter(st, jt, io, t):  # type: ignore[no-untyped-def]
    """Before the controller's sample at ``t`` [s]: start the rejoin if a restart armed it
    (from the checked measurement and the task's reference in ``io``), and while it runs put
    the offset reference into ``io``'s reference rows, keeping the task's in ``jt``.  Returns
    whether it did (then :func:`rejoin_leave` after the controller)."""
    n = io.shape[1]
    if st[_S.armed] != 0.0:
        st[_S.armed] = 0.0
        for j in range(n):
            k_a = jt[_J.stiffness, j]
            relief = io[TAU_S, j] / k_a if k_a > 0 else 0.0
            jt[_J.offset, j] = io[THETA_L, j] + relief - io[THETA_D, j]
            jt[_J.rate, j] = io[DTHETA_L, j] - io[DTHETA_D, j]
            jt[_J.accel, j] = -io[DDTHETA_D, j]
        gap = 0.0
        for j in range(n):
            ok = (math.isfinite(jt[_J.offset, j]) and math.isfinite(jt[_J.rate, j])
                  and math.isfinite(jt[_J.accel, j]))
            if not ok:
                jt[_J.offset, j] = jt[_J.rate, j] = jt[_J.accel, j] = 0.0
            gap = max(gap, rejoin_gap(jt[_J.offset, j], jt[_J.rate, j], st[_S.match_time]))
        st[_S.length] = rejoin_length(st[_S.rejoin_time], st[_S.rejoin_speed], gap)
        st[_S.start], st[_S.active] = t, 1.0
        # The soft limits begin a margin inside the range, or where the reference starts if
        # that is closer to the end (so that it starts where the arm is, with no step); none
        # for a joint that starts at or beyond an end.
        for j in range(n):
            start = io[THETA_D, j] + jt[_J.offset, j]
            lower, upper = jt[_J.lower, j], jt[_J.upper, j]
            jt[_J.upper_zone, j] = max(upper - st[_S.margin], start) if start < upper \
                else math.inf
            jt[_J.lower_zone, j] = min(lower + st[_S.margin], start) if start > lower \
                else -math.inf
    st[_S.ran] = 1.0
    if st[_S.active] == 0.0:
        return False
    shift = jt[_J.shift:_J.shift_accel + 1]  # this sample's δ, δ̇, δ̈ (no allocation)
    if not rejoin_offset(st, jt, t, shift):  # the rejoin is over
        return False
    for j in range(n):
        jt[_J.theta_d, j] = io[THETA_D, j]
        jt[_J.dtheta_d, j] = io[DTHETA_D, j]
        jt[_J.ddtheta_d, j] = io[DDTHETA_D, j]
        r = io[THETA_D, j] + shift[0, j]
        dr = io[DTHETA_D, j] + shift[1, j]
        ddr = io[DDTHETA_D, j] + shift[2, j]
        # the task's reference lies inside the range; the offset one must too
        r, dr, ddr = soft_limit(r, dr, ddr, jt[_J.upper_zone, j], jt[_J.upper, j])
        r, dr, ddr = soft_limit(r, dr, ddr, jt[_J.lower_zone, j], jt[_J.lower, j])
        io[THETA_D, j], io[DTHETA_D, j], io[DDTHETA_D, j] = r, dr, ddr
    return True


@njit(counted=False)
def rejoin_leave(jt, io):  # type: ignore[no-untyped-def]
    """After the controller's sample: the task's reference back into ``io`` (the log keeps
    it)."""
    for j in range(io.shape[1]):
        io[THETA_D, j] = jt[_J.theta_d, j]
        io[DTHETA_D, j] = jt[_J.dtheta_d, j]
        io[DDTHETA_D, j] = jt[_J.ddtheta_d, j]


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

    The offset reference is the task's moved by the gap, and the task moves on: an arm held
    near an end of its range, restarted, would be asked past that end, into the end stop,
    once the task swings that way (measured in a one-hour soak: the elbow held at 2.64 rad of
    its 2.7 rad, the task's elbow swinging 0.7 rad, a spring-rate stop 3 s after each reset,
    35 restarts in a row).  With ``position_range`` (lower, upper) [rad] per joint (the
    URDF's), the reference is bent smoothly towards an end within ``range_margin`` of it, or
    from where it starts if that is nearer the end (:func:`soft_limit`; value and rate
    continuous), so that it stays inside the range; a joint that starts at or beyond an end
    is not bent (the supervisor lets it back in).
    """

    def __init__(self, controller: Controller, rejoin_time: float = REJOIN_TIME, *,
                 match_time: float = MATCH_TIME, rejoin_speed: float = REJOIN_SPEED,
                 at_start: bool = False, position_range: tuple[Any, Any] | None = None,
                 range_margin: float = RANGE_MARGIN) -> None:
        for key, value in (("rejoin_time", rejoin_time), ("match_time", match_time),
                           ("rejoin_speed", rejoin_speed), ("range_margin", range_margin)):
            if isinstance(value, bool) or not (isinstance(value, (int, float))
                                               and math.isfinite(value) and value > 0):
                raise ConfigError(key, value, "must be finite and > 0 [s]"
                                  if key != "range_margin" else "must be finite and > 0 [rad]")
        if match_time > rejoin_time:
            raise ConfigError("match_time", match_time,
                              f"must not exceed rejoin_time ({rejoin_time:g} s)")
        self.match_time = float(match_time)
        self.rejoin_speed = float(rejoin_speed)
        self.inner = controller
        self.rejoin_time = float(rejoin_time)
        self.name = controller.name
        self.diagnostic_names = controller.diagnostic_names
        self.at_start = bool(at_start)
        self.state = np.zeros(STATE.size)
        """The rejoin's scalars (:data:`STATE`), read and written by :func:`rejoin_enter`."""
        st = self.state
        st[_S.length], st[_S.rejoin_time] = self.rejoin_time, self.rejoin_time
        st[_S.match_time], st[_S.rejoin_speed] = self.match_time, self.rejoin_speed
        st[_S.margin] = float(range_margin)
        self.range_margin = float(range_margin)
        self.position_range = None if position_range is None else (
            np.asarray(position_range[0], dtype=float), np.asarray(position_range[1],
                                                                  dtype=float))
        if self.position_range is not None and not np.all(
                self.position_range[0] < self.position_range[1]):
            raise ConfigError("position_range", [r.tolist() for r in self.position_range],
                              "needs lower < upper for every joint")
        self.joints = np.zeros((JOINTS.size, 0))
        """Its rows per joint (:data:`JOINTS`); sized by :meth:`prepare`."""

    def prepare(self, n: int) -> None:
        """Size the per-joint rows for ``n`` joints and read the controller's impedance
        stiffness K_a (:func:`impedance_gains`); the first sample does it where a loop did
        not."""
        if self.joints.shape[1] != n:
            joints = np.zeros((JOINTS.size, n))
            joints[_J.stiffness] = impedance_gains(self.inner, n)[0]
            lower, upper = (-math.inf, math.inf) if self.position_range is None \
                else self.position_range
            joints[_J.lower], joints[_J.upper] = lower, upper
            joints[_J.lower_zone], joints[_J.upper_zone] = -math.inf, math.inf
            self.joints = joints

    @property
    def params(self) -> Any:
        return getattr(self.inner, "params", None)

    def parameters(self) -> dict[str, Any]:
        return {**self.inner.parameters(), "rejoin_time": self.rejoin_time,
                "match_time": self.match_time, "rejoin_speed": self.rejoin_speed,
                "range_margin": self.range_margin,
                "position_range": None if self.position_range is None
                else [r.tolist() for r in self.position_range]}

    @property
    def length(self) -> float:
        """T of the current (or last) rejoin [s]: ``rejoin_time``, longer for a larger gap."""
        return float(self.state[_S.length])

    def reset(self) -> None:
        """Reset the controller; after its first sample a reset is a restart, and the next
        sample starts the rejoin."""
        self.inner.reset()
        st = self.state
        st[_S.armed] = 1.0 if (st[_S.ran] or self.at_start) else 0.0
        st[_S.active] = 0.0

    def begin(self, t: float, offset: np.ndarray, rate: np.ndarray, accel: np.ndarray,
              length: float | None = None) -> None:
        """Start a rejoin at ``t`` [s] from the gaps δ₀, δ̇₀, δ̈₀ [rad, rad/s, rad/s²] (what a
        restart takes from the arm), over ``length`` [s] (default ``rejoin_time``)."""
        self.prepare(len(offset))
        joints, st = self.joints, self.state
        joints[_J.offset], joints[_J.rate], joints[_J.accel] = offset, rate, accel
        st[_S.start], st[_S.active] = float(t), 1.0
        st[_S.length] = self.rejoin_time if length is None else float(length)

    def offset(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
        """δ, δ̇, δ̈ at time ``t`` [s] [rad, rad/s, rad/s²], or None outside a rejoin."""
        out = np.zeros((3, self.joints.shape[1]))
        if not rejoin_offset(self.state, self.joints, float(t), out):
            return None
        return out[0], out[1], out[2]

    def compute(self, io: np.ndarray, t: float, dt: float) -> dict[str, Any] | None:
        self.prepare(io.shape[1])
        if not rejoin_enter(self.state, self.joints, io, float(t)):
            return self.inner.compute(io, t, dt)
        try:
            return self.inner.compute(io, t, dt)
        finally:
            rejoin_leave(self.joints, io)  # the log keeps the task's reference

    def step(self, measurement: Measurement, reference: Reference, dt: float) -> Command:
        """One sample through the wrapped controller's :meth:`step`, with the rejoin's
        reference (for a loop that does not call :meth:`compute`)."""
        n = len(np.atleast_1d(measurement.theta_link))
        self.prepare(n)
        io = np.zeros((IO_ROWS, n))
        io[THETA_L], io[DTHETA_L] = measurement.theta_link, measurement.dtheta_link
        io[TAU_S] = measurement.spring_torque
        io[THETA_D], io[DTHETA_D] = reference.theta, reference.dtheta
        io[DDTHETA_D] = reference.ddtheta
        if rejoin_enter(self.state, self.joints, io, float(measurement.t)):
            reference = Reference(t=reference.t, theta=io[THETA_D].copy(),
                                  dtheta=io[DTHETA_D].copy(), ddtheta=io[DDTHETA_D].copy())
        return self.inner.step(measurement, reference, dt)
