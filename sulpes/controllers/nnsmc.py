"""NN-SMC baseline (SPEC ~51, ref. [39], standard RBF-compensated sliding mode) [ASSUMED form].

Same outer loop, admittance and plant as UPPAC; no TDE.  With e = y − y_d and s = ė + r_1 e::

    u = α⁻¹ [ ff − r_1 ė − r_2 s − Ŵᵀ Q(X) ] ,   Ŵ̇ = r_3 s Q(X) ,   Ŵ(0) = 0
    X = [y, ẏ, y_d, ẏ_d, ÿ_d]  (scales [1, 1, 1, 1, 5], SPEC §7.4 layout)

``ff`` is the ÿ_d feed-forward: ``"none"`` (SPEC's recommended form, default), ``"raw"`` (the
textbook term with a backward-difference ÿ_d; SPEC §9 reports it diverges at h = 1e-4) or
``"lowpass"`` (first-order filter, τ_f = 5 ms).

:func:`nnsmc_step` is the law, compiled; :class:`NnSmc` packs the gains and calls it.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from sulpes.controllers.base import SCRATCH, KernelController, io_layout
from sulpes.controllers.feedforward import AccelerationFeedforward, FeedforwardMode, feedforward
from sulpes.controllers.layout import Layout, StaleKernelError, check_rows, gain
from sulpes.controllers.outer import (
    OUTER_GAINS,
    OUTER_MEMORY,
    AdmittanceParams,
    ImpedanceAdmittance,
    outer_law,
)
from sulpes.controllers.rbf import GaussianRbf, rbf_features
from sulpes.errors import ConfigError
from sulpes.jit import njit

__all__ = ["NnSmcParams", "NnSmc", "GAINS", "MEMORY", "IO", "nnsmc_step"]

DIAGNOSTICS = ("theta_r", "dtheta_r", "ddtheta_r", "z1", "s", "weights_sum", "guard_events")
"""Rows :func:`nnsmc_step` writes after the I/O rows (``guard_events``: always 0)."""


@dataclass(frozen=True)
class NnSmcParams:
    """NN-SMC gains; SPEC §10: r = (50, 500, 10)."""

    outer: AdmittanceParams = field(default_factory=AdmittanceParams,
                                    metadata={"layout": OUTER_GAINS})
    alpha: Any = field(default=1.0, metadata=gain(unit="1/(kg·m²)", check="positive"))
    """α, input gain."""
    r1: Any = field(default=50.0, metadata=gain(unit="1/s", check="positive"))
    """Sliding-surface slope [1/s]."""
    r2: Any = field(default=500.0, metadata=gain(unit="1/s", check="positive"))
    """Reaching gain [1/s]."""
    r3: Any = field(default=10.0, metadata=gain(check="nonnegative"))
    """NN learning rate."""
    feedforward: FeedforwardMode = field(default="none", metadata=gain(per_joint=False))
    """ÿ_d feed-forward variant (its row holds the mode's code)."""
    feedforward_time_constant: float = field(default=5e-3, metadata=gain(unit="s", per_joint=False))
    """τ_f of the ``"lowpass"`` variant [s]."""
    anti_windup: bool = field(default=False, metadata=gain(per_joint=False))
    """Hold the NN adaptation while the drive reports that it clipped the last command (its
    applied torque differs from the command).  False is the paper's law (the default)."""
    rbf_nodes: int = 11
    x_scales: tuple[float, ...] = (1.0, 1.0, 1.0, 1.0, 5.0)


GAINS = Layout.of(NnSmcParams, "nnsmc gains")
"""NN-SMC's gain rows: the outer loop's block, then one row per gain field of
:class:`NnSmcParams` (the feed-forward mode as its code, flags as 0/1)."""
MEMORY = Layout("nnsmc memory", ("outer", OUTER_MEMORY), "ff_state", "u_prev", "started")
"""NN-SMC's state rows: the outer loop's memory, the feed-forward filter, u_{k−1} and a
has-a-previous-sample flag."""
IO = io_layout("nnsmc", DIAGNOSTICS)
"""NN-SMC's I/O rows: :data:`~sulpes.signals.IO_SIGNALS`, then :data:`DIAGNOSTICS`."""
MEMORY_ROWS = MEMORY.size
G, M, R = GAINS.index, MEMORY.index, IO.index
_ROWS = (GAINS.size, MEMORY.size, IO.size)


@njit(counted=False)
def nnsmc_step(p, s, weights, r, scratch, io, t, dt):  # type: ignore[no-untyped-def]
    """SPEC (~51) for every joint (column) of ``io``; ``weights`` Ŵ, shape (m, nodes).

    ``p``/``s``: packed gains and state (rows :data:`GAINS`, :data:`MEMORY`); ``io``: rows
    :data:`IO`; ``scratch``: room for one joint's X and Q (5 + nodes entries, overwritten
    every call: no state).
    """
    check_rows(p, s, io, _ROWS)
    outer_g, outer_m, ff_state = p[G.outer], s[M.outer], s[M.ff_state]
    nodes = weights.shape[1]
    if scratch.shape[0] < 5 + nodes:
        raise StaleKernelError("nnsmc_step", "scratch", "is shorter than X and Q",
                               "Pass an array of 5 + nodes entries.")
    x, q = scratch[:5], scratch[5:5 + nodes]
    for i in range(io.shape[1]):
        theta_l, dtheta_l = io[R.theta_link, i], io[R.dtheta_link, i]
        y, dy = io[R.theta_motor, i], io[R.dtheta_motor, i]
        tau_r, yd, dyd, ddyd = outer_law(outer_g, outer_m, i, theta_l, dtheta_l, y,
                                         io[R.theta_d, i], io[R.dtheta_d, i], dt)
        e = y - yd
        de = dy - dyd
        r1 = p[G.r1, i]
        sliding = de + r1 * e
        x[0], x[1], x[2], x[3], x[4] = y, dy, yd, dyd, ddyd
        rbf_features(r, x, q)
        nn = 0.0
        for j in range(nodes):
            nn += weights[i, j] * q[j]
        ff = feedforward(p[G.feedforward, i], p[G.feedforward_time_constant, i], ff_state, i,
                         ddyd, dt)
        u = (ff - r1 * de - p[G.r2, i] * sliding - nn) / p[G.alpha, i]
        # Anti-windup (if asked): the weights hold while the drive reports that it clipped the
        # last command (the saturation signal of the I/O).
        applied = io[R.applied_torque, i]
        u_last = s[M.u_prev, i]
        clipped = (s[M.started, i] != 0.0 and applied == applied
                   and abs(applied - u_last) > 1e-9 * (1.0 + abs(u_last)))
        adapt = p[G.anti_windup, i] == 0.0 or not clipped
        r3 = p[G.r3, i]
        total = 0.0
        for j in range(nodes):
            if adapt:
                weights[i, j] += dt * r3 * sliding * q[j]
            total += weights[i, j]
        s[M.u_prev, i] = u
        s[M.started, i] = 1.0
        io[R.motor_torque, i], io[R.assist_torque_ref, i] = u, tau_r
        io[R.theta_r, i], io[R.dtheta_r, i], io[R.ddtheta_r, i], io[R.z1, i] = yd, dyd, ddyd, e
        io[R.s, i], io[R.weights_sum, i], io[R.guard_events, i] = sliding, total, 0.0


class NnSmc(KernelController):
    """Neural-network sliding-mode control on the motor loop."""

    name = "nnsmc"
    diagnostic_names = DIAGNOSTICS
    kernel = staticmethod(nnsmc_step)
    joint_axes = (1, 1, 0, None, SCRATCH)

    def __init__(self, params: NnSmcParams, n: int, *, diagnostics: bool = True) -> None:
        super().__init__(n, diagnostics=diagnostics)
        self.ff = AccelerationFeedforward("nnsmc.feedforward", params.feedforward,
                                          params.feedforward_time_constant)
        self.params = params
        self.outer = ImpedanceAdmittance(params.outer, n)
        self.gains = GAINS.pack_params(params, n, "nnsmc.", outer=self.outer.gains,
                                       feedforward=self.ff.code)
        self.alpha, self.r1, self.r2, self.r3 = (self.gains[GAINS.row(key)].copy()
                                                 for key in ("alpha", "r1", "r2", "r3"))
        self.rbf = GaussianRbf(params.x_scales, params.rbf_nodes)
        if self.rbf.dimension != 5:
            raise ConfigError("nnsmc.x_scales", params.x_scales, "X has 5 entries")
        self.memory = MEMORY.zeros(n)
        self.weights = np.zeros((n, params.rbf_nodes))
        """Ŵ, shape (n, nodes)."""
        self.scratch = np.zeros(5 + params.rbf_nodes)
        """The kernel's room for one joint's X and Q (overwritten every call)."""
        self.kernel_args = (self.gains, self.memory, self.weights, self.rbf.packed,
                            self.scratch)
        self.reset()

    def reset(self) -> None:
        self.memory[:] = 0.0
        self.weights[:] = 0.0
        self.scratch[:] = 0.0

    @property
    def guard_events(self) -> int:
        """NN-SMC has no barrier, hence no guard."""
        return 0
