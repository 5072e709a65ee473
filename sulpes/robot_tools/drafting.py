"""``sulpes robot sidecar``: draft a sidecar TOML for driving chosen joints of a URDF.
"""

from __future__ import annotations

import math
import tempfile
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import pinocchio as pin

from sulpes.errors import (
    ConfigError,
    FrameNotFoundError,
    JointNotFoundError,
    ResultFileError,
    did_you_mean,
)
from sulpes.model.sea import SEA_ATTRIBUTES, SeaDrive
from sulpes.model.sidecar import Sidecar
from sulpes.outputs import refuse_overwrite
from sulpes.robot_tools.circle import _LIMIT_MARGIN, suggest_circle
from sulpes.robot_tools.inspection import _fmt, _vector
from sulpes.robot_tools.reach import _UNBOUNDED, _model, _reach
from sulpes.robot_tools.tree import _Joint, _Tree, find_urdf

if TYPE_CHECKING:
    from sulpes.model.robot import Robot
    from sulpes.studies.gains import GainScaling
    from sulpes.tasks import CircleTask

__all__ = ["SidecarPlan", "json_string", "plan_sidecar", "sidecar_skeleton", "write_sidecar"]


@dataclass(frozen=True)
class SidecarPlan:
    """Everything :func:`sidecar_skeleton` decided, and the TOML text it wrote."""

    urdf: Path
    joints: tuple[str, ...]
    """The driven joints, root first."""
    end_effector: str
    locked: dict[str, float]
    """Every other movable joint and the position it is locked at [rad or m]."""
    limits: dict[str, dict[str, float]]
    """Limits the sidecar gives because the URDF's are unusable, by joint."""
    drives: dict[str, SeaDrive]
    task: CircleTask
    """The suggested circle (reachable: checked by sulpes' IK over one turn)."""
    start_posture: np.ndarray
    """q₀: the circle's IK solution at t = 0 [rad], where the drive numbers are scaled."""
    scaling: GainScaling
    gravity: np.ndarray
    """The largest gravity torque each joint holds along the circle [N·m]."""
    text: str
    """The sidecar TOML, with comments and a commented run config for the circle."""
    run_config: str
    """That run config, uncommented."""


def _number(value: float) -> str:
    """A TOML float with four significant digits."""
    return repr(float(f"{value:.4g}")) if value != 0 else "0.0"


def _exact(values: Sequence[float] | np.ndarray) -> str:
    return "[" + ", ".join(repr(float(v) + 0.0) for v in values) + "]"


def _choose_joints(tree: _Tree, joints: Sequence[str]) -> tuple[str, ...]:
    names = [str(j).strip() for j in joints]
    if not names or not all(names):
        raise ConfigError("--joints", list(joints), "give the joints to drive",
                          f"Movable joints: {', '.join(tree.movable)}.")
    for name in names:
        if name not in tree.joints:
            raise JointNotFoundError(tree.path, "--joints", name, tree.movable)
        if not tree.joints[name].moves:
            raise ConfigError("--joints", name, "a fixed joint cannot move",
                              f"{did_you_mean(name, tree.movable).strip()} Movable joints: "
                              f"{', '.join(tree.movable)}.".strip())
    twice = sorted({n for n in names if names.count(n) > 1})
    if twice:
        raise ConfigError("--joints", twice[0], "named twice", "Name each joint once.")
    if len(names) < 2:
        raise ConfigError("--joints", names, "sulpes needs two or more moving joints (a task "
                          "point has at least two coordinates)",
                          f"Add a joint of {', '.join(tree.movable)}.")
    deepest = max(names, key=lambda n: len(tree.chain(tree.joints[n].child)))
    chain = tree.chain(tree.joints[deepest].child)
    off = [n for n in names if n not in chain]
    if off:
        raise ConfigError("--joints", off[0], f"is not on the chain from the root to {deepest} "
                          f"({' → '.join(j for j in chain if tree.joints[j].moves)})",
                          "Drive joints of one arm: one chain from the root to the hand.")
    return tuple(j for j in chain if j in names)


