"""URDF to robot: the Pinocchio model, the SEA drives and the end-effector point.

This is the only module that reads URDF.  A URDF for sulpes declares each actuated joint's series
elastic actuator with a ``<sulpes:sea>`` element and may name its task point with
``<sulpes:end_effector>``; both live in the namespace :data:`SULPES_NAMESPACE` so that other
parsers ignore them (see ``docs/urdf.md``).

Pinocchio accepts descriptions that are physically meaningless (``mass="nan"`` loads as a massless
link, negative masses and inverted limits pass) and prints XML errors only to stderr, so
:func:`load_robot` validates the XML itself before Pinocchio sees it and raises typed errors that
name the file, the element and the value.
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from collections.abc import Mapping
from dataclasses import dataclass, field, fields, replace
from pathlib import Path
from typing import Any

import numpy as np
import pinocchio as pin

from sulpes.errors import (
    ConfigError,
    FrameNotFoundError,
    JointNotFoundError,
    SeaDriveError,
    UrdfError,
    UrdfParseError,
)

__all__ = ["SULPES_NAMESPACE", "Robot", "SeaDrive", "load_robot", "shipped_urdf"]

SULPES_NAMESPACE = "urn:sulpes:urdf:1"
_SEA_TAG = f"{{{SULPES_NAMESPACE}}}sea"
_EE_TAG = f"{{{SULPES_NAMESPACE}}}end_effector"
_EE_FRAME_NAME = "sulpes_end_effector"
_SUPPORTED_JOINTS = ("revolute", "prismatic")
_IGNORED_JOINTS = ("fixed",)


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

    def __post_init__(self) -> None:
        for name, value in self.parameters().items():
            problem = _drive_problem(name, value)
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
}
_DRIVE_STRICT = {"motor_inertia", "stiffness", "torque_limit"}


def _drive_problem(name: str, value: Any) -> str:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        return "must be a number"
    if not math.isfinite(value):
        return "must be finite"
    if name in _DRIVE_STRICT and value <= 0:
        return "must be > 0"
    if value < 0:
        return "must be >= 0"
    return ""


@dataclass(frozen=True, eq=False)
class Robot:
    """A loaded robot: Pinocchio model and data, SEA drives, joint limits and the task point.

    Arrays are ordered like the model's joints (``joint_names``), shape ``(n,)``.
    """

    path: Path
    """The URDF file the robot came from."""
    name: str
    model: pin.Model
    """Pinocchio model; gravity is the model's default, −9.81 m/s² along world z."""
    data: pin.Data
    """A Pinocchio data for ``model``; not thread-safe, create another for parallel use."""
    joint_names: tuple[str, ...]
    position_lower: np.ndarray
    """Lower joint limits [rad] (or [m] for prismatic joints)."""
    position_upper: np.ndarray
    """Upper joint limits [rad]."""
    velocity_limit: np.ndarray
    """Joint speed limits [rad/s]."""
    effort_limit: np.ndarray
    """The URDF's joint effort limits [N·m] (informative; the drive's limit is ``torque_limit``)."""
    drives: tuple[SeaDrive, ...]
    """One SEA drive per actuated joint, in joint order."""
    end_effector_frame: str
    """Name of the URDF frame carrying the task point."""
    end_effector_offset: np.ndarray
    """Task point in ``end_effector_frame`` [m], shape (3,)."""
    end_effector_frame_id: int = field(repr=False)
    """Pinocchio frame id of the task point (an operational frame sulpes adds)."""

    # ----------------------------------------------------------------- drive parameters (n,)
    @property
    def nq(self) -> int:
        """Number of actuated joints."""
        return len(self.joint_names)

    def _drive_array(self, name: str) -> np.ndarray:
        return np.array([getattr(d, name) for d in self.drives], dtype=float)

    @property
    def motor_inertia(self) -> np.ndarray:
        """J_m per joint [kg·m²]."""
        return self._drive_array("motor_inertia")

    @property
    def motor_damping(self) -> np.ndarray:
        """B_m per joint [N·m·s/rad]."""
        return self._drive_array("motor_damping")

    @property
    def spring_stiffness(self) -> np.ndarray:
        """K_s per joint [N·m/rad]."""
        return self._drive_array("stiffness")

    @property
    def spring_damping(self) -> np.ndarray:
        """B_s per joint [N·m·s/rad]."""
        return self._drive_array("damping")

    @property
    def torque_limit(self) -> np.ndarray:
        """Motor torque limit per joint [N·m]."""
        return self._drive_array("torque_limit")

    def with_drives(self, **changes: float | np.ndarray) -> Robot:
        """A copy whose drives have some parameters replaced, e.g. ``with_drives(damping=0)``.

        Each value is a scalar (all joints) or a sequence of length ``nq``.
        """
        known = set(self.drives[0].parameters())
        for key in changes:
            if key not in known:
                raise ConfigError(key, changes[key], "not an SEA drive parameter",
                                  f"Use one of {sorted(known)}.")
        per_joint = {k: np.broadcast_to(np.asarray(v, dtype=float), (self.nq,))
                     for k, v in changes.items()}
        drives = []
        for i, drive in enumerate(self.drives):
            values: dict[str, Any] = {k: float(v[i]) for k, v in per_joint.items()}
            drives.append(replace(drive, **values))
        return replace(self, drives=tuple(drives), data=self.model.createData())
        return replace(self, drives=drives, data=self.model.createData())

    # ----------------------------------------------------------------- dynamics
    def mass_matrix(self, q: np.ndarray) -> np.ndarray:
        """Joint-space inertia matrix M(q), shape (n, n) [kg·m²]."""
        m = pin.crba(self.model, self.data, np.asarray(q, dtype=float))
        return np.triu(m) + np.triu(m, 1).T

    def gravity_torque(self, q: np.ndarray) -> np.ndarray:
        """G(q): the joint torques that hold the links still against gravity, shape (n,) [N·m]."""
        q = np.asarray(q, dtype=float)
        return pin.computeGeneralizedGravity(self.model, self.data, q).copy()

    def forward_dynamics(self, q: np.ndarray, v: np.ndarray, tau: np.ndarray) -> np.ndarray:
        """Link acceleration from SPEC eq. (1) by ABA, shape (n,) [rad/s²]."""
        return pin.aba(self.model, self.data, q, v, tau).copy()

    def link_energy(self, q: np.ndarray, v: np.ndarray) -> float:
        """Kinetic plus gravitational potential energy of the links [J]."""
        kinetic = pin.computeKineticEnergy(self.model, self.data, q, v)
        potential = pin.computePotentialEnergy(self.model, self.data, q)
        return float(kinetic + potential)

    # ----------------------------------------------------------------- kinematics
    def end_effector_position(self, q: np.ndarray) -> np.ndarray:
        """Task point in the world frame, shape (3,) [m]."""
        pin.forwardKinematics(self.model, self.data, np.asarray(q, dtype=float))
        placement = pin.updateFramePlacement(self.model, self.data, self.end_effector_frame_id)
        return placement.translation.copy()

    def end_effector_jacobian(self, q: np.ndarray) -> np.ndarray:
        """Linear velocity Jacobian of the task point, world-aligned, shape (3, n)."""
        jac = pin.computeFrameJacobian(self.model, self.data, np.asarray(q, dtype=float),
                                       self.end_effector_frame_id, pin.LOCAL_WORLD_ALIGNED)
        return jac[:3].copy()

    def end_effector_jacobian_dot(self, q: np.ndarray, v: np.ndarray) -> np.ndarray:
        """Time derivative of :meth:`end_effector_jacobian` along velocity ``v``, shape (3, n)."""
        q = np.asarray(q, dtype=float)
        v = np.asarray(v, dtype=float)
        pin.computeJointJacobiansTimeVariation(self.model, self.data, q, v)
        pin.updateFramePlacements(self.model, self.data)
        jdot = pin.getFrameJacobianTimeVariation(self.model, self.data, self.end_effector_frame_id,
                                                 pin.LOCAL_WORLD_ALIGNED)
        return jdot[:3].copy()

    def frame_names(self) -> list[str]:
        """All frame names of the model, as Pinocchio sees them."""
        return [f.name for f in self.model.frames]


