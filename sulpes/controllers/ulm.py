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
up.
"""

from __future__ import annotations

import numpy as np

__all__ = ["TimeDelayEstimator"]


class TimeDelayEstimator:
    """One-sample-delay estimate of the lumped term F of the ultra-local model."""

    def __init__(self, alpha: np.ndarray) -> None:
        self.alpha = np.asarray(alpha, dtype=float)
        self.reset()

    def reset(self) -> None:
        """SPEC §11: u_{−1} = 0 and ẏ_{−1} = ẏ_0, so F̂_0 = 0."""
        self._velocity_prev: np.ndarray | None = None
        self._input_prev = np.zeros_like(self.alpha)

    @property
    def previous_input(self) -> np.ndarray:
        """u_{k−1} [N·m]."""
        return self._input_prev

    def estimate(self, velocity: np.ndarray, dt: float) -> np.ndarray:
        """F̂_k from the current velocity ẏ_k [rad/s]; call :meth:`commit` with u_k afterwards."""
        prev = velocity if self._velocity_prev is None else self._velocity_prev
        return (velocity - prev) / dt - self.alpha * self._input_prev

    def use_feedback(self, applied: np.ndarray | None) -> None:
        """Replace the remembered u_{k−1} by the drive's report of what it applied, if any."""
        if applied is not None and self._velocity_prev is not None:
            self._input_prev = np.asarray(applied, dtype=float)

    def commit(self, velocity: np.ndarray, control: np.ndarray) -> None:
        """Remember ẏ_k and u_k for the next sample."""
        self._velocity_prev = np.array(velocity, dtype=float)
        self._input_prev = np.array(control, dtype=float)
