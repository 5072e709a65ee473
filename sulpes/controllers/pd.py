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

from sulpes.controllers.base import Controller, per_joint
from sulpes.controllers.outer import AdmittanceParams, ImpedanceAdmittance
from sulpes.signals import Command, Measurement, Reference

__all__ = ["MotorPD", "MotorPDParams"]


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


class MotorPD(Controller):
    """PD on the motor angle, tracking the admittance reference θ_r."""

    name = "pd"

    def __init__(self, params: MotorPDParams, n: int) -> None:
        self.params = params
        self.k_p = per_joint("pd.stiffness", params.stiffness, n, nonnegative=True)
        self.k_d = per_joint("pd.damping", params.damping, n, nonnegative=True)
        self.outer = ImpedanceAdmittance(params.outer, n)

    def reset(self) -> None:
        self.outer.reset()

    def step(self, measurement: Measurement, reference: Reference, dt: float) -> Command:
        out = self.outer.step(measurement, reference, dt)
        z1 = measurement.theta_motor - out.theta_r
        torque = self.k_p * (-z1) + self.k_d * (out.dtheta_r - measurement.dtheta_motor)
        if self.params.spring_feedforward:
            torque = torque + measurement.spring_torque
        return Command(motor_torque=torque, assist_torque_ref=out.assist_torque,
                       diagnostics={"theta_r": out.theta_r, "dtheta_r": out.dtheta_r, "z1": z1})
