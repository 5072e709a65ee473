"""An acting patient in the loop, and read from a run config (docs/patients.md).

:class:`PatientStage` holds the true state of a :class:`~sulpes.model.patient_acting.PatientModel`
and adds its torque at every RK4 stage through the loop's link-torque channel;
:func:`patient_stage` builds one for a run (θ_d, τ_need (:func:`intended_torque`) and the
ability on RK4's half-step grid, :func:`half_grid`).  :func:`patient_model_from_table` reads the
acting laws of a ``[patient]`` table.  Controllers never see any of it.  Everything here is also
importable from :mod:`sulpes.model.patient`.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import Any

import numpy as np

from sulpes.errors import ConfigError
from sulpes.model.patient_acting import (
    Fatigue,
    PatientModel,
    Slacking,
    Spasticity,
    Voluntary,
    patient_stage_kernel,
)
from sulpes.model.patient_paper import (
    ConstantActivity,
    Patient,
    PiecewiseLinearActivity,
    case2_activity,
)

__all__ = ["PATIENT_LAW_KEYS", "PatientStage", "half_grid", "half_grid_times", "intended_torque",
           "patient_model_from_table", "patient_stage", "schedule_on"]


def intended_torque(robot: Any, theta: np.ndarray, dtheta: np.ndarray,
                    ddtheta: np.ndarray) -> np.ndarray:
    """τ_need = M(θ)θ̈ + C(θ, θ̇)θ̇ + G(θ) along a path, shape (N, n) [N·m]: the torque the
    patient's intended motion needs (the robot's model, Pinocchio's RNEA)."""
    import pinocchio as pin  # the patient is on the plant's side of the boundary

    model = robot.model
    data = model.createData()
    rnea = pin.rnea
    out = np.empty(np.shape(theta))
    for k in range(len(theta)):
        out[k] = rnea(model, data, theta[k], dtheta[k], ddtheta[k])
    return out