# ===================================================================== loading


def load_robot(
    path: str | Path,
    *,
    end_effector: str | None = None,
    end_effector_offset: tuple[float, float, float] | np.ndarray | None = None,
    drives: Mapping[str, SeaDrive] | None = None,
    sea: str | Path | None = None,
) -> Robot:
    """Load and validate a URDF that declares its SEA drives.

    Args:
        path: The URDF file.
        sea: A sidecar TOML file with the SEA drives, joint limits and end-effector point of a
            URDF that was not written for sulpes (see ``docs/urdf.md``).  Its values replace
            the URDF's.
        end_effector: Frame of the task point.  Defaults to the file's ``<sulpes:end_effector>``.
        end_effector_offset: Task point in that frame [m], shape (3,).  Defaults to the file's
            ``xyz`` (or zero).
        drives: SEA drives by joint name, for a URDF that does not declare them (or to override
            those it does).

    Raises:
        UrdfParseError: The file is missing, is not well-formed XML, or its root is not ``<robot>``.
        UrdfError: A mass, inertia or joint limit is invalid.
        SeaDriveError: An actuated joint has no drive, or a drive parameter is invalid.
        JointNotFoundError: A drive names a joint the model does not actuate.
        FrameNotFoundError: The end-effector frame does not exist.
    """
    path = Path(path)
    root = _parse_xml(path)
    sidecar = _read_sidecar(Path(sea)) if sea is not None else _Sidecar()
    movable = [j.get("name", "") for j in root.findall("joint")
               if j.get("type") not in _IGNORED_JOINTS]
    unknown_joints = [name for name in sidecar.limits if name not in movable]
    if unknown_joints:
        raise JointNotFoundError(sidecar.path, f"joints.{unknown_joints[0]}", unknown_joints[0],
                                 movable)
    joints = _check_joints(path, root, sidecar)
    _check_links(path, root)
    declared = _read_sea_drives(path, root, [j.name for j in joints])
    declared.update(sidecar.drives)
    if drives:
        unknown = [name for name in drives if name not in {j.name for j in joints}]
        if unknown:
            raise JointNotFoundError(path, "drives", unknown[0], [j.name for j in joints])
        declared.update(drives)

    ee_frame, ee_offset = _read_end_effector(path, root)
    if sidecar.end_effector is not None:
        ee_frame, ee_offset = sidecar.end_effector
    if end_effector is not None:
        ee_frame = end_effector
    if end_effector_offset is not None:
        ee_offset = np.asarray(end_effector_offset, dtype=float).reshape(3)
    if ee_frame is None:
        raise UrdfError(path, "sulpes:end_effector", None, "no end-effector frame is named",
                        "Add <sulpes:end_effector frame=\"...\"/> to the URDF or pass "
                        "end_effector=... to load_robot.")
    if not np.all(np.isfinite(ee_offset)):
        raise UrdfError(path, "sulpes:end_effector/@xyz", ee_offset.tolist(),
                        "offset must be finite", "Give three finite numbers in metres.")

    model = _build_pinocchio_model(path)
    joint_names = tuple(model.names[1:])
    missing = [name for name in joint_names if name not in declared]
    if missing:
        raise SeaDriveError(
            path, f"joint[{missing[0]}]", None,
            "this actuated joint has no SEA drive",
            f"Add <sulpes:sea joint=\"{missing[0]}\" motor_inertia=... motor_damping=... "
            "stiffness=... damping=... torque_limit=.../> (xmlns:sulpes=\""
            f"{SULPES_NAMESPACE}\") or pass drives=... to load_robot.",
        )
    by_name = {j.name: j for j in joints}
    if not model.existFrame(ee_frame):
        raise FrameNotFoundError(path, ee_frame, [f.name for f in model.frames])
    ee_id = _add_end_effector_frame(model, ee_frame, ee_offset)
    robot = Robot(
        path=path,
        name=model.name,
        model=model,
        data=model.createData(),
        joint_names=joint_names,
        position_lower=np.array([by_name[n].lower for n in joint_names]),
        position_upper=np.array([by_name[n].upper for n in joint_names]),
        velocity_limit=np.array([by_name[n].velocity for n in joint_names]),
        effort_limit=np.array([by_name[n].effort for n in joint_names]),
        drives=tuple(declared[n] for n in joint_names),
        end_effector_frame=ee_frame,
        end_effector_offset=ee_offset,
        end_effector_frame_id=ee_id,
    )
    _check_mass_matrix(path, robot)
    return robot


