"""A motor-side PD controller behind the paper's outer loop.

A simple, robust baseline to exercise the closed loop: the outer loop (SPEC eqs. 6–8) gives the
motor reference θ_r, θ̇_r, and::

    τ_m = τ̂_s + K_p (θ_r − θ_m) + K_d (θ̇_r − θ̇_m)

where τ̂_s is the measured spring torque (feed-forward on by default), which turns the motor
side (2) into an inertia the PD can place.  It is not one of the paper's controllers.
"""

from __future__ import annotations

from collections import namedtuple
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from sulpes.controllers.base import KernelController, per_joint
from sulpes.controllers.outer import (
    AdmittanceParams,
    ImpedanceAdmittance,
    outer_gains,
    outer_law,
    outer_memory,
)
from sulpes.jit import njit, pack_rows

__all__ = ["MotorPD", "MotorPDParams", "pd_step"]

PdGains = namedtuple("PdGains", "outer k_p k_d spring_feedforward")
_OWN_GAINS = PdGains._fields[1:]
DIAGNOSTICS = ("theta_r", "dtheta_r", "z1")


@njit
def pd_step(p, s, io, t, dt):  # type: ignore[no-untyped-def]
    """τ_m = τ̂_s + K_p(θ_r − θ_m) + K_d(θ̇_r − θ̇_m) for every joint (column) of ``io``."""
    g = PdGains(outer_gains(p[0:4]), p[4], p[5], p[6])
    mem = outer_memory(s)
    for i in range(io.shape[1]):
        tau_r, yd, dyd, _ = outer_law(g.outer, mem, i, io[0, i], io[1, i], io[2, i], io[5, i],
                                      io[6, i], dt)
        z1 = io[2, i] - yd
        u = -g.k_p[i] * z1 + g.k_d[i] * (dyd - io[3, i])
        if g.spring_feedforward[i] != 0.0:
            u += io[4, i]
        io[9, i], io[10, i] = u, tau_r
        io[11, i], io[12, i], io[13, i] = yd, dyd, z1


@dataclass(frozen=True)
class MotorPDParams:
    """Gains of :class:`MotorPD`; per joint, scalars broadcast."""

    stiffness: Any = 400.0
    """K_p [N·m/rad] on the motor-angle error."""
    damping: Any = 40.0
    """K_d [N·m·s/rad] on the motor-velocity error."""
    spring_feedforward: bool = True
    """Add the measured spring torque to the command."""
    outer: AdmittanceParams = field(default_factory=AdmittanceParams)
    """Outer-loop gains and nominal SEA."""


class MotorPD(KernelController):
    """PD on the motor angle, tracking the admittance reference θ_r."""

    name = "pd"
    diagnostic_names = DIAGNOSTICS
    kernel = staticmethod(pd_step)
    joint_axes = (1, 1)

    def __init__(self, params: MotorPDParams, n: int, *, diagnostics: bool = True) -> None:
        super().__init__(n, diagnostics=diagnostics)
        self.params = params
        self.k_p = per_joint("pd.stiffness", params.stiffness, n, nonnegative=True)
        self.k_d = per_joint("pd.damping", params.damping, n, nonnegative=True)
        self.outer = ImpedanceAdmittance(params.outer, n)
        own = {"k_p": self.k_p, "k_d": self.k_d,
               "spring_feedforward": float(params.spring_feedforward)}
        self.gains = np.vstack([self.outer.gains, pack_rows(_OWN_GAINS, own, n)])
        self.memory = np.zeros((5, n))
        self.kernel_args = (self.gains, self.memory)

    def reset(self) -> None:
        self.memory[:] = 0.0
