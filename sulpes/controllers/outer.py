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

:func:`impedance_torque` is (6) itself, on numbers or whole arrays; :func:`outer_law` is the
outer loop, for one joint and one sample, which calls it; every controller calls
:func:`outer_law` on its :data:`OUTER_GAINS` and :data:`OUTER_MEMORY` blocks, and the metrics
call :func:`impedance_torque` on the logged true link state.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from sulpes.controllers.layout import Layout, gain
from sulpes.jit import njit
from sulpes.signals import Measurement, Reference

__all__ = ["AdmittanceParams", "ImpedanceAdmittance", "OUTER_GAINS", "OUTER_MEMORY",
           "OuterLoopOutput", "impedance_torque", "impedance_torques", "outer_law"]


@njit
def impedance_torque(stiffness, damping, theta_d, dtheta_d, theta_l, dtheta_l):  # type: ignore[no-untyped-def]
    """Eq. (6): τ_r = K_a (θ_d − θ_l) + B_a (θ̇_d − θ̇_l) [N·m].

    ``stiffness`` K_a [N·m/rad], ``damping`` B_a [N·m·s/rad]; θ_d, θ_l [rad], θ̇_d, θ̇_l
    [rad/s].  Compiled, on numbers (one joint, one sample: :func:`outer_law`); on whole arrays
    call :func:`impedance_torques`.
    """
    return stiffness * (theta_d - theta_l) + damping * (dtheta_d - dtheta_l)


_IMPEDANCE_TORQUE = getattr(impedance_torque, "py_func", impedance_torque)


def impedance_torques(stiffness: Any, damping: Any, theta_d: Any, dtheta_d: Any, theta_l: Any,
                      dtheta_l: Any) -> np.ndarray:
    """Eq. (6) on float arrays that broadcast as numpy's (per-joint gains (n,) against logs
    (N, n): the metrics) [N·m]: the arithmetic of :func:`impedance_torque` itself, run by
    numpy (the same numbers), so that a run does not compile an array copy of the law."""
    return np.asarray(_IMPEDANCE_TORQUE(stiffness, damping, theta_d, dtheta_d, theta_l,
                                        dtheta_l), dtype=float)


@njit(counted=False)
def outer_law(g, mem, i, theta_l, dtheta_l, theta_m, theta_d, dtheta_d, dt):  # type: ignore[no-untyped-def]
    """Eqs. (6)–(8) for joint ``i`` at one sample, from the measured θ_l, θ̇_l, θ_m [rad, rad/s].

    ``g``: the :data:`OUTER_GAINS` rows, ``mem``: the :data:`OUTER_MEMORY` rows (mutated).
    Returns (τ_r [N·m], θ_r [rad], θ̇_r [rad/s], θ̈_r [rad/s²]) and advances Δθ by ``dt`` [s].
    """
    k_s, b_s = g[_G.spring_stiffness, i], g[_G.spring_damping, i]
    tau_r = impedance_torque(g[_G.impedance_stiffness, i], g[_G.impedance_damping, i],
                             theta_d, dtheta_d, theta_l, dtheta_l)
    first = mem[_M.started, i] == 0.0
    if first:
        mem[_M.deflection, i] = theta_m - theta_l  # bumpless: θ_r(0) = θ_m(0), SPEC §11
    if mem[_M.decay_dt, i] != dt:
        mem[_M.decay, i] = math.exp(-k_s * dt / b_s)
        mem[_M.decay_dt, i] = dt
    deflection = mem[_M.deflection, i]
    theta_r = theta_l + deflection
    dtheta_r = dtheta_l + (tau_r - k_s * deflection) / b_s
    previous = dtheta_r if first else mem[_M.dtheta_r_prev, i]
    ddtheta_r = (dtheta_r - previous) / dt
    decay = mem[_M.decay, i]
    mem[_M.deflection, i] = decay * deflection + (1.0 - decay) * tau_r / k_s
    mem[_M.dtheta_r_prev, i] = dtheta_r
    mem[_M.started, i] = 1.0
    return tau_r, theta_r, dtheta_r, ddtheta_r


@njit(counted=False)
def _outer_step(p, s, theta_l, dtheta_l, theta_m, theta_d, dtheta_d, dt, out):  # type: ignore[no-untyped-def]
    for i in range(theta_l.shape[0]):
        out[0, i], out[1, i], out[2, i], out[3, i] = outer_law(
            p, s, i, theta_l[i], dtheta_l[i], theta_m[i], theta_d[i], dtheta_d[i], dt)


@dataclass(frozen=True)
class AdmittanceParams:
    """Gains of the outer loop; per joint, scalars broadcast (SPEC §10 defaults)."""

    impedance_stiffness: Any = field(default=3000.0,
                                     metadata=gain(unit="N·m/rad", check="positive"))
    """K_a [N·m/rad]."""
    impedance_damping: Any = field(default=300.0,
                                   metadata=gain(unit="N·m·s/rad", check="nonnegative"))
    """B_a [N·m·s/rad]."""
    spring_stiffness: Any = field(default=30.0, metadata=gain(unit="N·m/rad", check="positive"))
    """Nominal K_s [N·m/rad]."""
    spring_damping: Any = field(default=2.0, metadata=gain(unit="N·m·s/rad", check="positive"))
    """Nominal B_s [N·m·s/rad], > 0 (the admittance ODE needs it)."""

    def gain_rows(self, n: int) -> np.ndarray:
        """The :data:`OUTER_GAINS` rows for ``n`` joints, checked.

        Raises:
            ConfigError: A gain has the wrong length or is out of range.
        """
        return OUTER_GAINS.pack_params(self, n)


OUTER_GAINS = Layout.of(AdmittanceParams, "outer gains")
"""The outer loop's gain rows, one per :class:`AdmittanceParams` field: K_a [N·m/rad],
B_a [N·m·s/rad], nominal K_s [N·m/rad] and B_s [N·m·s/rad]."""
OUTER_MEMORY = Layout("outer memory", "started", "deflection", "dtheta_r_prev", "decay",
                      "decay_dt")
"""Per joint: first-sample flag, Δθ [rad], previous θ̇_r [rad/s], e^{−K_s h/B_s} and its h."""
_G, _M = OUTER_GAINS.index, OUTER_MEMORY.index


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
        self.k_a, self.b_a, self.k_s, self.b_s = (self.gains[OUTER_GAINS.row(key)] for key in (
            "impedance_stiffness", "impedance_damping", "spring_stiffness", "spring_damping"))
        self.memory = OUTER_MEMORY.zeros(n)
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
