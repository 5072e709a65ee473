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
from sulpes.controllers.outer import AdmittanceParams
from sulpes.errors import ConfigError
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

__all__ = ["Rejoin", "REJOIN_TIME", "MATCH_TIME", "REJOIN_SPEED", "impedance_gains"]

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
