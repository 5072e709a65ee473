"""The SEA drive and the sulpes tags of a URDF: ``<sulpes:sea>`` and ``<sulpes:end_effector>``.

Both elements live in the namespace :data:`SULPES_NAMESPACE`, so that other URDF parsers
(Pinocchio/urdfdom, yourdfpy, ROS tools) skip them (see ``docs/urdf.md``).
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any

import numpy as np

from sulpes.errors import ConfigError, JointNotFoundError, SeaDriveError, UrdfError

__all__ = ["SULPES_NAMESPACE", "SEA_ATTRIBUTES", "END_STOP_ATTRIBUTES", "END_STOP_STIFFNESS",
           "END_STOP_DAMPING", "SeaDrive", "drive_hint", "drive_problem", "read_end_effector",
           "read_sea_drives"]

SULPES_NAMESPACE = "urn:sulpes:urdf:1"
_SEA_TAG = f"{{{SULPES_NAMESPACE}}}sea"
_EE_TAG = f"{{{SULPES_NAMESPACE}}}end_effector"
SEA_ATTRIBUTES = ("motor_inertia", "motor_damping", "stiffness", "damping", "torque_limit")
"""The numeric attributes of one drive, in declaration order (all required)."""
END_STOP_ATTRIBUTES = ("end_stop_stiffness", "end_stop_damping")
"""The optional attributes of one drive: its joint's mechanical end stops (the plant's
:class:`~sulpes.model.plant.EndStops`), defaulted where not given."""
END_STOP_STIFFNESS = 5000.0
"""Default stiffness K_e of a joint's mechanical end stops [N·m/rad] [ASSUMED].  On the shipped
arm the drive's full torque plus the arm's weight (200 + 9.4 N·m at the shoulder, 150 + 1.4 N·m
at the elbow) press a stop in by at most 0.042 rad, inside the 0.05 rad margin of invariant I4;
the stop's own mode (K_e with the elbow's 0.026 kg·m²) stays far inside RK4's stability at
0.1 ms."""
END_STOP_DAMPING = 30.0
"""Default damping B_e of a joint's mechanical end stops [N·m·s/rad] [ASSUMED]: damping ratio
0.39 on the shoulder's 0.31 kg·m², 1.3 on the elbow's 0.026 kg·m² (a rubber buffer, not a
bounce)."""


@dataclass(frozen=True)
class SeaDrive:
    """One series elastic actuator, SPEC eqs. (2)-(3), all on the joint (output) side.

    ``J_m θ̈_m + B_m θ̇_m + τ_s = τ_m`` and ``τ_s = K_s (θ_m − θ_l) + B_s (θ̇_m − θ̇_l)``.
    """

    joint: str
    """Name of the actuated joint this drive moves."""
    motor_inertia: float
    """J_m, motor inertia reflected to the joint side [kg·m²], > 0."""
    motor_damping: float
    """B_m, motor viscous friction reflected to the joint side [N·m·s/rad], ≥ 0."""
    stiffness: float
    """K_s, spring stiffness [N·m/rad], > 0."""
    damping: float
    """B_s, spring damping [N·m·s/rad], ≥ 0."""
    torque_limit: float
    """Motor torque saturation, |τ_m| ≤ torque_limit [N·m], > 0."""
    end_stop_stiffness: float = END_STOP_STIFFNESS
    """K_e, stiffness of the joint's mechanical end stops at the ends of its range [N·m/rad],
    > 0 (:class:`~sulpes.model.plant.EndStops`)."""
    end_stop_damping: float = END_STOP_DAMPING
    """B_e, damping of the joint's mechanical end stops [N·m·s/rad], ≥ 0."""

    def __post_init__(self) -> None:
        for name, value in self.parameters().items():
            problem = drive_problem(name, value)
            if problem:
                raise ConfigError(f"sea[{self.joint}].{name}", value, problem,
                                  _DRIVE_HINTS[name])

    def parameters(self) -> dict[str, float]:
        """The numeric parameters by attribute name."""
        return {f.name: getattr(self, f.name) for f in fields(self) if f.name != "joint"}


