"""The hand's task P_d(t): the :class:`Task` interface and its kinds.

Every task gives the desired position of the task point (the robot's end-effector frame) in the
world frame, and its first two time derivatives, vectorised over time::

    task.position(t)      P_d(t)  [m]      shape (3,) for a scalar t, (N, 3) for t of shape (N,)
    task.velocity(t)      Ṗ_d(t)  [m/s]
    task.acceleration(t)  P̈_d(t)  [m/s²]

The kinds (``kind`` is the ``[task] kind`` key of a run config):

* ``circle`` (:class:`CircleTask`): SPEC §2's circle, in any plane (centre, normal, radius).
* ``figure_eight`` (:class:`FigureEightTask`): a lemniscate of Gerono in any plane.
* ``reach`` (:class:`ReachTask`): minimum-jerk point-to-point reaching, out and back, with dwell
  times at both ends (the classic rehabilitation exercise).
* ``path`` (:class:`SampledPathTask`): a sampled hand path (a CSV file or arrays of t, x, y, z),
  resampled by a cubic spline through every sample that starts and ends at rest (zero
  velocity and acceleration), so P_d is C² everywhere.

Each task also names a plane (``plane``: rows u, v; ``normal`` = u × v; ``origin``, a point of
it): the plane the task lies in when it is planar, else the plane that best fits it.  Metrics
and plots project on it, the viewer looks at it, and a planar arm's task must lie in the arm's
plane of motion (:mod:`sulpes.tasks.ik` checks this).

Tasks are frozen dataclasses of plain numbers, so ``dataclasses.asdict(task)`` is their
complete description (a CSV path task records the file, not its samples).
"""

from __future__ import annotations

import abc
import math
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, NamedTuple

import numpy as np

from sulpes.errors import ConfigError

__all__ = ["CircleTask", "FigureEightTask", "ReachTask", "SampledPathTask", "TASK_KINDS", "Task",
           "plane_axes", "read_path_csv"]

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


def read_path_csv(path: str | Path) -> tuple[np.ndarray, np.ndarray]:
    """Read a sampled hand path: rows ``t, x, y, z`` (s, then world-frame m).

    Blank lines and lines starting with ``#`` are skipped; the first other line may be the
    header ``t,x,y,z``.

    Returns:
        times (N,), points (N, 3).

    Raises:
        ConfigError: The file cannot be read, or a row is not four finite numbers (the message
            names the file and the line).
    """
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as err:
        raise ConfigError(f"{path}", str(path), f"cannot be read: {err.strerror}",
                          "Give task.csv relative to the run config.") from err
    rows: list[list[float]] = []
    header_seen = False
    for number, raw in enumerate(text.splitlines(), start=1):
        line = raw.strip()
        if not line or line.startswith("#"):
            continue
        cells = [c.strip() for c in line.split(",")]
        if not rows and not header_seen and [c.lower() for c in cells] == ["t", "x", "y", "z"]:
            header_seen = True
            continue
        if len(cells) != 4:
            raise ConfigError(f"{path}:{number}", line, "must have four columns t, x, y, z",
                              "Write one sample per line: time [s], x, y, z [m].")
        try:
            values = [float(c) for c in cells]
        except ValueError as err:
            raise ConfigError(f"{path}:{number}", line, "must be four numbers t, x, y, z "
                              "(an optional first line t,x,y,z is the header)") from err
        if not all(math.isfinite(v) for v in values):
            raise ConfigError(f"{path}:{number}", line, "must be finite (no NaN or inf)")
        rows.append(values)
    if len(rows) < 2:
        raise ConfigError(f"{path}", len(rows), "a path needs at least two samples")
    data = np.array(rows)
    return data[:, 0], data[:, 1:]


