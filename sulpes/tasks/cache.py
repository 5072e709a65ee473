"""A content-keyed, memory-bounded cache of solved joint references.

:func:`~sulpes.tasks.solve_joint_trajectory` solves the IK of a task once per robot, task, time
grid and IK option set in a process and hands the same :class:`~sulpes.tasks.JointTrajectory`
back to every later call with equal content: sweep points, batches, campaign rows and repeated
runs of a study reuse one solve.

The key is a SHA-256 over what the IK reads, not over object identities, so two separately
loaded copies of the same robot share an entry, and any change that could change the result
misses:

* the robot: every joint's type, placement, motion axis and parent, the end-effector frame, its
  parent joint and placement, the end-effector offset, the joint limits and the locked joints
  (inertias, drives and gravity are not read by the IK, so model-mismatch and drive studies
  share the reference of their robot);
* the task: its class and fields (a sampled path also its samples); a task that is not a
  dataclass is keyed by its position, velocity and acceleration at the sample times, its
  breakpoints and its plane;
* the sample times (every bit), and every IK option (seed, tolerances, knot spacing, posture,
  posture weights).

The arrays of a returned trajectory are read-only (``ndarray.flags.writeable`` is False), so no
caller can change what the next one receives; take ``.copy()`` to modify one.

The cache is bounded by the memory its arrays take, least recently used entries first out:
128 MiB by default, set by the environment variable ``SULPES_IK_CACHE_MB`` (0 turns it off) or
:func:`set_limit`.  A 20 s run at a 0.1 ms step holds 200 001 samples × n joints × 3 arrays of
8 bytes: 19 MiB for four joints.  :func:`clear` empties it, :func:`info` reports its use.

**On disk, across processes** (off unless asked for): with ``SULPES_IK_CACHE_DIR`` set to a
folder (``~/.cache/sulpes/ik``, say), each solved reference is also written there as
``<key>.npz`` and later processes load it instead of solving.  The key then also covers the
versions of sulpes, NumPy and Pinocchio and the source of the IK itself, so a file written by
other code never matches.  Files are written to a temporary name and renamed into place (a
reader never sees half a file), read without pickle, and checked against the key they hold;
an unreadable or mismatched file is ignored and replaced.  The folder is kept under
``SULPES_IK_CACHE_DIR_MB`` (default 1024) by removing the least recently used files.  Delete
the folder at any time to empty it.
"""

from __future__ import annotations

import dataclasses
import hashlib
import os
import struct
import tempfile
import threading
import zipfile
from collections import OrderedDict
from collections.abc import Callable
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

from sulpes.model.robot import Robot
from sulpes.tasks.kinds import SampledPathTask, Task
from sulpes.tasks.trajectory import JointTrajectory

__all__ = ["CacheInfo", "cached", "clear", "disk_folder", "enabled", "frozen", "info", "key",
           "lookup", "set_limit", "store"]

KEY_VERSION = b"sulpes-ik-cache/1"
"""Part of every key: changed whenever the IK's results change, so old keys never match."""

_DEFAULT_LIMIT_MB = 128.0


class CacheInfo(NamedTuple):
    """The cache's state: entries, the bytes they hold, the limit, hits and misses."""

    entries: int
    bytes: int
    limit: int
    hits: int
    misses: int


def _limit_from_environment() -> int:
    raw = os.environ.get("SULPES_IK_CACHE_MB", "")
    try:
        megabytes = float(raw) if raw.strip() else _DEFAULT_LIMIT_MB
    except ValueError:
        megabytes = _DEFAULT_LIMIT_MB
    if not np.isfinite(megabytes) or megabytes < 0:
        megabytes = _DEFAULT_LIMIT_MB
    return int(megabytes * 2**20)


_lock = threading.Lock()
_entries: OrderedDict[str, JointTrajectory] = OrderedDict()
_state = {"bytes": 0, "limit": _limit_from_environment(), "hits": 0, "misses": 0}


# ===================================================================== the key


