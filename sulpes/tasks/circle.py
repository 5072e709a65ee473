"""The ``circle`` task: SPEC §2's circle, in any plane (:class:`CircleTask`)."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from sulpes.errors import ConfigError
from sulpes.tasks.base import _check_axes, _PlanarCurve, _vector3, plane_axes

__all__ = ["CircleTask"]


@dataclass(frozen=True)
class CircleTask(_PlanarCurve):
    """The desired hand path P_d(t), a circle in the plane spanned by ``axis_u`` and ``axis_v``.

    SPEC §2::

        P_d(t) = c + r [cos(φ0 + s ω t) u + sin(φ0 + s ω t) v],   ω = 2π / T_c,  s = ±1

    Defaults are SPEC §2's: centre (0.35, 0) m in front of the shoulder, radius 0.15 m, period
    5 s, counter-clockwise from (0.50, 0); the arm's plane is world x (forward) – z (up).  A
    circle in any plane: :meth:`in_plane` (centre, normal, radius), or ``normal`` in a config.
    """

    center: tuple[float, float, float] = (0.35, 0.0, 0.0)
    """Circle centre in the world frame [m]."""
    radius: float = 0.15
    """[m], > 0."""
    period: float = 5.0
    """T_c, time for one turn [s], > 0."""
    counter_clockwise: bool = True
    """Turn from ``axis_u`` towards ``axis_v`` (True) or the other way."""
    start_angle: float = 0.0
    """φ0 [rad]: the start point is ``center + radius·(cos φ0 u + sin φ0 v)``."""
    axis_u: tuple[float, float, float] = (1.0, 0.0, 0.0)
    """First in-plane unit vector, world frame."""
    axis_v: tuple[float, float, float] = (0.0, 0.0, 1.0)
    """Second in-plane unit vector, orthogonal to ``axis_u``."""
    kind: str = field(default="circle", init=False)

    def __post_init__(self) -> None:
        _vector3("task.center", self.center)
        _vector3("task.axis_u", self.axis_u)
        _vector3("task.axis_v", self.axis_v)
        for key, value in (("task.radius", self.radius), ("task.period", self.period)):
            if not (math.isfinite(value) and value > 0):
                raise ConfigError(key, value, "must be finite and > 0")
        if not math.isfinite(self.start_angle):
            raise ConfigError("task.start_angle", self.start_angle, "must be finite")
        _check_axes(self.axis_u, self.axis_v)

    @classmethod
    def in_plane(cls, center: Any, normal: Any, radius: float, *, axis_u: Any = None,
                 **kwargs: Any) -> CircleTask:
        """A circle of ``radius`` [m] about ``center`` [m] in the plane of normal ``normal``
        (world frame); it turns counter-clockwise about the normal, from ``axis_u``
        (see :func:`plane_axes`)."""
        u, v = plane_axes(normal, axis_u)
        c = _vector3("task.center", center)
        return cls(center=(float(c[0]), float(c[1]), float(c[2])), radius=radius, axis_u=u,
                   axis_v=v, **kwargs)

    def position(self, t: float | np.ndarray) -> np.ndarray:
        """P_d(t) in the world frame [m], shape (3,) or (N, 3)."""
        phi, _ = self._angle(np.asarray(t))
        return self._combine(np.cos(phi), np.sin(phi), 1.0)

    def velocity(self, t: float | np.ndarray) -> np.ndarray:
        """Ṗ_d(t) [m/s], shape (3,) or (N, 3)."""
        phi, omega = self._angle(np.asarray(t))
        return self._combine(-np.sin(phi), np.cos(phi), omega, offset=False)

    def acceleration(self, t: float | np.ndarray) -> np.ndarray:
        """P̈_d(t) [m/s²], shape (3,) or (N, 3)."""
        phi, omega = self._angle(np.asarray(t))
        return self._combine(-np.cos(phi), -np.sin(phi), omega**2, offset=False)

    def _combine(self, a: np.ndarray, b: np.ndarray, scale: float,
                 offset: bool = True) -> np.ndarray:
        u = np.asarray(self.axis_u, dtype=float)
        v = np.asarray(self.axis_v, dtype=float)
        out = self.radius * scale * (np.multiply.outer(a, u) + np.multiply.outer(b, v))
        return out + np.asarray(self.center, dtype=float) if offset else out