@dataclass(frozen=True)
class _JointSpec:
    name: str
    lower: float
    upper: float
    velocity: float
    effort: float


def _parse_xml(path: Path) -> ET.Element:
    try:
        text = path.read_bytes()
    except OSError as err:
        raise UrdfParseError(path, "file", str(path), f"cannot be read: {err.strerror}",
                             "Check the path.") from err
    try:
        root = ET.fromstring(text)
    except ET.ParseError as err:
        line, column = err.position
        raise UrdfParseError(path, f"line {line}, column {column}", _line(text, line),
                             f"not well-formed XML: {err}",
                             "Fix the XML at that position.") from err
    if root.tag != "robot":
        raise UrdfParseError(path, "root element", root.tag, "the root element must be <robot>",
                             "A URDF file starts with <robot name=\"...\">.")
    return root


def _line(text: bytes, line: int) -> str:
    lines = text.decode("utf-8", errors="replace").splitlines()
    return lines[line - 1].strip() if 0 < line <= len(lines) else ""


def _number(path: Path, element: str, raw: str | None, *, required: bool = True,
            default: float = 0.0) -> float:
    if raw is None:
        if required:
            raise UrdfError(path, element, None, "the attribute is missing", "Add it.")
        return default
    try:
        value = float(raw)
    except ValueError:
        raise UrdfError(path, element, raw, "not a number", "Write a decimal number.") from None
    if not math.isfinite(value):
        raise UrdfError(path, element, raw, "must be finite", "Write a finite number.")
    return value


