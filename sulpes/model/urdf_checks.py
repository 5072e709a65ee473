"""The URDF checks of :func:`sulpes.model.robot.load_robot`: the XML, the links, the joints, the
bodies.

Pinocchio accepts descriptions that are physically meaningless (``mass="nan"`` loads as a massless
link, negative masses and inverted limits pass) and prints XML errors only to stderr, so the XML
is checked before Pinocchio sees it.  Masses and inertias are judged where physics does:

* each link's own numbers must be finite, and its mass ≥ 0 (zero-mass frames, tips and sensor
  mounts are everywhere in real URDFs);
* each *moving body*, after Pinocchio has merged the links welded to it by fixed joints (its
  ``model.inertias[j]``), must have a physical inertia: positive semi-definite and satisfying
  the triangle inequality of principal moments;
* a link whose own inertia is doubtful but that is welded into a valid body (or to the fixed
  base) only gives a :class:`~sulpes.errors.UrdfWarning` naming it;
* the joint-space mass matrix must be positive definite.

Continuous joints become revolute joints with unbounded limits, so that every joint has one
angle (``model.nq == model.nv``) throughout sulpes.
"""

from __future__ import annotations

import math
import warnings
import xml.etree.ElementTree as ET
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pinocchio as pin

from sulpes.errors import (
    JointNotFoundError,
    UrdfError,
    UrdfParseError,
    UrdfWarning,
    did_you_mean,
)
from sulpes.model.sidecar import Sidecar

__all__ = ["JointSpec", "build_model", "check_bodies", "check_joints", "check_links",
           "check_mass_matrix", "movable_joints", "parse_xml"]

SUPPORTED_JOINTS = ("revolute", "continuous", "prismatic")
IGNORED_JOINTS = ("fixed",)
_INERTIA_RTOL = 1e-6
"""Relative tolerance of the inertia checks (rounding in the files' printed numbers)."""
_INERTIA_ATOL = 1e-12
"""Absolute tolerance [kg·m², kg]: round-off of merging zero inertias is far below it."""


@dataclass(frozen=True)
class JointSpec:
    """Limits of one movable joint, after the sidecar's replacements."""

    name: str
    kind: str
    lower: float
    """[rad] or [m]; −inf for a continuous joint."""
    upper: float
    velocity: float
    effort: float


def parse_xml(path: Path) -> ET.Element:
    """The parsed ``<robot>`` element of a URDF file.

    Raises:
        UrdfParseError: The file is missing, not well-formed XML, or its root is not ``<robot>``.
    """
    try:
        text = path.read_bytes()
    except OSError as err:
        fix = "Check the path."
        if isinstance(err, FileNotFoundError):
            from sulpes.model.resources import shipped_names

            names = shipped_names("urdf")
            stems = [n.removesuffix(".urdf") for n in names]
            hint = did_you_mean(path.name, names) or did_you_mean(path.name, stems)
            start = "" if path.is_absolute() else \
                f" (a relative path starts from the current folder, {Path.cwd()})"
            fix = (f"Check the path{start}.{hint} Shipped robots, found by name from any "
                   f"folder: {', '.join(names)}.")
        raise UrdfParseError(path, "file", str(path), f"cannot be read: {err.strerror}",
                             fix) from err
    try:
        root = ET.fromstring(text)
    except ET.ParseError as err:
        line, column = err.position
        raise UrdfParseError(path, f"line {line}, column {column}", _line(text, line),
                             f"not well-formed XML: {err}",
                             "Fix the XML at that position.") from err
    except (LookupError, ValueError, UnicodeError) as err:  # e.g. encoding="nan"
        raise UrdfParseError(path, "XML declaration", _line(text, 1),
                             f"cannot be decoded: {err}",
                             "Declare encoding=\"UTF-8\" (or leave the encoding out).") from err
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


def movable_joints(root: ET.Element) -> list[str]:
    """Names of the joints that are not fixed, in file order."""
    return [j.get("name", "") for j in root.findall("joint")
            if j.get("type") not in IGNORED_JOINTS]


# ============================================================================ links


