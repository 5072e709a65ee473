"""The SEA sidecar: a TOML file with what a URDF not written for sulpes lacks.

Tables (see ``docs/urdf.md``): ``[joints.NAME]`` (the five drive numbers, optionally the
joint's end stops ``end_stop_stiffness`` [N·m/rad] and ``end_stop_damping`` [N·m·s/rad] with
them, and optional limits that replace the URDF's), ``[end_effector]`` (the task point),
``[locked]`` (joints frozen at a position [rad] or [m]) and ``package_dirs`` (folders searched
for ``package://`` URIs, relative to the sidecar).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import tomllib

from sulpes.errors import SeaDriveError, did_you_mean
from sulpes.model.sea import (
    END_STOP_ATTRIBUTES,
    SEA_ATTRIBUTES,
    SeaDrive,
    drive_hint,
    drive_problem,
)

__all__ = ["LIMIT_KEYS", "Sidecar", "read_sidecar"]

LIMIT_KEYS = ("lower", "upper", "velocity", "effort")
"""Joint-limit keys a ``[joints.NAME]`` table may give [rad or m, rad/s or m/s, N·m or N]."""
_TOP_KEYS = ("joints", "end_effector", "locked", "package_dirs")


@dataclass
class Sidecar:
    """A parsed sidecar (empty when a URDF has none)."""

    path: Path = Path("<none>")
    drives: dict[str, SeaDrive] = field(default_factory=dict)
    limits: dict[str, dict[str, float]] = field(default_factory=dict)
    """Limits that replace the URDF's, by joint, then by :data:`LIMIT_KEYS` key."""
    end_effector: tuple[str, np.ndarray] | None = None
    locked: dict[str, float] = field(default_factory=dict)
    """Joints frozen at a position [rad] (or [m] for a prismatic joint)."""
    package_dirs: list[Path] = field(default_factory=list)
    """Folders searched first for ``package://NAME/...`` URIs (absolute)."""


def _number(path: Path, key: str, raw: Any, hint: str) -> float:
    if isinstance(raw, bool) or not isinstance(raw, (int, float)) or not math.isfinite(raw):
        raise SeaDriveError(path, key, raw, "must be a finite number", hint)
    return float(raw)


def read_sidecar(path: Path) -> Sidecar:
    """Parse a sidecar TOML file.

    Raises:
        SeaDriveError: The file cannot be read, is not TOML, or a key or value is invalid; the
            message names the file and the key.
    """
    try:
        document = tomllib.loads(path.read_text())
    except OSError as err:
        raise SeaDriveError(path, "file", str(path), f"cannot be read: {err.strerror}",
                            "Check the --sea path.") from err
    except UnicodeDecodeError as err:
        raise SeaDriveError(path, "file", str(path), f"is not UTF-8 text ({err.reason} at byte "
                            f"{err.start})", "Save the sidecar as UTF-8.") from err
    except tomllib.TOMLDecodeError as err:
        raise SeaDriveError(path, "document", str(path), f"not valid TOML: {err}",
                            "Fix the TOML syntax.") from err
    unknown = sorted(set(document) - set(_TOP_KEYS))
    if unknown:
        raise SeaDriveError(path, unknown[0], document[unknown[0]], "unknown key",
                            f"{did_you_mean(unknown[0], _TOP_KEYS).strip()} A sidecar has "
                            "[end_effector], [joints.NAME] and [locked] tables and a "
                            "package_dirs list only.".lstrip())
    sidecar = Sidecar(path=path)
    joints = document.get("joints", {})
    if not isinstance(joints, dict):
        raise SeaDriveError(path, "joints", joints, "must be a table", "Write [joints.NAME].")
    for joint, table in joints.items():
        _read_joint(sidecar, joint, table)
    ee = document.get("end_effector")
    if ee is not None:
        if not isinstance(ee, dict) or set(ee) - {"frame", "offset"} or "frame" not in ee:
            extra = sorted(set(ee) - {"frame", "offset"}) if isinstance(ee, dict) else []
            hint = did_you_mean(extra[0], ("frame", "offset")).strip() if extra else ""
            raise SeaDriveError(path, "end_effector", ee, "needs frame (and optional offset)",
                                f"{hint} Known keys of [end_effector]: frame, offset. Write "
                                "[end_effector] frame = \"...\" offset = [x, y, z].".lstrip())
        try:
            offset = np.asarray(ee.get("offset", [0.0, 0.0, 0.0]), dtype=float)
        except (TypeError, ValueError):
            offset = np.array([np.nan])
        if offset.shape != (3,) or not np.all(np.isfinite(offset)):
            raise SeaDriveError(path, "end_effector.offset", ee.get("offset"),
                                "must be three finite numbers", "Give x, y, z in metres.")
        if not isinstance(ee["frame"], str) or not ee["frame"]:
            raise SeaDriveError(path, "end_effector.frame", ee["frame"],
                                "must be the name of a frame of the URDF (a string)",
                                "Write frame = \"link_name\".")
        sidecar.end_effector = (ee["frame"], offset)
    locked = document.get("locked", {})
    if not isinstance(locked, dict):
        raise SeaDriveError(path, "locked", locked, "must be a table",
                            "Write [locked] with one line per joint: NAME = position [rad].")
    for joint, raw in locked.items():
        sidecar.locked[joint] = _number(path, f"locked.{joint}", raw,
                                        "Give the position the joint is frozen at, in rad "
                                        "(m for a prismatic joint).")
    dirs = document.get("package_dirs", [])
    if not isinstance(dirs, list) or not all(isinstance(d, str) for d in dirs):
        raise SeaDriveError(path, "package_dirs", dirs, "must be a list of folder paths",
                            "Write package_dirs = [\"../meshes_parent\"] (relative to the "
                            "sidecar).")
    sidecar.package_dirs = [(path.parent / d).resolve() for d in dirs]
    return sidecar


