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

:func:`uppac_step` is the law (compiled, per joint, so R runs of an n-joint arm are R·n
joints); :class:`Uppac` validates the gains, packs them and calls it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from sulpes.controllers.base import SCRATCH, KernelController, io_layout
from sulpes.controllers.funnels import (
    FUNNEL_GAINS,
    LENS_GAINS,
    Funnel,
    FunnelParams,
    Lens,
    LensParams,
    funnel_at,
    lens_bound,
)
from sulpes.controllers.iblf import b_term, kernel
from sulpes.controllers.layout import Layout, StaleKernelError, check_rows, gain
from sulpes.controllers.outer import (
    OUTER_GAINS,
    OUTER_MEMORY,
    AdmittanceParams,
    ImpedanceAdmittance,
    outer_law,
)
from sulpes.controllers.rbf import GaussianRbf, rbf_features
from sulpes.controllers.ulm import TDE_MEMORY, tde_commit, tde_estimate
from sulpes.errors import ConfigError
from sulpes.jit import njit

__all__ = ["UppacParams", "Uppac", "X1_SCALES", "X2_SCALES", "GUARD_KINDS", "GAINS", "MEMORY",
           "IO", "scratch_size", "uppac_step"]

X1_SCALES = (1.0, 1.0, 0.01, 0.05, 0.01, 0.05)
"""SPEC §7.4: scales of X_1 = [y, y_d, μ_zl, μ̇_zl, μ_zu, μ̇_zu]."""
X2_SCALES = (1.0, 1.0, 1.0, 1.0, 5.0, 0.01, 0.05, 0.2, 0.01, 0.05, 0.2, 1.5, 1.0, 1.5, 1.0, 1.0,
             10.0)
"""SPEC §7.4: scales of X_2 = [y, ẏ, y_d, ẏ_d, ÿ_d, μ_zl, μ̇_zl, μ̈_zl, μ_zu, μ̇_zu, μ̈_zu, μ_xl,
μ̇_xl, μ_xu, μ̇_xu, ζ̂_1ᵀQ_1, u(t−Δ)]."""
GUARD_KINDS = ("funnel", "lens", "velocity", "virtual_control")
"""Kinds of domain guard (SPEC §8)."""
DIAGNOSTICS = ("theta_r", "dtheta_r", "ddtheta_r", "z1", "z2", "virtual_control", "mu_x",
               "mu_zl", "mu_zu", "K1", "K2", "F_hat", "zeta1_sum", "zeta2_sum", "guard_events")
"""Rows :func:`uppac_step` writes after the I/O rows (``guard_events``: cumulative, per joint)."""
GUARDS = Layout("uppac guards", *GUARD_KINDS)
"""One counter row per kind of guard."""


@dataclass(frozen=True)
class UppacParams:
    """UPPAC gains; per joint where it matters, scalars broadcast.  SPEC §10 case-1 defaults."""

    outer: AdmittanceParams = field(default_factory=AdmittanceParams,
                                    metadata={"layout": OUTER_GAINS})
    """Impedance (6) and admittance (7)–(8)."""
    funnel: FunnelParams = field(default_factory=FunnelParams, metadata={"layout": FUNNEL_GAINS})
    """Prescribed error bounds (13)–(14)."""
    lens: LensParams = field(default_factory=LensParams, metadata={"layout": LENS_GAINS})
    """Complex velocity constraint (~50)."""
    alpha: Any = field(default=1.0, metadata=gain(unit="1/(kg·m²)", check="positive"))
    """α, the ULM input gain [1/(kg·m²)]; needs J_m > 1/(2α)."""
    c1: Any = field(default=100.0, metadata=gain(unit="1/s", check="positive"))
    """c_1 [1/s]."""
    c2: Any = field(default=500.0, metadata=gain(unit="1/s", check="positive"))
    """c_2 [1/s]; case 2 uses 1000."""
    lambda1: Any = field(default=10.0, metadata=gain(check="nonnegative"))
    """λ_1, NN-1 learning rate (the parameter list's 10; Remark 5 says 20)."""
    lambda2: Any = field(default=10.0, metadata=gain(check="nonnegative"))
    """λ_2, NN-2 learning rate."""
    leakage1: Any = field(default=10.0, metadata=gain(check="nonnegative"))
    """ς_1, NN-1 leakage."""
    leakage2: Any = field(default=100.0, metadata=gain(check="nonnegative"))
    """ς_2, NN-2 leakage."""
    young_terms: bool = field(default=True, metadata=gain(per_joint=False))
    """Keep the −½ z_1 K_1 and −½ z_2 K_2 Young terms of (24) and (38) [ASSUMED, default on]."""
    guard_margin: float = field(default=1e-3, metadata=gain(per_joint=False))
    """ε of the domain guards (SPEC §8)."""
    drive_feedback: bool = field(default=True, metadata=gain(per_joint=False))
    """Use the drive's applied-torque report as u(t − Δ) in the TDE (10) when it is available,
    so that saturation cannot wind up F̂.  False uses the controller's own previous command, as
    the paper writes it; the two agree while the drive does not saturate."""
    anti_windup: bool = field(default=False, metadata=gain(per_joint=False))
    """Hold the NN adaptation (42)–(43) while the drive reports that it clipped the last
    command (its applied torque differs from the command: the saturation signal of the I/O,
    the supervisor's clip included).  False is the paper's law [default: the paper's
    results stay as they are]."""
    rbf_nodes: int = 11
    """Gaussians per network (SPEC §7.4)."""
    x1_scales: tuple[float, ...] = X1_SCALES
    x2_scales: tuple[float, ...] = X2_SCALES