def _lock_position(joint: _Joint) -> tuple[float, str]:
    if joint.unbounded:
        return 0.0, "at 0 (a continuous joint)"
    lower, upper = joint.lower, joint.upper
    if lower is None or upper is None or not lower < upper:
        return 0.0, "at 0 (the URDF gives no usable range)"
    if lower <= 0.0 <= upper:
        return 0.0, f"at 0, inside its range [{lower:.4g}, {upper:.4g}]"
    return 0.5 * (lower + upper), f"at mid-range: 0 is outside [{lower:.4g}, {upper:.4g}]"


def _limit_overrides(joint: _Joint) -> tuple[dict[str, float], list[str]]:
    """Limits the sidecar must give where the URDF's are unusable, and why."""
    values: dict[str, float] = {}
    why = []
    prismatic = joint.kind == "prismatic"
    if not joint.unbounded and (joint.lower is None or joint.upper is None
                                or not joint.lower < joint.upper):
        half = 0.1 if prismatic else math.pi
        values["lower"], values["upper"] = -half, half
        why += [f"lower, upper: the URDF gives no usable range ({_fmt(joint.lower)}.."
                f"{_fmt(joint.upper)});",
                f"±{half:g} {'m' if prismatic else 'rad'} is a placeholder: give the joint's "
                "real range"]
    if joint.velocity is None or joint.velocity <= 0:
        values["velocity"] = 0.5 if prismatic else 5.0
        why += [f"velocity: the URDF gives no speed limit ({_fmt(joint.velocity)}); "
                f"{values['velocity']:g} {'m/s' if prismatic else 'rad/s'} is a placeholder:",
                "give the joint's real one (sulpes monitors it)"]
    return values, why


def _sidecar_text(plan: dict[str, Any]) -> str:
    """The sidecar TOML of ``plan`` (see :func:`plan_sidecar`)."""
    out: list[str] = list(plan["header"])
    out += ["", "[end_effector]", *plan["ee_comment"], f"frame = \"{plan['end_effector']}\"",
            f"offset = {_exact(plan['offset'])}"]
    if plan["locked"]:
        out += ["", "[locked]", "# every other movable joint, welded where it stands "
                "[rad, or m for a prismatic joint]"]
        for name, (position, why) in plan["locked"].items():
            out += [f"# {why}", f"{name} = {float(position)!r}"]
    for name in plan["joints"]:
        out += ["", f"[joints.{name}]", *plan["drive_comments"].get(name, [])]
        for key in SEA_ATTRIBUTES:
            out += [f"# {c}" for c in plan["value_comments"].get(name, {}).get(key, [])]
            out.append(f"{key} = {_number(plan['drives'][name][key])}")
        for key, value in plan["limits"].get(name, {}).items():
            out += [f"# {c}" for c in plan["limit_comments"].get(name, {}).get(key, [])]
            out.append(f"{key} = {float(value)!r}")
    out += ["", *plan["footer"]]
    return "\n".join(out) + "\n"


