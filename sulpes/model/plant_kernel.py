"""The plant's compiled core: the work array, the RK4 stage around the ABA, the end stops.

SPEC eqs. (1)–(3), the arithmetic that :class:`sulpes.model.plant.SeaPlant`, the simulation loop
(:mod:`sulpes.sim.loop_advance`) and the compiled runs (:mod:`sulpes.sim.runner`) share::

    (1)  M(θ_l) θ̈_l + C(θ_l, θ̇_l) θ̇_l + G(θ_l) = τ_s + τ_p (+ τ_ext)
    (2)  J_m θ̈_m + B_m θ̇_m + τ_s = τ_m ,   |τ_m| ≤ torque limit (saturated)
    (3)  τ_s = K_s (θ_m − θ_l) + B_s (θ̇_m − θ̇_l)

:func:`rk4_stage` is the bookkeeping of one RK4 stage on the work array of
:func:`plant_work` (one column per joint, rows :data:`X_QL` … :data:`C_STOP_B`); the link
acceleration of each stage comes from outside (``pin.aba`` or the compiled ABA of
:mod:`sulpes.model.dynamics`).  :func:`spring_torque` is eq. (3), once, for the stage, the plant's
sensors and the loop's log.  Everything here is also importable from :mod:`sulpes.model.plant`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from sulpes.errors import ConfigError
from sulpes.jit import njit
from sulpes.model.patient import patient_law
from sulpes.model.robot import Robot
from sulpes.model.sea import END_STOP_DAMPING, END_STOP_STIFFNESS

__all__ = [
    "C_BM", "C_BP", "C_BS", "C_JM", "C_KP", "C_KS", "C_LIMIT", "C_STOP_B", "C_STOP_HIGH",
    "C_STOP_K", "C_STOP_LOW", "END_STOP_DAMPING", "END_STOP_STIFFNESS", "K_ROW", "PATIENT_ROWS",
    "TAU_LINK", "TAU_M", "WORK_ROWS", "XS_ROW", "X_QL", "X_QM", "X_VL", "X_VM",
    "STAGE", "EndStops", "PlantState", "end_stop_torque", "plant_work", "rk4_stage",
    "spring_torque", "spring_torques",
]


# Rows of the plant's work array (one column per joint; R runs of an n-joint arm are R·n columns).
(X_QL, X_VL, X_QM, X_VM) = range(4)
"""The true state θ_l, θ̇_l, θ_m, θ̇_m."""

K_ROW = 4
"""RK4's k_1 … k_4, four rows each, from row 4."""

XS_ROW = 20
"""The stage state (θ_l, θ̇_l, θ_m, θ̇_m at which the next ``pin.aba`` is evaluated), rows 20–23."""

TAU_LINK, TAU_M, C_KS, C_BS, C_BM, C_JM, C_LIMIT, C_KP, C_BP = range(24, 33)
"""The stage's link torque τ_s + τ_p (+ τ_ext), the applied τ_m, then the constants K_s, B_s,
B_m, J_m, torque limit, and the patient's K_p, B_p."""

C_STOP_LOW, C_STOP_HIGH, C_STOP_K, C_STOP_B = range(33, 37)
"""The mechanical end stops: the lower and upper end of the range [rad], the stops' stiffness
K_e [N·m/rad] and damping B_e [N·m·s/rad] (:class:`EndStops`)."""

WORK_ROWS = 37

PATIENT_ROWS = 5
"""Rows of the patient grid ``pat``, each on the half-step grid: θ_d, θ̇_d, τ_tremor, k_p, θ̈_d."""

STAGE = tuple(np.int64(s) for s in range(5))
"""The stage numbers 0 … 4 of :func:`rk4_stage` as numpy integers, for compiled callers.

numba compiles a function called from compiled code once per *literal* argument value: called
as ``rk4_stage(4, ...)``, ``rk4_stage(0, ...)`` … it compiled six copies of the stage (about
three seconds each on a first run).  ``STAGE[s]`` is typed ``int64``, so every compiled caller
shares one (LLVM still sees the constant where it inlines the stage)."""


@njit
def spring_torque(stiffness, damping, theta_m, theta_l, dtheta_m, dtheta_l):  # type: ignore[no-untyped-def]
    """Eq. (3): τ_s = K_s (θ_m − θ_l) + B_s (θ̇_m − θ̇_l) [N·m].

    Compiled, on numbers: :func:`rk4_stage` calls it per joint at every RK4 stage.  On whole
    arrays call :func:`spring_torques`."""
    return stiffness * (theta_m - theta_l) + damping * (dtheta_m - dtheta_l)


_SPRING_TORQUE = getattr(spring_torque, "py_func", spring_torque)