class PatientStage:
    """An acting patient in the loop: holds the true patient state (effort, the three muscle
    compartments, the reflex) and adds its torque at every RK4 stage through the loop's
    link-torque channel (``simulate(..., faults=stage)``; no fault is scheduled and no
    measurement or command is changed).  The paper's (5) stays in the plant.

    The intended path comes on the plant's half-step grid (:func:`patient_stage` builds it);
    subclasses may override :meth:`intent` (the patient following a trainer's cue)."""

    faults: tuple[Any, ...] = ()

    def __init__(self, model: PatientModel, plant_dt: float, *, theta: np.ndarray,
                 need: np.ndarray, ability: np.ndarray, record_every: int = 10) -> None:
        if not model.acts:
            raise ConfigError("patient", model.name, "only an acting patient needs a stage")
        self.model = model
        self.n = model.base.n
        self.dt = plant_dt
        self._theta = np.ascontiguousarray(theta, dtype=float)
        self._need = np.ascontiguousarray(need, dtype=float)
        self._ability = np.ascontiguousarray(ability, dtype=float)
        if self._theta.shape != self._need.shape or self._theta.shape[1] != self.n or \
                self._ability.shape != (len(self._theta),):
            raise ConfigError("patient_stage", self._theta.shape,
                              "theta and need need shape (N, n), ability (N,)")
        self._p, self._s0 = model.stage_tables()
        self._record_every = max(int(record_every), 1)
        self._record_calls = 4 * self._record_every
        self._half_rate = 2.0 / plant_dt
        self._last = len(self._theta) - 1
        self.reset()

    def reset(self) -> None:
        """Back to the start of the session (the true state's initial values)."""
        self._s = self._s0.copy()
        self._out = np.zeros(self.n)
        self._calls = 0
        self._rows: list[np.ndarray] = []
        self._times: list[float] = []

    # the loop's hooks (the same as a FaultInjector's, none of them changes anything)
    def corrupt(self, m: Any) -> Any:
        return m

    def controller_runs(self, t: float) -> bool:
        return True

    def actuate(self, t: float, torque: np.ndarray) -> np.ndarray:
        return torque

    @property
    def has_link_torque(self) -> bool:
        return True

    def index(self, t: float) -> int:
        """The half-step grid index of time ``t``."""
        k = int(t * self._half_rate + 0.5)
        return k if 0 <= k <= self._last else (0 if k < 0 else self._last)

    def intent(self, t: float, k: int) -> tuple[np.ndarray, np.ndarray]:
        """The intended θ_d and τ_need at time ``t`` (grid index ``k``)."""
        return self._theta[k], self._need[k]

    def extra(self, t: float, theta: np.ndarray, dtheta: np.ndarray) -> np.ndarray | None:
        """Torque added besides the acting laws (None: nothing)."""
        return None

    def link_torque(self, t: float, theta: np.ndarray, dtheta: np.ndarray) -> np.ndarray:
        """The acting patient's torque at one RK4 stage [N·m]; the loop calls it four times per
        plant step, the first at the step's start."""
        call = self._calls
        self._calls = call + 1
        start = call % 4 == 0
        k = self.index(t)
        theta_d, need = self.intent(t, k)
        out = self._out
        patient_stage_kernel(self._p, self._s, start, start and call > 0, self._ability[k],
                             theta_d, need, theta, dtheta, self.dt, out)
        more = self.extra(t, theta, dtheta)
        if more is not None:
            out = out + more
        if start and call % self._record_calls == 0:
            self._times.append(t)
            self._rows.append(np.concatenate([self._s[[0, 1, 2, 3, 8, 9]].ravel(), need, out,
                                              [self._ability[k]]]))
        return out

    def initial_torque(self, theta: np.ndarray, dtheta: np.ndarray) -> np.ndarray:
        """What the patient adds at t = 0 in the state ``theta``, ``dtheta`` [N·m] (the true
        state is not changed): for a start in which the springs carry only the rest
        (:func:`sulpes.model.plant.droop_equilibrium`, ``relief``)."""
        s = self._s0.copy()
        out = np.zeros(self.n)
        theta_d, need = self.intent(0.0, 0)
        patient_stage_kernel(self._p, s, False, False, self._ability[0], theta_d, need,
                             np.asarray(theta, float), np.asarray(dtheta, float), self.dt, out)
        return out

    @property
    def history(self) -> dict[str, np.ndarray]:
        """The patient's true state every ``record_every`` plant steps: ``t``, ``effort`` ε,
        ``active``/``fatigued``/``resting`` M_A, M_F, M_R, ``voluntary`` τ_v, ``spastic``
        τ_sp, ``need`` τ_need, ``torque`` (all the stage adds) [N·m] and ``ability`` a."""
        n = self.n
        rows = np.array(self._rows) if self._rows else np.zeros((0, 8 * n + 1))
        names = ("effort", "active", "fatigued", "resting", "voluntary", "spastic", "need",
                 "torque")
        out = {"t": np.array(self._times)}
        for r, name in enumerate(names):
            out[name] = rows[:, r * n:(r + 1) * n]
        out["ability"] = rows[:, 8 * n]
        return out


def schedule_on(schedule: Callable[[float], float], times: np.ndarray) -> np.ndarray:
    """``schedule`` (k_p(t) or a(t)) at every time of ``times``; the provided schedules are
    evaluated as whole arrays, any other callable point by point."""
    times = np.asarray(times, dtype=float)
    if isinstance(schedule, ConstantActivity):
        return np.full(times.shape, float(schedule.value))
    if isinstance(schedule, PiecewiseLinearActivity):
        return np.interp(times, schedule.times, schedule.values)
    return np.array([float(schedule(float(t))) for t in times])


def half_grid_times(count: int, plant_dt: float, t0: float = 0.0) -> np.ndarray:
    """The RK4 half-step grid of ``count`` plant samples, (2 count − 1,) [s]."""
    return t0 + 0.5 * plant_dt * np.arange(2 * count - 1)


def half_grid(values: np.ndarray, midpoints: np.ndarray) -> np.ndarray:
    """``values`` on the plant grid and ``midpoints`` between them, interleaved onto the
    half-step grid an RK4 stage samples (2N − 1 rows)."""
    grid = np.empty((2 * len(values) - 1, *values.shape[1:]))
    grid[0::2], grid[1::2] = values, midpoints
    return grid