def plan_sidecar(urdf: str | Path, joints: Sequence[str], end_effector: str | None = None, *,
                 sidecar_name: str | None = None) -> SidecarPlan:
    """Decide a sidecar for driving ``joints`` of ``urdf`` (see :func:`sidecar_skeleton`).

    Args:
        urdf: A URDF file, a shipped robot's name or an example-robot-data name.
        joints: The joints to drive (two or more, on one chain from the root).
        end_effector: The task point's frame; default the end of the chain they carry (where
            it branches, e.g. the Panda's hand between its fingers).
        sidecar_name: The sidecar's file name, used in the run config it suggests.

    Raises:
        JointNotFoundError: A joint does not exist (with a did-you-mean hint).
        FrameNotFoundError: The end-effector frame does not exist.
        ConfigError: A fixed joint, a joint named twice, fewer than two joints, joints not on
            one chain, a frame the joints do not move, or no reachable circle was found.
    """
    from sulpes.model.robot import load_robot
    from sulpes.studies import gains

    path, erd_name = find_urdf(urdf)
    tree = _Tree.read(path)
    chosen = _choose_joints(tree, joints)
    last_child = tree.joints[chosen[-1]].child
    carried = tree.below(last_child)
    default_tip = tree.tip(last_child)
    frames = [f.name for f in _model(tree, Sidecar())[0].frames]
    if end_effector is None:
        ee = default_tip
        ee_comment = [f"# {ee}: the end of the chain that {chosen[-1]} carries "
                      "(a tool frame, or where the chain branches or ends)"]
    else:
        if end_effector not in frames:
            raise FrameNotFoundError(path, end_effector, frames)
        if end_effector in tree.masses and end_effector not in carried:
            raise ConfigError("--end-effector", end_effector,
                              f"the chosen joints do not move this frame (it is not carried "
                              f"by {chosen[-1]})",
                              f"Choose a frame below {chosen[-1]}: "
                              f"{', '.join(tree.candidates(default_tip, last_child))}.")
        ee = end_effector
        ee_comment = [f"# {ee}: given with --end-effector"]
    others = [c for c in tree.candidates(default_tip, last_child) if c != ee]
    if others:
        ee_comment.append(f"# other frames carried by {chosen[-1]}: {', '.join(others)}")
    ee_comment.append("# offset: the task point in that frame [m]")

    locked = {j: _lock_position(tree.joints[j]) for j in tree.movable if j not in chosen}
    limits: dict[str, dict[str, float]] = {}
    limit_comments: dict[str, dict[str, list[str]]] = {}
    for name in chosen:
        values, why = _limit_overrides(tree.joints[name])
        if values:
            limits[name] = values
            limit_comments[name] = {next(iter(values)): why}
    placeholder = {k: 1.0 for k in SEA_ATTRIBUTES}
    draft: dict[str, Any] = {
        "header": ["# draft"], "end_effector": ee, "offset": np.zeros(3), "ee_comment": [],
        "locked": locked,
        "joints": chosen, "drive_comments": {}, "value_comments": {},
        "drives": {n: placeholder for n in chosen}, "limits": limits,
        "limit_comments": limit_comments, "footer": []}
    robot = _load_text(path, _sidecar_text(draft))
    offset = _tip_offset(robot)
    if offset is not None:
        draft["offset"] = offset
        ee_comment += [f"# {ee}'s origin lies on the axis of {chosen[-1]}, which cannot move it,",
                       "# so the offset is the tip of a uniform link: twice the centre of mass "
                       "of the body",
                       f"# {chosen[-1]} moves (measured off its axis). Measure the real one."]
        robot = _load_text(path, _sidecar_text(draft))

    circle = suggest_circle(robot)
    task, trajectory = circle.task, circle.trajectory
    q0 = np.asarray(trajectory.theta[0], dtype=float)
    scaling = gains.joint_inertia_ratio(robot, q0)
    scaled = gains.scaled_drives(robot, scaling)
    from sulpes.model.resources import shipped_urdf

    arm = load_robot(shipped_urdf("sulpes_arm.urdf"))
    gravity = np.max(np.abs([robot.gravity_torque(q) for q in trajectory.theta]), axis=0)
    drives: dict[str, dict[str, float]] = {}
    drive_comments: dict[str, list[str]] = {}
    value_comments: dict[str, dict[str, list[str]]] = {}
    units = {"motor_inertia": "kg m^2", "motor_damping": "N m s/rad", "stiffness": "N m/rad",
             "damping": "N m s/rad", "torque_limit": "N m"}
    symbols = {"motor_inertia": "J_m", "motor_damping": "B_m", "stiffness": "K_s",
               "damping": "B_s", "torque_limit": "torque limit"}
    for i, name in enumerate(robot.joint_names):
        k = scaling.reference_joint[i]
        which = arm.joint_names[k]
        r = float(scaling.ratio[i])
        reference = arm.drives[k].parameters()
        values = scaled[name].parameters()
        comments: dict[str, list[str]] = {}
        for key in SEA_ATTRIBUTES:
            comments[key] = [f"{symbols[key]}: the arm's {which} {reference[key]:.4g} "
                             f"{units[key]} x r"]
        effort = tree.joints[name].effort
        if effort is not None and effort > 0:
            values["torque_limit"] = effort
            comments["torque_limit"] = [f"torque limit: the URDF's effort limit of {name} "
                                        f"(the arm's {which} {reference['torque_limit']:.4g} "
                                        f"N m x r would be {scaled[name].torque_limit:.4g})"]
        held = gravity[i] if gravity[i] > 1e-9 else 0.0
        comments["torque_limit"].append(
            f"the largest gravity torque on this joint along the circle is {held:.3g} N m "
            f"({held / values['torque_limit'] * 100:.2g} % of the limit)")
        if gravity[i] > 0.5 * values["torque_limit"]:
            comments["torque_limit"].append(
                "WARNING: that leaves little torque to move the arm; check the drive's rating")
        comments["stiffness"].append(f"the spring deflects up to {held / values['stiffness']:.3g}"
                                     f" rad under the gravity torque along the circle ({held:.3g}"
                                     " N m)")
        if name in limits and "effort" not in limits[name] and not (effort and effort > 0):
            limits[name]["effort"] = float(_number(values["torque_limit"]))
            limit_comments.setdefault(name, {})["effort"] = [
                "effort: the URDF gives none; the drive's torque limit"]
        drives[name] = values
        value_comments[name] = comments
        drive_comments[name] = [
            f"# r = M_ii(q0) {scaling.joint_inertia[i]:.4g} kg m^2 / the arm's {which} "
            f"{scaling.reference_inertia[i]:.4g} kg m^2 = {r:.4g} (sulpes.studies.gains)"]

    reach = _reach(tree, Sidecar(locked={n: p for n, (p, _) in locked.items()},
                                 limits=limits), ee, draft["offset"])
    source = f"example-robot-data's {erd_name!r}" if erd_name else path.name
    motion = ("in 3-D" if reach.plane is None else
              f"in the plane n.p = d with n = {_vector(reach.plane[0], 6)}, "
              f"d = {reach.plane[1]:.6g} m")
    header = [
        f"# SEA sidecar for {source}, written by `sulpes robot sidecar`.",
        "# A skeleton to review, not a datasheet. The URDF:",
        f"#   {path}",
        "# Load it with load_robot(URDF, sea=THIS_FILE), or run the run config at the end.",
        "#",
        f"# Driven joints: {', '.join(chosen)};",
        f"# they move the task point {motion}.",
        f"# The reach of {reach.tip}: {reach.lowest:.3f} to {reach.highest:.3f} m from the "
        f"origin of {reach.origin_joint}",
        f"# ({reach.samples} postures inside the limits; `sulpes robot inspect URDF --sea "
        "THIS_FILE` shows it again).",
        "#",
        "# The drive numbers follow sulpes.studies.gains (docs/urdf.md, \"Gains for a new "
        "robot\"):",
        "# the shipped arm's drives (sulpes_arm.urdf) times the joint-inertia ratio",
        "# r = M_ii(q0) / M_kk(arm), with k the arm's shoulder for the first driven joint and",
        "# its elbow for the others, at q0 = " + _vector(q0, 4) + " rad, the start posture",
        "# of the circle below, so every loop keeps the arm's time constants. The gains of a",
        "# run config that gives none are scaled by the same rule. Units: kg m^2, N m s/rad,",
        "# N m/rad, N m; rad, rad/s.",
    ]
    center = np.asarray(task.center, dtype=float)
    robot_lines = ([f"example_robot_data = \"{erd_name}\""] if erd_name
                   else [f"urdf = {json_string(path)}"])
    sea_line = (f"sea = {json_string(sidecar_name)}   # this file, next to the run config"
                if sidecar_name else "sea = \"robot.sea.toml\"   # this file's path")
    run_config = "\n".join([
        "[robot]", *robot_lines, sea_line, "",
        "[run]", "case = 1", "controller = \"uppac\"", "duration = 20.0", "",
        "[task]", "kind = \"circle\"", f"center = {_exact(center)}",
        f"normal = {_exact(circle.normal)}", f"radius = {float(task.radius)!r}",
        f"period = {float(task.period)!r}"]) + "\n"
    footer = [
        "# ---------------------------------------------------------------- a reachable task",
        f"# A circle of radius {task.radius:g} m about {_vector(center, 4)} m that these "
        "joints can follow:",
        "# sulpes' inverse kinematics solved one full turn inside the joint limits (at least "
        f"{_LIMIT_MARGIN:g} rad",
        "# from each, below half the speed limits). A sidecar holds no task; the run config "
        "below does.",
        "# Save its lines without the leading \"# \" as a .toml file next to this one, and run",
        "#   sulpes run --config THAT_FILE --out runs/NAME",
        "# No gains are given there: sulpes.studies.gains scales them from the model as above.",
        "#",
        *[("# " + line).rstrip() for line in run_config.splitlines()],
    ]
    final = {**draft, "header": header, "ee_comment": ee_comment, "drives": drives,
             "drive_comments": drive_comments, "value_comments": value_comments,
             "limits": limits, "limit_comments": limit_comments, "footer": footer}
    text = _sidecar_text(final)
    _load_text(path, text)
    return SidecarPlan(
        urdf=path, joints=chosen, end_effector=ee,
        locked={n: p for n, (p, _) in locked.items()}, limits=limits,
        drives={n: SeaDrive(joint=n, **{k: float(_number(v)) for k, v in drives[n].items()})
                for n in chosen},
        task=task, start_posture=q0, scaling=scaling, gravity=gravity, text=text,
        run_config=run_config)