def spring_torques(stiffness: Any, damping: Any, theta_m: Any, theta_l: Any, dtheta_m: Any,
                   dtheta_l: Any) -> np.ndarray:
    """Eq. (3) on whole arrays (shapes broadcast as numpy's) [N·m]: the plant's sensors, the
    loop's log.  The arithmetic of :func:`spring_torque` itself, run by numpy (the same
    numbers), so that a run does not compile an array copy of it (a second or so on a first
    run, for whole-array arithmetic that numpy does as fast)."""
    return np.asarray(_SPRING_TORQUE(stiffness, damping, theta_m, theta_l, dtheta_m, dtheta_l),
                      dtype=float)


@njit
def end_stop_torque(q, v, low, high, k, b):  # type: ignore[no-untyped-def]
    """The torque of a mechanical end stop on a link at angle ``q`` [rad], speed ``v``
    [rad/s] [N·m]: a one-sided spring–damper beyond ``low`` or ``high``.

    Beyond ``high`` by ``e`` it is ``−max(k·e + b·v, 0)``, beyond ``low`` its mirror image: the
    stop pushes the link back and damps it, but never pulls it in (a buffer the link leaves
    freely).  Inside the range it is exactly zero.
    """
    if q > high:
        f = k * (q - high) + b * v
        return -f if f > 0.0 else 0.0
    if q < low:
        f = k * (low - q) - b * v
        return f if f > 0.0 else 0.0
    return 0.0


@njit(counted=False)
def rk4_stage(s, h, w, accel, pat, j):  # type: ignore[no-untyped-def]
    """The bookkeeping of one RK4 stage of SPEC eqs. (1)–(3), around Pinocchio's ABA.

    ``s`` = 0 prepares stage 1 at the state; ``s`` = 1–3 stores the link acceleration
    ``accel`` of stage ``s`` (from ``pin.aba`` at the stage state) and prepares stage ``s``+1;
    ``s`` = 4 stores the last acceleration and advances the state by ``h`` [s].  Preparing a
    stage writes its state (rows 20–23), its link torque τ_s + τ_p (row 24, the patient (5) at
    half-step ``j`` of ``pat``, plus the end stops' :func:`end_stop_torque` where a link is
    beyond its range) and the rest of its derivative (motor side, eq. 2).
    ``pat`` has shape (5, half steps, c); column ``col`` of ``w`` reads column ``col % c``
    (``j`` is not read when ``s`` = 4).  Compiled callers pass ``s`` as :data:`STAGE` ``[s]``.
    """
    m = w.shape[1]
    c = pat.shape[2]
    if s > 0:
        for col in range(m):
            w[K_ROW + 4 * (s - 1) + 1, col] = accel[col]
    if s == 4:
        sixth = h / 6.0
        for r in range(4):
            for col in range(m):
                w[r, col] += sixth * (w[K_ROW + r, col] + 2.0 * w[K_ROW + 4 + r, col]
                                      + 2.0 * w[K_ROW + 8 + r, col] + w[K_ROW + 12 + r, col])
        return
    coef = 0.0 if s == 0 else (0.5 if s < 3 else 1.0)
    for col in range(m):
        for r in range(4):
            w[XS_ROW + r, col] = w[r, col] + (coef * h * w[K_ROW + 4 * (s - 1) + r, col]
                                              if s > 0 else 0.0)
        ql, vl = w[XS_ROW, col], w[XS_ROW + 1, col]
        qm, vm = w[XS_ROW + 2, col], w[XS_ROW + 3, col]
        tau_s = spring_torque(w[C_KS, col], w[C_BS, col], qm, ql, vm, vl)
        pc = col % c
        w[TAU_LINK, col] = tau_s + patient_law(pat[3, j, pc], w[C_KP, col], w[C_BP, col],
                                               pat[0, j, pc], pat[1, j, pc], ql, vl,
                                               pat[2, j, pc])
        if ql < w[C_STOP_LOW, col] or ql > w[C_STOP_HIGH, col]:  # inside the range: nothing
            w[TAU_LINK, col] += end_stop_torque(ql, vl, w[C_STOP_LOW, col],
                                                w[C_STOP_HIGH, col], w[C_STOP_K, col],
                                                w[C_STOP_B, col])
        k = K_ROW + 4 * s
        w[k, col] = vl
        w[k + 2, col] = vm
        w[k + 3, col] = (w[TAU_M, col] - w[C_BM, col] * vm - tau_s) / w[C_JM, col]