GAINS = Layout.of(UppacParams, "uppac gains")
"""UPPAC's gain rows: the outer loop's, the funnel's and the lens's blocks, then one row per
:func:`~sulpes.controllers.layout.gain` field of :class:`UppacParams` (flags as 0/1)."""
MEMORY = Layout("uppac memory", ("outer", OUTER_MEMORY), ("tde", TDE_MEMORY), "t0",
                ("guards", GUARDS))
"""UPPAC's state rows: the outer loop's and the TDE's memory, the start time [s], the guard
counters."""
IO = io_layout("uppac", DIAGNOSTICS)
"""UPPAC's I/O rows: :data:`~sulpes.signals.IO_SIGNALS`, then :data:`DIAGNOSTICS`."""
MEMORY_ROWS = MEMORY.size
G, M, R, GU = GAINS.index, MEMORY.index, IO.index, GUARDS.index
_ROWS = (GAINS.size, MEMORY.size, IO.size)
_OM, _TM = OUTER_MEMORY.index, TDE_MEMORY.index


def scratch_size(nodes: int) -> int:
    """The length of :func:`uppac_step`'s ``scratch``: X_1 (6), Q_1 (``nodes``), X_2 (17),
    Q_2 (``nodes``)."""
    return 23 + 2 * nodes