def _load_text(urdf: Path, text: str) -> Robot:
    """``load_robot(urdf)`` with the sidecar ``text``."""
    from sulpes.model.robot import load_robot

    with tempfile.TemporaryDirectory(prefix="sulpes-sidecar-") as folder:
        path = Path(folder) / "robot.sea.toml"
        path.write_text(text)
        return load_robot(urdf, sea=path)


def _tip_offset(robot: Robot) -> np.ndarray | None:
    """A task-point offset [m] in the end-effector frame for a frame whose origin the last joint
    cannot move (it lies on its axis): twice the centre of mass of the last body, or None."""
    lo = np.where(np.isfinite(robot.position_lower), robot.position_lower, -_UNBOUNDED)
    hi = np.where(np.isfinite(robot.position_upper), robot.position_upper, _UNBOUNDED)
    postures = [0.5 * (lo + hi), *np.random.default_rng(3).uniform(lo, hi, size=(4, robot.nq))]
    if any(np.linalg.norm(robot.end_effector_jacobian(q)[:, -1]) > 1e-9 for q in postures):
        return None
    model = robot.model
    last = model.njoints - 1
    com = np.asarray(model.inertias[last].lever, dtype=float)
    frame = model.frames[model.getFrameId(robot.end_effector_frame)]
    data = model.createData()
    pin.forwardKinematics(model, data, pin.neutral(model))
    axis = np.asarray(data.joints[last].S, dtype=float).reshape(6, -1)[3:, 0]
    if frame.parentJoint != last or np.linalg.norm(axis) == 0.0:
        return None
    along = (com @ axis) * axis / (axis @ axis)
    if np.linalg.norm(com - along) < 1e-3:
        return None
    point = frame.placement.actInv(along + 2.0 * (com - along))
    return np.round(point, 4) + 0.0


