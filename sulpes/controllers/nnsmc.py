"""NN-SMC baseline (SPEC ~51, ref. [39], standard RBF-compensated sliding mode) [ASSUMED form].

Same outer loop, admittance and plant as UPPAC; no TDE.  With e = y − y_d and s = ė + r_1 e::

    u = α⁻¹ [ ff − r_1 ė − r_2 s − Ŵᵀ Q(X) ] ,   Ŵ̇ = r_3 s Q(X) ,   Ŵ(0) = 0
    X = [y, ẏ, y_d, ẏ_d, ÿ_d]  (scales [1, 1, 1, 1, 5], SPEC §7.4 layout)

``ff`` is the ÿ_d feed-forward: ``"none"`` (SPEC's recommended form, default), ``"raw"`` (the
textbook term with a backward-difference ÿ_d; SPEC §9 reports it diverges at h = 1e-4) or
``"lowpass"`` (first-order filter, τ_f = 5 ms).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from sulpes.controllers.base import Controller, per_joint
from sulpes.controllers.feedforward import AccelerationFeedforward, FeedforwardMode
from sulpes.controllers.outer import AdmittanceParams, ImpedanceAdmittance
from sulpes.controllers.rbf import GaussianRbf
from sulpes.errors import ConfigError
from sulpes.signals import Command, Measurement, Reference

__all__ = ["NnSmcParams", "NnSmc"]


@dataclass(frozen=True)
class NnSmcParams:
    """NN-SMC gains; SPEC §10: r = (50, 500, 10)."""

    outer: AdmittanceParams = field(default_factory=AdmittanceParams)
    alpha: Any = 1.0
    """α, input gain."""
    r1: Any = 50.0
    """Sliding-surface slope [1/s]."""
    r2: Any = 500.0
    """Reaching gain [1/s]."""
    r3: Any = 10.0
    """NN learning rate."""
    feedforward: FeedforwardMode = "none"
    """ÿ_d feed-forward variant."""
    feedforward_time_constant: float = 5e-3
    """τ_f of the ``"lowpass"`` variant [s]."""
    rbf_nodes: int = 11
    x_scales: tuple[float, ...] = (1.0, 1.0, 1.0, 1.0, 5.0)


class NnSmc(Controller):
    """Neural-network sliding-mode control on the motor loop."""

    name = "nnsmc"

    def __init__(self, params: NnSmcParams, n: int) -> None:
        self.ff = AccelerationFeedforward("nnsmc.feedforward", params.feedforward,
                                          params.feedforward_time_constant)
        self.params = params
        self.n = n
        self.outer = ImpedanceAdmittance(params.outer, n)
        self.alpha = per_joint("nnsmc.alpha", params.alpha, n, positive=True)
        self.r1 = per_joint("nnsmc.r1", params.r1, n, positive=True)
        self.r2 = per_joint("nnsmc.r2", params.r2, n, positive=True)
        self.r3 = per_joint("nnsmc.r3", params.r3, n, nonnegative=True)
        self.rbf = GaussianRbf(params.x_scales, params.rbf_nodes)
        if self.rbf.dimension != 5:
            raise ConfigError("nnsmc.x_scales", params.x_scales, "X has 5 entries")
        self.reset()

    def reset(self) -> None:
        self.outer.reset()
        self.weights = np.zeros((self.n, self.params.rbf_nodes))
        self.ff.reset()

    @property
    def guard_events(self) -> int:
        """NN-SMC has no barrier, hence no guard."""
        return 0

    def step(self, measurement: Measurement, reference: Reference, dt: float) -> Command:
        out = self.outer.step(measurement, reference, dt)
        y, dy = measurement.theta_motor, measurement.dtheta_motor
        e = y - out.theta_r
        de = dy - out.dtheta_r
        s = de + self.r1 * e
        q = self.rbf(np.column_stack([y, dy, out.theta_r, out.dtheta_r, out.ddtheta_r]))
        nn = np.einsum("ij,ij->i", self.weights, q)
        ff = self.ff(out.ddtheta_r, dt)
        u = (ff - self.r1 * de - self.r2 * s - nn) / self.alpha
        self.weights += dt * self.r3[:, None] * s[:, None] * q
        return Command(motor_torque=u, assist_torque_ref=out.assist_torque,
                       diagnostics={"theta_r": out.theta_r, "dtheta_r": out.dtheta_r,
                                    "ddtheta_r": out.ddtheta_r, "z1": e, "s": s,
                                    "weights_sum": self.weights.sum(axis=1),
                                    "guard_events": np.array(0.0)})
