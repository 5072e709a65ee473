"""Gaussian radial-basis-function layer, SPEC §7.4 [ASSUMED layout].

Inputs are normalised elementwise by ``scales``; the n nodes sit on the diagonal
c_j = (−2 + 0.4 (j−1))·1_d, and q_j(X̄) = exp(−‖X̄ − c_j‖² / b²) with b² = 2d by default.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from sulpes.errors import ConfigError
from sulpes.jit import njit

__all__ = ["GaussianRbf", "rbf_features"]


@njit
def rbf_features(r, x, q):  # type: ignore[no-untyped-def]
    """Q(X) for one input ``x`` (shape (d,)), written into ``q`` (shape (nodes,)).

    ``r`` packs the layout (:attr:`GaussianRbf.packed`): [d, nodes, b², scales (d),
    centre offsets (nodes)]; node j sits at c_j·1_d in normalised coordinates, so
    ‖X̄ − c_j·1_d‖² = Σ X̄_k² − 2 c_j Σ X̄_k + d c_j², which costs O(d + nodes) rather than
    O(d · nodes).
    """
    d = int(r[0])
    nodes = int(r[1])
    width_squared = r[2]
    total = 0.0
    total_sq = 0.0
    for k in range(d):
        normalised = x[k] / r[3 + k]
        total += normalised
        total_sq += normalised * normalised
    for j in range(nodes):
        centre = r[3 + d + j]
        distance_sq = max(total_sq - 2.0 * centre * total + d * centre * centre, 0.0)
        q[j] = math.exp(-distance_sq / width_squared)


@njit
def _features_table(r, x, q):  # type: ignore[no-untyped-def]
    for k in range(x.shape[0]):
        rbf_features(r, x[k], q[k])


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
        self.packed = np.concatenate([[d, nodes, self.width_squared], self.scales, offsets])
        """The layout as :func:`rbf_features` reads it."""

    def __call__(self, x: np.ndarray) -> np.ndarray:
        """Q for inputs of shape (..., d): returns (..., n)."""
        x = np.asarray(x, dtype=float)
        flat = np.ascontiguousarray(x.reshape(-1, self.dimension))
        q = np.empty((flat.shape[0], self.nodes))
        _features_table(self.packed, flat, q)
        return q.reshape(*x.shape[:-1], self.nodes)