def json_string(value: str | Path) -> str:
    """A TOML basic string (JSON's escaping is valid TOML)."""
    import json

    return json.dumps(str(value))


def sidecar_skeleton(urdf: str | Path, joints: Sequence[str],
                     end_effector: str | None = None) -> str:
    """A sidecar TOML that drives ``joints`` of ``urdf``, ready to review.

    It gives each joint an SEA drive scaled from the model (the shipped arm's drives times the
    joint-inertia ratio of :mod:`sulpes.studies.gains`, at the start posture of the suggested
    circle;
    the torque limit is the URDF's effort limit where it has one), with a comment on where
    each number comes from; locks every other movable joint (at 0, or mid-range where 0 is
    outside its limits); replaces limits the URDF lacks with marked placeholders; names the
    task point; and ends with a commented run config for a circle that sulpes' IK solved
    over one full turn.  The text loads with :func:`sulpes.load_robot` (checked).

    Raises:
        As :func:`plan_sidecar`.
    """
    return plan_sidecar(urdf, joints, end_effector).text


def write_sidecar(urdf: str | Path, joints: Sequence[str], out: str | Path, *,
                  force: bool = False, end_effector: str | None = None) -> Path:
    """Write :func:`sidecar_skeleton` to ``out`` (atomically) and return its path.

    Raises:
        ResultFileError: ``out`` exists and ``force`` is False, or it is a folder.
        As :func:`plan_sidecar` otherwise.
    """
    from sulpes.atomic import atomic_write_text

    target = Path(out)
    if target.is_dir():
        raise ResultFileError(f"{target} is a folder; give the sidecar's file name, e.g. "
                              f"{target / 'robot.sea.toml'}.")
    refuse_overwrite(target, force=force, instead="another file", how="--force (force=True)")
    plan = plan_sidecar(urdf, joints, end_effector, sidecar_name=target.name)
    return atomic_write_text(target, plan.text)
