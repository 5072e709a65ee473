"""Prescribed error funnels and the velocity "lens": the constraint shapes of UPPAC.

SPEC §3::

    (12)  −μ_zl(t) < z_1(t) < μ_zu(t)
    (13)  μ_zl(t) = (μ_zl0 − μ_zlf) e^{−k_zl t} + μ_zlf
    (14)  μ_zu(t) = (μ_zu0 − μ_zuf) e^{−k_zu t} + μ_zuf
    (4)   −μ_xl(z_1) < θ̇_m < μ_xu(z_1)
    (~50) μ_x(z) = μ_a cos(π z / (2 μ_b))        option A, closes at |z| = μ_b
          μ_x(z) = μ_a cos(z / μ_b)              option B, 0.54 μ_a at |z| = μ_b

:func:`funnel_at` and :func:`lens_bound` are the laws, per joint and per sample; UPPAC's kernel
and the classes here (which the metrics use on whole logs) call them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np

from sulpes.controllers.base import per_joint
from sulpes.controllers.layout import Layout
from sulpes.errors import ConfigError
from sulpes.jit import njit

__all__ = ["FUNNEL_GAINS", "FunnelParams", "Funnel", "FunnelSample", "LENS_GAINS", "LensParams",
           "Lens", "funnel_at", "lens_bound"]

FUNNEL_GAINS = Layout("funnel gains", "l0", "lf", "u0", "uf", "kl", "ku")
"""The rows :class:`Funnel` packs: μ_zl0, μ_zlf, μ_zu0, μ_zuf [rad] and k_zl, k_zu [1/s]."""
LENS_GAINS = Layout("lens gains", "amplitude", "scale", "limit")
"""The rows :class:`Lens` packs: μ_a [rad/s], the argument scale [1/rad] (μ_x = μ_a
cos(scale·z)) and the guard on |scale·z|."""
F, LG = FUNNEL_GAINS.index, LENS_GAINS.index
ARGUMENT_LIMIT = 0.49 * math.pi
"""Largest |scale · z| used (SPEC §8 guard); beyond it the bound is clamped."""


@njit(counted=False)
def funnel_at(g, i, t):  # type: ignore[no-untyped-def]
    """Eqs. (13)–(14) for joint ``i`` at time ``t`` [s] since the start; ``g``: the rows of
    :data:`FUNNEL_GAINS`.

    Returns (μ_zl, μ̇_zl, μ̈_zl, μ_zu, μ̇_zu, μ̈_zu) [rad, rad/s, rad/s²].
    """
    kl, ku = g[F.kl, i], g[F.ku, i]
    fall = math.exp(-kl * t)
    dl = (g[F.l0, i] - g[F.lf, i]) * fall
    du = (g[F.u0, i] - g[F.uf, i]) * (fall if ku == kl else math.exp(-ku * t))
    return (dl + g[F.lf, i], -kl * dl, kl * kl * dl,
            du + g[F.uf, i], -ku * du, ku * ku * du)


@njit(counted=False)
def lens_bound(g, i, z1):  # type: ignore[no-untyped-def]
    """μ_x(z_1) of (~50) for joint ``i``, its slope dμ_x/dz, and whether the guard clamped;
    ``g``: the rows of :data:`LENS_GAINS`.

    The clamp keeps μ_x > 0, so the barrier functions stay defined; a clamp means the guarantee
    failed and the caller must count it.
    """
    scale, limit, amplitude = g[LG.scale, i], g[LG.limit, i], g[LG.amplitude, i]
    arg = scale * z1
    clamped = abs(arg) > limit
    if clamped:
        arg = min(max(arg, -limit), limit)
    return (amplitude * math.cos(arg), -amplitude * scale * math.sin(arg), clamped)


@njit(counted=False)
def _funnel_table(g, t, out):  # type: ignore[no-untyped-def]
    for k in range(t.shape[0]):
        for i in range(g.shape[1]):
            b = funnel_at(g, i, t[k])
            for r in range(6):
                out[r, k, i] = b[r]


@njit(counted=False)
def _lens_table(g, z, out):  # type: ignore[no-untyped-def]
    for k in range(z.shape[0]):
        for i in range(g.shape[1]):
            mu, slope, clamped = lens_bound(g, i, z[k, i])
            out[0, k, i], out[1, k, i], out[2, k, i] = mu, slope, 1.0 if clamped else 0.0


@dataclass(frozen=True)
class FunnelParams:
    """Eqs. (13)–(14) per joint; SPEC (~53) case-1 defaults [ASSUMED]."""

    lower_initial: Any = 0.01
    """μ_zl0 [rad]."""
    lower_final: Any = 1.0e-3
    """μ_zlf [rad], 0 < μ_zlf ≤ μ_zl0."""
    upper_initial: Any = 0.01
    """μ_zu0 [rad]."""
    upper_final: Any = (1.2e-3, 1.3e-3)
    """μ_zuf [rad]."""
    lower_rate: Any = 2.0
    """k_zl [1/s], > 0."""
    upper_rate: Any = 2.0
    """k_zu [1/s], > 0."""


@dataclass(frozen=True)
class FunnelSample:
    """Both funnel bounds and their first two time derivatives at one instant; shape (n,)."""

    lower: np.ndarray
    dlower: np.ndarray
    ddlower: np.ndarray
    upper: np.ndarray
    dupper: np.ndarray
    ddupper: np.ndarray


class Funnel:
    """The prescribed-performance bounds (13)–(14) on the motor error z_1."""

    def __init__(self, params: FunnelParams, n: int) -> None:
        self.params = params
        self.l0 = per_joint("funnel.lower_initial", params.lower_initial, n, positive=True)
        self.lf = per_joint("funnel.lower_final", params.lower_final, n, positive=True)
        self.u0 = per_joint("funnel.upper_initial", params.upper_initial, n, positive=True)
        self.uf = per_joint("funnel.upper_final", params.upper_final, n, positive=True)
        self.kl = per_joint("funnel.lower_rate", params.lower_rate, n, positive=True)
        self.ku = per_joint("funnel.upper_rate", params.upper_rate, n, positive=True)
        if np.any(self.lf > self.l0) or np.any(self.uf > self.u0):
            raise ConfigError("funnel", params, "a funnel must not widen: final <= initial")

        self.gains = FUNNEL_GAINS.pack({
            "l0": self.l0, "lf": self.lf, "u0": self.u0, "uf": self.uf, "kl": self.kl,
            "ku": self.ku}, n)

    def at(self, t: float | np.ndarray) -> FunnelSample:
        """Bounds at time ``t`` since the start [s]; with an array ``t`` each field is (N, n)."""
        times = np.atleast_1d(np.asarray(t, dtype=float))
        out = np.empty((6, times.shape[0], self.gains.shape[1]))
        _funnel_table(self.gains, times, out)
        rows = out if np.ndim(t) else out[:, 0]
        return FunnelSample(*rows)

    def ratio(self, t: np.ndarray, z1: np.ndarray) -> np.ndarray:
        """How far into the funnel z_1 is: z_1/μ_zu above zero, −z_1/μ_zl below; ≥ 1 violates."""
        sample = self.at(t)
        return np.where(z1 >= 0, z1 / sample.upper, -z1 / sample.lower)


@dataclass(frozen=True)
class LensParams:
    """The complex velocity constraint (~50); SPEC §10 case-1 values."""

    amplitude: Any = (1.5, 1.0)
    """μ_a, the speed bound at z_1 = 0 [rad/s]."""
    width: Any = (6e-3, 9e-3)
    """μ_b, the error scale [rad]."""
    shape: Literal["A", "B"] = "A"
    """"A": cos(π z/(2μ_b)) closes at μ_b (SPEC's recommendation); "B": cos(z/μ_b)."""


class Lens:
    """Symmetric velocity bound μ_x(z_1) of eq. (4), μ_xl = μ_xu = μ_x."""

    def __init__(self, params: LensParams, n: int) -> None:
        if params.shape not in ("A", "B"):
            raise ConfigError("lens.shape", params.shape, "must be 'A' or 'B'")
        self.params = params
        self.amplitude = per_joint("lens.amplitude", params.amplitude, n, positive=True)
        self.width = per_joint("lens.width", params.width, n, positive=True)
        with np.errstate(over="ignore"):
            self.scale = (math.pi / 2 if params.shape == "A" else 1.0) / self.width
        if not np.all(np.isfinite(self.scale)):
            raise ConfigError("lens.width", params.width, "is too small to divide by")
        """Argument scale: μ_x = μ_a cos(scale · z)."""
        self.argument_limit = ARGUMENT_LIMIT
        """Largest |scale · z| used (SPEC §8 guard); beyond it the bound is clamped."""
        self.gains = LENS_GAINS.pack({
            "amplitude": self.amplitude, "scale": self.scale, "limit": ARGUMENT_LIMIT}, n)
        self._closing_gains = LENS_GAINS.pack({
            "amplitude": self.amplitude, "scale": self.scale, "limit": math.pi / 2}, n)

    def bound(self, z1: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """μ_x(z_1), dμ_x/dz and a mask of joints whose argument had to be clamped (see
        :func:`lens_bound`); ``z1`` shape (n,) or (N, n)."""
        z = np.asarray(z1, dtype=float)
        table = np.atleast_2d(z)
        out = np.empty((3, table.shape[0], table.shape[1]))
        _lens_table(self.gains, table, out)
        mu, slope, clamped = (out if z.ndim == 2 else out[:, 0])
        return mu, slope, clamped.astype(bool)

    def true_bound(self, z1: np.ndarray) -> np.ndarray:
        """μ_x(z_1) without the guard, zero where the lens has closed [rad/s].

        Option A closes at |z_1| = μ_b, option B at |z_1| = (π/2) μ_b.  The bound is
        :func:`lens_bound`'s, with the guard moved out to where the cosine reaches zero.
        """
        z = np.asarray(z1, dtype=float)
        table = np.atleast_2d(z)
        out = np.empty((3, *table.shape))
        _lens_table(self._closing_gains, table, out)
        mu = out[0] if z.ndim == 2 else out[0, 0]
        return np.where(np.abs(self.scale * z) < math.pi / 2, mu, 0.0)

    def ratio(self, z1: np.ndarray, velocity: np.ndarray) -> np.ndarray:
        """|θ̇_m| / μ_x(z_1); ≥ 1 violates (inf where the bound has closed)."""
        bound = self.true_bound(z1)
        with np.errstate(divide="ignore", invalid="ignore"):
            return np.where(bound > 0, np.abs(velocity) / np.where(bound > 0, bound, 1.0), np.inf)