def _check_links(path: Path, root: ET.Element) -> None:
    names = set()
    for link in root.findall("link"):
        name = link.get("name", "")
        if name in names:
            raise UrdfError(path, f"link[{name}]", name, "duplicate link name", "Rename one.")
        names.add(name)
        inertial = link.find("inertial")
        if inertial is None:
            continue
        where = f"link[{name}]/inertial"
        mass_el = inertial.find("mass")
        if mass_el is None:
            raise UrdfError(path, where, None, "<inertial> has no <mass>", "Add <mass value=.../>.")
        mass = _number(path, f"{where}/mass/@value", mass_el.get("value"))
        if mass <= 0:
            raise UrdfError(path, f"{where}/mass/@value", mass_el.get("value"),
                            "mass must be > 0", "Give the link's mass in kg, or remove "
                            "<inertial> for a massless frame.")
        inertia_el = inertial.find("inertia")
        if inertia_el is None:
            raise UrdfError(path, where, None, "<inertial> has no <inertia>",
                            "Add <inertia ixx=... iyy=... izz=... ixy=... ixz=... iyz=.../>.")
        c = {k: _number(path, f"{where}/inertia/@{k}", inertia_el.get(k),
                        required=k in ("ixx", "iyy", "izz"))
             for k in ("ixx", "ixy", "ixz", "iyy", "iyz", "izz")}
        inertia = np.array([[c["ixx"], c["ixy"], c["ixz"]],
                            [c["ixy"], c["iyy"], c["iyz"]],
                            [c["ixz"], c["iyz"], c["izz"]]])
        principal = np.linalg.eigvalsh(inertia)
        scale = max(float(np.max(np.abs(principal))), 1e-300)
        tol = 1e-9 * scale
        triangle = principal[0] + principal[1] >= principal[2] - tol
        if principal[0] <= 0 or not triangle:
            raise UrdfError(
                path, f"{where}/inertia", {k: inertia_el.get(k) for k in c},
                f"not a physically valid inertia (principal moments {principal.tolist()})",
                "The inertia matrix about the centre of mass must be positive definite and its "
                "principal moments must satisfy the triangle inequality (I1 + I2 >= I3).",
            )


def _check_joints(path: Path, root: ET.Element, sidecar: _Sidecar) -> list[_JointSpec]:
    specs = []
    for joint in root.findall("joint"):
        name = joint.get("name", "")
        kind = joint.get("type", "")
        where = f"joint[{name}]"
        if kind in _IGNORED_JOINTS:
            continue
        if kind not in _SUPPORTED_JOINTS:
            raise UrdfError(path, f"{where}/@type", kind, "unsupported joint type",
                            "sulpes drives revolute (or prismatic) joints with limits; the range "
                            "of motion is a monitored safety limit. Use type=\"revolute\" with "
                            "<limit lower=... upper=...>, or \"fixed\".")
        override = sidecar.limits.get(name, {})
        limit = joint.find("limit")
        if limit is None and len(override) < 4:
            raise UrdfError(path, where, None, "the joint has no <limit>",
                            "Add <limit lower=... upper=... effort=... velocity=.../>, or give "
                            "lower, upper, velocity and effort in the SEA sidecar.")

        def value(key: str, name: str = name, limit: ET.Element | None = limit
                  ) -> tuple[float, Path, str]:
            return _limit_value(path, sidecar, name, limit, key)

        lower, _, _ = value("lower")
        upper, _, _ = value("upper")
        if not lower < upper:
            from_sidecar = "lower" in override or "upper" in override
            raise UrdfError(sidecar.path if from_sidecar else path,
                            f"joints.{name}" if from_sidecar else f"{where}/limit",
                            {"lower": lower, "upper": upper},
                            "the limits are inverted or empty (lower must be < upper)",
                            "Swap or correct lower and upper (a sidecar's joints.NAME.lower and "
                            ".upper replace the URDF's).")
        velocity, file, element = value("velocity")
        if velocity <= 0:
            raise UrdfError(file, element, velocity, "the speed limit must be > 0",
                            "Give the joint's maximum speed in rad/s (in the URDF, or as "
                            "joints.NAME.velocity in the SEA sidecar); sulpes monitors it.")
        effort, file, element = value("effort")
        if effort < 0:
            raise UrdfError(file, element, effort, "the effort limit must be >= 0",
                            "Give it in N·m.")
        specs.append(_JointSpec(name, lower, upper, velocity, effort))
    if not specs:
        raise UrdfError(path, "robot", root.get("name"), "the robot has no actuated joint",
                        "Add at least one revolute joint.")
    return specs