@dataclass(frozen=True)
class EndStops:
    """The arm's mechanical end stops: at each end of a joint's range a stiff, damped buffer
    (:func:`end_stop_torque`), per joint, shape (n,).

    The plant knows them; a controller does not.  A continuous joint (infinite range) has none.
    """

    lower: np.ndarray
    """Where the lower stop begins [rad] (the range's lower end)."""
    upper: np.ndarray
    """Where the upper stop begins [rad]."""
    stiffness: np.ndarray
    """K_e [N·m/rad], > 0."""
    damping: np.ndarray
    """B_e [N·m·s/rad], ≥ 0."""

    def __post_init__(self) -> None:
        for key in ("stiffness", "damping"):
            value = np.asarray(getattr(self, key), dtype=float)
            if value.shape != np.shape(self.lower) or not np.all(np.isfinite(value)) \
                    or np.any(value < 0) or (key == "stiffness" and np.any(value <= 0)):
                raise ConfigError(f"end_stop_{key}", value.tolist(),
                                  "must be finite, one per joint, and "
                                  + ("> 0" if key == "stiffness" else ">= 0"))
        if np.any(np.isnan(self.lower)) or np.any(np.isnan(self.upper)) \
                or np.any(np.asarray(self.lower) >= np.asarray(self.upper)):
            raise ConfigError("end_stop_lower", np.asarray(self.lower).tolist(),
                              "must be below end_stop_upper, one per joint")

    @classmethod
    def for_robot(cls, robot: Robot) -> EndStops:
        """The stops at the robot's range of motion (URDF or sidecar limits), with each
        drive's ``end_stop_stiffness`` and ``end_stop_damping`` where the sidecar gives them,
        else :data:`END_STOP_STIFFNESS` and :data:`END_STOP_DAMPING`."""
        k = [float(getattr(d, "end_stop_stiffness", END_STOP_STIFFNESS)) for d in robot.drives]
        b = [float(getattr(d, "end_stop_damping", END_STOP_DAMPING)) for d in robot.drives]
        return cls(np.asarray(robot.position_lower, dtype=float),
                   np.asarray(robot.position_upper, dtype=float), np.array(k), np.array(b))

    def compliance(self, torque: np.ndarray | float) -> np.ndarray:
        """How far a static ``torque`` [N·m] presses each stop in [rad]: torque / K_e."""
        return np.abs(np.asarray(torque, dtype=float)) / self.stiffness


@dataclass(frozen=True)
class PlantState:
    """The true state of the SEA arm; each array shape (n,)."""

    theta_link: np.ndarray
    """θ_l [rad]."""
    dtheta_link: np.ndarray
    """θ̇_l [rad/s]."""
    theta_motor: np.ndarray
    """θ_m, joint side [rad]."""
    dtheta_motor: np.ndarray
    """θ̇_m [rad/s]."""

    def as_vector(self) -> np.ndarray:
        """[θ_l, θ̇_l, θ_m, θ̇_m], shape (4n,)."""
        return np.concatenate([self.theta_link, self.dtheta_link, self.theta_motor,
                               self.dtheta_motor])

    @classmethod
    def from_vector(cls, x: np.ndarray) -> PlantState:
        """Inverse of :meth:`as_vector`."""
        q_l, v_l, q_m, v_m = np.split(np.asarray(x, dtype=float).copy(), 4)
        return cls(q_l, v_l, q_m, v_m)


def plant_work(robot: Robot, state: PlantState, runs: int = 1,
               patient_stiffness: np.ndarray | None = None,
               patient_damping: np.ndarray | None = None,
               end_stops: EndStops | None = None) -> np.ndarray:
    """The work array of :func:`rk4_stage` for ``runs`` copies of ``robot`` starting at
    ``state`` (columns run-major: run r, joint j is column r·n + j); ``end_stops`` default
    :meth:`EndStops.for_robot`."""
    n = robot.nq
    stops = end_stops if end_stops is not None else EndStops.for_robot(robot)
    w = np.zeros((WORK_ROWS, runs * n))
    w[0:4] = np.tile(state.as_vector().reshape(4, n), runs)
    zeros = np.zeros(n)
    for row, values in ((C_KS, robot.spring_stiffness), (C_BS, robot.spring_damping),
                        (C_BM, robot.motor_damping), (C_JM, robot.motor_inertia),
                        (C_LIMIT, robot.torque_limit),
                        (C_KP, zeros if patient_stiffness is None else patient_stiffness),
                        (C_BP, zeros if patient_damping is None else patient_damping),
                        (C_STOP_LOW, stops.lower), (C_STOP_HIGH, stops.upper),
                        (C_STOP_K, stops.stiffness), (C_STOP_B, stops.damping)):
        w[row] = np.tile(np.asarray(values, dtype=float), runs)
    return w