class _Hasher:
    """SHA-256 over typed, length-prefixed items (no two different inputs share a stream)."""

    def __init__(self) -> None:
        self._h = hashlib.sha256(KEY_VERSION)

    def tag(self, text: str) -> None:
        data = text.encode()
        self._h.update(b"s" + struct.pack("<q", len(data)) + data)

    def number(self, value: float) -> None:
        self._h.update(b"f" + struct.pack("<d", float(value)))

    def array(self, value: Any) -> None:
        arr = np.ascontiguousarray(np.asarray(value, dtype=float))
        self._h.update(b"a" + struct.pack("<q", arr.ndim)
                       + struct.pack(f"<{arr.ndim}q", *arr.shape) + arr.tobytes())

    def optional_array(self, value: Any) -> None:
        if value is None:
            self.tag("none")
        else:
            self.array(value)

    def value(self, value: Any) -> None:
        """Plain values of a dataclass field: numbers, strings, booleans, sequences, mappings."""
        if isinstance(value, bool) or value is None:
            self.tag(repr(value))
        elif isinstance(value, (int, float, np.floating, np.integer)):
            self.number(float(value))
        elif isinstance(value, str):
            self.tag("str:" + value)
        elif isinstance(value, np.ndarray):
            self.array(value)
        elif isinstance(value, (list, tuple)):
            self.tag(f"seq{len(value)}")
            for item in value:
                self.value(item)
        elif isinstance(value, dict):
            self.tag(f"map{len(value)}")
            for name in sorted(value):
                self.tag(str(name))
                self.value(value[name])
        else:
            raise TypeError(type(value).__name__)

    def hexdigest(self) -> str:
        return self._h.hexdigest()


def _hash_robot(h: _Hasher, robot: Robot) -> None:
    model = robot.model
    h.tag(f"robot nq={model.nq} nv={model.nv} joints={model.njoints}")
    h.array(np.asarray(model.parents, dtype=float))
    for index in range(1, model.njoints):
        joint = model.joints[index]
        h.tag(joint.shortname())
        placement = model.jointPlacements[index]
        h.array(placement.rotation)
        h.array(placement.translation)
        data = joint.createData()
        neutral = np.zeros(joint.nq)
        if joint.nq == 2:  # an unbounded revolute joint: (cos, sin)
            neutral[0] = 1.0
        joint.calc(data, neutral)
        h.array(np.asarray(data.S))  # the motion axis
    frame = model.frames[robot.end_effector_frame_id]
    h.tag(f"frame parent={int(frame.parentJoint)}")
    h.array(frame.placement.rotation)
    h.array(frame.placement.translation)
    h.tag(robot.end_effector_frame)
    h.array(robot.end_effector_offset)
    h.array(robot.position_lower)
    h.array(robot.position_upper)
    h.value({str(k): float(v) for k, v in robot.locked.items()})


def _hash_task(h: _Hasher, task: Task, times: np.ndarray) -> None:
    cls = type(task)
    h.tag(f"task {cls.__module__}.{cls.__qualname__}")
    if dataclasses.is_dataclass(task):
        try:
            for item in dataclasses.fields(task):
                h.tag(item.name)
                h.value(getattr(task, item.name))
            if isinstance(task, SampledPathTask):  # its samples, not only its file's name
                h.array(task.sample_times)
                h.array(task.sample_points)
            return
        except TypeError:
            h.tag("by value")
    # Any other task: what the IK reads of it.
    h.array(task.position(times))
    h.array(task.velocity(times))
    h.array(task.acceleration(times))
    h.array(task.breakpoints(float(times[0]), float(times[-1])) if len(times) else [])
    h.array(task.plane)
    h.array(task.origin)
    h.tag(f"planar={bool(task.planar)}")