def _limit_value(path: Path, sidecar: _Sidecar, joint: str, limit: ET.Element | None,
                 key: str) -> tuple[float, Path, str]:
    """A joint limit, from the sidecar if it gives one, else from the URDF's <limit>."""
    override = sidecar.limits.get(joint, {})
    if key in override:
        return override[key], sidecar.path, f"joints.{joint}.{key}"
    element = f"joint[{joint}]/limit/@{key}"
    return _number(path, element, limit.get(key) if limit is not None else None), path, element


@dataclass
class _Sidecar:
    path: Path = Path("<none>")
    drives: dict[str, SeaDrive] = field(default_factory=dict)
    limits: dict[str, dict[str, float]] = field(default_factory=dict)
    end_effector: tuple[str, np.ndarray] | None = None


_LIMIT_KEYS = ("lower", "upper", "velocity", "effort")


def _read_sidecar(path: Path) -> _Sidecar:
    """Parse the SEA sidecar TOML (drives, limits and end effector for a plain URDF)."""
    import tomllib

    try:
        document = tomllib.loads(path.read_text())
    except OSError as err:
        raise SeaDriveError(path, "file", str(path), f"cannot be read: {err.strerror}",
                            "Check the --sea path.") from err
    except tomllib.TOMLDecodeError as err:
        raise SeaDriveError(path, "document", str(path), f"not valid TOML: {err}",
                            "Fix the TOML syntax.") from err
    unknown = sorted(set(document) - {"joints", "end_effector"})
    if unknown:
        raise SeaDriveError(path, unknown[0], document[unknown[0]], "unknown key",
                            "A sidecar has [end_effector] and [joints.NAME] tables only.")
    sidecar = _Sidecar(path=path)
    joints = document.get("joints", {})
    if not isinstance(joints, dict):
        raise SeaDriveError(path, "joints", joints, "must be a table", "Write [joints.NAME].")
    for joint, table in joints.items():
        where = f"joints.{joint}"
        if not isinstance(table, dict):
            raise SeaDriveError(path, where, table, "must be a table", f"Write [{where}].")
        unknown = sorted(set(table) - {*_SEA_ATTRIBUTES, *_LIMIT_KEYS})
        if unknown:
            raise SeaDriveError(path, f"{where}.{unknown[0]}", table[unknown[0]], "unknown key",
                                f"Allowed: {', '.join((*_SEA_ATTRIBUTES, *_LIMIT_KEYS))}.")
        for key, raw in table.items():
            if isinstance(raw, bool) or not isinstance(raw, (int, float)) or not math.isfinite(raw):
                raise SeaDriveError(path, f"{where}.{key}", raw, "must be a finite number",
                                    _DRIVE_HINTS.get(key, "Give a number in SI units."))
        present = [k for k in _SEA_ATTRIBUTES if k in table]
        if present:
            missing = [k for k in _SEA_ATTRIBUTES if k not in table]
            if missing:
                raise SeaDriveError(path, f"{where}.{missing[0]}", None, "missing",
                                    _DRIVE_HINTS[missing[0]])
            for key in _SEA_ATTRIBUTES:
                problem = _drive_problem(key, float(table[key]))
                if problem:
                    raise SeaDriveError(path, f"{where}.{key}", table[key], problem,
                                        _DRIVE_HINTS[key])
            sidecar.drives[joint] = SeaDrive(joint=joint,
                                             **{k: float(table[k]) for k in _SEA_ATTRIBUTES})
        sidecar.limits[joint] = {k: float(table[k]) for k in _LIMIT_KEYS if k in table}
    ee = document.get("end_effector")
    if ee is not None:
        if not isinstance(ee, dict) or set(ee) - {"frame", "offset"} or "frame" not in ee:
            raise SeaDriveError(path, "end_effector", ee, "needs frame (and optional offset)",
                                "Write [end_effector] frame = \"...\" offset = [x, y, z].")
        offset = np.asarray(ee.get("offset", [0.0, 0.0, 0.0]), dtype=float)
        if offset.shape != (3,) or not np.all(np.isfinite(offset)):
            raise SeaDriveError(path, "end_effector.offset", ee.get("offset"),
                                "must be three finite numbers", "Give x, y, z in metres.")
        sidecar.end_effector = (str(ee["frame"]), offset)
    return sidecar