@njit(counted=False)
def uppac_step(p, s, zeta, r1, r2, scratch, io, t, dt):  # type: ignore[no-untyped-def]
    """SPEC §14, steps 1–12, for every joint (column) of ``io`` at time ``t`` [s], period ``dt``.

    ``p``/``s``: packed gains and state (rows :data:`GAINS`, :data:`MEMORY`); ``zeta``:
    NN weights ζ̂_1, ζ̂_2, shape (2, m, nodes); ``r1``/``r2``: the RBF layouts of X_1 and X_2;
    ``scratch``: room for X_1, Q_1, X_2 and Q_2 of one joint (:func:`scratch_size`), which
    the kernel overwrites before it reads (no state: an allocation per call would cost more
    than a sixth of the law).
    Reads the measurement rows of ``io`` and writes τ_m, τ_r and :data:`DIAGNOSTICS` (rows
    :data:`IO`).
    """
    check_rows(p, s, io, _ROWS)
    outer_g, outer_m, tde, guards = p[G.outer], s[M.outer], s[M.tde], s[M.guards]
    funnel, lens = p[G.funnel], p[G.lens]
    nodes = zeta.shape[2]
    if scratch.shape[0] < 23 + 2 * nodes:
        raise StaleKernelError("uppac_step", "scratch", "is shorter than X_1, Q_1, X_2 and Q_2",
                               "Pass an array of scratch_size(nodes) entries.")
    x1, q1 = scratch[:6], scratch[6:6 + nodes]
    x2, q2 = scratch[6 + nodes:23 + nodes], scratch[23 + nodes:23 + 2 * nodes]
    for i in range(io.shape[1]):
        theta_l, dtheta_l = io[R.theta_link, i], io[R.dtheta_link, i]
        y, dy = io[R.theta_motor, i], io[R.dtheta_motor, i]
        eps = p[G.guard_margin, i]
        if outer_m[_OM.started, i] == 0.0:
            s[M.t0, i] = t
        tk = t - s[M.t0, i]

        # 1–2: outer loop, motor reference y_d = θ_r (6)–(8).
        tau_r, yd, dyd, ddyd = outer_law(outer_g, outer_m, i, theta_l, dtheta_l, y,
                                         io[R.theta_d, i], io[R.dtheta_d, i], dt)

        # 3: motor error and its funnel (12)–(14); guard z_1 strictly inside.
        lower, dlower, ddlower, upper, dupper, ddupper = funnel_at(funnel, i, tk)
        z1_raw = y - yd
        z1 = min(max(z1_raw, -(1.0 - eps) * lower), (1.0 - eps) * upper)
        if z1 != z1_raw:
            guards[GU.funnel, i] += 1.0

        # 4–5: step 1, virtual control (24).
        k1 = kernel(z1, lower, upper)
        b1 = b_term(z1, lower, dlower, upper, dupper)
        x1[0], x1[1], x1[2], x1[3], x1[4], x1[5] = y, yd, lower, dlower, upper, dupper
        rbf_features(r1, x1, q1)
        nn1 = 0.0
        for j in range(nodes):
            nn1 += zeta[0, i, j] * q1[j]
        a = dyd - b1 - p[G.c1, i] * z1 - nn1
        if p[G.young_terms, i] != 0.0:
            a -= 0.5 * z1 * k1

        # 6: complex velocity constraint (~50); guard ẏ and a strictly inside (−μ_x, μ_x).
        mu_x, dmu_dz, lens_clamped = lens_bound(lens, i, z1)
        if lens_clamped:
            guards[GU.lens, i] += 1.0
        dmu_x = dmu_dz * (dy - dyd)
        limit = (1.0 - eps) * mu_x
        dy_g = min(max(dy, -limit), limit)
        a_g = min(max(a, -limit), limit)
        if dy_g != dy:
            guards[GU.velocity, i] += 1.0
        if a_g != a:
            guards[GU.virtual_control, i] += 1.0

        # 7: step 2 quantities (27), (33), symmetric bounds μ_xl = μ_xu = μ_x.
        z2 = dy_g - a_g
        k2 = kernel(dy_g, mu_x, mu_x)
        b2 = b_term(dy_g, mu_x, dmu_x, mu_x, dmu_x)

        # 8: time-delay estimate of F (10), with the drive's applied-torque feedback.  The
        # drive's report against the command sent tells whether it was clipped (the
        # saturation signal of the I/O, for the anti-windup of step 11).
        applied = io[R.applied_torque, i]
        started, u_last = tde[_TM.started, i], tde[_TM.u_prev, i]
        clipped = (started != 0.0 and not math.isnan(applied)
                   and abs(applied - u_last) > 1e-9 * (1.0 + abs(u_last)))
        f_hat, u_prev = tde_estimate(tde, i, p[G.alpha, i], dy, applied,
                                     p[G.drive_feedback, i] != 0.0, dt)

        # 9–10: NN-2 and the control law (38).
        x2[0], x2[1], x2[2], x2[3], x2[4] = y, dy, yd, dyd, ddyd
        x2[5], x2[6], x2[7], x2[8], x2[9], x2[10] = lower, dlower, ddlower, upper, dupper, ddupper
        x2[11], x2[12], x2[13], x2[14], x2[15], x2[16] = mu_x, dmu_x, mu_x, dmu_x, nn1, u_prev
        rbf_features(r2, x2, q2)
        nn2 = 0.0
        for j in range(nodes):
            nn2 += zeta[1, i, j] * q2[j]
        v = -f_hat - b2 - p[G.c2, i] * z2 - nn2 - z1 * k1 / k2
        if p[G.young_terms, i] != 0.0:
            v -= 0.5 * z2 * k2
        u = v / p[G.alpha, i]

        # 11: adaptive laws (42)–(43), forward Euler; with anti-windup they hold while the
        # drive clipped the last command.
        sum1 = 0.0
        sum2 = 0.0
        adapt = p[G.anti_windup, i] == 0.0 or not clipped
        lambda1, lambda2 = p[G.lambda1, i], p[G.lambda2, i]
        leakage1, leakage2 = p[G.leakage1, i], p[G.leakage2, i]
        for j in range(nodes):
            if adapt:
                zeta[0, i, j] += dt * lambda1 * (z1 * k1 * q1[j] - leakage1 * zeta[0, i, j])
                zeta[1, i, j] += dt * lambda2 * (z2 * k2 * q2[j] - leakage2 * zeta[1, i, j])
            sum1 += zeta[0, i, j]
            sum2 += zeta[1, i, j]

        # 12: remember u and ẏ for the TDE.
        tde_commit(tde, i, dy, u)
        io[R.motor_torque, i], io[R.assist_torque_ref, i] = u, tau_r
        io[R.theta_r, i], io[R.dtheta_r, i], io[R.ddtheta_r, i] = yd, dyd, ddyd
        io[R.z1, i], io[R.z2, i], io[R.virtual_control, i] = z1_raw, z2, a
        io[R.mu_x, i], io[R.mu_zl, i], io[R.mu_zu, i] = mu_x, lower, upper
        io[R.K1, i], io[R.K2, i], io[R.F_hat, i] = k1, k2, f_hat
        io[R.zeta1_sum, i], io[R.zeta2_sum, i] = sum1, sum2
        io[R.guard_events, i] = (guards[GU.funnel, i] + guards[GU.lens, i]
                                 + guards[GU.velocity, i] + guards[GU.virtual_control, i])


