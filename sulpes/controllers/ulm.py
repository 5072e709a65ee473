"""Ultra-local model and time-delay estimation, SPEC §6.

(9)  ÿ = F + α u        (y = θ_m, u = τ_m, α constant)
(10) F̂(t) = ÿ(t − Δ) − α u(t − Δ),  Δ = h, in the discrete form
     F̂_k = (ẏ_k − ẏ_{k−1})/h − α u_{k−1}

(ẏ_k − ẏ_{k−1})/h is the mean acceleration over the last zero-order-hold interval.  The TDE loop
needs β = 1/(α J_m) ∈ (0, 2), i.e. J_m > 1/(2α) (SPEC §6).

u(t − Δ) must be the torque that actually acted over that interval.  When the drive reports it
(:attr:`~sulpes.signals.Measurement.applied_torque`) the estimator uses that feedback; otherwise
its own previous command.  The two are the same until the drive saturates or a supervisor
changes the command — and then the commanded value would make F̂ absorb the difference and wind
up.  SPEC §11: u_{−1} = 0 and ẏ_{−1} = ẏ_0, so F̂_0 = 0.

:func:`tde_law` is (10) itself, one joint and one sample, on plain numbers;
:func:`tde_estimate` and :func:`tde_commit` wrap it with the estimator's memory, per joint (UPPAC
and BLFTC call them), and the trainer's delay predictor calls :func:`tde_law` and its inverse
:func:`tde_input` on the delay-aligned samples.
"""

from __future__ import annotations

import math

import numpy as np

from sulpes.controllers.layout import Layout
from sulpes.jit import njit

__all__ = ["TDE_MEMORY", "TimeDelayEstimator", "tde_commit", "tde_estimate", "tde_input",
           "tde_law"]

TDE_MEMORY = Layout("tde memory", "started", "v_prev", "u_prev")
"""Per joint: has a previous sample, ẏ_{k−1} [rad/s], u_{k−1} [N·m]."""
_M = TDE_MEMORY.index


@njit
def tde_law(dy, dy_prev, alpha, u_prev, dt):  # type: ignore[no-untyped-def]
    """Eq. (10), discrete: F̂_k = (ẏ_k − ẏ_{k−1})/h − α u_{k−1} [rad/s²].

    ``dy``, ``dy_prev``: ẏ_k, ẏ_{k−1} [rad/s]; ``u_prev``: the torque that acted over the
    interval between them [N·m]; ``dt``: h [s].  Compiled; one joint's numbers, or arrays (numpy's
    broadcasting).
    """
    return (dy - dy_prev) / dt - alpha * u_prev


@njit
def tde_input(dy, dy_prev, alpha, f_hat, dt):  # type: ignore[no-untyped-def]
    """The inverse of (10): the u_{k−1} [N·m] for which :func:`tde_law` of ẏ_k, ẏ_{k−1}
    [rad/s] gives ``f_hat`` [rad/s²], u_{k−1} = ((ẏ_k − ẏ_{k−1})/h − F̂)/α."""
    return ((dy - dy_prev) / dt - f_hat) / alpha


@njit(counted=False)
def tde_estimate(mem, i, alpha, dy, applied, use_feedback, dt):  # type: ignore[no-untyped-def]
    """F̂_k of (10) for joint ``i`` from ẏ_k [rad/s]; returns (F̂, u_{k−1}).

    ``mem``: the :data:`TDE_MEMORY` rows (mutated).  ``applied`` is the drive's report of
    u_{k−1} [N·m] (NaN when it gives none); with ``use_feedback`` it replaces the remembered
    command.
    """
    if mem[_M.started, i] == 0.0:
        if use_feedback and not math.isnan(applied) and applied != 0.0:
            # the first sample after a restart from a held torque: the drive's report is
            # u_{k−1}, so the first command continues from it (a start at rest reports 0)
            return -alpha * applied, applied
        return 0.0, 0.0
    if use_feedback and not math.isnan(applied):
        mem[_M.u_prev, i] = applied
    return tde_law(dy, mem[_M.v_prev, i], alpha, mem[_M.u_prev, i], dt), mem[_M.u_prev, i]


@njit(counted=False)
def tde_commit(mem, i, dy, u):  # type: ignore[no-untyped-def]
    """Remember ẏ_k [rad/s] and u_k [N·m] of joint ``i`` in the :data:`TDE_MEMORY` rows."""
    mem[_M.v_prev, i] = dy
    mem[_M.u_prev, i] = u
    mem[_M.started, i] = 1.0


@njit(counted=False)
def _estimate_all(s, alpha, dy, applied, use_feedback, dt, out):  # type: ignore[no-untyped-def]
    for i in range(dy.shape[0]):
        out[i] = tde_estimate(s, i, alpha[i], dy[i], applied[i], use_feedback, dt)[0]


@njit(counted=False)
def _commit_all(s, dy, u):  # type: ignore[no-untyped-def]
    for i in range(dy.shape[0]):
        tde_commit(s, i, dy[i], u[i])


class TimeDelayEstimator:
    """One-sample-delay estimate of the lumped term F of the ultra-local model (an adapter of
    :func:`tde_estimate` and :func:`tde_commit`, for tests and studies)."""

    def __init__(self, alpha: np.ndarray) -> None:
        self.alpha = np.asarray(alpha, dtype=float)
        self.memory = TDE_MEMORY.zeros(self.alpha.shape[0])
        self._applied = np.full(self.alpha.shape[0], math.nan)

    def reset(self) -> None:
        """SPEC §11: u_{−1} = 0 and ẏ_{−1} = ẏ_0, so F̂_0 = 0."""
        self.memory[:] = 0.0
        self._applied[:] = math.nan

    @property
    def previous_input(self) -> np.ndarray:
        """u_{k−1} [N·m]."""
        return self.memory[_M.u_prev].copy()

    def use_feedback(self, applied: np.ndarray | None) -> None:
        """Use the drive's report of what it applied (if any) as u_{k−1} in the next estimate."""
        self._applied[:] = math.nan if applied is None else applied

    def estimate(self, velocity: np.ndarray, dt: float) -> np.ndarray:
        """F̂_k from the current velocity ẏ_k [rad/s]; call :meth:`commit` with u_k afterwards."""
        out = np.empty_like(self.alpha)
        _estimate_all(self.memory, self.alpha, np.asarray(velocity, dtype=float), self._applied,
                      True, dt, out)
        return out

    def commit(self, velocity: np.ndarray, control: np.ndarray) -> None:
        """Remember ẏ_k and u_k for the next sample."""
        _commit_all(self.memory, np.asarray(velocity, dtype=float),
                    np.asarray(control, dtype=float))
        self._applied[:] = math.nan
