"""The ``reach`` task: minimum-jerk point-to-point reaching, out and back, with dwell times at
both ends (:class:`ReachTask`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from sulpes.errors import ConfigError
from sulpes.tasks.base import Task, _non_negative, _positive, _vector3

__all__ = ["ReachTask"]


def _min_jerk(s: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The minimum-jerk profile σ(s) = 10s³ − 15s⁴ + 6s⁵ and its first two derivatives."""
    return (s**3 * (10 - 15 * s + 6 * s**2), 30 * s**2 * (1 - s) ** 2,
            60 * s * (1 - s) * (1 - 2 * s))


@dataclass(frozen=True)
class ReachTask(Task):
    """Minimum-jerk point-to-point reaching with dwell times (Flash & Hogan 1985)::

        P_d = A + (B − A) σ(τ),  σ(s) = 10s³ − 15s⁴ + 6s⁵,  s = (t − t_0) / T_m

    One cycle: rest at ``start`` for ``dwell_start``, reach to ``goal`` in ``move_time``, rest
    there for ``dwell_goal``, return in ``move_time``; the cycle repeats.  Velocity and
    acceleration are zero at both ends of each movement, so P_d is C² everywhere.
    """

    start: tuple[float, float, float] = (0.25, 0.0, -0.05)
    """A, world frame [m]."""
    goal: tuple[float, float, float] = (0.45, 0.0, 0.10)
    """B, world frame [m]."""
    move_time: float = 1.5
    """T_m, duration of each movement [s], > 0."""
    dwell_start: float = 0.5
    """Rest at ``start`` before each reach [s], >= 0."""
    dwell_goal: float = 0.5
    """Rest at ``goal`` before each return [s], >= 0."""
    kind: str = field(default="reach", init=False)

    def __post_init__(self) -> None:
        a = _vector3("task.start", self.start)
        b = _vector3("task.goal", self.goal)
        if np.linalg.norm(b - a) < 1e-6:
            raise ConfigError("task.goal", self.goal, "must differ from task.start")
        _positive("task.move_time", self.move_time)
        _non_negative("task.dwell_start", self.dwell_start)
        _non_negative("task.dwell_goal", self.dwell_goal)

    @property
    def cycle(self) -> float:
        return self.dwell_start + 2 * self.move_time + self.dwell_goal

    @property
    def repeats(self) -> bool:
        return True

    def _profile(self, t: float | np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """σ, dσ/dt, d²σ/dt² at times t (before t = 0 the hand rests at ``start``)."""
        t = np.asarray(t, dtype=float)
        tau = np.where(t > 0, np.mod(np.maximum(t, 0.0), self.cycle), 0.0)
        m = self.move_time
        out_start = self.dwell_start
        back_start = self.dwell_start + m + self.dwell_goal
        s_out = np.clip((tau - out_start) / m, 0.0, 1.0)
        s_back = np.clip((tau - back_start) / m, 0.0, 1.0)
        p_out, v_out, a_out = _min_jerk(s_out)
        p_back, v_back, a_back = _min_jerk(s_back)
        sigma = p_out - p_back
        return sigma, (v_out - v_back) / m, (a_out - a_back) / m**2

    def breakpoints(self, start: float, stop: float) -> np.ndarray:
        """Where each movement starts and ends."""
        c, m = self.cycle, self.move_time
        phases = np.array([self.dwell_start, self.dwell_start + m,
                           self.dwell_start + m + self.dwell_goal, c])
        first, last = math.floor(max(start, 0.0) / c), math.ceil(max(stop, 0.0) / c)
        times = (np.arange(first, last + 1)[:, None] * c + phases).ravel()
        return np.unique(times[(times >= start) & (times <= stop)])

    def _along(self, value: np.ndarray, offset: bool) -> np.ndarray:
        a = np.asarray(self.start, dtype=float)
        out = np.multiply.outer(value, np.asarray(self.goal, dtype=float) - a)
        return out + a if offset else out

    def position(self, t: float | np.ndarray) -> np.ndarray:
        return self._along(self._profile(t)[0], True)

    def velocity(self, t: float | np.ndarray) -> np.ndarray:
        return self._along(self._profile(t)[1], False)

    def acceleration(self, t: float | np.ndarray) -> np.ndarray:
        return self._along(self._profile(t)[2], False)

    @property
    def plane(self) -> np.ndarray:
        """u along the reach; v world z (else x) made perpendicular to it."""
        a, b = np.asarray(self.start, dtype=float), np.asarray(self.goal, dtype=float)
        u = (b - a) / np.linalg.norm(b - a)
        hint = np.array([0.0, 0.0, 1.0]) if abs(u[2]) < 0.9 else np.array([1.0, 0.0, 0.0])
        v = hint - (hint @ u) * u
        return np.array([u, v / np.linalg.norm(v)])

    @property
    def origin(self) -> np.ndarray:
        return 0.5 * (np.asarray(self.start, dtype=float) + np.asarray(self.goal, dtype=float))