def key(robot: Robot, task: Task, times: np.ndarray, options: dict[str, Any]) -> str:
    """The content key of one IK solve: a SHA-256 hex digest (see the module's docstring)."""
    h = _Hasher()
    _hash_robot(h, robot)
    times = np.asarray(times, dtype=float)
    _hash_task(h, task, times)
    h.tag("times")
    h.array(times)
    for name in sorted(options):
        h.tag("option " + name)
        value = options[name]
        if value is None or isinstance(value, np.ndarray) or (
                isinstance(value, (list, tuple)) and not isinstance(value, str)):
            h.optional_array(value)
        else:
            h.number(float(value))
    return h.hexdigest()


# ===================================================================== the store


def _size(trajectory: JointTrajectory) -> int:
    return int(sum(a.nbytes for a in (trajectory.t, trajectory.theta, trajectory.dtheta,
                                      trajectory.ddtheta)))


def frozen(trajectory: JointTrajectory, owned: bool = False) -> JointTrajectory:
    """``trajectory`` with read-only arrays.

    Each array becomes a read-only view of a read-only array (a view of a read-only array
    cannot be made writeable again).  The times are always copied (they are often the caller's
    own array); with ``owned`` the other arrays, which no one else holds, are not.
    """
    arrays = []
    for index, a in enumerate((trajectory.t, trajectory.theta, trajectory.dtheta,
                               trajectory.ddtheta)):
        if a.flags.writeable or a.base is None or a.base.flags.writeable:
            base = a if owned and index > 0 and a.base is None and a.dtype == float \
                else np.array(a, dtype=float)
            base.flags.writeable = False
            a = base.view()
        arrays.append(a)
    return type(trajectory)(t=arrays[0], theta=arrays[1], dtheta=arrays[2], ddtheta=arrays[3])


def lookup(digest: str) -> JointTrajectory | None:
    """The cached trajectory of key ``digest``, or None (counted as a hit or a miss)."""
    with _lock:
        found = _entries.get(digest)
        if found is None:
            _state["misses"] += 1
            return None
        _entries.move_to_end(digest)
        _state["hits"] += 1
        return found


def store(digest: str, trajectory: JointTrajectory, owned: bool = False) -> JointTrajectory:
    """Keep ``trajectory`` (made read-only, see :func:`frozen`) under ``digest``; returns the
    read-only one."""
    trajectory = frozen(trajectory, owned)
    size = _size(trajectory)
    with _lock:
        if size > _state["limit"]:
            return trajectory
        old = _entries.pop(digest, None)
        if old is not None:
            _state["bytes"] -= _size(old)
        _entries[digest] = trajectory
        _state["bytes"] += size
        _evict()
    return trajectory


def _evict() -> None:
    while _entries and _state["bytes"] > _state["limit"]:
        _, old = _entries.popitem(last=False)
        _state["bytes"] -= _size(old)


def enabled() -> bool:
    """Whether the cache keeps anything: in memory (its limit is above zero) or on disk."""
    return _state["limit"] > 0 or disk_folder() is not None


def set_limit(megabytes: float) -> None:
    """Bound the cache to ``megabytes`` MiB of arrays (0 turns it off), evicting at once."""
    if not (isinstance(megabytes, (int, float)) and np.isfinite(megabytes) and megabytes >= 0):
        from sulpes.errors import ConfigError

        raise ConfigError("ik cache limit", megabytes, "must be a finite number of MiB >= 0",
                          "Give 0 to turn the cache off.")
    with _lock:
        _state["limit"] = int(megabytes * 2**20)
        _evict()


def clear() -> None:
    """Empty the cache and reset its counters."""
    with _lock:
        _entries.clear()
        _state.update(bytes=0, hits=0, misses=0)


def info() -> CacheInfo:
    """Entries, bytes held, the limit [bytes], hits and misses since the last :func:`clear`."""
    with _lock:
        return CacheInfo(len(_entries), _state["bytes"], _state["limit"], _state["hits"],
                         _state["misses"])


def cached(digest: str | None, solve: Callable[[], JointTrajectory]) -> JointTrajectory:
    """The trajectory under ``digest`` if cached (in memory, then on disk), else ``solve()``'s,
    stored (read-only); ``solve`` must return arrays that no one else holds, but its times."""
    if digest is None:
        return frozen(solve(), owned=True)
    found = lookup(digest)
    if found is not None:
        return found
    folder = disk_folder()
    if folder is not None:
        loaded = _load(folder, digest)
        if loaded is not None:
            return store(digest, loaded, owned=True)
    trajectory = store(digest, solve(), owned=True)
    if folder is not None:
        _save(folder, digest, trajectory)
    return trajectory


