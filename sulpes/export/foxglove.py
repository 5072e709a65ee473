"""A run as MCAP for Foxglove and PlotJuggler: JSON messages with JSON schemas on
``/sulpes/signals``, ``/sulpes/task``, ``/tf`` and ``/sulpes/arm`` (the channels are
:mod:`sulpes.export`'s), with the link poses by Pinocchio forward kinematics.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from sulpes.errors import ResultFileError
from sulpes.export.units import _units
from sulpes.sim.result import SimulationResult

__all__ = ["MAX_POSE_RATE_HZ", "link_poses", "quaternions_xyzw"]

MAX_POSE_RATE_HZ = 100.0
"""The most messages per second of simulated time on ``/tf`` and ``/sulpes/arm``."""

_WORLD = "world"
_TASK_POINTS = 2000  # at most this many points per path line on /sulpes/task


def _time(ns: int) -> dict[str, int]:
    sec, nsec = divmod(int(ns), 1_000_000_000)
    return {"sec": sec, "nsec": nsec}


def _ns(t: np.ndarray) -> np.ndarray:
    return np.rint(np.asarray(t, dtype=float) * 1e9).astype(np.int64)


def _json_rows(values: np.ndarray) -> list[list[Any]]:
    """Rows of a 2-D float array as lists, non-finite values as None (JSON null)."""
    rows: list[list[Any]] = values.tolist()
    bad = ~np.isfinite(values)
    for i, j in zip(*np.nonzero(bad), strict=True):
        rows[i][j] = None
    return rows


def _dump(message: dict[str, Any]) -> bytes:
    return json.dumps(message, separators=(",", ":"), allow_nan=False).encode("utf-8")


# JSON schemas, with the field layout of Foxglove's well-known schemas
# (https://docs.foxglove.dev/docs/visualization/message-schemas); only the fields sulpes
# writes are listed.
def _obj(title: str | None = None, **properties: Any) -> dict[str, Any]:
    schema: dict[str, Any] = {"type": "object", "properties": properties}
    if title is not None:
        schema["title"] = title
    return schema


_NUMBER = {"type": "number"}
_TIME = _obj("time", sec={"type": "integer", "minimum": 0},
             nsec={"type": "integer", "minimum": 0, "maximum": 999_999_999})
_VECTOR3 = _obj("foxglove.Vector3", x=_NUMBER, y=_NUMBER, z=_NUMBER)
_POINT3 = _obj("foxglove.Point3", x=_NUMBER, y=_NUMBER, z=_NUMBER)
_QUATERNION = _obj("foxglove.Quaternion", x=_NUMBER, y=_NUMBER, z=_NUMBER, w=_NUMBER)
_POSE = _obj("foxglove.Pose", position=_VECTOR3, orientation=_QUATERNION)
_COLOR = _obj("foxglove.Color", r=_NUMBER, g=_NUMBER, b=_NUMBER, a=_NUMBER)
_FRAME_TRANSFORMS = _obj("foxglove.FrameTransforms", transforms={
    "type": "array", "items": _obj(
        "foxglove.FrameTransform", timestamp=_TIME, parent_frame_id={"type": "string"},
        child_frame_id={"type": "string"}, translation=_VECTOR3, rotation=_QUATERNION)})
_LINE = _obj("foxglove.LinePrimitive",
             type={"title": "foxglove.LineType", "description": "0 LINE_STRIP, 1 LINE_LOOP, "
                   "2 LINE_LIST", "oneOf": [{"title": t, "const": i} for i, t in
                                            enumerate(("LINE_STRIP", "LINE_LOOP", "LINE_LIST"))]},
             pose=_POSE, thickness=_NUMBER, scale_invariant={"type": "boolean"},
             points={"type": "array", "items": _POINT3}, color=_COLOR,
             colors={"type": "array", "items": _COLOR},
             indices={"type": "array", "items": {"type": "integer", "minimum": 0}})
_SPHERE = _obj("foxglove.SpherePrimitive", pose=_POSE, size=_VECTOR3, color=_COLOR)
_SCENE_UPDATE = _obj("foxglove.SceneUpdate", deletions={"type": "array", "items": _obj(
    "foxglove.SceneEntityDeletion", timestamp=_TIME, type={"type": "integer"},
    id={"type": "string"})}, entities={"type": "array", "items": _obj(
        "foxglove.SceneEntity", timestamp=_TIME, frame_id={"type": "string"},
        id={"type": "string"}, lifetime=_obj("duration", sec={"type": "integer"},
                                             nsec={"type": "integer"}),
        frame_locked={"type": "boolean"},
        metadata={"type": "array", "items": _obj("foxglove.KeyValuePair",
                                                 key={"type": "string"},
                                                 value={"type": "string"})},
        lines={"type": "array", "items": _LINE},
        spheres={"type": "array", "items": _SPHERE})})

_IDENTITY_POSE = {"position": {"x": 0.0, "y": 0.0, "z": 0.0},
                  "orientation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}}


def _signals_schema(units: dict[str, str]) -> dict[str, Any]:
    props: dict[str, Any] = {"timestamp": _TIME}
    for name, unit in units.items():
        props[name] = {"type": ["number", "null"],
                       "description": f"[{unit}]" if unit else "controller diagnostic"}
    schema = _obj("sulpes.Signals", **props)
    schema["description"] = ("One logged sample of a sulpes run; fields are named as the "
                             "columns of SimulationResult.to_table(), units in the names; "
                             "null where the value is NaN or infinite.")
    return schema


def quaternions_xyzw(rotations: np.ndarray) -> np.ndarray:
    """Unit quaternions (x, y, z, w), w ≥ 0, of rotation matrices (..., 3, 3), vectorised."""
    r = np.asarray(rotations, dtype=float)
    shape = r.shape[:-2]
    r = r.reshape(-1, 3, 3)
    r00, r11, r22 = r[:, 0, 0], r[:, 1, 1], r[:, 2, 2]
    traces = np.stack([1 + r00 + r11 + r22, 1 + r00 - r11 - r22, 1 - r00 + r11 - r22,
                       1 - r00 - r11 + r22], axis=1)
    pick = np.argmax(traces, axis=1)
    s = 2.0 * np.sqrt(np.maximum(traces[np.arange(len(r)), pick], 1e-300))
    d21, d02, d10 = r[:, 2, 1] - r[:, 1, 2], r[:, 0, 2] - r[:, 2, 0], r[:, 1, 0] - r[:, 0, 1]
    s01, s02, s12 = r[:, 0, 1] + r[:, 1, 0], r[:, 0, 2] + r[:, 2, 0], r[:, 1, 2] + r[:, 2, 1]
    q = np.empty((len(r), 4))  # x, y, z, w
    candidates = (
        np.stack([d21, d02, d10, s * s / 4], axis=1),   # w largest
        np.stack([s * s / 4, s01, s02, d21], axis=1),   # x largest
        np.stack([s01, s * s / 4, s12, d02], axis=1),   # y largest
        np.stack([s02, s12, s * s / 4, d10], axis=1),   # z largest
    )
    for k, cand in enumerate(candidates):
        rows = pick == k
        q[rows] = cand[rows] / s[rows, None]
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    q[q[:, 3] < 0] *= -1.0
    return q.reshape(*shape, 4)


def _robot_of(result: SimulationResult) -> Any:
    """The run's robot, reloaded as ``sulpes animate`` does."""
    from sulpes.model.robot import load_robot

    robot_meta = result.metadata.get("robot", {})
    if not isinstance(robot_meta, dict) or "path" not in robot_meta:
        raise ResultFileError("the result's metadata names no robot (metadata['robot']['path'])"
                              "; export it as csv or parquet, or run it again with sulpes.")
    config = result.metadata.get("config", {}).get("robot", {})
    ee = robot_meta.get("end_effector", {})
    return load_robot(robot_meta["path"], sea=config.get("sea"), end_effector=ee.get("frame"),
                      end_effector_offset=ee.get("offset"))


