"""The ``path`` task: a sampled hand path (a CSV file or arrays of t, x, y, z) through a cubic
spline that starts and ends at rest (:class:`SampledPathTask`, :func:`read_path_csv`).
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

from sulpes.errors import ConfigError
from sulpes.tasks.base import Task, _numeric

__all__ = ["SampledPathTask", "read_path_csv"]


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
