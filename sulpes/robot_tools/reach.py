"""The Pinocchio model of a URDF with a sidecar's locks, and the reach of its task point over
postures sampled inside the joint limits.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from sulpes.model.sidecar import Sidecar
from sulpes.model.urdf_checks import JointSpec, build_model
from sulpes.robot_tools.tree import _Joint, _Tree

__all__ = ["REACH_SAMPLES", "frame_positions", "reach_range"]


REACH_SAMPLES = 20000
"""Random postures inside the joint limits sampled for the reach (plus mid-range and, for up to
ten joints, every corner of the limits)."""
_UNBOUNDED = math.pi
"""Half-range sampled for a joint without a usable range (a continuous joint, or limits 0..0)."""


def _sample_range(joint: _Joint, override: Mapping[str, float]) -> tuple[float, float, str]:
    """(lower, upper, note) sampled for a joint: its limits, or ±π where it has none."""
    lower = override.get("lower", None if joint.unbounded else joint.lower)
    upper = override.get("upper", None if joint.unbounded else joint.upper)
    if lower is not None and upper is not None and lower < upper:
        return lower, upper, ""
    note = "continuous" if joint.unbounded and lower is None else "no usable range"
    return -_UNBOUNDED, _UNBOUNDED, note


def _model(tree: _Tree, sidecar: Sidecar) -> tuple[pin.Model, np.ndarray, np.ndarray]:
    """The Pinocchio model with the sidecar's locked joints frozen, and the range sampled for
    each of its joints (lower, upper), shape (nq,) each."""
    specs = []
    for name in tree.movable:
        if name in sidecar.locked:
            continue
        lower, upper, _ = _sample_range(tree.joints[name], sidecar.limits.get(name, {}))
        specs.append(JointSpec(name, tree.joints[name].kind, lower, upper, 1.0, 1.0))
    model = build_model(tree.path, tree.root, specs, sidecar.locked)
    return model, model.lowerPositionLimit.copy(), model.upperPositionLimit.copy()


def _postures(lower: np.ndarray, upper: np.ndarray, count: int, seed: int) -> np.ndarray:
    """Mid-range, every corner of the limits (up to ten joints) and ``count`` random postures
    inside them, shape (N, n)."""
    n = len(lower)
    rows = [0.5 * (lower + upper)[None, :]]
    if n <= 10:
        corners = (np.arange(2 ** n)[:, None] >> np.arange(n)[None, :]) & 1
        rows.append(np.where(corners == 1, upper, lower))
    rows.append(np.random.default_rng(seed).uniform(lower, upper, size=(count, n)))
    return np.vstack(rows)


def _rotations(axis: np.ndarray, angle: np.ndarray) -> np.ndarray:
    """Rotation matrices about unit ``axis`` by each ``angle`` (Rodrigues), shape (N, 3, 3)."""
    k = np.array([[0.0, -axis[2], axis[1]], [axis[2], 0.0, -axis[0]], [-axis[1], axis[0], 0.0]])
    s, c = np.sin(angle)[:, None, None], np.cos(angle)[:, None, None]
    return np.eye(3)[None] + s * k + (1.0 - c) * (k @ k)


def _frame_positions_loop(model: pin.Model, frame_id: int, q: np.ndarray,
                          offset: np.ndarray) -> np.ndarray:
    data = model.createData()
    out = np.empty((len(q), 3))
    for i, row in enumerate(q):
        pin.forwardKinematics(model, data, row)
        out[i] = pin.updateFramePlacement(model, data, frame_id).act(offset)
    return out


def frame_positions(model: pin.Model, frame_id: int, q: np.ndarray,
                    offset: Sequence[float] | np.ndarray = (0.0, 0.0, 0.0)) -> np.ndarray:
    """World position of the point ``offset`` [m] of frame ``frame_id`` at every posture of ``q``
    (N, nq), shape (N, 3) [m].

    Forward kinematics vectorised over the postures, from Pinocchio's joint placements and
    joint motion subspaces; checked against ``pinocchio.forwardKinematics`` on the first
    postures (any joint that is not a plain revolute or prismatic one falls back to it).
    """
    q = np.atleast_2d(np.asarray(q, dtype=float))
    point = np.asarray(offset, dtype=float).reshape(3)
    data = model.createData()
    pin.forwardKinematics(model, data, pin.neutral(model))
    frame = model.frames[frame_id]
    chain = []
    joint = int(frame.parentJoint)
    while joint > 0:
        chain.append(joint)
        joint = int(model.parents[joint])
    rot = np.broadcast_to(np.eye(3), (len(q), 3, 3)).copy()
    pos = np.zeros((len(q), 3))
    for joint in reversed(chain):
        placement = model.jointPlacements[joint]
        pos = pos + rot @ placement.translation
        rot = rot @ placement.rotation
        try:
            motion = np.asarray(data.joints[joint].S, dtype=float).reshape(6, -1)
        except (AttributeError, TypeError, ValueError):
            return _frame_positions_loop(model, frame_id, q, point)
        if motion.shape[1] != 1 or model.nqs[joint] != 1:
            return _frame_positions_loop(model, frame_id, q, point)
        linear, angular = motion[:3, 0], motion[3:, 0]
        angle = q[:, model.idx_qs[joint]]
        if np.linalg.norm(linear) == 0.0 and abs(np.linalg.norm(angular) - 1.0) < 1e-12:
            rot = rot @ _rotations(angular, angle)
        elif np.linalg.norm(angular) == 0.0:
            pos = pos + (rot @ linear) * angle[:, None]
        else:
            return _frame_positions_loop(model, frame_id, q, point)
    out = pos + rot @ frame.placement.act(point)
    check = _frame_positions_loop(model, frame_id, q[:3], point)
    if not np.allclose(out[:3], check, rtol=0.0, atol=1e-9):
        return _frame_positions_loop(model, frame_id, q, point)
    return out


@dataclass(frozen=True)
class _Reach:
    tip: str
    offset: np.ndarray
    joints: tuple[str, ...]
    """The moving joints on the tip's chain."""
    origin_joint: str
    origin: np.ndarray
    lowest: float
    highest: float
    samples: int
    plane: tuple[np.ndarray, float] | None
    """(normal, offset) where every sampled tip position lies in one plane."""
    sampled_wide: tuple[str, ...]
    """Joints sampled over ±π (continuous, or without a usable range), with the reason."""