def _inertia_problem(mass: float, inertia: np.ndarray) -> str:
    """Why (mass, rotational inertia about the centre of mass) is not physical ('' if it is)."""
    if not (math.isfinite(mass) and np.all(np.isfinite(inertia))):
        return "mass or inertia is not finite"
    if mass < 0:
        return f"negative mass {mass:g} kg"
    try:
        with np.errstate(over="ignore", invalid="ignore"):
            principal = np.linalg.eigvalsh(0.5 * (inertia + inertia.T))
    except np.linalg.LinAlgError:  # e.g. entries near the float range
        return "the inertia matrix has no principal moments (its entries are out of range)"
    scale = float(np.max(np.abs(principal)))
    if scale <= _INERTIA_ATOL:
        return ""
    if mass <= _INERTIA_ATOL:
        return f"zero mass with a non-zero inertia (principal moments {principal.tolist()} kg·m²)"
    tol = max(_INERTIA_RTOL * scale, _INERTIA_ATOL)
    if principal[0] < -tol:
        return (f"principal moments {principal.tolist()} kg·m²: the inertia is not positive "
                "semi-definite")
    if principal[0] + principal[1] < principal[2] - tol:
        return (f"principal moments {principal.tolist()} kg·m² break the triangle inequality "
                "(I1 + I2 >= I3)")
    return ""


def check_links(path: Path, root: ET.Element) -> dict[str, str]:
    """Check each link's own mass and inertia; return the doubtful ones (name → reason).

    Raises:
        UrdfError: A duplicate link name, a missing or unparseable number, a NaN or infinite
            value, or a negative mass.
    """
    names: set[str] = set()
    doubtful: dict[str, str] = {}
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
        if mass < 0:
            raise UrdfError(path, f"{where}/mass/@value", mass_el.get("value"),
                            "mass must be >= 0", "Give the link's mass in kg (0 for a massless "
                            "frame).")
        inertia_el = inertial.find("inertia")
        if inertia_el is None:
            if mass > 0:
                raise UrdfError(path, where, None, "<inertial> has no <inertia>",
                                "Add <inertia ixx=... iyy=... izz=... ixy=... ixz=... iyz=.../>.")
            continue
        c = {k: _number(path, f"{where}/inertia/@{k}", inertia_el.get(k), required=False)
             for k in ("ixx", "ixy", "ixz", "iyy", "iyz", "izz")}
        inertia = np.array([[c["ixx"], c["ixy"], c["ixz"]],
                            [c["ixy"], c["iyy"], c["iyz"]],
                            [c["ixz"], c["iyz"], c["izz"]]])
        problem = _inertia_problem(mass, inertia)
        if problem:
            doubtful[name] = problem
    return doubtful


# ============================================================================ joints


def check_joints(path: Path, root: ET.Element, sidecar: Sidecar,
                 locked: Mapping[str, float]) -> list[JointSpec]:
    """The limits of every movable joint that is not locked.

    Raises:
        UrdfError: An unsupported joint type, a missing ``<limit>``, inverted limits, a speed
            limit ≤ 0, a negative effort limit, or a locked position outside the joint's range.
        JointNotFoundError: ``locked`` names a joint that is not a movable joint of the file.
    """
    movable = movable_joints(root)
    for name in locked:
        if name not in movable:
            raise JointNotFoundError(sidecar.path, f"locked.{name}", name, movable)
    specs = []
    for joint in root.findall("joint"):
        name = joint.get("name", "")
        kind = joint.get("type", "")
        where = f"joint[{name}]"
        if kind in IGNORED_JOINTS:
            continue
        if kind not in SUPPORTED_JOINTS:
            raise UrdfError(path, f"{where}/@type", kind, "unsupported joint type",
                            "sulpes drives revolute, continuous and prismatic joints (one "
                            "coordinate each). Use one of those or \"fixed\"; a floating or "
                            "planar base is not an exoskeleton joint.")
        limit = joint.find("limit")
        override = sidecar.limits.get(name, {})
        if name in locked:
            _check_locked(path, sidecar, name, kind, limit, locked[name])
            continue
        if kind == "continuous" and limit is None and not {"velocity", "effort"} <= set(override):
            # URDF: a continuous joint's <limit> is optional and its absence means no limits.
            warnings.warn(f"{path}: joint[{name}]: a continuous joint without <limit> has no speed "
                          "or effort limit, so sulpes cannot monitor its speed; give "
                          f"velocity and effort in the sidecar's [joints.{name}]",
                          UrdfWarning, stacklevel=3)
            specs.append(JointSpec(name, kind, -math.inf, math.inf, math.inf, math.inf))
            continue
        if limit is None and not {"velocity", "effort"} <= set(override):
            raise UrdfError(path, where, None, "the joint has no <limit>",
                            "Add <limit lower=... upper=... effort=... velocity=.../>, give "
                            "velocity and effort (and lower, upper) in the sidecar's "
                            f"[joints.{name}], or lock the joint in the sidecar's [locked].")

        def value(key: str, name: str = name, limit: ET.Element | None = limit
                  ) -> tuple[float, Path, str]:
            return _limit_value(path, sidecar, name, limit, key)

        if kind == "continuous" and "lower" not in override and "upper" not in override:
            lower, upper = -math.inf, math.inf
        else:
            for key in ("lower", "upper"):
                if key not in override and (limit is None or limit.get(key) is None):
                    raise UrdfError(path, f"{where}/limit/@{key}", None,
                                    "the range of motion is not given (the URDF default "
                                    "lower = upper = 0 is an empty range)",
                                    f"Give lower and upper in rad in the URDF or the sidecar's "
                                    f"[joints.{name}], or lock the joint in [locked].")
            lower, _, _ = value("lower")
            upper, _, _ = value("upper")
        if not lower < upper:
            from_sidecar = "lower" in override or "upper" in override
            raise UrdfError(sidecar.path if from_sidecar else path,
                            f"joints.{name}" if from_sidecar else f"{where}/limit",
                            {"lower": lower, "upper": upper},
                            "the limits are inverted or empty (lower must be < upper)",
                            "Swap or correct lower and upper (a sidecar's joints.NAME.lower and "
                            ".upper replace the URDF's), or lock the joint in [locked].")
        velocity, file, element = value("velocity")
        if velocity <= 0:
            raise UrdfError(file, element, velocity, "the speed limit must be > 0",
                            "Give the joint's maximum speed in rad/s (in the URDF, or as "
                            "joints.NAME.velocity in the SEA sidecar); sulpes monitors it.")
        effort, file, element = value("effort")
        if effort < 0:
            raise UrdfError(file, element, effort, "the effort limit must be >= 0",
                            "Give it in N·m.")
        specs.append(JointSpec(name, kind, lower, upper, velocity, effort))
    if not specs:
        raise UrdfError(path, "robot", root.get("name"), "the robot has no actuated joint",
                        "Add at least one revolute joint, or lock fewer joints.")
    return specs


