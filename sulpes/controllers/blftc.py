"""BLFTC baseline (SPEC ~52, ref. [33]): log-BLF backstepping with time-delay estimation.

Same outer loop, admittance and plant as UPPAC.  With a constant symmetric error bound k_e::

    e_1 = y − y_d ,  α_1 = ẏ_d − k_1 e_1 ,  e_2 = ẏ − α_1 ,  α̇_1 = ÿ_d − k_1 (ẏ − ẏ_d)
    u = α⁻¹ [ −F̂ + α̇_1 − k_2 e_2 − e_1/(k_e² − e_1²) ] ,   F̂ as in (10)

Variants: ``alpha1_dot`` switches the α̇_1 feed-forward (textbook: on), and ``feedforward``
chooses the ÿ_d inside it: raw backward difference (default), none, or low-passed.  The barrier
needs |e_1| < k_e: e_1 is clamped to (1−ε)k_e and every clamp is counted.

:func:`blftc_step` is the law, compiled; :class:`Blftc` packs the gains and calls it.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from sulpes.controllers.base import KernelController, io_layout
from sulpes.controllers.feedforward import AccelerationFeedforward, FeedforwardMode, feedforward
from sulpes.controllers.layout import Layout, check_rows, gain
from sulpes.controllers.outer import (
    OUTER_GAINS,
    OUTER_MEMORY,
    AdmittanceParams,
    ImpedanceAdmittance,
    outer_law,
)
from sulpes.controllers.ulm import TDE_MEMORY, tde_commit, tde_estimate
from sulpes.errors import ConfigError
from sulpes.jit import njit

__all__ = ["BlftcParams", "Blftc", "GAINS", "MEMORY", "IO", "blftc_step"]

DIAGNOSTICS = ("theta_r", "dtheta_r", "ddtheta_r", "z1", "e2", "F_hat", "guard_events")
"""Rows :func:`blftc_step` writes after the I/O rows (``guard_events``: cumulative, per joint)."""


@dataclass(frozen=True)
class BlftcParams:
    """BLFTC gains; SPEC §10: k_e = 0.002, k_1 = 250, k_2 = 1000."""

    outer: AdmittanceParams = field(default_factory=AdmittanceParams,
                                    metadata={"layout": OUTER_GAINS})
    alpha: Any = field(default=1.0, metadata=gain(unit="1/(kg·m²)", check="positive"))
    """α, the ULM input gain."""
    error_bound: Any = field(default=0.002, metadata=gain(unit="rad", check="positive"))
    """k_e [rad]."""
    k1: Any = field(default=250.0, metadata=gain(unit="1/s", check="positive"))
    k2: Any = field(default=1000.0, metadata=gain(unit="1/s", check="positive"))
    alpha1_dot: bool = field(default=True, metadata=gain(per_joint=False))
    """Include the α̇_1 feed-forward (textbook form)."""
    feedforward: FeedforwardMode = field(default="raw", metadata=gain(per_joint=False))
    """ÿ_d inside α̇_1 (its row holds the mode's code)."""
    feedforward_time_constant: float = field(default=5e-3, metadata=gain(unit="s", per_joint=False))
    guard_margin: float = field(default=1e-3, metadata=gain(per_joint=False))
    drive_feedback: bool = field(default=True, metadata=gain(per_joint=False))
    """Use the drive's applied-torque report as u(t − Δ) in the TDE (10), as UPPAC does."""


GAINS = Layout.of(BlftcParams, "blftc gains")
"""BLFTC's gain rows: the outer loop's block, then one row per gain field of :class:`BlftcParams`
(the feed-forward mode as its code, flags as 0/1)."""
MEMORY = Layout("blftc memory", ("outer", OUTER_MEMORY), ("tde", TDE_MEMORY), "ff_state",
                "guards")
"""BLFTC's state rows: the outer loop's and the TDE's memory, the feed-forward filter and the
error-bound guard counter."""
IO = io_layout("blftc", DIAGNOSTICS)
"""BLFTC's I/O rows: :data:`~sulpes.signals.IO_SIGNALS`, then :data:`DIAGNOSTICS`."""
MEMORY_ROWS = MEMORY.size
G, M, R = GAINS.index, MEMORY.index, IO.index
_ROWS = (GAINS.size, MEMORY.size, IO.size)


@njit(counted=False)
def blftc_step(p, s, io, t, dt):  # type: ignore[no-untyped-def]
    """SPEC (~52) for every joint (column) of ``io``; writes τ_m, τ_r and the diagnostics.

    ``p``/``s``: packed gains and state (rows :data:`GAINS`, :data:`MEMORY`); ``io``: rows
    :data:`IO`.
    """
    check_rows(p, s, io, _ROWS)
    outer_g, outer_m, tde, ff_state = p[G.outer], s[M.outer], s[M.tde], s[M.ff_state]
    for i in range(io.shape[1]):
        theta_l, dtheta_l = io[R.theta_link, i], io[R.dtheta_link, i]
        y, dy = io[R.theta_motor, i], io[R.dtheta_motor, i]
        tau_r, yd, dyd, ddyd = outer_law(outer_g, outer_m, i, theta_l, dtheta_l, y,
                                         io[R.theta_d, i], io[R.dtheta_d, i], dt)
        bound, k1 = p[G.error_bound, i], p[G.k1, i]
        e1_raw = y - yd
        limit = (1.0 - p[G.guard_margin, i]) * bound
        e1 = min(max(e1_raw, -limit), limit)
        if e1 != e1_raw:
            s[M.guards, i] += 1.0
        alpha1 = dyd - k1 * e1
        e2 = dy - alpha1
        f_hat = tde_estimate(tde, i, p[G.alpha, i], dy, io[R.applied_torque, i],
                             p[G.drive_feedback, i] != 0.0, dt)[0]
        v = -f_hat - p[G.k2, i] * e2 - e1 / (bound ** 2 - e1 * e1)
        if p[G.alpha1_dot, i] != 0.0:
            v += feedforward(p[G.feedforward, i], p[G.feedforward_time_constant, i], ff_state, i,
                             ddyd, dt) - k1 * (dy - dyd)
        u = v / p[G.alpha, i]
        tde_commit(tde, i, dy, u)
        io[R.motor_torque, i], io[R.assist_torque_ref, i] = u, tau_r
        io[R.theta_r, i], io[R.dtheta_r, i], io[R.ddtheta_r, i] = yd, dyd, ddyd
        io[R.z1, i], io[R.e2, i], io[R.F_hat, i] = e1_raw, e2, f_hat
        io[R.guard_events, i] = s[M.guards, i]


class Blftc(KernelController):
    """Barrier-Lyapunov-function time-delay controller."""

    name = "blftc"
    diagnostic_names = DIAGNOSTICS
    kernel = staticmethod(blftc_step)
    joint_axes = (1, 1)

    def __init__(self, params: BlftcParams, n: int, *, diagnostics: bool = True) -> None:
        super().__init__(n, diagnostics=diagnostics)
        self.ff = AccelerationFeedforward("blftc.feedforward", params.feedforward,
                                          params.feedforward_time_constant)
        if not 0 < params.guard_margin < 0.5:
            raise ConfigError("blftc.guard_margin", params.guard_margin, "must lie in (0, 0.5)")
        self.params = params
        self.outer = ImpedanceAdmittance(params.outer, n)
        self.gains = GAINS.pack_params(params, n, "blftc.", outer=self.outer.gains,
                                       feedforward=self.ff.code)
        self.alpha, self.bound, self.k1, self.k2 = (self.gains[GAINS.row(key)].copy() for key in (
            "alpha", "error_bound", "k1", "k2"))
        self.memory = MEMORY.zeros(n)
        self.kernel_args = (self.gains, self.memory)
        self.reset()

    def reset(self) -> None:
        self.memory[:] = 0.0

    @property
    def guard_counts(self) -> dict[str, int]:
        return {"error_bound": int(self.memory[M.guards].sum())}

    @property
    def guard_events(self) -> int:
        return self.guard_counts["error_bound"]
