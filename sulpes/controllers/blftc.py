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

from collections import namedtuple
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from sulpes.controllers.base import KernelController, per_joint
from sulpes.controllers.feedforward import AccelerationFeedforward, FeedforwardMode, feedforward
from sulpes.controllers.outer import (
    AdmittanceParams,
    ImpedanceAdmittance,
    outer_gains,
    outer_law,
    outer_memory,
)
from sulpes.controllers.ulm import tde_commit, tde_estimate, tde_memory
from sulpes.errors import ConfigError
from sulpes.jit import njit, pack_rows

__all__ = ["BlftcParams", "Blftc", "blftc_step"]

BlftcGains = namedtuple("BlftcGains", "outer alpha bound k1 k2 alpha1_dot ff_mode ff_time eps "
                                      "feedback")
_OWN_GAINS = BlftcGains._fields[1:]
BlftcMemory = namedtuple("BlftcMemory", "outer tde ff_state guards")
MEMORY_ROWS = 5 + 3 + 1 + 1
DIAGNOSTICS = ("theta_r", "dtheta_r", "ddtheta_r", "z1", "e2", "F_hat", "guard_events")


@njit
def blftc_gains(p):  # type: ignore[no-untyped-def]
    """The :class:`BlftcGains` view of the packed gains ``p`` (shape (13, m))."""
    return BlftcGains(outer_gains(p[0:4]), p[4], p[5], p[6], p[7], p[8], p[9], p[10], p[11],
                      p[12])


@njit
def blftc_memory(s):  # type: ignore[no-untyped-def]
    """The :class:`BlftcMemory` view of the packed state ``s`` (shape (10, m))."""
    return BlftcMemory(outer_memory(s[0:5]), tde_memory(s[5:8]), s[8], s[9])


@njit
def blftc_step(p, s, io, t, dt):  # type: ignore[no-untyped-def]
    """SPEC (~52) for every joint (column) of ``io``; writes τ_m, τ_r and the diagnostics."""
    g, mem = blftc_gains(p), blftc_memory(s)
    for i in range(io.shape[1]):
        theta_l, dtheta_l, y, dy = io[0, i], io[1, i], io[2, i], io[3, i]
        tau_r, yd, dyd, ddyd = outer_law(g.outer, mem.outer, i, theta_l, dtheta_l, y, io[5, i],
                                         io[6, i], dt)
        e1_raw = y - yd
        limit = (1.0 - g.eps[i]) * g.bound[i]
        e1 = min(max(e1_raw, -limit), limit)
        if e1 != e1_raw:
            mem.guards[i] += 1.0
        alpha1 = dyd - g.k1[i] * e1
        e2 = dy - alpha1
        f_hat = tde_estimate(mem.tde, i, g.alpha[i], dy, io[8, i], g.feedback[i] != 0.0, dt)[0]
        v = -f_hat - g.k2[i] * e2 - e1 / (g.bound[i] ** 2 - e1 * e1)
        if g.alpha1_dot[i] != 0.0:
            v += feedforward(g.ff_mode[i], g.ff_time[i], mem.ff_state, i, ddyd, dt) \
                - g.k1[i] * (dy - dyd)
        u = v / g.alpha[i]
        tde_commit(mem.tde, i, dy, u)
        io[9, i], io[10, i] = u, tau_r
        io[11, i], io[12, i], io[13, i], io[14, i] = yd, dyd, ddyd, e1_raw
        io[15, i], io[16, i], io[17, i] = e2, f_hat, mem.guards[i]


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
        self.alpha = per_joint("blftc.alpha", params.alpha, n, positive=True)
        self.bound = per_joint("blftc.error_bound", params.error_bound, n, positive=True)
        self.k1 = per_joint("blftc.k1", params.k1, n, positive=True)
        self.k2 = per_joint("blftc.k2", params.k2, n, positive=True)
        own = {"alpha": self.alpha, "bound": self.bound, "k1": self.k1, "k2": self.k2,
               "alpha1_dot": float(params.alpha1_dot), "ff_mode": self.ff.code,
               "ff_time": params.feedforward_time_constant, "eps": params.guard_margin,
               "feedback": float(params.drive_feedback)}
        self.gains = np.vstack([self.outer.gains, pack_rows(_OWN_GAINS, own, n)])
        self.memory = np.zeros((MEMORY_ROWS, n))
        self.kernel_args = (self.gains, self.memory)
        self.reset()

    def reset(self) -> None:
        self.memory[:] = 0.0

    @property
    def guard_counts(self) -> dict[str, int]:
        return {"error_bound": int(self.memory[9].sum())}

    @property
    def guard_events(self) -> int:
        return self.guard_counts["error_bound"]
