"""The outer loop: impedance (assistive torque) and admittance (motor reference).

SPEC §4–§5::

    (6)  τ_r = K_a (θ_d − θ_l) + B_a (θ̇_d − θ̇_l)               (measured θ_l, θ̇_l)
    (7)  K_s Δθ + B_s Δθ̇ = τ_r        ⇔  Δθ̇ = B_s⁻¹ (τ_r − K_s Δθ)
    (8)  θ_r = θ_l + Δθ ,  θ̇_r = θ̇_l + Δθ̇ ,  θ̈_r by backward difference

The admittance is a first-order ODE, discretised exactly under zero-order hold of τ_r::

    Δθ_{k+1} = e^{−K_s h/B_s} Δθ_k + (1 − e^{−K_s h/B_s}) K_s⁻¹ τ_r,k

K_s and B_s here are the controller's *nominal* spring parameters, given to it as numbers; the
plant's true ones may differ.

**Bumpless start (SPEC §11).**  On the first sample Δθ starts at the deflection that is there,
θ_m − θ_l as measured, so θ_r(0) = θ_m(0) and z_1(0) = 0 whatever the start: a mismatch between
τ_r(0) and K_sΔθ(0) only sets a reference-velocity jump (τ_r − K_sΔθ)/B_s, never a position
error outside the funnel.  θ̈_r starts at zero.

:func:`outer_law` is the law, for one joint and one sample; every controller calls it.
"""

from __future__ import annotations

import math
from collections import namedtuple
from dataclasses import dataclass
from typing import Any

import numpy as np

from sulpes.controllers.base import per_joint
from sulpes.jit import njit, pack_rows
from sulpes.signals import Measurement, Reference

__all__ = ["AdmittanceParams", "ImpedanceAdmittance", "OuterGains", "OuterMemory",
           "OuterLoopOutput", "outer_gains", "outer_law", "outer_memory"]

OuterGains = namedtuple("OuterGains", "k_a b_a k_s b_s")
"""K_a [N·m/rad], B_a [N·m·s/rad], nominal K_s [N·m/rad] and B_s [N·m·s/rad]; each (m,)."""
OuterMemory = namedtuple("OuterMemory", "started deflection dtheta_r_prev decay decay_dt")
"""Per joint: first-sample flag, Δθ [rad], previous θ̇_r [rad/s], e^{−K_s h/B_s} and its h."""
OUTER_GAIN_ROWS = len(OuterGains._fields)
OUTER_MEMORY_ROWS = len(OuterMemory._fields)


@njit
def outer_gains(rows):  # type: ignore[no-untyped-def]
    """The :class:`OuterGains` view of ``rows`` (shape (4, m))."""
    return OuterGains(rows[0], rows[1], rows[2], rows[3])


@njit
def outer_memory(rows):  # type: ignore[no-untyped-def]
    """The :class:`OuterMemory` view of ``rows`` (shape (5, m)), mutated in place."""
    return OuterMemory(rows[0], rows[1], rows[2], rows[3], rows[4])


@njit
def outer_law(g, mem, i, theta_l, dtheta_l, theta_m, theta_d, dtheta_d, dt):  # type: ignore[no-untyped-def]
    """Eqs. (6)–(8) for joint ``i`` at one sample, from the measured θ_l, θ̇_l, θ_m [rad, rad/s].

    Returns (τ_r [N·m], θ_r [rad], θ̇_r [rad/s], θ̈_r [rad/s²]) and advances Δθ by ``dt`` [s].
    """
    tau_r = g.k_a[i] * (theta_d - theta_l) + g.b_a[i] * (dtheta_d - dtheta_l)
    first = mem.started[i] == 0.0
    if first:
        mem.deflection[i] = theta_m - theta_l  # bumpless: θ_r(0) = θ_m(0), SPEC §11
    if mem.decay_dt[i] != dt:
        mem.decay[i] = math.exp(-g.k_s[i] * dt / g.b_s[i])
        mem.decay_dt[i] = dt
    deflection = mem.deflection[i]
    theta_r = theta_l + deflection
    dtheta_r = dtheta_l + (tau_r - g.k_s[i] * deflection) / g.b_s[i]
    previous = dtheta_r if first else mem.dtheta_r_prev[i]
    ddtheta_r = (dtheta_r - previous) / dt
    decay = mem.decay[i]
    mem.deflection[i] = decay * deflection + (1.0 - decay) * tau_r / g.k_s[i]
    mem.dtheta_r_prev[i] = dtheta_r
    mem.started[i] = 1.0
    return tau_r, theta_r, dtheta_r, ddtheta_r