def link_poses(robot: Any, theta_link: np.ndarray) -> tuple[list[str], np.ndarray, np.ndarray,
                                                             np.ndarray]:
    """World poses of the robot's links (its URDF links but one named ``world``, and the task
    point) and joints.

    Returns:
        (frame names, positions (N, F, 3) [m], quaternions (N, F, 4) as x y z w, joint
        origins (N, J + 1, 3) [m] with the world origin first), for the N rows of
        ``theta_link`` (N, n).
    """
    import pinocchio as pin

    model = robot.model
    data = model.createData()
    # A URDF's root link is often called "world" itself; it is the world frame, not a child.
    ids = [i for i, f in enumerate(model.frames)
           if (f.type == pin.FrameType.BODY or i == robot.end_effector_frame_id)
           and f.name != _WORLD]
    names = [model.frames[i].name for i in ids]
    q = np.ascontiguousarray(theta_link, dtype=float)
    positions = np.empty((len(q), len(ids), 3))
    rotations = np.empty((len(q), len(ids), 3, 3))
    joints = np.zeros((len(q), model.njoints, 3))
    for k, qk in enumerate(q):
        pin.framesForwardKinematics(model, data, qk)
        for m, i in enumerate(ids):
            placement = data.oMf[i]
            positions[k, m] = placement.translation
            rotations[k, m] = placement.rotation
        for j in range(1, model.njoints):
            joints[k, j] = data.oMi[j].translation
    return names, positions, quaternions_xyzw(rotations), joints


