"""The integral barrier Lyapunov functions of UPPAC and their partial derivatives.

SPEC §7.1 and §8.  With the kernel

    K(x; μ_l, μ_u) = (μ_l + μ_u)² / ((μ_l + x)(μ_u − x))

the iBLFs are (15) V_b1 = ∫_0^{z_1} σ K(σ; μ_zl, μ_zu) dσ and
(27) V_b2 = ∫_0^{z_2} σ K(σ + a; μ_xl, μ_xu) dσ.  Their partial derivatives produce the text's
ψ_zl, ψ_zu (step 1) and φ, ψ_xl, ψ_xu (step 2), and the terms b_1, b_2.  Every log is written
with ``log1p`` and every 0/0 at z → 0 is replaced by its limit below a 1e-12 relative threshold
(SPEC §8), so nothing cancels catastrophically and nothing jumps.

All functions are elementwise on arrays of equal shape.
"""

from __future__ import annotations

import numpy as np

from sulpes.jit import njit

__all__ = [
    "kernel",
    "v_b1",
    "v_b2",
    "psi_z",
    "phi_psi_x",
    "b_term",
]

_TINY = 1e-12


@njit
def kernel(x, lower, upper):  # type: ignore[no-untyped-def]
    """K(x; μ_l, μ_u), defined for −μ_l < x < μ_u; K ≥ 4 and K(0) = (μ_l+μ_u)²/(μ_l μ_u).

    Compiled; works on floats (inside the laws) and elementwise on arrays."""
    return (lower + upper) ** 2 / ((lower + x) * (upper - x))


def v_b1(z1: np.ndarray, lower: np.ndarray, upper: np.ndarray) -> np.ndarray:
    """Eq. (15) in closed form: (μ_l+μ_u)[μ_u ln(μ_u/(μ_u−z)) + μ_l ln(μ_l/(μ_l+z))]."""
    return (lower + upper) * (upper * -np.log1p(-z1 / upper) + lower * -np.log1p(z1 / lower))


def v_b2(z2: np.ndarray, a: np.ndarray, lower: np.ndarray, upper: np.ndarray) -> np.ndarray:
    """Eq. (27) in closed form, with L = μ_xl + a and U = μ_xu − a."""
    big_l, big_u = lower + a, upper - a
    return (lower + upper) * (big_u * -np.log1p(-z2 / big_u) + big_l * -np.log1p(z2 / big_l))


def _safe_ratio(numerator: np.ndarray, z: np.ndarray, limit: np.ndarray,
                small: np.ndarray) -> np.ndarray:
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(small, limit, numerator / np.where(small, 1.0, z))


def psi_z(z1: np.ndarray, lower: np.ndarray, upper: np.ndarray
          ) -> tuple[np.ndarray, np.ndarray]:
    """ψ_zl and ψ_zu of step 1 (SPEC §7.1, §8).

    ψ_zl = [(2μ_zl+μ_zu) L_l + μ_zu L_u]/z_1 ,  ψ_zu = [μ_zl L_l + (μ_zl+2μ_zu) L_u]/z_1 ,
    L_l = −log1p(z_1/μ_zl), L_u = −log1p(−z_1/μ_zu); limits −(μ_zl+μ_zu)/μ_zl, (μ_zl+μ_zu)/μ_zu.
    """
    ll = -np.log1p(z1 / lower)
    lu = -np.log1p(-z1 / upper)
    small = np.abs(z1) < _TINY * np.minimum(lower, upper)
    total = lower + upper
    psi_l = _safe_ratio((2 * lower + upper) * ll + upper * lu, z1, -total / lower, small)
    psi_u = _safe_ratio(lower * ll + (lower + 2 * upper) * lu, z1, total / upper, small)
    return psi_l, psi_u


def phi_psi_x(z2: np.ndarray, a: np.ndarray, lower: np.ndarray, upper: np.ndarray
              ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """φ, ψ_xl and ψ_xu of step 2 (SPEC §7.1, §8), with L = μ_xl + a, U = μ_xu − a.

    φ = (μ_xl+μ_xu)(LL − LU)/z_2, ψ_xl = [(2μ_xl+μ_xu+a) LL + (μ_xu−a) LU]/z_2,
    ψ_xu = [(μ_xl+a) LL + (μ_xl+2μ_xu−a) LU]/z_2, LL = −log1p(z_2/L), LU = −log1p(−z_2/U);
    limits −(μ_xl+μ_xu)²/(LU), −(μ_xl+μ_xu)/L, (μ_xl+μ_xu)/U.
    """
    big_l, big_u = lower + a, upper - a
    ll = -np.log1p(z2 / big_l)
    lu = -np.log1p(-z2 / big_u)
    small = np.abs(z2) < _TINY * np.minimum(big_l, big_u)
    total = lower + upper
    phi = _safe_ratio(total * (ll - lu), z2, -(total**2) / (big_l * big_u), small)
    psi_l = _safe_ratio((2 * lower + upper + a) * ll + (upper - a) * lu, z2, -total / big_l, small)
    psi_u = _safe_ratio((lower + a) * ll + (lower + 2 * upper - a) * lu, z2, total / big_u, small)
    return phi, psi_l, psi_u


@njit
def b_term(x, lower, dlower, upper, dupper):  # type: ignore[no-untyped-def]
    """b = (μ_u − x)/(μ_l+μ_u)·μ̇_l − (μ_l + x)/(μ_l+μ_u)·μ̇_u: b_1 of (20) with x = z_1,
    b_2 of (33) with x = θ̇_m."""
    total = lower + upper
    return (upper - x) / total * dlower - (lower + x) / total * dupper