def _check_locked(path: Path, sidecar: Sidecar, name: str, kind: str,
                  limit: ET.Element | None, position: float) -> None:
    override = sidecar.limits.get(name, {})
    bounds = []
    for key in ("lower", "upper"):
        if key in override:
            bounds.append(override[key])
        elif kind != "continuous" and limit is not None and limit.get(key) is not None:
            bounds.append(_number(path, f"joint[{name}]/limit/@{key}", limit.get(key)))
    if len(bounds) == 2 and bounds[0] < bounds[1] and not bounds[0] <= position <= bounds[1]:
        raise UrdfError(sidecar.path, f"locked.{name}", position,
                        f"outside the joint's range [{bounds[0]:g}, {bounds[1]:g}]",
                        "Lock the joint at a position inside its limits.")


def _limit_value(path: Path, sidecar: Sidecar, joint: str, limit: ET.Element | None,
                 key: str) -> tuple[float, Path, str]:
    """A joint limit, from the sidecar if it gives one, else from the URDF's <limit>."""
    override = sidecar.limits.get(joint, {})
    if key in override:
        return override[key], sidecar.path, f"joints.{joint}.{key}"
    element = f"joint[{joint}]/limit/@{key}"
    return _number(path, element, limit.get(key) if limit is not None else None), path, element


# ============================================================================ the model


def build_model(path: Path, root: ET.Element, specs: list[JointSpec],
                locked: Mapping[str, float]) -> pin.Model:
    """The Pinocchio model: continuous joints as unbounded revolute joints, ``locked`` joints
    frozen by ``pinocchio.buildReducedModel``, and the limits of ``specs`` in the model.

    Raises:
        UrdfParseError: Pinocchio cannot build a model from the file.
    """
    continuous = [j for j in root.findall("joint") if j.get("type") == "continuous"]
    try:
        if continuous:
            for joint in continuous:
                joint.set("type", "revolute")
                limit = joint.find("limit")
                if limit is None:
                    limit = ET.SubElement(joint, "limit", {"effort": "0", "velocity": "0"})
                limit.set("lower", "-3.141592653589793")  # replaced by ∓inf below
                limit.set("upper", "3.141592653589793")
            try:
                model = pin.buildModelFromXML(ET.tostring(root, encoding="unicode"))
            finally:
                for joint in continuous:
                    joint.set("type", "continuous")
        else:
            model = pin.buildModelFromUrdf(str(path))
    except (ValueError, RuntimeError) as err:
        raise UrdfParseError(path, "robot", str(path), f"Pinocchio cannot build a model: {err}",
                             "Check the link/joint tree (parents, children, one root).") from err
    if locked:
        q_lock = pin.neutral(model)
        ids = []
        for name, position in locked.items():
            joint_id = model.getJointId(name)
            q_lock[model.idx_qs[joint_id]] = position
            ids.append(joint_id)
        model = pin.buildReducedModel(model, sorted(ids), q_lock)
    if model.nq != model.nv:
        raise UrdfError(path, "robot", model.nq, "configuration and velocity sizes differ",
                        "Use revolute, continuous or prismatic joints only.")
    by_name = {s.name: s for s in specs}
    for joint_id in range(1, model.njoints):
        spec = by_name[model.names[joint_id]]
        iq, iv = model.idx_qs[joint_id], model.idx_vs[joint_id]
        model.lowerPositionLimit[iq] = spec.lower
        model.upperPositionLimit[iq] = spec.upper
        model.velocityLimit[iv] = spec.velocity
        model.effortLimit[iv] = spec.effort
    return model