# ===================================================================== on disk


def disk_folder() -> Path | None:
    """The folder of the disk cache (``SULPES_IK_CACHE_DIR``), or None when it is off."""
    raw = os.environ.get("SULPES_IK_CACHE_DIR", "").strip()
    return Path(raw).expanduser() if raw else None


def _disk_limit() -> int:
    try:
        megabytes = float(os.environ.get("SULPES_IK_CACHE_DIR_MB", "") or 1024.0)
    except ValueError:
        megabytes = 1024.0
    return int(max(megabytes, 0.0) * 2**20)


def _disk_key(digest: str) -> str:
    """``digest`` made specific to this code and its libraries (a file name)."""
    return hashlib.sha256((_code_version() + digest).encode()).hexdigest()


_CODE_VERSION: list[str] = []


def _code_version() -> str:
    if not _CODE_VERSION:
        import importlib.metadata

        import pinocchio

        h = hashlib.sha256(KEY_VERSION)
        try:
            h.update(importlib.metadata.version("sulpes").encode())
        except importlib.metadata.PackageNotFoundError:
            h.update(b"sulpes ?")
        h.update(f"numpy {np.__version__} pinocchio {pinocchio.__version__}".encode())
        here = Path(__file__).parent
        for path in sorted(here.glob("*.py")):  # every module of sulpes.tasks
            h.update(path.read_bytes())
        _CODE_VERSION.append(h.hexdigest())
    return _CODE_VERSION[0]


def _load(folder: Path, digest: str) -> JointTrajectory | None:
    name = _disk_key(digest)
    path = folder / f"{name}.npz"
    try:
        with np.load(path, allow_pickle=False) as data:
            if str(data["key"]) != name:
                return None
            arrays = [np.array(data[k], dtype=float) for k in ("t", "theta", "dtheta",
                                                              "ddtheta")]
        os.utime(path)  # recently used
    except (OSError, KeyError, ValueError, EOFError, zipfile.BadZipFile):
        return None
    t, theta, dtheta, ddtheta = arrays
    if t.ndim != 1 or any(a.shape != (len(t), theta.shape[-1]) or a.ndim != 2
                          for a in (theta, dtheta, ddtheta)):
        return None
    return JointTrajectory(t=t, theta=theta, dtheta=dtheta, ddtheta=ddtheta)


def _save(folder: Path, digest: str, trajectory: JointTrajectory) -> None:
    """Write atomically (a temporary file renamed into place); a failure only skips it."""
    name = _disk_key(digest)
    try:
        folder.mkdir(parents=True, exist_ok=True)
        handle, temporary = tempfile.mkstemp(dir=folder, prefix=f".{name}.", suffix=".tmp")
        try:
            with os.fdopen(handle, "wb") as stream:
                np.savez(stream, key=np.array(name), t=trajectory.t, theta=trajectory.theta,
                         dtheta=trajectory.dtheta, ddtheta=trajectory.ddtheta)
            os.replace(temporary, folder / f"{name}.npz")
        finally:
            if os.path.exists(temporary):
                os.remove(temporary)
        _trim(folder)
    except OSError:
        return


def _trim(folder: Path) -> None:
    """Remove the least recently used files beyond ``SULPES_IK_CACHE_DIR_MB``."""
    files = []
    for path in folder.glob("*.npz"):
        try:
            stat = path.stat()
        except OSError:
            continue
        files.append((stat.st_mtime, stat.st_size, path))
    total = sum(size for _, size, _ in files)
    limit = _disk_limit()
    for _, size, path in sorted(files, key=lambda f: f[0]):
        if total <= limit:
            break
        try:
            path.unlink()
        except OSError:
            continue
        total -= size