def _pose_rows(result: SimulationResult) -> np.ndarray:
    """Indices of the samples that get a /tf message: at most MAX_POSE_RATE_HZ."""
    n = len(result.t)
    if n < 2:
        return np.arange(n)
    spacing = float(np.median(np.diff(result.t)))
    every = max(1, math.ceil(1.0 / (MAX_POSE_RATE_HZ * spacing) - 1e-9)) if spacing > 0 else 1
    return np.arange(0, n, every)


def _line(kind: int, points: np.ndarray, color: tuple[float, float, float, float],
          thickness: float) -> dict[str, Any]:
    finite = points[np.all(np.isfinite(points), axis=1)]
    return {"type": kind, "pose": _IDENTITY_POSE, "thickness": thickness,
            "scale_invariant": False,
            "points": [{"x": x, "y": y, "z": z} for x, y, z in finite.tolist()],
            "color": dict(zip("rgba", color, strict=True)), "colors": [], "indices": []}


def _entity(stamp: dict[str, int], entity_id: str, **primitives: Any) -> dict[str, Any]:
    return {"timestamp": stamp, "frame_id": _WORLD, "id": entity_id,
            "lifetime": {"sec": 0, "nsec": 0}, "frame_locked": False, "metadata": [],
            **primitives}


def _write_mcap(result: SimulationResult, path: Path) -> None:
    from mcap.writer import Writer

    robot = _robot_of(result)
    table = result.to_table()
    units = _units(table)
    del units["t_s"]
    names = list(units)
    stamps = _ns(result.t)
    values = np.column_stack([np.asarray(table[n], dtype=float) for n in names]) \
        if names else np.empty((len(stamps), 0))
    rows = _json_rows(values)
    t_s = np.asarray(result.t, dtype=float).tolist()
    integer = {n for n in names if np.issubdtype(np.asarray(table[n]).dtype, np.integer)}

    pose_rows = _pose_rows(result)
    frames, positions, quats, joints = link_poses(robot, np.asarray(result.theta_link)[pose_rows])
    parents = list(robot.model.parents)
    ee_frame = robot.model.frames[robot.end_effector_frame_id]
    segments = [(parents[j], j) for j in range(1, robot.model.njoints)]
    ee_index = frames.index(ee_frame.name)

    version = result.metadata.get("versions", {}).get("sulpes", "unknown")
    with open(path, "wb") as stream:
        writer = Writer(stream)
        writer.start(profile="", library=f"sulpes {version}")

        def channel(topic: str, schema: dict[str, Any]) -> int:
            schema_id = writer.register_schema(name=schema["title"], encoding="jsonschema",
                                               data=json.dumps(schema).encode("utf-8"))
            return int(writer.register_channel(topic=topic, message_encoding="json",
                                               schema_id=schema_id))

        signals = channel("/sulpes/signals", _signals_schema(dict(units, t_s="s")))
        task = channel("/sulpes/task", _SCENE_UPDATE)
        tf = channel("/tf", _FRAME_TRANSFORMS)
        arm = channel("/sulpes/arm", _SCENE_UPDATE)
        writer.add_metadata("sulpes", {
            "metadata": json.dumps(result.metadata, sort_keys=True, default=str),
            "units": json.dumps(units)})

        first = int(stamps[0]) if len(stamps) else 0
        step = max(1, math.ceil(len(result.t) / _TASK_POINTS))
        path_lines = {"desired_path": (np.asarray(result.p_desired)[::step], (0.1, 0.8, 0.2, 1.0)),
                      "hand_path": (np.asarray(result.p_endpoint)[::step], (0.9, 0.5, 0.1, 0.8))}
        scene = {"deletions": [], "entities": [
            _entity(_time(first), key, lines=[_line(0, points, color, 0.004)], spheres=[])
            for key, (points, color) in path_lines.items()]}
        writer.add_message(task, log_time=first, publish_time=first, sequence=0,
                           data=_dump(scene))

        for k, (stamp, row) in enumerate(zip(stamps.tolist(), rows, strict=True)):
            message: dict[str, Any] = {"timestamp": _time(stamp), "t_s": t_s[k]}
            message.update(zip(names, row, strict=True))
            for n in integer:
                if message[n] is not None:
                    message[n] = int(message[n])
            writer.add_message(signals, log_time=stamp, publish_time=stamp, sequence=k,
                               data=_dump(message))

        pos_rows, quat_rows, joint_rows = positions.tolist(), quats.tolist(), joints.tolist()
        for m, k in enumerate(pose_rows.tolist()):
            stamp = int(stamps[k])
            when = _time(stamp)
            transforms = [
                {"timestamp": when, "parent_frame_id": _WORLD, "child_frame_id": frame,
                 "translation": dict(zip("xyz", pos_rows[m][f], strict=True)),
                 "rotation": dict(zip("xyzw", quat_rows[m][f], strict=True))}
                for f, frame in enumerate(frames)]
            writer.add_message(tf, log_time=stamp, publish_time=stamp, sequence=m,
                               data=_dump({"transforms": transforms}))
            origins = np.asarray(joint_rows[m])
            hand = positions[m, ee_index]
            ends = [origins[a] for pair in segments for a in pair]
            ends += [origins[ee_frame.parentJoint], hand]
            spheres = [{"pose": {"position": dict(zip("xyz", p.tolist(), strict=True)),
                                 "orientation": _IDENTITY_POSE["orientation"]},
                        "size": {"x": 0.05, "y": 0.05, "z": 0.05},
                        "color": {"r": 0.2, "g": 0.4, "b": 0.9, "a": 1.0}}
                       for p in [*origins[1:], hand]]
            body = {"deletions": [], "entities": [_entity(
                when, "arm", lines=[_line(2, np.asarray(ends), (0.8, 0.8, 0.8, 1.0), 0.03)],
                spheres=spheres)]}
            writer.add_message(arm, log_time=stamp, publish_time=stamp, sequence=m,
                               data=_dump(body))
        writer.finish()
