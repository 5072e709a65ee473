"""Gains for a robot other than the shipped arm, scaled from its model (dynamic similarity).

The paper's gains (SPEC §10) are tuned for the shipped 2-DOF arm.  A robot ten times lighter
cannot use them: the outer loop's per-step gain is about ``B_a·h/M_ii`` (SPEC §12), so the arm's
``B_a = 300`` on a joint with ``M_ii = 0.005 kg·m²`` diverges.  The rule keeps every loop's time
constants, joint by joint:

* the **joint-inertia ratio** ``r_i = M_ii(q₀) / M_kk^arm(q₀^arm)``, where ``q₀`` is the robot's
  start posture (the task's IK solution at t = 0), ``q₀^arm`` the arm's on the paper's case-1
  circle, and ``k = min(i, 1)``: the first actuated joint is compared with the arm's shoulder,
  every further joint with its elbow;
* **torque-like numbers** are the arm's times ``r_i``: the impedance ``K_a``, ``B_a``
  ([admittance]), the patient's stiffness and damping ([patient]), the PD gains ([pd]) and the
  SEA drive numbers ``J_m``, ``B_m``, ``K_s``, ``B_s`` and the torque limit
  (:func:`scaled_drives`, for writing a sidecar);
* the ULM input gain ``α`` keeps ``β = 1/(α J_m)`` the arm's: ``α_i = α^paper·J_m,k^arm / J_m,i``
  with the robot's own drive inertia ``J_m,i``;
* gains in 1/s (``c₁``, ``c₂``, ``r₁``, ``r₂``, ``k₁``, ``k₂``), learning rates, the funnel and the
  velocity lens (angles and speeds) are the paper's.

Per-joint defaults given for two joints (the funnel's final widths, the lens, the patient) are
extended to ``n`` joints by repeating the elbow's value (the second entry), as
``configs/sulpes_arm_3dof.toml`` does by hand.  Both rules touch only the keys a run config does
not give.  ``configs/double_pendulum.toml`` is this rule applied by hand.
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from sulpes.controllers import (
    AdmittanceParams,
    BlftcParams,
    FunnelParams,
    MotorPDParams,
    NnSmcParams,
    UppacParams,
)
from sulpes.controllers.layout import per_joint_keys
from sulpes.model.robot import Robot, SeaDrive, load_robot
from sulpes.studies.scenarios import Scenario, case1

__all__ = ["PER_JOINT_KEYS", "SCALED_KEYS", "ALPHA_KEYS", "GainScaling", "extend_per_joint",
           "is_shipped_arm", "joint_inertia_ratio", "scale_scenario", "scaled_drives",
           "start_posture"]

SCALED_KEYS = ("admittance.impedance_stiffness", "admittance.impedance_damping",
               "patient.stiffness", "patient.damping", "pd.stiffness", "pd.damping")
"""Torque-like gains [N·m/rad, N·m·s/rad]: the arm's × r_i."""
ALPHA_KEYS = ("uppac.alpha", "nnsmc.alpha", "blftc.alpha")
"""ULM input gains [1/(kg·m²)]: chosen so that β = 1/(α J_m) is the arm's."""
PER_JOINT_KEYS = tuple(dict.fromkeys((
    *SCALED_KEYS, *ALPHA_KEYS, "initial_offset",
    *per_joint_keys(AdmittanceParams, "admittance"), *per_joint_keys(UppacParams, "uppac"),
    *(f"uppac.funnel.{f.name}" for f in dataclasses.fields(FunnelParams)),
    "uppac.lens.amplitude", "uppac.lens.width",
    *per_joint_keys(NnSmcParams, "nnsmc"), *per_joint_keys(BlftcParams, "blftc"),
    *per_joint_keys(MotorPDParams, "pd"),
)))
"""Every scenario value that may be given per joint (a scalar broadcasts): the controllers'
per-joint gains come from their Params declarations (:func:`~sulpes.controllers.layout.gain`
metadata), the funnel's and the lens's from their fields."""
_SHIPPED_ARM = "sulpes_arm.urdf"


@dataclass(frozen=True)
class GainScaling:
    """The joint-inertia ratios of a robot against the shipped arm; arrays shape (n,)."""

    start_posture: np.ndarray
    """q₀, the robot's start posture [rad]."""
    joint_inertia: np.ndarray
    """M_ii(q₀) [kg·m²]."""
    reference_joint: tuple[int, ...]
    """k(i): the arm joint each joint is compared with (0 shoulder, 1 elbow)."""
    reference_inertia: np.ndarray
    """M_kk of the arm at its case-1 start posture [kg·m²]."""
    reference_motor_inertia: np.ndarray
    """The arm's J_m,k [kg·m²]."""
    ratio: np.ndarray
    """r_i = M_ii(q₀) / M_kk^arm, dimensionless."""

    def as_dict(self) -> dict[str, Any]:
        """Plain lists, for metadata and reports."""
        return {f.name: np.asarray(getattr(self, f.name)).tolist()
                for f in dataclasses.fields(self)}


def is_shipped_arm(robot: Robot) -> bool:
    """Whether ``robot`` is the shipped 2-DOF arm (same file content, no locked joints)."""
    from sulpes.model.resources import shipped_urdf

    try:
        return (not robot.locked
                and Path(robot.path).read_bytes() == shipped_urdf(_SHIPPED_ARM).read_bytes())
    except OSError:
        return False


