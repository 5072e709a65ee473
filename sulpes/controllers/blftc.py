"""BLFTC baseline (SPEC ~52, ref. [33]): log-BLF backstepping with time-delay estimation.

Same outer loop, admittance and plant as UPPAC.  With a constant symmetric error bound k_e::

    e_1 = y − y_d ,  α_1 = ẏ_d − k_1 e_1 ,  e_2 = ẏ − α_1 ,  α̇_1 = ÿ_d − k_1 (ẏ − ẏ_d)
    u = α⁻¹ [ −F̂ + α̇_1 − k_2 e_2 − e_1/(k_e² − e_1²) ] ,   F̂ as in (10)

Variants: ``alpha1_dot`` switches the α̇_1 feed-forward (textbook: on), and ``feedforward``
chooses the ÿ_d inside it: raw backward difference (default), none, or low-passed.  The barrier
needs |e_1| < k_e: e_1 is clamped to (1−ε)k_e and every clamp is counted.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from sulpes.controllers.base import Controller, per_joint
from sulpes.controllers.feedforward import AccelerationFeedforward, FeedforwardMode
from sulpes.controllers.outer import AdmittanceParams, ImpedanceAdmittance
from sulpes.controllers.ulm import TimeDelayEstimator
from sulpes.errors import ConfigError
from sulpes.signals import Command, Measurement, Reference

__all__ = ["BlftcParams", "Blftc"]


@dataclass(frozen=True)
class BlftcParams:
    """BLFTC gains; SPEC §10: k_e = 0.002, k_1 = 250, k_2 = 1000."""

    outer: AdmittanceParams = field(default_factory=AdmittanceParams)
    alpha: Any = 1.0
    """α, the ULM input gain."""
    error_bound: Any = 0.002
    """k_e [rad]."""
    k1: Any = 250.0
    k2: Any = 1000.0
    alpha1_dot: bool = True
    """Include the α̇_1 feed-forward (textbook form)."""
    feedforward: FeedforwardMode = "raw"
    """ÿ_d inside α̇_1."""
    feedforward_time_constant: float = 5e-3
    guard_margin: float = 1e-3
    drive_feedback: bool = True
    """Use the drive's applied-torque report as u(t − Δ) in the TDE (10), as UPPAC does."""


class Blftc(Controller):
    """Barrier-Lyapunov-function time-delay controller."""

    name = "blftc"

    def __init__(self, params: BlftcParams, n: int) -> None:
        self.ff = AccelerationFeedforward("blftc.feedforward", params.feedforward,
                                          params.feedforward_time_constant)
        if not 0 < params.guard_margin < 0.5:
            raise ConfigError("blftc.guard_margin", params.guard_margin, "must lie in (0, 0.5)")
        self.params = params
        self.n = n
        self.outer = ImpedanceAdmittance(params.outer, n)
        self.alpha = per_joint("blftc.alpha", params.alpha, n, positive=True)
        self.bound = per_joint("blftc.error_bound", params.error_bound, n, positive=True)
        self.k1 = per_joint("blftc.k1", params.k1, n, positive=True)
        self.k2 = per_joint("blftc.k2", params.k2, n, positive=True)
        self.tde = TimeDelayEstimator(self.alpha)
        self.reset()

    def reset(self) -> None:
        self.outer.reset()
        self.tde.reset()
        self.guard_counts = {"error_bound": 0}
        self.ff.reset()

    @property
    def guard_events(self) -> int:
        return self.guard_counts["error_bound"]

    def step(self, measurement: Measurement, reference: Reference, dt: float) -> Command:
        out = self.outer.step(measurement, reference, dt)
        y, dy = measurement.theta_motor, measurement.dtheta_motor
        e1_raw = y - out.theta_r
        limit = (1 - self.params.guard_margin) * self.bound
        e1 = np.clip(e1_raw, -limit, limit)
        self.guard_counts["error_bound"] += int(np.count_nonzero(e1 != e1_raw))
        alpha1 = out.dtheta_r - self.k1 * e1
        e2 = dy - alpha1
        if self.params.drive_feedback:
            self.tde.use_feedback(measurement.applied_torque)
        f_hat = self.tde.estimate(dy, dt)
        v = -f_hat - self.k2 * e2 - e1 / (self.bound**2 - e1**2)
        if self.params.alpha1_dot:
            v = v + self.ff(out.ddtheta_r, dt) - self.k1 * (dy - out.dtheta_r)
        u = v / self.alpha
        self.tde.commit(dy, u)
        return Command(motor_torque=u, assist_torque_ref=out.assist_torque,
                       diagnostics={"theta_r": out.theta_r, "dtheta_r": out.dtheta_r,
                                    "ddtheta_r": out.ddtheta_r, "z1": e1_raw, "e2": e2,
                                    "F_hat": f_hat,
                                    "guard_events": np.array(float(self.guard_events))})
