"""The ``figure_eight`` task: a lemniscate of Gerono in any plane (:class:`FigureEightTask`)."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from sulpes.errors import ConfigError
from sulpes.tasks.base import _check_axes, _PlanarCurve, _positive, _vector3

__all__ = ["FigureEightTask"]


@dataclass(frozen=True)
class FigureEightTask(_PlanarCurve):
    """A figure-eight (lemniscate of Gerono) in the plane spanned by ``axis_u`` and ``axis_v``::

        P_d(t) = c + (w/2) sin φ u + (h/2) sin 2φ v,   φ = φ0 + s ω t,  ω = 2π / T

    It crosses itself at the centre (at φ = 0 and π), where it starts by default, moving along
    +u and +v; its lobes lie at ±w/2 along u, its height is h.
    """

    center: tuple[float, float, float] = (0.35, 0.0, 0.0)
    """Crossing point in the world frame [m]."""
    width: float = 0.30
    """w, extent along ``axis_u`` [m], > 0."""
    height: float = 0.15
    """h, extent along ``axis_v`` [m], > 0."""
    period: float = 8.0
    """T, time for the whole eight [s], > 0."""
    counter_clockwise: bool = True
    """s = +1 (True) or −1."""
    start_angle: float = 0.0
    """φ0 [rad]."""
    axis_u: tuple[float, float, float] = (1.0, 0.0, 0.0)
    """First in-plane unit vector, world frame."""
    axis_v: tuple[float, float, float] = (0.0, 0.0, 1.0)
    """Second in-plane unit vector, orthogonal to ``axis_u``."""
    kind: str = field(default="figure_eight", init=False)

    def __post_init__(self) -> None:
        _vector3("task.center", self.center)
        for key, value in (("task.width", self.width), ("task.height", self.height),
                           ("task.period", self.period)):
            _positive(key, value)
        if not math.isfinite(self.start_angle):
            raise ConfigError("task.start_angle", self.start_angle, "must be finite")
        _check_axes(self.axis_u, self.axis_v)

    def _curve(self, t: float | np.ndarray, order: int) -> np.ndarray:
        c, u, v = self._frame()
        phi, omega = self._angle(t)
        a, b = 0.5 * self.width, 0.5 * self.height
        if order == 0:
            x, y = a * np.sin(phi), b * np.sin(2 * phi)
        elif order == 1:
            x, y = a * omega * np.cos(phi), 2 * b * omega * np.cos(2 * phi)
        else:
            x, y = -a * omega**2 * np.sin(phi), -4 * b * omega**2 * np.sin(2 * phi)
        out = np.multiply.outer(x, u) + np.multiply.outer(y, v)
        return out + c if order == 0 else out

    def position(self, t: float | np.ndarray) -> np.ndarray:
        return self._curve(t, 0)

    def velocity(self, t: float | np.ndarray) -> np.ndarray:
        return self._curve(t, 1)

    def acceleration(self, t: float | np.ndarray) -> np.ndarray:
        return self._curve(t, 2)