def start_posture(robot: Robot, scenario: Scenario, *, posture: np.ndarray | None = None,
                  posture_weights: np.ndarray | None = None) -> np.ndarray:
    """q₀: the IK solution of the scenario's task at t = 0 [rad], shape (n,)."""
    from sulpes.tasks import solve_joint_trajectory

    trajectory = solve_joint_trajectory(robot, scenario.task, np.array([0.0]), posture=posture,
                                        posture_weights=posture_weights)
    return np.asarray(trajectory.theta[0], dtype=float)


@functools.lru_cache(maxsize=1)
def _arm_reference() -> tuple[np.ndarray, np.ndarray]:
    """(diag M of the arm at its case-1 start posture [kg·m²], the arm's J_m [kg·m²])."""
    from sulpes.model.resources import shipped_urdf

    arm = load_robot(shipped_urdf(_SHIPPED_ARM))
    q0 = start_posture(arm, case1())
    return np.diag(arm.mass_matrix(q0)).copy(), arm.motor_inertia


def joint_inertia_ratio(robot: Robot, q0: np.ndarray) -> GainScaling:
    """The ratios r_i of ``robot`` at start posture ``q0`` against the shipped arm."""
    arm_inertia, arm_motor = _arm_reference()
    ref = tuple(min(i, len(arm_inertia) - 1) for i in range(robot.nq))
    inertia = np.diag(robot.mass_matrix(q0)).copy()
    return GainScaling(start_posture=np.asarray(q0, dtype=float), joint_inertia=inertia,
                       reference_joint=ref, reference_inertia=arm_inertia[list(ref)],
                       reference_motor_inertia=arm_motor[list(ref)],
                       ratio=inertia / arm_inertia[list(ref)])


def scaled_drives(robot: Robot, scaling: GainScaling) -> dict[str, SeaDrive]:
    """The arm's SEA drives times r_i, for each joint of ``robot`` (to write a sidecar)."""
    from sulpes.model.resources import shipped_urdf

    arm = load_robot(shipped_urdf(_SHIPPED_ARM))
    drives = {}
    for i, name in enumerate(robot.joint_names):
        reference = arm.drives[scaling.reference_joint[i]]
        values = {k: v * float(scaling.ratio[i]) for k, v in reference.parameters().items()}
        drives[name] = SeaDrive(joint=name, **values)
    return drives


# ============================================================================ scenario edits


def _get(scenario: Scenario, key: str) -> Any:
    value: Any = scenario
    for part in key.split("."):
        value = getattr(value, part)
    return value


def _apply(obj: Any, changes: dict[str, Any]) -> Any:
    """``obj`` with the dotted ``changes`` applied, one ``replace`` per dataclass (so that
    fields checked together, such as the patient's stiffness and damping, change together)."""
    direct = {k: v for k, v in changes.items() if "." not in k}
    nested: dict[str, dict[str, Any]] = {}
    for key, value in changes.items():
        head, _, rest = key.partition(".")
        if rest:
            nested.setdefault(head, {})[rest] = value
    for head, sub in nested.items():
        direct[head] = _apply(getattr(obj, head), sub)
    return dataclasses.replace(obj, **direct) if direct else obj


def _per_joint(value: Any, n: int) -> np.ndarray:
    arr = np.atleast_1d(np.asarray(value, dtype=float))
    if arr.size == 1:
        return np.full(n, float(arr[0]))
    if arr.size >= n:
        return arr[:n].copy()
    return np.concatenate([arr, np.full(n - arr.size, arr[-1])])


def _value(original: Any, values: np.ndarray) -> Any:
    if not isinstance(original, (tuple, list, np.ndarray)) and np.all(values == values[0]):
        return float(values[0])
    return tuple(float(v) for v in values)


def extend_per_joint(scenario: Scenario, n: int, given: Iterable[str] = ()) -> Scenario:
    """``scenario`` with every per-joint value not in ``given`` sized for ``n`` joints.

    A vector shorter than ``n`` is extended with its last entry (the elbow's), a longer one
    truncated; scalars stay scalars.
    """
    given = set(given)
    changes = {}
    for key in PER_JOINT_KEYS:
        if key in given:
            continue
        original = _get(scenario, key)
        if isinstance(original, (tuple, list, np.ndarray)) and len(original) != n:
            changes[key] = _value(original, _per_joint(original, n))
    return _apply(scenario, changes)


def scale_scenario(scenario: Scenario, robot: Robot, scaling: GainScaling,
                   given: Iterable[str] = ()) -> Scenario:
    """``scenario`` with the torque-like gains and α not in ``given`` scaled by the rule above.

    The values scaled are the scenario's own (the paper's unless the config changed them).
    """
    given = set(given)
    n = robot.nq
    scenario = extend_per_joint(scenario, n, given)
    changes: dict[str, Any] = {}
    for key in SCALED_KEYS:
        if key not in given:
            changes[key] = tuple(float(v) for v in _per_joint(_get(scenario, key), n)
                                 * scaling.ratio)
    for key in ALPHA_KEYS:
        if key not in given:
            alpha = _per_joint(_get(scenario, key), n)
            value = alpha * scaling.reference_motor_inertia / robot.motor_inertia
            changes[key] = tuple(float(v) for v in value)
    return _apply(scenario, changes)