def _read_joint(sidecar: Sidecar, joint: str, table: Any) -> None:
    path = sidecar.path
    where = f"joints.{joint}"
    if not isinstance(table, dict):
        raise SeaDriveError(path, where, table, "must be a table", f"Write [{where}].")
    allowed = (*SEA_ATTRIBUTES, *END_STOP_ATTRIBUTES, *LIMIT_KEYS)
    unknown = sorted(set(table) - set(allowed))
    if unknown:
        raise SeaDriveError(path, f"{where}.{unknown[0]}", table[unknown[0]], "unknown key",
                            f"{did_you_mean(unknown[0], allowed).strip()} "
                            f"Known keys of [{where}]: {', '.join(allowed)}.".lstrip())
    values = {key: _number(path, f"{where}.{key}", raw, drive_hint(key))
              for key, raw in table.items()}
    present = [k for k in SEA_ATTRIBUTES if k in values]
    stops = [k for k in END_STOP_ATTRIBUTES if k in values]
    if stops and not present:
        # The end stops are part of the drive's numbers here: a table that gives them alone
        # (its drive in the URDF's <sulpes:sea>) would otherwise be ignored without a word.
        raise SeaDriveError(path, f"{where}.{stops[0]}", table[stops[0]],
                            "an end stop needs the joint's drive in the same table",
                            f"Give {', '.join(SEA_ATTRIBUTES)} in [{where}] too, or put "
                            f"{stops[0]}=\"...\" on the URDF's <sulpes:sea joint=\"{joint}\">.")
    for key in stops:
        problem = drive_problem(key, values[key])
        if problem:
            raise SeaDriveError(path, f"{where}.{key}", table[key], problem, drive_hint(key))
    if present:
        missing = [k for k in SEA_ATTRIBUTES if k not in values]
        if missing:
            raise SeaDriveError(path, f"{where}.{missing[0]}", None, "missing",
                                drive_hint(missing[0]))
        for key in SEA_ATTRIBUTES:
            problem = drive_problem(key, values[key])
            if problem:
                raise SeaDriveError(path, f"{where}.{key}", table[key], problem, drive_hint(key))
        sidecar.drives[joint] = SeaDrive(joint=joint, **{k: values[k] for k in
                                                         (*SEA_ATTRIBUTES, *stops)})
    sidecar.limits[joint] = {k: values[k] for k in LIMIT_KEYS if k in values}
