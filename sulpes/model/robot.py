"""URDF to robot: the Pinocchio model, the SEA drives and the end-effector point.

This is the only public entry to robot loading: :func:`load_robot` and :class:`Robot`.  The work
is split by concern:

* :mod:`sulpes.model.urdf_checks`: the XML, link, joint and body checks, and the Pinocchio model
  (continuous joints as unbounded revolute joints, locked joints frozen);
* :mod:`sulpes.model.sidecar`: the SEA sidecar TOML (drives, limits, end effector, ``[locked]``);
* :mod:`sulpes.model.sea`: :class:`SeaDrive` and the ``<sulpes:sea>`` / ``<sulpes:end_effector>``
tags;
* :mod:`sulpes.model.resources`: shipped files, example-robot-data names and ``package://`` URIs.

Every joint of a loaded robot has one coordinate (``model.nq == model.nv``): the whole code uses
one angle per joint.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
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
    did_you_mean,
)
from sulpes.model.resources import find_shipped, resolve_uri, shipped_urdf
from sulpes.model.sea import SULPES_NAMESPACE, SeaDrive, read_end_effector, read_sea_drives
from sulpes.model.sidecar import Sidecar, read_sidecar
from sulpes.model.urdf_checks import (
    build_model,
    check_bodies,
    check_joints,
    check_links,
    check_mass_matrix,
    movable_joints,
    parse_xml,
)

__all__ = ["SULPES_NAMESPACE", "Robot", "SeaDrive", "load_robot", "shipped_urdf"]

_EE_FRAME_NAME = "sulpes_end_effector"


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
    locked: Mapping[str, float] = field(default_factory=dict)
    """Joints of the URDF frozen at a position [rad] (or [m]), not part of ``model``."""
    package_dirs: tuple[Path, ...] = ()
    """Folders searched first for ``package://`` URIs (see :meth:`resolve_uri`)."""

    # ----------------------------------------------------------------- drive parameters (n,)
    @property
    def nq(self) -> int:
        """Number of actuated joints (one coordinate each: ``model.nq == model.nv``)."""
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
                                  f"{did_you_mean(key, sorted(known)).strip()} "
                                  f"Use one of {sorted(known)}.".lstrip())
        per_joint = {k: np.broadcast_to(np.asarray(v, dtype=float), (self.nq,))
                     for k, v in changes.items()}
        drives = []
        for i, drive in enumerate(self.drives):
            values: dict[str, Any] = {k: float(v[i]) for k, v in per_joint.items()}
            drives.append(replace(drive, **values))
        return replace(self, drives=tuple(drives), data=self.model.createData())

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

    def resolve_uri(self, uri: str) -> Path | None:
        """The file a mesh URI of this robot's URDF names, or ``None`` if it cannot be found.

        ``package://`` URIs are searched through :attr:`package_dirs`, then example-robot-data's
        share folder, then ``ROS_PACKAGE_PATH``; plain paths are relative to the URDF.
        """
        return resolve_uri(uri, urdf_path=self.path, package_dirs=self.package_dirs)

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
    locked: Mapping[str, float] | None = None,
    package_dirs: Sequence[str | Path] = (),
) -> Robot:
    """Load and validate a URDF (as it ships) with its SEA drives.

    Args:
        path: The URDF file.  A path that exists always wins; one that does not, given as a
            shipped robot's name (``"sulpes_arm"``, ``"sulpes_arm.urdf"`` or
            ``"urdf/sulpes_arm.urdf"``), loads the robot shipped with sulpes, from any folder.
        sea: A sidecar TOML file with the SEA drives, joint limits, locked joints and
            end-effector point of a URDF that was not written for sulpes (see
            ``docs/urdf.md``).  Its values replace the URDF's.  Shipped sidecars
            (``"panda.sea.toml"``) are found by name like ``path``.
        end_effector: Frame of the task point.  Defaults to the file's ``<sulpes:end_effector>``.
        end_effector_offset: Task point in that frame [m], shape (3,).  Defaults to the file's
            ``xyz`` (or zero).
        drives: SEA drives by joint name, for a URDF that does not declare them (or to override
            those it does).
        locked: Joints frozen at a position [rad] (or [m]), joined to the sidecar's
            ``[locked]`` (these win); they are removed with ``pinocchio.buildReducedModel`` and
            need no drive.
        package_dirs: Folders searched first for ``package://`` mesh URIs.

    Raises:
        UrdfParseError: The file is missing, is not well-formed XML, or its root is not ``<robot>``.
        UrdfError: A mass, inertia, moving body or joint limit is invalid.
        SeaDriveError: An actuated joint has no drive, or a drive parameter is invalid.
        JointNotFoundError: A drive, a sidecar table or a locked joint names a joint the model
            does not have.
        FrameNotFoundError: The end-effector frame does not exist.

    Warns:
        UrdfWarning: A welded link's own inertia is doubtful while its body is valid.
    """
    path = _existing_or_shipped(path, "urdf")
    root = parse_xml(path)
    sidecar = read_sidecar(_existing_or_shipped(sea, "sea")) if sea is not None else Sidecar()
    frozen = {**sidecar.locked, **(dict(locked) if locked else {})}
    movable = movable_joints(root)
    unknown_joints = [name for name in sidecar.limits if name not in movable]
    if unknown_joints:
        raise JointNotFoundError(sidecar.path, f"joints.{unknown_joints[0]}", unknown_joints[0],
                                 movable)
    specs = check_joints(path, root, sidecar, frozen)
    doubtful = check_links(path, root)
    declared = read_sea_drives(path, root, movable)
    declared.update(sidecar.drives)
    if drives:
        unknown = [name for name in drives if name not in movable]
        if unknown:
            raise JointNotFoundError(path, "drives", unknown[0], movable)
        declared.update(drives)

    ee_frame, ee_offset = read_end_effector(path, root)
    if sidecar.end_effector is not None:
        ee_frame, ee_offset = sidecar.end_effector
    if end_effector is not None:
        ee_frame = end_effector
    if end_effector_offset is not None:
        ee_offset = np.asarray(end_effector_offset, dtype=float).reshape(3)
    if ee_frame is None:
        raise UrdfError(path, "sulpes:end_effector", None, "no end-effector frame is named",
                        "Add <sulpes:end_effector frame=\"...\"/> to the URDF, an "
                        "[end_effector] table to the sidecar, or pass end_effector=... to "
                        "load_robot.")
    if not np.all(np.isfinite(ee_offset)):
        raise UrdfError(path, "sulpes:end_effector/@xyz", ee_offset.tolist(),
                        "offset must be finite", "Give three finite numbers in metres.")

    missing = [s.name for s in specs if s.name not in declared]
    if missing:
        name = missing[0]
        where = f"sidecar {sidecar.path}" if sea is not None else "a sidecar (sea=...)"
        raise SeaDriveError(
            path, f"joint[{name}]", None,
            f"this actuated joint has no SEA drive ({len(missing)} of {len(specs)} actuated "
            f"joints lack one: {', '.join(missing)})",
            f"Give its drive in {where} as a [joints.{name}] table with motor_inertia, "
            "motor_damping, stiffness, damping and torque_limit, or freeze it there under "
            f"[locked] as {name} = POSITION_RAD; or add <sulpes:sea joint=\"{name}\" .../> "
            f"(xmlns:sulpes=\"{SULPES_NAMESPACE}\") to the URDF, or pass drives=... / "
            "locked=... to load_robot.",
        )
    model = build_model(path, root, specs, frozen)
    check_bodies(path, model, doubtful)
    joint_names = tuple(model.names[1:])
    by_name = {s.name: s for s in specs}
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
        locked=frozen,
        package_dirs=tuple(Path(p).resolve() for p in (*package_dirs, *sidecar.package_dirs)),
    )
    check_mass_matrix(path, robot.mass_matrix, robot.position_lower, robot.position_upper,
                      joint_names)
    return robot


def _add_end_effector_frame(model: pin.Model, frame: str, offset: np.ndarray) -> int:
    parent_id = model.getFrameId(frame)
    parent = model.frames[parent_id]
    placement = parent.placement * pin.SE3(np.eye(3), np.asarray(offset, dtype=float))
    new = pin.Frame(_EE_FRAME_NAME, parent.parentJoint, parent_id, placement,
                    pin.FrameType.OP_FRAME)
    return int(model.addFrame(new, False))


def _existing_or_shipped(path: str | Path, kind: str) -> Path:
    """``path`` where it exists (or names no shipped file: the reader's error then says so),
    else the shipped robot or sidecar it names."""
    path = Path(path)
    if path.exists():
        return path
    return find_shipped(path, kind) or path
