"""The interface of a hand task (:class:`Task`), the plane helpers and the checks every kind
uses (:mod:`sulpes.tasks.kinds` lists the kinds).
"""

from __future__ import annotations

import abc
import math
from typing import TYPE_CHECKING, Any

import numpy as np

from sulpes.errors import ConfigError

__all__ = ["Task", "plane_axes"]

_ORTHONORMAL_TOLERANCE = 1e-9


def _vector3(key: str, value: Any) -> np.ndarray:
    arr = np.asarray(value, dtype=float) if _numeric(value) else np.array([np.nan])
    if arr.shape != (3,) or not np.all(np.isfinite(arr)):
        raise ConfigError(key, value, "must be three finite numbers")
    return arr


def _numeric(value: Any) -> bool:
    try:
        np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        return False
    return True


def _positive(key: str, value: float) -> None:
    if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
        raise ConfigError(key, value, "must be finite and > 0")


def _non_negative(key: str, value: float) -> None:
    if not (isinstance(value, (int, float)) and math.isfinite(value) and value >= 0):
        raise ConfigError(key, value, "must be finite and >= 0")


def plane_axes(normal: Any, axis_u: Any = None) -> tuple[tuple[float, float, float],
                                                            tuple[float, float, float]]:
    """In-plane unit vectors (u, v) with u × v = n̂ for a plane of normal ``normal``.

    ``axis_u`` (perpendicular to the normal) fixes u; by default u is world x projected on the
    plane (world z where the normal is along x).  The normal (0, −1, 0) gives u = x, v = z: the
    shipped arm's x–z plane, oriented as :class:`CircleTask`'s defaults.

    Raises:
        ConfigError: The normal is zero or not finite, or ``axis_u`` is not a unit vector
            perpendicular to it.
    """
    n = _vector3("task.normal", normal)
    length = float(np.linalg.norm(n))
    if length < 1e-12:
        raise ConfigError("task.normal", normal, "must not be the zero vector")
    n = n / length
    if axis_u is None:
        hint = np.array([1.0, 0.0, 0.0]) if abs(n[0]) < 0.9 else np.array([0.0, 0.0, 1.0])
        u = hint - (hint @ n) * n
        u /= np.linalg.norm(u)
    else:
        u = _vector3("task.axis_u", axis_u)
        if abs(np.linalg.norm(u) - 1) > _ORTHONORMAL_TOLERANCE or abs(u @ n) > 1e-9:
            raise ConfigError("task.axis_u", axis_u, f"must be a unit vector perpendicular to "
                              f"task.normal {np.round(n, 6).tolist()}")
    v = np.cross(n, u)
    return (tuple(float(x) for x in u), tuple(float(x) for x in v))  # type: ignore[return-value]


def _check_axes(axis_u: Any, axis_v: Any) -> None:
    u = _vector3("task.axis_u", axis_u)
    v = _vector3("task.axis_v", axis_v)
    if abs(np.linalg.norm(u) - 1) > _ORTHONORMAL_TOLERANCE or \
            abs(np.linalg.norm(v) - 1) > _ORTHONORMAL_TOLERANCE or \
            abs(u @ v) > _ORTHONORMAL_TOLERANCE:
        raise ConfigError("task.axis_u/axis_v", (axis_u, axis_v),
                          "the plane axes must be orthonormal unit vectors",
                          "Or give task.normal alone.")


class Task(abc.ABC):
    """The interface of a hand task: P_d(t) and its derivatives in the world frame.

    Subclasses are frozen dataclasses; ``t`` is a time [s] (float) or an array of shape (N,),
    and each method returns shape (3,) or (N, 3) accordingly.
    """

    kind: str
    """The task's ``[task] kind`` name."""

    @abc.abstractmethod
    def position(self, t: float | np.ndarray) -> np.ndarray:
        """P_d(t) in the world frame [m]."""

    @abc.abstractmethod
    def velocity(self, t: float | np.ndarray) -> np.ndarray:
        """Ṗ_d(t) [m/s]."""

    @abc.abstractmethod
    def acceleration(self, t: float | np.ndarray) -> np.ndarray:
        """P̈_d(t) [m/s²]."""

    @property
    @abc.abstractmethod
    def plane(self) -> np.ndarray:
        """Rows u and v of the task's plane (orthonormal, world frame), shape (2, 3)."""

    @property
    @abc.abstractmethod
    def origin(self) -> np.ndarray:
        """A point of the task's plane (its centre) [m], shape (3,)."""

    @property
    @abc.abstractmethod
    def cycle(self) -> float:
        """Duration of one repetition of the motion [s] (the whole path for a sampled one)."""

    @property
    def repeats(self) -> bool:
        """Whether the motion repeats with its :attr:`cycle` from t = 0 on: P_d(t + cycle) =
        P_d(t) for every t ≥ 0 (so a reference is the same one cycle later).  False unless a
        task says so."""
        return False

    @property
    def normal(self) -> np.ndarray:
        """Unit normal u × v of the task's plane, shape (3,)."""
        u, v = self.plane
        return np.cross(u, v)

    @property
    def planar(self) -> bool:
        """Whether every point of the task lies in :attr:`plane` through :attr:`origin`."""
        return True

    def breakpoints(self, start: float, stop: float) -> np.ndarray:
        """Times in [start, stop] [s] where the jerk of P_d jumps (P_d is C² but not C³
        there); the IK puts knots on both sides of each.  None for smooth tasks."""
        return np.empty(0)

    def samples(self, count: int = 400) -> np.ndarray:
        """``count`` points of one cycle, shape (count, 3) [m] (for views and checks)."""
        return self.position(np.linspace(0.0, self.cycle, count))


class _PlanarCurve(Task):
    """A closed curve in the plane (u, v), traced at a constant rate ω = ±2π/T.

    A mixin, not a dataclass: the subclasses declare these fields.
    """

    if TYPE_CHECKING:
        center: tuple[float, float, float]
        axis_u: tuple[float, float, float]
        axis_v: tuple[float, float, float]
        period: float
        counter_clockwise: bool
        start_angle: float

    def _frame(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        return (np.asarray(self.center, dtype=float), np.asarray(self.axis_u, dtype=float),
                np.asarray(self.axis_v, dtype=float))

    def _angle(self, t: float | np.ndarray) -> tuple[np.ndarray, float]:
        omega = (1.0 if self.counter_clockwise else -1.0) * 2.0 * math.pi / self.period
        return self.start_angle + omega * np.asarray(t, dtype=float), omega

    @property
    def plane(self) -> np.ndarray:
        _, u, v = self._frame()
        return np.array([u, v])

    @property
    def origin(self) -> np.ndarray:
        return self._frame()[0]

    @property
    def cycle(self) -> float:
        return float(self.period)

    @property
    def repeats(self) -> bool:
        return True