def _rest_spline(t: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The cubic spline through (t, y) that starts and ends at rest: y' = y'' = 0 at both ends.

    Two free knots (halfway into the first and the last interval, a third of the way for two
    samples) give the two extra conditions; their values are y_end + h² M/6, which keeps the
    system tridiagonal in the second derivatives M.

    Returns:
        knots (K,), values (K, 3), second derivatives M (K, 3), with K = N + 2.
    """
    n = len(t)
    first = t[0] + (t[1] - t[0]) * (0.5 if n > 2 else 1 / 3)
    last = t[-1] - (t[-1] - t[-2]) * (0.5 if n > 2 else 1 / 3)
    knots = np.concatenate([[t[0], first], t[1:-1], [last, t[-1]]])
    c = np.concatenate([y[:1], y[:1], y[1:-1], y[-1:], y[-1:]])  # values: c + d·M
    d = np.zeros(len(knots))
    d[1] = (first - t[0]) ** 2 / 6
    d[-2] = (t[-1] - last) ** 2 / 6
    h = np.diff(knots)
    size = len(knots)
    lower, diag, upper = np.zeros(size), np.ones(size), np.zeros(size)
    rhs = np.zeros((size, y.shape[1]))  # rows 0 and K−1: M = 0 (no acceleration at the ends)
    k = np.arange(1, size - 1)
    hl, hr = h[k - 1], h[k]
    lower[k] = hl - 6 * d[k - 1] / hl
    diag[k] = 2 * (hl + hr) + 6 * d[k] * (1 / hr + 1 / hl)
    upper[k] = hr - 6 * d[k + 1] / hr
    rhs[k] = 6 * ((c[k + 1] - c[k]) / hr[:, None] - (c[k] - c[k - 1]) / hl[:, None])
    # Thomas algorithm (diagonally dominant rows).
    cp = np.zeros(size)
    dp = np.zeros_like(rhs)
    cp[0], dp[0] = upper[0] / diag[0], rhs[0] / diag[0]
    for i in range(1, size):
        denominator = diag[i] - lower[i] * cp[i - 1]
        cp[i] = upper[i] / denominator
        dp[i] = (rhs[i] - lower[i] * dp[i - 1]) / denominator
    m = np.zeros_like(rhs)
    m[-1] = dp[-1]
    for i in range(size - 2, -1, -1):
        m[i] = dp[i] - cp[i] * m[i + 1]
    return knots, c + d[:, None] * m, m


class _Spline(NamedTuple):
    t: np.ndarray
    """Sample times (N,) [s]."""
    p: np.ndarray
    """Samples (N, 3) [m]."""
    knots: np.ndarray
    """Spline knots (N + 2,) [s]."""
    values: np.ndarray
    """Values at the knots (N + 2, 3) [m]."""
    m: np.ndarray
    """Second derivatives at the knots (N + 2, 3) [m/s²]."""


@dataclass(frozen=True)
class SampledPathTask(Task):
    """A sampled hand path, resampled smoothly: a cubic spline through the samples.

    The spline passes through every sample, is C² (continuous acceleration), and has zero
    velocity and acceleration at the first and last sample (:func:`_rest_spline`); before the
    first sample time the hand rests at the first point, after the last at the last point, so
    P_d is C² for all t.  Give either ``csv`` (a file of rows
    ``t, x, y, z``, see :func:`read_path_csv`) or ``times`` and ``points``.
    """

    times: tuple[float, ...] = ()
    """Sample times [s], strictly increasing (empty when ``csv`` is given)."""
    points: tuple[tuple[float, float, float], ...] = ()
    """Sample points in the world frame [m], one (x, y, z) per time."""
    csv: str = ""
    """A CSV file of the samples (absolute, or relative to the working folder)."""
    kind: str = field(default="path", init=False)

    def __post_init__(self) -> None:
        if self.csv and (self.times or self.points):
            raise ConfigError("task.csv", self.csv, "give either csv or times and points")
        if self.csv:
            t, p = read_path_csv(self.csv)
        elif not self.times and not self.points:
            raise ConfigError("task", "path", "a sampled path needs samples",
                              "Give task.csv, or task.times and task.points.")
        else:
            t = np.asarray(self.times, dtype=float) if _numeric(self.times) else np.array([np.nan])
            p = np.asarray(self.points, dtype=float) if _numeric(self.points) else np.array([])
            if t.ndim != 1 or not np.all(np.isfinite(t)):
                raise ConfigError("task.times", self.times, "must be a list of finite times [s]")
            if p.shape != (len(t), 3) or not np.all(np.isfinite(p)):
                raise ConfigError("task.points", self.points, f"must be {len(t)} points "
                                  "[x, y, z] of finite numbers, one per time")
            if len(t) < 2:
                raise ConfigError("task.times", self.times, "a path needs at least two samples")
        where = f"{self.csv}" if self.csv else "task.times"
        steps = np.diff(t)
        if np.any(steps <= 0):
            k = int(np.argmax(steps <= 0)) + 1
            raise ConfigError(where, float(t[k]), f"sample times must increase strictly "
                              f"(sample {k + 1} at {t[k]:g} s follows {t[k - 1]:g} s)")
        knots, values, second = _rest_spline(t, p)
        # Not fields: asdict(task) is the description (a CSV path, or the samples), not these.
        object.__setattr__(self, "_fit", _Spline(t, p, knots, values, second))
        self._warn_if_not_at_rest(where)

    def _warn_if_not_at_rest(self, where: str) -> None:
        """Warn when the samples start or end moving: the spline then stops the hand within
        half a sample interval, with an acceleration far above the path's own."""
        if len(self._s.t) < 4:
            return
        peak = np.linalg.norm(self._s.m, axis=1)
        inner = float(peak[3:-3].max()) if len(peak) > 6 else float(peak[2:-2].max())
        for end, index, span in (("start", 1, self._s.t[1] - self._s.t[0]),
                                 ("end", -2, self._s.t[-1] - self._s.t[-2])):
            if peak[index] > 3 * inner + 1e-9:
                warnings.warn(
                    f"{where}: the sampled path does not {end} at rest; the spline brings the "
                    f"hand to rest within {span / 2:.3g} s, with an acceleration of "
                    f"{peak[index]:.3g} m/s² ({peak[index] / max(inner, 1e-12):.0f}× the "
                    "path's own). Record it from rest to rest, or add samples that slow it "
                    "down.", UserWarning, stacklevel=4)

    @property
    def _s(self) -> _Spline:
        spline: _Spline = self.__dict__["_fit"]
        return spline

    @classmethod
    def from_arrays(cls, times: Any, points: Any) -> SampledPathTask:
        """A path from arrays: times (N,) [s], points (N, 3) [m]."""
        return cls(times=tuple(float(x) for x in np.asarray(times, dtype=float)),
                   points=tuple(tuple(float(x) for x in row)  # type: ignore[misc]
                                for row in np.asarray(points, dtype=float)))

    @property
    def sample_times(self) -> np.ndarray:
        """The samples' times [s], shape (N,)."""
        return self._s.t

    @property
    def sample_points(self) -> np.ndarray:
        """The samples [m], shape (N, 3)."""
        return self._s.p

    def _spline(self, t: float | np.ndarray, order: int) -> np.ndarray:
        knots, y, m = self._s.knots, self._s.values, self._s.m
        t = np.asarray(t, dtype=float)
        scalar = t.ndim == 0
        tt = np.atleast_1d(t)
        inside = (tt >= knots[0]) & (tt <= knots[-1])
        clipped = np.clip(tt, knots[0], knots[-1])
        i = np.clip(np.searchsorted(knots, clipped, side="right") - 1, 0, len(knots) - 2)
        h = (knots[i + 1] - knots[i])[:, None]
        a = (knots[i + 1] - clipped)[:, None]
        b = (clipped - knots[i])[:, None]
        m0, m1, y0, y1 = m[i], m[i + 1], y[i], y[i + 1]
        c0, c1 = y0 / h - m0 * h / 6, y1 / h - m1 * h / 6
        if order == 0:
            out = m0 * a**3 / (6 * h) + m1 * b**3 / (6 * h) + c0 * a + c1 * b
        elif order == 1:
            out = -m0 * a**2 / (2 * h) + m1 * b**2 / (2 * h) - c0 + c1
            out = np.where(inside[:, None], out, 0.0)
        else:
            out = m0 * a / h + m1 * b / h
            out = np.where(inside[:, None], out, 0.0)
        return out[0] if scalar else out

    def breakpoints(self, start: float, stop: float) -> np.ndarray:
        """The spline's knots (the sample times, and one free knot near each end)."""
        return self._s.knots[(self._s.knots >= start) & (self._s.knots <= stop)]

    def position(self, t: float | np.ndarray) -> np.ndarray:
        return self._spline(t, 0)

    def velocity(self, t: float | np.ndarray) -> np.ndarray:
        return self._spline(t, 1)

    def acceleration(self, t: float | np.ndarray) -> np.ndarray:
        return self._spline(t, 2)

    def _principal(self) -> tuple[np.ndarray, np.ndarray, float]:
        points = self.position(np.linspace(self.sample_times[0], self.sample_times[-1],
                                           max(4 * len(self.sample_times), 200)))
        centre = points.mean(axis=0)
        vt = np.linalg.svd(points - centre, full_matrices=False)[2]  # (3, 3): N >= 200
        axes = vt.copy()
        for k in range(3):  # deterministic signs: largest component positive
            if axes[k][np.argmax(np.abs(axes[k]))] < 0:
                axes[k] = -axes[k]
        spread = float(np.max(np.abs((points - centre) @ axes[2])))
        return centre, axes, spread

    @property
    def plane(self) -> np.ndarray:
        """The best-fit plane of the path (its two principal directions)."""
        _, axes, _ = self._principal()
        return axes[:2]

    @property
    def origin(self) -> np.ndarray:
        return self._principal()[0]

    @property
    def planar(self) -> bool:
        return self._principal()[2] < 1e-9

    @property
    def cycle(self) -> float:
        return float(self.sample_times[-1])


TASK_KINDS: dict[str, type[Task]] = {
    "circle": CircleTask,
    "figure_eight": FigureEightTask,
    "reach": ReachTask,
    "path": SampledPathTask,
}
"""The ``[task] kind`` names and their classes."""