class Uppac(KernelController):
    """The paper's UPPAC on motor I/O: sees encoders and spring torque, returns τ_m."""

    name = "uppac"
    diagnostic_names = DIAGNOSTICS
    kernel = staticmethod(uppac_step)
    joint_axes = (1, 1, 1, None, None, SCRATCH)

    def __init__(self, params: UppacParams, n: int, *, diagnostics: bool = True) -> None:
        super().__init__(n, diagnostics=diagnostics)
        self.params = params
        self.outer = ImpedanceAdmittance(params.outer, n)
        self.funnel = Funnel(params.funnel, n)
        self.lens = Lens(params.lens, n)
        gains = GAINS.pack_params(params, n, "uppac.", outer=self.outer.gains,
                                  funnel=self.funnel.gains, lens=self.lens.gains)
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
        for key in ("alpha", "c1", "c2", "lambda1", "lambda2", "leakage1", "leakage2"):
            setattr(self, key, gains[GAINS.row(key)].copy())
        self.gains = gains
        self.memory = MEMORY.zeros(n)
        self.weights = np.zeros((2, n, params.rbf_nodes))
        """ζ̂_1 and ζ̂_2, shape (2, n, nodes)."""
        self.scratch = np.zeros(scratch_size(params.rbf_nodes))
        """The kernel's room for one joint's X_1, Q_1, X_2, Q_2 (overwritten every call)."""
        self.kernel_args = (self.gains, self.memory, self.weights, self.rbf1.packed,
                            self.rbf2.packed, self.scratch)
        self.reset()

    def reset(self) -> None:
        self.memory[:] = 0.0
        self.weights[:] = 0.0
        self.scratch[:] = 0.0

    @property
    def zeta1(self) -> np.ndarray:
        """ζ̂_1, shape (n, nodes)."""
        return self.weights[0]

    @property
    def zeta2(self) -> np.ndarray:
        """ζ̂_2, shape (n, nodes)."""
        return self.weights[1]

    @property
    def guard_counts(self) -> dict[str, int]:
        """Guard activations since :meth:`reset`, per kind (joint-samples)."""
        counts = self.memory[M.guards].sum(axis=1)
        return {kind: int(c) for kind, c in zip(GUARD_KINDS, counts, strict=True)}

    @property
    def guard_events(self) -> int:
        """Total guard activations since :meth:`reset` (joint-samples)."""
        return sum(self.guard_counts.values())
