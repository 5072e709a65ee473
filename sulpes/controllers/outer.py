"""The outer loop: impedance (assistive torque) and admittance (motor reference).

SPEC §4–§5::

    (6)  τ_r = K_a (θ_d − θ_l) + B_a (θ̇_d − θ̇_l)               (measured θ_l, θ̇_l)
    (7)  K_s Δθ + B_s Δθ̇ = τ_r        ⇔  Δθ̇ = B_s⁻¹ (τ_r − K_s Δθ)
    (8)  θ_r = θ_l + Δθ ,  θ̇_r = θ̇_l + Δθ̇ ,  θ̈_r by backward difference

The admittance is a first-order ODE, discretised exactly under zero-order hold of τ_r::

    Δθ_{k+1} = e^{−K_s h/B_s} Δθ_k + (1 − e^{−K_s h/B_s}) K_s⁻¹ τ_r,k

K_s and B_s here are the controller's *nominal* spring parameters, given to it as numbers; the
plant's true ones may differ.  On the first sample Δθ starts at its equilibrium K_s⁻¹ τ_r and
θ̈_r at zero (SPEC §11).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from sulpes.controllers.base import per_joint
from sulpes.signals import Measurement, Reference

__all__ = ["AdmittanceParams", "ImpedanceAdmittance", "OuterLoopOutput"]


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
    """Impedance law (6) and admittance ODE (7)–(8), per joint."""

    def __init__(self, params: AdmittanceParams, n: int) -> None:
        self.params = params
        self.k_a = per_joint("impedance_stiffness", params.impedance_stiffness, n, positive=True)
        self.b_a = per_joint("impedance_damping", params.impedance_damping, n, nonnegative=True)
        self.k_s = per_joint("spring_stiffness", params.spring_stiffness, n, positive=True)
        self.b_s = per_joint("spring_damping", params.spring_damping, n, positive=True)
        self.n = n
        self.reset()

    def reset(self) -> None:
        """Forget Δθ and the previous θ̇_r."""
        self._deflection: np.ndarray | None = None
        self._dtheta_r_prev: np.ndarray | None = None
        self._decay_dt = math.nan
        self._decay = np.ones(self.n)

    def step(self, measurement: Measurement, reference: Reference, dt: float) -> OuterLoopOutput:
        """One sample of (6)–(8); ``dt`` is the control period [s]."""
        theta_l, dtheta_l = measurement.theta_link, measurement.dtheta_link
        tau_r = self.k_a * (reference.theta - theta_l) + self.b_a * (reference.dtheta - dtheta_l)
        if self._deflection is None:
            self._deflection = tau_r / self.k_s
        deflection = self._deflection
        ddeflection = (tau_r - self.k_s * deflection) / self.b_s
        theta_r = theta_l + deflection
        dtheta_r = dtheta_l + ddeflection
        prev = dtheta_r if self._dtheta_r_prev is None else self._dtheta_r_prev
        ddtheta_r = (dtheta_r - prev) / dt
        if dt != self._decay_dt:
            self._decay = np.exp(-self.k_s * dt / self.b_s)
            self._decay_dt = dt
        self._deflection = self._decay * deflection + (1.0 - self._decay) * tau_r / self.k_s
        self._dtheta_r_prev = dtheta_r
        return OuterLoopOutput(tau_r, theta_r, dtheta_r, ddtheta_r)
