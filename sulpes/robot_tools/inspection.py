"""``sulpes robot inspect``: a URDF as sulpes sees it, as a report for a person.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np
import pinocchio as pin

from sulpes.errors import JointNotFoundError, SulpesError, did_you_mean
from sulpes.model.resources import resolve_sea
from sulpes.model.sea import read_end_effector, read_sea_drives
from sulpes.model.sidecar import Sidecar, read_sidecar
from sulpes.robot_tools.reach import _model, _reach
from sulpes.robot_tools.tree import _Joint, _Tree, find_urdf

__all__ = ["inspect_text"]


def _suggest_joints(tree: _Tree, sidecar: Sidecar, chain: Sequence[str], count: int = 3
                    ) -> list[str]:
    """The first ``count`` revolute joints of ``chain`` whose axes, at the zero posture, do not
    lie on the axis of one already taken (the Panda's joint 3 is joint 1's axis there)."""
    model = _model(tree, sidecar)[0]
    data = model.createData()
    pin.forwardKinematics(model, data, pin.neutral(model))
    taken: list[tuple[str, np.ndarray, np.ndarray]] = []
    for name in chain:
        if tree.joints[name].kind == "prismatic" or len(taken) == count:
            continue
        joint = model.getJointId(name)
        motion = np.asarray(data.joints[joint].S, dtype=float).reshape(6, -1)[:, 0]
        axis = data.oMi[joint].rotation @ motion[3:]
        origin = data.oMi[joint].translation
        if any(np.linalg.norm(np.cross(axis, a)) < 1e-6
               and np.linalg.norm(np.cross(origin - o, a)) < 1e-6 for _, a, o in taken):
            continue
        taken.append((name, axis, origin))
    return [name for name, _, _ in taken]



def _fmt(value: float | None, digits: int = 4) -> str:
    if value is None:
        return "-"
    if math.isinf(value):
        return "inf" if value > 0 else "-inf"
    return f"{value:.{digits}g}"


def _vector(values: np.ndarray, digits: int = 4) -> str:
    return "[" + ", ".join(f"{0.0 if abs(v) < 5e-13 else v:.{digits}g}" for v in values) + "]"


def _limit_problems(joint: _Joint, override: Mapping[str, float]) -> list[str]:
    """What sulpes would reject in this joint's limits (unless a sidecar replaces them)."""
    problems = []
    lower = override.get("lower", joint.lower)
    upper = override.get("upper", joint.upper)
    if not joint.unbounded or "lower" in override or "upper" in override:
        if lower is None or upper is None:
            problems.append("no range (lower/upper)")
        elif not lower < upper:
            problems.append(f"empty range {lower:g}..{upper:g}")
    velocity = override.get("velocity", joint.velocity)
    if velocity is None:
        problems.append("no speed limit")
    elif velocity <= 0:
        problems.append(f"speed limit {velocity:g}")
    return problems


def _table(rows: list[list[str]], indent: str = "  ") -> list[str]:
    widths = [max(len(r[i]) for r in rows) for i in range(len(rows[0]))]
    return [indent + "  ".join(c.ljust(w) for c, w in zip(r, widths, strict=True)).rstrip()
            for r in rows]


