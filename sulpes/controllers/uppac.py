"""UPPAC: ultra-local-model-based prescribed-performance assist-as-needed control.

The paper's controller, implemented literally from SPEC §14 (per joint, per sample k)::

     1  τ_r = K_a(θ_d−θ_l) + B_a(θ̇_d−θ̇_l)                                   (6)
     2  Δθ̇ = (τ_r − K_sΔθ)/B_s ; y_d = θ_l+Δθ ; ẏ_d = θ̇_l+Δθ̇ ; ÿ_d backward   (7)–(8)
     3  z_1 = y − y_d ; μ_zl, μ_zu and derivatives                            (12)–(14)
     4  K_1 = K(z_1; μ_zl, μ_zu) ; b_1                                         (20)
     5  a = ẏ_d − b_1 − c_1 z_1 − ζ̂_1ᵀQ(X_1) − ½ z_1 K_1                     (24)
     6  μ_x = μ_a cos(π z_1/(2μ_b)) ; μ̇_x = μ_x'(z_1)(ẏ − ẏ_d)                (~50)
     7  z_2 = ẏ − a ; K_2 = K(ẏ; μ_x, μ_x) ; b_2 = −ẏ μ̇_x/μ_x                (27), (33)
     8  F̂ = (ẏ − ẏ_prev)/h − α u_prev                                          (10)
    10  u = (−F̂ − b_2 − c_2 z_2 − ζ̂_2ᵀQ(X_2) − z_1K_1/K_2 − ½ z_2 K_2)/α      (38)
    11  ζ̂_1 += hλ_1(z_1K_1Q_1 − ς_1ζ̂_1) ; ζ̂_2 += hλ_2(z_2K_2Q_2 − ς_2ζ̂_2)     (42)–(43)

Domain guards (SPEC §8): z_1 is clamped into its funnel, the lens argument to ±0.49π, and ẏ and
a to ±(1−ε)μ_x.  Every clamp is counted per kind in :attr:`Uppac.guard_counts`: a clamp means
the barrier's guarantee failed, so a healthy run has none.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from sulpes.controllers.base import Controller, per_joint
from sulpes.controllers.funnels import Funnel, FunnelParams, Lens, LensParams
from sulpes.controllers.iblf import b_term, kernel
from sulpes.controllers.outer import AdmittanceParams, ImpedanceAdmittance
from sulpes.controllers.rbf import GaussianRbf
from sulpes.controllers.ulm import TimeDelayEstimator
from sulpes.errors import ConfigError
from sulpes.signals import Command, Measurement, Reference

__all__ = ["UppacParams", "Uppac", "X1_SCALES", "X2_SCALES", "GUARD_KINDS"]

X1_SCALES = (1.0, 1.0, 0.01, 0.05, 0.01, 0.05)
"""SPEC §7.4: scales of X_1 = [y, y_d, μ_zl, μ̇_zl, μ_zu, μ̇_zu]."""
X2_SCALES = (1.0, 1.0, 1.0, 1.0, 5.0, 0.01, 0.05, 0.2, 0.01, 0.05, 0.2, 1.5, 1.0, 1.5, 1.0, 1.0,
             10.0)
"""SPEC §7.4: scales of X_2 = [y, ẏ, y_d, ẏ_d, ÿ_d, μ_zl, μ̇_zl, μ̈_zl, μ_zu, μ̇_zu, μ̈_zu, μ_xl,
μ̇_xl, μ_xu, μ̇_xu, ζ̂_1ᵀQ_1, u(t−Δ)]."""
GUARD_KINDS = ("funnel", "lens", "velocity", "virtual_control")
"""Kinds of domain guard (SPEC §8)."""


@dataclass(frozen=True)
class UppacParams:
    """UPPAC gains; per joint where it matters, scalars broadcast.  SPEC §10 case-1 defaults."""

    outer: AdmittanceParams = field(default_factory=AdmittanceParams)
    """Impedance (6) and admittance (7)–(8)."""
    funnel: FunnelParams = field(default_factory=FunnelParams)
    """Prescribed error bounds (13)–(14)."""
    lens: LensParams = field(default_factory=LensParams)
    """Complex velocity constraint (~50)."""
    alpha: Any = 1.0
    """α, the ULM input gain [1/(kg·m²)]; needs J_m > 1/(2α)."""
    c1: Any = 100.0
    """c_1 [1/s]."""
    c2: Any = 500.0
    """c_2 [1/s]; case 2 uses 1000."""
    lambda1: Any = 10.0
    """λ_1, NN-1 learning rate (the parameter list's 10; Remark 5 says 20)."""
    lambda2: Any = 10.0
    """λ_2, NN-2 learning rate."""
    leakage1: Any = 10.0
    """ς_1, NN-1 leakage."""
    leakage2: Any = 100.0
    """ς_2, NN-2 leakage."""
    young_terms: bool = True
    """Keep the −½ z_1 K_1 and −½ z_2 K_2 Young terms of (24) and (38) [ASSUMED, default on]."""
    guard_margin: float = 1e-3
    """ε of the domain guards (SPEC §8)."""
    drive_feedback: bool = True
    """Use the drive's applied-torque report as u(t − Δ) in the TDE (10) when it is available,
    so that saturation cannot wind up F̂.  False uses the controller's own previous command, as
    the paper writes it; the two agree while the drive does not saturate."""
    rbf_nodes: int = 11
    """Gaussians per network (SPEC §7.4)."""
    x1_scales: tuple[float, ...] = X1_SCALES
    x2_scales: tuple[float, ...] = X2_SCALES


class Uppac(Controller):
    """The paper's UPPAC on motor I/O: sees encoders and spring torque, returns τ_m."""

    name = "uppac"

    def __init__(self, params: UppacParams, n: int) -> None:
        self.params = params
        self.n = n
        self.outer = ImpedanceAdmittance(params.outer, n)
        self.funnel = Funnel(params.funnel, n)
        self.lens = Lens(params.lens, n)
        self.alpha = per_joint("uppac.alpha", params.alpha, n, positive=True)
        self.c1 = per_joint("uppac.c1", params.c1, n, positive=True)
        self.c2 = per_joint("uppac.c2", params.c2, n, positive=True)
        self.lambda1 = per_joint("uppac.lambda1", params.lambda1, n, nonnegative=True)
        self.lambda2 = per_joint("uppac.lambda2", params.lambda2, n, nonnegative=True)
        self.leakage1 = per_joint("uppac.leakage1", params.leakage1, n, nonnegative=True)
        self.leakage2 = per_joint("uppac.leakage2", params.leakage2, n, nonnegative=True)
        if not 0 < params.guard_margin < 0.5:
            raise ConfigError("uppac.guard_margin", params.guard_margin, "must lie in (0, 0.5)")
        if np.any(np.asarray(self.lens.width) > self.funnel.l0) or np.any(
                np.asarray(self.lens.width) > self.funnel.u0):
            raise ConfigError("uppac.lens.width", params.lens.width,
                              "μ_b must not exceed the funnel's initial width μ_z0 (Remark 5)")
        self.rbf1 = GaussianRbf(params.x1_scales, params.rbf_nodes)
        self.rbf2 = GaussianRbf(params.x2_scales, params.rbf_nodes)
        if self.rbf1.dimension != 6 or self.rbf2.dimension != 17:
            raise ConfigError("uppac.x1_scales/x2_scales",
                              (len(params.x1_scales), len(params.x2_scales)),
                              "X_1 has 6 entries and X_2 has 17 (SPEC §7.2–7.3)")
        self.tde = TimeDelayEstimator(self.alpha)
        self.reset()

    def reset(self) -> None:
        self.outer.reset()
        self.tde.reset()
        self.zeta1 = np.zeros((self.n, self.params.rbf_nodes))
        self.zeta2 = np.zeros((self.n, self.params.rbf_nodes))
        self.guard_counts = dict.fromkeys(GUARD_KINDS, 0)
        self._t_start: float | None = None

    @property
    def guard_events(self) -> int:
        """Total guard activations since :meth:`reset` (joint-samples)."""
        return sum(self.guard_counts.values())

    def _count(self, kind: str, mask: np.ndarray) -> None:
        self.guard_counts[kind] += int(np.count_nonzero(mask))

    def step(self, measurement: Measurement, reference: Reference, dt: float) -> Command:
        p, eps = self.params, self.params.guard_margin
        if self._t_start is None:
            self._t_start = measurement.t
        t = measurement.t - self._t_start
        y, dy = measurement.theta_motor, measurement.dtheta_motor

        # 1–2: outer loop, motor reference y_d = θ_r.
        out = self.outer.step(measurement, reference, dt)
        yd, dyd, ddyd = out.theta_r, out.dtheta_r, out.ddtheta_r

        # 3: motor error and its funnel; guard z_1 strictly inside.
        f = self.funnel.at(t)
        z1_raw = y - yd
        z1 = np.clip(z1_raw, -(1 - eps) * f.lower, (1 - eps) * f.upper)
        self._count("funnel", z1 != z1_raw)

        # 4–5: step 1, virtual control (24).
        k1 = kernel(z1, f.lower, f.upper)
        b1 = b_term(z1, f.lower, f.dlower, f.upper, f.dupper)
        x1 = np.column_stack([y, yd, f.lower, f.dlower, f.upper, f.dupper])
        q1 = self.rbf1(x1)
        nn1 = np.einsum("ij,ij->i", self.zeta1, q1)
        a = dyd - b1 - self.c1 * z1 - nn1
        if p.young_terms:
            a = a - 0.5 * z1 * k1

        # 6: complex velocity constraint; guard ẏ and a strictly inside (−μ_x, μ_x).
        mu_x, dmu_dz, lens_clamped = self.lens.bound(z1)
        self._count("lens", lens_clamped)
        dmu_x = dmu_dz * (dy - dyd)
        limit = (1 - eps) * mu_x
        dy_g = np.clip(dy, -limit, limit)
        a_g = np.clip(a, -limit, limit)
        self._count("velocity", dy_g != dy)
        self._count("virtual_control", a_g != a)

        # 7: step 2 quantities (symmetric bounds μ_xl = μ_xu = μ_x).
        z2 = dy_g - a_g
        k2 = kernel(dy_g, mu_x, mu_x)
        b2 = b_term(dy_g, mu_x, dmu_x, mu_x, dmu_x)

        # 8: time-delay estimate of F (10), from the raw measured velocity and the torque
        # that acted over the last period (drive feedback where reported).
        if self.params.drive_feedback:
            self.tde.use_feedback(measurement.applied_torque)
        f_hat = self.tde.estimate(dy, dt)

        # 9–10: NN-2 and the control law (38).
        u_prev = self.tde.previous_input
        x2 = np.column_stack([y, dy, yd, dyd, ddyd, f.lower, f.dlower, f.ddlower, f.upper,
                              f.dupper, f.ddupper, mu_x, dmu_x, mu_x, dmu_x, nn1, u_prev])
        q2 = self.rbf2(x2)
        nn2 = np.einsum("ij,ij->i", self.zeta2, q2)
        v = -f_hat - b2 - self.c2 * z2 - nn2 - z1 * k1 / k2
        if p.young_terms:
            v = v - 0.5 * z2 * k2
        u = v / self.alpha

        # 11: adaptive laws (42)–(43), forward Euler.
        self.zeta1 += dt * self.lambda1[:, None] * (
            (z1 * k1)[:, None] * q1 - self.leakage1[:, None] * self.zeta1)
        self.zeta2 += dt * self.lambda2[:, None] * (
            (z2 * k2)[:, None] * q2 - self.leakage2[:, None] * self.zeta2)

        # 12: remember u and ẏ for the TDE (the admittance state advanced in step 2).
        self.tde.commit(dy, u)
        return Command(
            motor_torque=u,
            assist_torque_ref=out.assist_torque,
            diagnostics={
                "theta_r": yd, "dtheta_r": dyd, "ddtheta_r": ddyd, "z1": z1_raw, "z2": z2,
                "virtual_control": a, "mu_x": mu_x, "mu_zl": f.lower, "mu_zu": f.upper,
                "K1": k1, "K2": k2, "F_hat": f_hat, "zeta1_sum": self.zeta1.sum(axis=1),
                "zeta2_sum": self.zeta2.sum(axis=1),
                "guard_events": np.array(float(self.guard_events)),
            },
        )