def reach_range(model: pin.Model, frame: str, lower: np.ndarray, upper: np.ndarray,
                samples: int = REACH_SAMPLES, seed: int = 0,
                offset: Sequence[float] | np.ndarray = (0.0, 0.0, 0.0)
                ) -> tuple[float, float, np.ndarray, np.ndarray]:
    """(min, max) distance [m] of the point ``offset`` of ``frame`` from the origin of the first
    moving joint of its chain, over postures sampled inside ``lower``…``upper``; that origin
    (3,) [m]; and every sampled position of the point (N, 3) [m]."""
    frame_id = model.getFrameId(frame)
    joint = int(model.frames[frame_id].parentJoint)
    first = joint
    while joint > 0:
        first, joint = joint, int(model.parents[joint])
    if first == 0:
        origin = np.zeros(3)
    else:
        parent = int(model.parents[first])
        data = model.createData()
        pin.forwardKinematics(model, data, pin.neutral(model))
        origin = (data.oMi[parent] * model.jointPlacements[first]).translation.copy()
    points = frame_positions(model, frame_id, _postures(lower, upper, samples, seed), offset)
    distances = np.linalg.norm(points - origin, axis=1)
    return float(distances.min()), float(distances.max()), origin, points


def _plane_of(points: np.ndarray) -> tuple[np.ndarray, float] | None:
    centred = points - points.mean(axis=0)
    _, sigma, vt = np.linalg.svd(centred, full_matrices=False)
    if sigma[0] == 0.0 or sigma[-1] > 1e-9 * sigma[0]:
        return None
    normal = vt[-1]
    if normal[np.argmax(np.abs(normal))] > 0:
        normal = -normal
    normal = np.where(np.abs(normal) < 1e-12, 0.0, normal) + 0.0
    return normal, float(normal @ points.mean(axis=0))


def _reach(tree: _Tree, sidecar: Sidecar, tip: str,
           offset: Sequence[float] | np.ndarray = (0.0, 0.0, 0.0)) -> _Reach:
    model, lower, upper = _model(tree, sidecar)
    low, high, origin, points = reach_range(model, tip, lower, upper, offset=offset)
    frame_joint = int(model.frames[model.getFrameId(tip)].parentJoint)
    joints = []
    joint = frame_joint
    while joint > 0:
        joints.append(model.names[joint])
        joint = int(model.parents[joint])
    joints.reverse()
    notes = {j: _sample_range(tree.joints[j], sidecar.limits.get(j, {}))[2] for j in joints}
    wide = tuple(f"{j} ({note})" for j, note in notes.items() if note)
    return _Reach(tip=tip, offset=np.asarray(offset, dtype=float), joints=tuple(joints),
                  origin_joint=joints[0] if joints else "", origin=origin, lowest=low,
                  highest=high, samples=len(points),
                  plane=_plane_of(points) if joints else None, sampled_wide=wide)