_DRIVE_HINTS = {
    "motor_inertia": "Give J_m reflected to the joint side in kg·m² (e.g. 1.0); a rotor-side "
                     "inertia (~1e-4) must be multiplied by the gear ratio squared.",
    "motor_damping": "Give B_m in N·m·s/rad, zero or positive.",
    "stiffness": "Give K_s in N·m/rad, positive (e.g. 30).",
    "damping": "Give B_s in N·m·s/rad, zero or positive.",
    "torque_limit": "Give the drive's peak torque in N·m, positive.",
    "end_stop_stiffness": "Give the end stops' stiffness K_e in N·m/rad, positive (default "
                          f"{END_STOP_STIFFNESS:g}); the drive's full torque over K_e is how far "
                          "it presses a stop in.",
    "end_stop_damping": "Give the end stops' damping B_e in N·m·s/rad, zero or positive "
                        f"(default {END_STOP_DAMPING:g}).",
}
_DRIVE_STRICT = {"motor_inertia", "stiffness", "torque_limit", "end_stop_stiffness"}


def drive_hint(name: str) -> str:
    """How to give drive parameter ``name`` right (for error messages)."""
    return _DRIVE_HINTS.get(name, "Give a number in SI units.")


def drive_problem(name: str, value: Any) -> str:
    """What is wrong with ``value`` for drive parameter ``name`` ('' when nothing is)."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        return "must be a number"
    if not math.isfinite(value):
        return "must be finite"
    if name in _DRIVE_STRICT and value <= 0:
        return "must be > 0"
    if value < 0:
        return "must be >= 0"
    return ""


def read_sea_drives(path: Path, root: ET.Element, joint_names: list[str]) -> dict[str, SeaDrive]:
    """The ``<sulpes:sea>`` drives of a URDF by joint name.

    Raises:
        SeaDriveError: A drive lacks an attribute, has an unknown or invalid one, or a joint
            has two drives.
        JointNotFoundError: A drive names a joint that is not a movable joint of the file.
    """
    drives: dict[str, SeaDrive] = {}
    for element in root.iter(_SEA_TAG):
        joint = element.get("joint")
        where = f"sulpes:sea[{joint}]"
        if joint is None:
            raise SeaDriveError(path, "sulpes:sea", None, "the element has no joint attribute",
                                "Add joint=\"NAME\".")
        if joint not in joint_names:
            raise JointNotFoundError(path, where, joint, joint_names)
        if joint in drives:
            raise SeaDriveError(path, where, joint, "the joint has two SEA drives",
                                "Keep one <sulpes:sea> per joint.")
        unknown = sorted(set(element.keys()) - {"joint", *SEA_ATTRIBUTES, *END_STOP_ATTRIBUTES})
        if unknown:
            raise SeaDriveError(path, f"{where}/@{unknown[0]}", element.get(unknown[0]),
                                "unknown attribute",
                                f"Allowed attributes: joint, {', '.join(SEA_ATTRIBUTES)} "
                                f"(and optionally {', '.join(END_STOP_ATTRIBUTES)}).")
        values = {}
        for name in (*SEA_ATTRIBUTES, *END_STOP_ATTRIBUTES):
            raw = element.get(name)
            if raw is None and name in END_STOP_ATTRIBUTES:
                continue  # optional: the default end stop
            if raw is None:
                raise SeaDriveError(path, f"{where}/@{name}", None, "the attribute is missing",
                                    _DRIVE_HINTS[name])
            try:
                value = float(raw)
            except ValueError:
                raise SeaDriveError(path, f"{where}/@{name}", raw, "not a number",
                                    _DRIVE_HINTS[name]) from None
            problem = drive_problem(name, value)
            if problem:
                raise SeaDriveError(path, f"{where}/@{name}", raw, problem, _DRIVE_HINTS[name])
            values[name] = value
        drives[joint] = SeaDrive(joint=joint, **values)
    return drives


def read_end_effector(path: Path, root: ET.Element) -> tuple[str | None, np.ndarray]:
    """The ``<sulpes:end_effector>`` frame and offset [m] (``None`` and zeros when absent)."""
    elements = list(root.iter(_EE_TAG))
    if not elements:
        return None, np.zeros(3)
    if len(elements) > 1:
        raise UrdfError(path, "sulpes:end_effector", len(elements), "declared more than once",
                        "Keep one <sulpes:end_effector>.")
    element = elements[0]
    raw = element.get("xyz", "0 0 0")
    try:
        offset = np.array([float(x) for x in raw.split()])
    except ValueError:
        offset = np.array([])
    if offset.shape != (3,):
        raise UrdfError(path, "sulpes:end_effector/@xyz", raw, "must be three numbers",
                        "Write xyz=\"x y z\" in metres.")
    return element.get("frame"), offset