def check_bodies(path: Path, model: pin.Model, doubtful: Mapping[str, str]) -> None:
    """Judge each moving body as Pinocchio built it (welded links merged into it).

    Raises:
        UrdfError: A moving body is non-physical; names the joint and the links in it.

    Warns:
        UrdfWarning: A link whose own inertia is doubtful but that lies in a valid body or is
            welded to the fixed base.
    """
    links_of: dict[int, list[str]] = {}
    for frame in model.frames:
        if frame.type == pin.FrameType.BODY:
            links_of.setdefault(int(frame.parentJoint), []).append(frame.name)
    for joint_id in range(1, model.njoints):
        body = model.inertias[joint_id]
        problem = _inertia_problem(float(body.mass), np.asarray(body.inertia))
        if problem:
            links = links_of.get(joint_id, [])
            raise UrdfError(
                path, f"joint[{model.names[joint_id]}]", {"links": links, "mass": body.mass},
                f"the body this joint moves (links {', '.join(links)}, merged as Pinocchio "
                f"merges welded links) is not physical: {problem}",
                "Correct the <inertial> of those links: about its centre of mass the inertia "
                "must be positive semi-definite with I1 + I2 >= I3.")
    for link, problem in doubtful.items():
        warnings.warn(f"{path}: link[{link}]/inertial: {problem}; it is welded into a valid "
                      "body (judged after merging), so the model is used as Pinocchio builds it",
                      UrdfWarning, stacklevel=3)


def _singular(m: np.ndarray) -> bool:
    eigenvalues = np.linalg.eigvalsh(m)
    return bool(not np.all(np.isfinite(eigenvalues))
                or eigenvalues[0] <= 1e-12 * max(eigenvalues[-1], 1.0))


def check_mass_matrix(path: Path, mass_matrix: Callable[[np.ndarray], np.ndarray],
                      lower: np.ndarray, upper: np.ndarray, joint_names: Sequence[str],
                      samples: int = 8) -> None:
    """Reject a joint-space mass matrix that is singular at every posture tried.

    It is evaluated at mid-range (0 for an unbounded joint) and, if singular there, at
    ``samples`` random postures inside the limits (unbounded joints in [−π, π]).

    Raises:
        UrdfError: Singular everywhere: a moving joint carries no mass; names the joints whose
            diagonal entry is zero where it can tell.

    Warns:
        UrdfWarning: Singular at mid-range only (e.g. two axes aligned across a massless body).
    """
    finite = np.isfinite(lower) & np.isfinite(upper)
    q_mid = 0.5 * (np.where(finite, lower, 0.0) + np.where(finite, upper, 0.0))
    m_mid = mass_matrix(q_mid)
    if not _singular(m_mid):
        return
    lo = np.where(finite, lower, -np.pi)
    hi = np.where(finite, upper, np.pi)
    rng = np.random.default_rng(0)
    if any(not _singular(mass_matrix(q)) for q in rng.uniform(lo, hi, (samples, len(lo)))):
        warnings.warn(f"{path}: the joint-space mass matrix is singular at mid-range "
                      f"{np.round(q_mid, 4).tolist()} rad but not elsewhere (joint axes line up "
                      "across a massless body there); keep the task away from that posture",
                      UrdfWarning, stacklevel=3)
        return
    scale = max(float(np.max(np.abs(np.diag(m_mid)))), 1e-300)
    massless = [joint_names[i] for i in range(len(joint_names)) if m_mid[i, i] <= 1e-12 * scale]
    named = (f"joints {', '.join(massless)} move no mass" if massless
             else "some combination of joints moves no mass")
    raise UrdfError(path, "robot", np.linalg.eigvalsh(m_mid).tolist(),
                    f"the joint-space mass matrix is singular at every posture tried: {named} "
                    "(an SEA cannot drive a link without inertia)",
                    "Give a link beyond each actuated joint a mass and inertia, or lock those "
                    "joints in the sidecar's [locked].")
