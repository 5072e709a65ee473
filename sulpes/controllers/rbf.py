"""Gaussian radial-basis-function layer, SPEC §7.4 [ASSUMED layout].

Inputs are normalised elementwise by ``scales``; the n nodes sit on the diagonal
c_j = (−2 + 0.4 (j−1))·1_d, and q_j(X̄) = exp(−‖X̄ − c_j‖² / b²) with b² = 2d by default.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from sulpes.errors import ConfigError

__all__ = ["GaussianRbf"]


class GaussianRbf:
    """Q(X) for a batch of inputs, one network per joint sharing the layout.

    Args:
        scales: Normalisation s of each input coordinate, shape (d,).
        nodes: Number of Gaussians n (> 1).
        spread: Spacing of the diagonal centres: c_j = (−spread·(n−1)/2 + spread·j)·1_d;
            SPEC's 0.4 with n = 11 gives −2 … 2.
        width_squared: b²; default 2d.
    """

    def __init__(self, scales: Sequence[float], nodes: int = 11, spread: float = 0.4,
                 width_squared: float | None = None) -> None:
        self.scales = np.asarray(scales, dtype=float)
        if self.scales.ndim != 1 or np.any(~np.isfinite(self.scales)) or np.any(self.scales <= 0):
            raise ConfigError("rbf.scales", scales, "must be a list of positive numbers")
        if nodes < 2:
            raise ConfigError("rbf.nodes", nodes, "needs at least two nodes")
        d = len(self.scales)
        self.dimension = d
        self.nodes = nodes
        offsets = spread * (np.arange(nodes) - (nodes - 1) / 2)
        self.centers = np.repeat(offsets[:, None], d, axis=1)
        """Node centres in normalised coordinates, shape (n, d)."""
        self.width_squared = float(2 * d if width_squared is None else width_squared)
        if not self.width_squared > 0:
            raise ConfigError("rbf.width_squared", width_squared, "must be > 0")

    def __call__(self, x: np.ndarray) -> np.ndarray:
        """Q for inputs of shape (..., d): returns (..., n)."""
        normalised = np.asarray(x, dtype=float) / self.scales
        diff = normalised[..., None, :] - self.centers
        return np.exp(-np.einsum("...nd,...nd->...n", diff, diff) / self.width_squared)