def inspect_text(urdf: str | Path, sea: str | Path | None = None) -> str:
    """A report of the URDF as sulpes sees it, for a person (``sulpes robot inspect``).

    It lists every joint (type, whether it moves, limits, SEA drive), each link's mass and the
    total, the frames that can carry the task point, and the reach of the task point: the
    least and greatest distance from the origin of the first moving joint of its chain, over
    postures sampled inside the joint limits.  With a sidecar ``sea``, its locked joints, limits
    and end effector apply.  Without drives, it says what a sidecar must give and suggests
    ``sulpes robot sidecar``.  Finally, it says whether :func:`sulpes.load_robot` loads the
    robot as given.

    Args:
        urdf: A URDF file, a shipped robot's name or an example-robot-data name.
        sea: An SEA sidecar (a path or a shipped sidecar's name).

    Raises:
        ConfigError: ``urdf`` or ``sea`` names no file.
        UrdfParseError: The URDF is not well-formed XML.
        SeaDriveError: The sidecar cannot be read or is invalid.
    """
    from sulpes.model.robot import load_robot

    path, erd_name = find_urdf(urdf)
    tree = _Tree.read(path)
    sea_path = resolve_sea(sea, key="--sea") if sea is not None else None
    sidecar = read_sidecar(sea_path) if sea_path is not None else Sidecar()
    for name in [*sidecar.locked, *sidecar.limits]:
        if name not in tree.movable:
            raise JointNotFoundError(sidecar.path, f"joints.{name}" if name in sidecar.limits
                                     else f"locked.{name}", name, tree.movable)
    try:
        declared = read_sea_drives(path, tree.root, tree.movable)
        ee_frame, ee_offset = read_end_effector(path, tree.root)
        drive_error = ""
    except SulpesError as err:
        declared, ee_frame, ee_offset, drive_error = {}, None, np.zeros(3), str(err)
    drives = {**declared, **sidecar.drives}
    if sidecar.end_effector is not None:
        ee_frame, ee_offset = sidecar.end_effector

    source = f"example-robot-data {erd_name!r}: {path}" if erd_name else str(path)
    lines = [f"Robot {tree.name!r} ({source})"]
    if sea_path is not None:
        lines.append(f"Sidecar: {sea_path}")
    movable = tree.movable
    moving = [j for j in movable if j not in sidecar.locked]
    lines.append(f"{len(tree.joints)} joints ({len(movable)} movable, {len(moving)} moving"
                 f"{', ' + str(len(sidecar.locked)) + ' locked' if sidecar.locked else ''}),"
                 f" {len(tree.masses)} links")

    # --- joints
    lines += ["", "Joints (file order; limits in rad, rad/s, N·m, or m, m/s, N for a prismatic "
              "joint; * = from the sidecar):"]
    rows = [["name", "type", "moves", "lower", "upper", "velocity", "effort", "SEA drive",
             "note"]]
    for joint in tree.joints.values():
        override = sidecar.limits.get(joint.name, {})

        def limit(key: str, joint: _Joint = joint, override: Mapping[str, float] = override
                  ) -> str:
            if key in override:
                return _fmt(override[key]) + "*"
            if joint.unbounded and key in ("lower", "upper"):
                return "-inf" if key == "lower" else "inf"
            return _fmt(getattr(joint, key)) if joint.moves else "-"

        if not joint.moves:
            moves = "no"
        elif joint.name in sidecar.locked:
            moves = f"locked at {sidecar.locked[joint.name]:.4g}"
        else:
            moves = "yes"
        drive = "-"
        if joint.moves and joint.name not in sidecar.locked:
            drive = ("sidecar" if joint.name in sidecar.drives
                     else "URDF" if joint.name in declared else "none")
        note = ""
        if joint.moves and joint.name not in sidecar.locked:
            note = "; ".join(_limit_problems(joint, override))
        rows.append([joint.name, joint.kind, moves, limit("lower"), limit("upper"),
                     limit("velocity"), limit("effort"), drive, note])
    lines += _table(rows)

    # --- links
    lines += ["", "Links (mass in kg; massless frames are fine):"]
    rows = [["name", "mass", "hangs from"]]
    total = 0.0
    for link, mass in tree.masses.items():
        total += mass or 0.0
        rows.append([link, _fmt(mass), tree.parent_joint.get(link, "(root)")])
    lines += _table(rows)
    lines.append(f"  total mass: {total:.4g} kg")

    # --- end effector and reach
    default_tip = tree.tip(tree.root_link)
    candidates = tree.candidates(default_tip)
    frames = [f.name for f in _model(tree, sidecar)[0].frames]
    lines += ["", "End-effector frame candidates (the task point): "
              f"{default_tip} (the end of the main chain)"
              + (f"; leaves: {', '.join(c for c in candidates[1:])}" if len(candidates) > 1
                 else "")]
    tip, tip_offset = default_tip, np.zeros(3)
    if ee_frame is not None:
        where = "sidecar" if sidecar.end_effector is not None else "URDF"
        lines.append(f"  declared in the {where}: {ee_frame}, offset {_vector(ee_offset)} m")
        if ee_frame in frames:
            tip, tip_offset = ee_frame, ee_offset
        else:
            lines.append(f"  but {ee_frame!r} is no frame of this model."
                         f"{did_you_mean(ee_frame, frames)}")
    reach = _reach(tree, sidecar, tip, tip_offset)
    point = f"{tip}'s origin" if not np.any(tip_offset) else \
        f"the point {_vector(tip_offset)} m of {tip}"
    lines += ["", f"Reach of {point}, moved by {len(reach.joints)} joints "
              f"({', '.join(reach.joints) or 'none'}):"]
    if reach.joints:
        lines.append(f"  {reach.lowest:.3f} to {reach.highest:.3f} m from the origin of "
                     f"{reach.origin_joint} at {_vector(reach.origin)} m (3-D distance, "
                     f"{reach.samples} postures inside the joint limits)")
        if reach.sampled_wide:
            lines.append(f"  sampled over ±π: {', '.join(reach.sampled_wide)}")
        if reach.plane is not None:
            normal, offset = reach.plane
            lines.append(f"  planar: the point moves in the plane n·p = d, n = "
                         f"{_vector(normal, 6)}, d = {offset:.6g} m; a task must lie in it")
    else:
        lines.append("  no moving joint carries it")

    # --- drives and loading
    lines += ["", "SEA drives:"]
    if drive_error:
        lines.append(f"  the URDF's <sulpes:sea> elements are invalid: {drive_error}")
    missing = [j for j in moving if j not in drives]
    if not drives and sea_path is None:
        arm = _suggest_joints(tree, sidecar, reach.joints) or moving[:3]
        lines += [
            "  none: this URDF declares no <sulpes:sea> drive, and no sidecar was given.",
            "  sulpes needs a sidecar TOML (docs/urdf.md) with a [joints.NAME] table",
            "  (motor_inertia, motor_damping, stiffness, damping, torque_limit) for each joint",
            "  that moves, a [locked] line for every other movable joint, and an [end_effector]",
            "  frame. Write one, with drive numbers scaled from this model and a reachable task:",
            f"    sulpes robot sidecar {urdf} --joints {','.join(arm)} --out "
            f"{tree.name or 'robot'}.sea.toml",
        ]
    else:
        for name in moving:
            if name in drives:
                numbers = ", ".join(f"{k} {_fmt(v)}" for k, v in drives[name].parameters()
                                    .items())
                lines.append(f"  {name}: {numbers}")
        if missing:
            lines.append(f"  missing for {', '.join(missing)}: give each a [joints.NAME] table "
                         "in the sidecar, or lock it under [locked]")
    needs = [j for j in moving if _limit_problems(tree.joints[j], sidecar.limits.get(j, {}))]
    if needs:
        lines.append(f"  limits to give in the sidecar's [joints.NAME] (lower, upper, velocity): "
                     f"{', '.join(needs)}")
    if ee_frame is None:
        lines.append(f"  no end-effector frame is named: give [end_effector] frame = "
                     f"\"{default_tip}\" (or another candidate) in the sidecar")

    lines += ["", "Loads in sulpes:"]
    if not drives and sea_path is None:
        lines.append("  not yet (no SEA drives)")
    else:
        try:
            robot = load_robot(path, sea=sea_path)
        except SulpesError as err:
            lines.append(f"  no: {err}")
        else:
            lines.append(f"  yes: {robot.nq} actuated joints ({', '.join(robot.joint_names)}),"
                         f" task point on {robot.end_effector_frame}")
    return "\n".join(lines) + "\n"
