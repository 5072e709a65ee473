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


_SMALLEST_NORMAL = 2.2250738585072014e-308
"""The smallest normal float64 (``sys.float_info.min``)."""


@njit(counted=False)
def rbf_features(r, x, q):  # type: ignore[no-untyped-def]
    """Q(X) for one input ``x`` (shape (d,)), written into ``q`` (shape (nodes,)).

    ``r`` packs the layout (:attr:`GaussianRbf.packed`): [d, nodes, b², scales (d),
    centre offsets (nodes), shrink]; node j sits at c_j·1_d in normalised coordinates, so
    ‖X̄ − c_j·1_d‖² = Σ X̄_k² − 2 c_j Σ X̄_k + d c_j², which costs O(d + nodes) rather than
    O(d · nodes).

    The centres are evenly spaced (c_j = c_0 + jΔ), so the exponent e_j = −‖X̄ − c_j·1_d‖²/b²
    is a quadratic in j whose step e_{j+1} − e_j = (2Δ Σ X̄_k − dΔ(2c_j + Δ))/b² falls by
    2dΔ²/b² per node: q_j = exp(e_j) is computed at the node nearest the peak and carried to
    its neighbours by that ratio (the law's costliest part; the same numbers to within 1e-12
    relative, tested).  The factor's fall per node, shrink = exp(−2dΔ²/b²), is the layout's
    (packed once), and the first factors up and down multiply to it, so a call takes two
    exponentials instead of one per node.  Outward from the peak every factor is below one, so
    nothing overflows; a non-finite input (or nodes that all sit at one centre) takes the
    direct sum.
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
    first = r[3 + d]
    step = r[4 + d] - first
    peak = (total / d - first) / step if step != 0.0 else math.nan
    if not (math.isfinite(peak) and math.isfinite(total_sq)):
        for j in range(nodes):
            centre = r[3 + d + j]
            distance_sq = max(total_sq - 2.0 * centre * total + d * centre * centre, 0.0)
            q[j] = math.exp(-distance_sq / width_squared)
        return
    j0 = int(min(max(peak, 0.0), nodes - 1.0) + 0.5)  # clamped first: peak may be huge
    centre = r[3 + d + j0]
    q[j0] = math.exp(-max(total_sq - 2.0 * centre * total + d * centre * centre, 0.0)
                     / width_squared)
    shrink = r[3 + d + nodes]
    up = math.exp((2.0 * step * total - d * step * (2.0 * centre + step)) / width_squared)
    # exp(−(2Δ ΣX̄ − dΔ(2c − Δ))/b²), as up · down = shrink: up lies in [shrink, 1] unless
    # the peak is past the first or last node, so the ratio is exact to rounding where shrink
    # is a normal number; a layout so narrow that it is not takes the exponential
    if shrink >= _SMALLEST_NORMAL and up > 0.0:
        down = shrink / up
    else:
        down = math.exp(-(2.0 * step * total - d * step * (2.0 * centre - step))
                        / width_squared)
    for j in range(j0 + 1, nodes):
        q[j] = q[j - 1] * up
        up *= shrink
    for j in range(j0 - 1, -1, -1):
        q[j] = q[j + 1] * down
        down *= shrink


@njit(counted=False)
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
        step = float(offsets[1] - offsets[0])
        shrink = math.exp(-2.0 * d * step * step / self.width_squared)
        self.packed = np.concatenate([[d, nodes, self.width_squared], self.scales, offsets,
                                      [shrink]])
        """The layout as :func:`rbf_features` reads it."""

    def __call__(self, x: np.ndarray) -> np.ndarray:
        """Q for inputs of shape (..., d): returns (..., n)."""
        x = np.asarray(x, dtype=float)
        flat = np.ascontiguousarray(x.reshape(-1, self.dimension))
        q = np.empty((flat.shape[0], self.nodes))
        _features_table(self.packed, flat, q)
        return q.reshape(*x.shape[:-1], self.nodes)
