"""A motor-side PD controller behind the paper's outer loop.

A simple, robust baseline to exercise the closed loop: the outer loop (SPEC eqs. 6–8) gives the
motor reference θ_r, θ̇_r, and::

    τ_m = τ̂_s + K_p (θ_r − θ_m) + K_d (θ̇_r − θ̇_m)

where τ̂_s is the measured spring torque (feed-forward on by default), which turns the motor
side (2) into an inertia the PD can place.  It is not one of the paper's controllers.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from sulpes.controllers.base import KernelController, io_layout
from sulpes.controllers.layout import Layout, check_rows, gain
from sulpes.controllers.outer import (
    OUTER_GAINS,
    OUTER_MEMORY,
    AdmittanceParams,
    ImpedanceAdmittance,
    outer_law,
)
from sulpes.jit import njit

__all__ = ["MotorPD", "MotorPDParams", "GAINS", "MEMORY", "IO", "pd_step"]

DIAGNOSTICS = ("theta_r", "dtheta_r", "z1")
"""Rows :func:`pd_step` writes after the I/O rows."""


@dataclass(frozen=True)
class MotorPDParams:
    """Gains of :class:`MotorPD`; per joint, scalars broadcast."""

    stiffness: Any = field(default=400.0, metadata=gain(unit="N·m/rad", check="nonnegative"))
    """K_p [N·m/rad] on the motor-angle error."""
    damping: Any = field(default=40.0, metadata=gain(unit="N·m·s/rad", check="nonnegative"))
    """K_d [N·m·s/rad] on the motor-velocity error."""
    spring_feedforward: bool = field(default=True, metadata=gain(per_joint=False))
    """Add the measured spring torque to the command."""
    outer: AdmittanceParams = field(default_factory=AdmittanceParams,
                                    metadata={"layout": OUTER_GAINS})
    """Outer-loop gains and nominal SEA."""


GAINS = Layout.of(MotorPDParams, "pd gains")
"""The PD's gain rows, one per gain field of :class:`MotorPDParams` and the outer loop's block."""
MEMORY = Layout("pd memory", ("outer", OUTER_MEMORY))
"""The PD's state rows: the outer loop's memory."""
IO = io_layout("pd", DIAGNOSTICS)
"""The PD's I/O rows: :data:`~sulpes.signals.IO_SIGNALS`, then :data:`DIAGNOSTICS`."""
G, M, R = GAINS.index, MEMORY.index, IO.index
_ROWS = (GAINS.size, MEMORY.size, IO.size)


@njit(counted=False)
def pd_step(p, s, io, t, dt):  # type: ignore[no-untyped-def]
    """τ_m = τ̂_s + K_p(θ_r − θ_m) + K_d(θ̇_r − θ̇_m) for every joint (column) of ``io``.

    ``p``/``s``: packed gains and state (rows :data:`GAINS`, :data:`MEMORY`); ``io``: rows
    :data:`IO`.
    """
    check_rows(p, s, io, _ROWS)
    outer_g, outer_m = p[G.outer], s[M.outer]
    for i in range(io.shape[1]):
        y = io[R.theta_motor, i]
        tau_r, yd, dyd, _ = outer_law(outer_g, outer_m, i, io[R.theta_link, i],
                                      io[R.dtheta_link, i], y, io[R.theta_d, i],
                                      io[R.dtheta_d, i], dt)
        z1 = y - yd
        u = -p[G.stiffness, i] * z1 + p[G.damping, i] * (dyd - io[R.dtheta_motor, i])
        if p[G.spring_feedforward, i] != 0.0:
            u += io[R.spring_torque, i]
        io[R.motor_torque, i], io[R.assist_torque_ref, i] = u, tau_r
        io[R.theta_r, i], io[R.dtheta_r, i], io[R.z1, i] = yd, dyd, z1


class MotorPD(KernelController):
    """PD on the motor angle, tracking the admittance reference θ_r."""

    name = "pd"
    diagnostic_names = DIAGNOSTICS
    kernel = staticmethod(pd_step)
    joint_axes = (1, 1)

    def __init__(self, params: MotorPDParams, n: int, *, diagnostics: bool = True) -> None:
        super().__init__(n, diagnostics=diagnostics)
        self.params = params
        self.gains = GAINS.pack_params(params, n, "pd.", outer=0.0)  # K_p, K_d checked first
        self.outer = ImpedanceAdmittance(params.outer, n)
        self.gains[G.outer] = self.outer.gains
        self.k_p, self.k_d = (self.gains[GAINS.row(key)].copy()
                              for key in ("stiffness", "damping"))
        self.memory = MEMORY.zeros(n)
        self.kernel_args = (self.gains, self.memory)

    def reset(self) -> None:
        self.memory[:] = 0.0