def patient_stage(model: PatientModel, robot: Any, trajectory: Any, plant_dt: float, *,
                  need: np.ndarray | None = None, record_every: int = 10) -> PatientStage:
    """The :class:`PatientStage` of ``model`` for a run on ``trajectory`` (the plant grid):
    θ_d and τ_need on the half-step grid (τ_need at the midpoints is the mean of its
    neighbours, as the plant takes θ̈_d), the ability on the same grid.

    Args:
        model: The acting patient.
        robot: The plant's robot (its model gives τ_need).
        trajectory: The patient's intended path on the plant grid (a ``JointTrajectory``).
        plant_dt: The plant step h [s].
        need: τ_need on the plant grid, if already computed (:func:`intended_torque`).
        record_every: Keep the true state every this many plant steps.
    """
    if need is None:
        need = intended_torque(robot, trajectory.theta, trajectory.dtheta, trajectory.ddtheta)
    theta_mid, _ = trajectory.midpoints()
    theta = half_grid(trajectory.theta, theta_mid)
    need_half = half_grid(need, 0.5 * (need[1:] + need[:-1]))
    times = half_grid_times(len(trajectory), plant_dt, float(trajectory.t[0]))
    schedule = model.voluntary.ability if model.voluntary is not None else ConstantActivity(0.0)
    ability = schedule_on(schedule, times)
    if np.any(~np.isfinite(ability)) or np.any(ability < 0) or np.any(ability > 1):
        raise ConfigError("patient.voluntary.ability", [float(ability.min()),
                                                        float(ability.max())],
                          "the ability must lie in [0, 1]")
    return PatientStage(model, plant_dt, theta=theta, need=need_half, ability=ability,
                        record_every=record_every)


def _schedule_from(value: Any, key: str) -> Callable[[float], float]:
    if value == "case2":
        return case2_activity()
    if isinstance(value, Mapping):
        unknown = set(value) - {"times", "values"}
        if unknown:
            raise ConfigError(f"{key}.{sorted(unknown)[0]}", value[sorted(unknown)[0]],
                              "unknown key; a schedule has times and values")
        try:
            times = tuple(float(v) for v in np.atleast_1d(value.get("times", [])))
            values = tuple(float(v) for v in np.atleast_1d(value.get("values", [])))
        except (TypeError, ValueError) as err:
            raise ConfigError(key, value, "times and values must be numbers") from err
        try:
            return PiecewiseLinearActivity(times, values)
        except ConfigError as err:
            raise ConfigError(key, value, str(err)) from err
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ConfigError(key, value, "must be a number in [0, 1], \"case2\" or a table of "
                          "times and values")
    try:
        return ConstantActivity(float(value))
    except ConfigError as err:
        raise ConfigError(key, value, "must lie in [0, 1]") from err


_LAW_KEYS = {"voluntary": {"ability"},
             "slacking": {"time_constant", "full_effort_error", "initial_effort"},
             "fatigue": {"fatigue_rate", "recovery_rate", "develop_gain", "relax_gain", "mvc"},
             "spasticity": {"threshold", "gain", "catch_gain", "catch_time"}}

PATIENT_LAW_KEYS = tuple(_LAW_KEYS)
"""The keys of the ``[patient]`` table that :func:`patient_model_from_table` reads."""


def patient_model_from_table(table: Mapping[str, Any], base: Patient) -> PatientModel:
    """The acting laws of a ``[patient]`` table on top of ``base`` (the table's (5) part,
    parsed as before).  Each law is a sub-table (``[patient.voluntary]`` ``ability = 0.8``,
    ``[patient.slacking]``, ``[patient.fatigue]``, ``[patient.spasticity]``), or ``true`` for
    its defaults; other keys of ``table`` are ignored here.

    Raises:
        ConfigError: A key is unknown or a value is out of range; the key path is
            ``patient.<law>.<key>``.
    """
    laws: dict[str, Any] = {}
    classes = {"voluntary": Voluntary, "slacking": Slacking, "fatigue": Fatigue,
               "spasticity": Spasticity}
    for law, keys in _LAW_KEYS.items():
        if law not in table or table[law] is False:
            continue
        sub = table[law]
        if sub is True:
            sub = {}
        if not isinstance(sub, Mapping):
            raise ConfigError(f"patient.{law}", sub, "must be a table, true or false")
        for key in sub:
            if key not in keys:
                raise ConfigError(f"patient.{law}.{key}", sub[key],
                                  f"unknown key; {law} takes {', '.join(sorted(keys))}")
        values = dict(sub)
        if law == "voluntary" and "ability" in values:
            values["ability"] = _schedule_from(values["ability"], "patient.voluntary.ability")
        for key, value in list(values.items()):
            if isinstance(value, list):
                values[key] = tuple(value)
        try:
            laws[law] = classes[law](**values)
        except TypeError as err:
            raise ConfigError(f"patient.{law}", sub, f"has a value of the wrong type ({err})"
                              ) from err
    return PatientModel(base=base, **laws)