_SEA_ATTRIBUTES = ("motor_inertia", "motor_damping", "stiffness", "damping", "torque_limit")


def _read_sea_drives(path: Path, root: ET.Element, joint_names: list[str]) -> dict[str, SeaDrive]:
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
        unknown = sorted(set(element.keys()) - {"joint", *_SEA_ATTRIBUTES})
        if unknown:
            raise SeaDriveError(path, f"{where}/@{unknown[0]}", element.get(unknown[0]),
                                "unknown attribute",
                                f"Allowed attributes: joint, {', '.join(_SEA_ATTRIBUTES)}.")
        values = {}
        for name in _SEA_ATTRIBUTES:
            raw = element.get(name)
            if raw is None:
                raise SeaDriveError(path, f"{where}/@{name}", None, "the attribute is missing",
                                    _DRIVE_HINTS[name])
            try:
                value = float(raw)
            except ValueError:
                raise SeaDriveError(path, f"{where}/@{name}", raw, "not a number",
                                    _DRIVE_HINTS[name]) from None
            problem = _drive_problem(name, value)
            if problem:
                raise SeaDriveError(path, f"{where}/@{name}", raw, problem, _DRIVE_HINTS[name])
            values[name] = value
        drives[joint] = SeaDrive(joint=joint, **values)
    return drives


def _read_end_effector(path: Path, root: ET.Element) -> tuple[str | None, np.ndarray]:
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


def _build_pinocchio_model(path: Path) -> pin.Model:
    try:
        model = pin.buildModelFromUrdf(str(path))
    except (ValueError, RuntimeError) as err:
        raise UrdfParseError(path, "robot", str(path), f"Pinocchio cannot build a model: {err}",
                             "Check the link/joint tree (parents, children, one root).") from err
    if model.nq != model.nv:
        raise UrdfError(path, "robot", model.nq, "configuration and velocity sizes differ",
                        "Use revolute or prismatic joints only.")
    return model


def _add_end_effector_frame(model: pin.Model, frame: str, offset: np.ndarray) -> int:
    parent_id = model.getFrameId(frame)
    parent = model.frames[parent_id]
    placement = parent.placement * pin.SE3(np.eye(3), np.asarray(offset, dtype=float))
    new = pin.Frame(_EE_FRAME_NAME, parent.parentJoint, parent_id, placement,
                    pin.FrameType.OP_FRAME)
    return int(model.addFrame(new, False))


def _check_mass_matrix(path: Path, robot: Robot) -> None:
    q_mid = 0.5 * (robot.position_lower + robot.position_upper)
    eigenvalues = np.linalg.eigvalsh(robot.mass_matrix(q_mid))
    if eigenvalues[0] <= 1e-12 * max(eigenvalues[-1], 1.0):
        raise UrdfError(path, "robot", eigenvalues.tolist(),
                        "the joint-space mass matrix is singular: a moving joint carries no mass",
                        "Give every link beyond an actuated joint an <inertial>.")


def shipped_urdf(name: str = "sulpes_arm.urdf") -> Path:
    """Path of a robot description shipped with sulpes (the repository's ``urdf/`` folder).

    In a source checkout (or an editable install) that is ``urdf/`` beside the package; a wheel
    carries the same files as the ``sulpes.urdf`` package data.

    Raises:
        FileNotFoundError: No such file is shipped; the message lists those that are.
    """
    folders = [Path(__file__).resolve().parents[1] / "urdf"]
    try:
        from importlib import resources

        folders.append(Path(str(resources.files("sulpes.urdf"))))
    except ModuleNotFoundError:
        pass
    for folder in folders:
        if (folder / name).is_file():
            return folder / name
    available = sorted({p.name for f in folders if f.is_dir() for p in f.glob("*.urdf")})
    raise FileNotFoundError(f"no shipped URDF {name!r}; available: {', '.join(available)}")