@njit
def _outer_step(p, s, theta_l, dtheta_l, theta_m, theta_d, dtheta_d, dt, out):  # type: ignore[no-untyped-def]
    g, mem = outer_gains(p), outer_memory(s)
    for i in range(theta_l.shape[0]):
        out[0, i], out[1, i], out[2, i], out[3, i] = outer_law(
            g, mem, i, theta_l[i], dtheta_l[i], theta_m[i], theta_d[i], dtheta_d[i], dt)


@dataclass(frozen=True)
class AdmittanceParams:
    """Gains of the outer loop; per joint, scalars broadcast (SPEC §10 defaults)."""

    impedance_stiffness: Any = 3000.0
    """K_a [N·m/rad]."""
    impedance_damping: Any = 300.0
    """B_a [N·m·s/rad]."""
    spring_stiffness: Any = 30.0
    """Nominal K_s [N·m/rad]."""
    spring_damping: Any = 2.0
    """Nominal B_s [N·m·s/rad], > 0 (the admittance ODE needs it)."""

    def gain_rows(self, n: int) -> np.ndarray:
        """The :class:`OuterGains` rows for ``n`` joints, checked.

        Raises:
            ConfigError: A gain has the wrong length or is out of range.
        """
        return pack_rows(OuterGains._fields, {
            "k_a": per_joint("impedance_stiffness", self.impedance_stiffness, n, positive=True),
            "b_a": per_joint("impedance_damping", self.impedance_damping, n, nonnegative=True),
            "k_s": per_joint("spring_stiffness", self.spring_stiffness, n, positive=True),
            "b_s": per_joint("spring_damping", self.spring_damping, n, positive=True)}, n)


@dataclass(frozen=True)
class OuterLoopOutput:
    """One sample of the outer loop; arrays shape (n,)."""

    assist_torque: np.ndarray
    """τ_r [N·m]."""
    theta_r: np.ndarray
    """θ_r = y_d, motor-angle reference [rad]."""
    dtheta_r: np.ndarray
    """θ̇_r = ẏ_d [rad/s]."""
    ddtheta_r: np.ndarray
    """θ̈_r = ÿ_d [rad/s²], backward difference."""


class ImpedanceAdmittance:
    """Impedance law (6) and admittance ODE (7)–(8) on their own, per joint (an adapter of
    :func:`outer_law`)."""

    def __init__(self, params: AdmittanceParams, n: int) -> None:
        self.params = params
        self.n = n
        self.gains = params.gain_rows(n)
        g = OuterGains(*self.gains)
        self.k_a, self.b_a, self.k_s, self.b_s = g.k_a, g.b_a, g.k_s, g.b_s
        self.memory = np.zeros((OUTER_MEMORY_ROWS, n))
        self._out = np.zeros((4, n))

    def reset(self) -> None:
        """Forget Δθ and the previous θ̇_r."""
        self.memory[:] = 0.0

    def step(self, measurement: Measurement, reference: Reference, dt: float) -> OuterLoopOutput:
        """One sample of (6)–(8); ``dt`` is the control period [s]."""
        _outer_step(self.gains, self.memory, measurement.theta_link, measurement.dtheta_link,
                    measurement.theta_motor, reference.theta, reference.dtheta, dt, self._out)
        out = self._out.copy()
        return OuterLoopOutput(out[0], out[1], out[2], out[3])
