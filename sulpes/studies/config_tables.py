"""Reading a run config's tables strictly: each value checked, each error naming the key.

The readers :func:`sulpes.studies.config.parse_config` builds a
:class:`~sulpes.studies.config.RunConfig`
with: keys checked against the fields they set (:func:`_no_unknown`, :func:`_dataclass`),
numbers finite, of the right type and of plausible units (:func:`_scalar`, :func:`_vector`),
the robot's paths (:func:`_robot_paths`), the task (:func:`_task`) and the patient
(:func:`_patient`); every error carries the file and the key path (:func:`_in_file`).
"""

from __future__ import annotations

import dataclasses
import math
import types
import typing
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from sulpes.errors import ConfigError, did_you_mean
from sulpes.model.patient import (
    PATIENT_LAW_KEYS,
    ConstantActivity,
    Patient,
    PiecewiseLinearActivity,
    SinusoidalTremor,
    case2_activity,
)
from sulpes.model.resources import (
    example_robot_data_urdf,
    resolve_sea,
    resolve_urdf,
    shipped_urdf,
)
from sulpes.studies.scenarios import GAIN_TABLES
from sulpes.tasks import TASK_KINDS, SampledPathTask, plane_axes

__all__: list[str] = []  # the readers are sulpes.studies.config's own; nothing here is public


_PLAUSIBLE = {
    "run.plant_dt": (1e-6, 1e-2, "s", "a plant step outside 1 µs … 10 ms; did you give "
                     "milliseconds?"),
    "run.duration": (1e-4, 3600.0, "s", "a duration outside 0.1 ms … 1 h"),
    "run.control_period": (1e-6, 0.1, "s", "a control period outside 1 µs … 100 ms; "
                           "did you give milliseconds?"),
    "run.measurement_delay": (0.0, 1.0, "s", "a delay outside 0 … 1 s; did you give ms?"),
    "task.radius": (1e-3, 2.0, "m", "a circle radius outside 1 mm … 2 m; did you give cm?"),
    "task.period": (0.1, 600.0, "s", "a period outside 0.1 s … 10 min"),
    "noise.angle_std": (0.0, 0.1, "rad", "encoder noise above 0.1 rad; did you give degrees?"),
}


def _in_file(err: ConfigError, source: Path | None, key: str | None = None) -> ConfigError:
    """``err`` (same class, same message) with its key replaced by ``key`` and the file
    named in front: ``FILE: uppac.c2: must be > 0 (got -5.0).``, never wrapped twice."""
    if source is not None and err.key.startswith(f"{source}: "):
        return err  # read in this file already
    key = err.key if key is None else key
    message = str(err)
    if message.startswith(f"{err.key}: "):
        message = f"{key}: {message[len(err.key) + 2:]}"
    where = f"{source}: " if source is not None else ""
    if message.startswith(where):
        where = ""  # named already (or no file)
    new = type(err).__new__(type(err))
    Exception.__init__(new, f"{where}{message}")
    new.key = f"{where}{key}"
    new.value = err.value
    return new


def _fail(source: Path | None, key: str, value: Any, problem: str, fix: str = "") -> ConfigError:
    where = f"{source}: {key}" if source is not None else key
    return ConfigError(where, value, problem, fix)


_GAIN_MODES = ("auto", "scaled", "paper")


def _given_keys(document: Mapping[str, Any]) -> frozenset[str]:
    """The dotted keys of the gain-carrying tables a config gives."""
    keys = {"initial_offset"} if "initial_offset" in document.get("run", {}) else set()

    def walk(prefix: str, table: Mapping[str, Any]) -> None:
        for key, value in table.items():
            if isinstance(value, dict):
                walk(f"{prefix}.{key}", value)
            else:
                keys.add(f"{prefix}.{key}")

    for name in ("patient", "admittance", *GAIN_TABLES):
        if isinstance(document.get(name), dict):
            walk(name, document[name])
    return frozenset(keys)


def _array(values: tuple[float, ...] | None) -> np.ndarray | None:
    return None if values is None else np.asarray(values, dtype=float)


def _no_unknown(table: Mapping[str, Any], known: set[str], prefix: str,
                source: Path | None) -> None:
    """Refuse a key not in ``known``; the message lists every key the table takes."""
    unknown = sorted(set(table) - known)
    if unknown:
        raise _fail(source, f"{prefix}.{unknown[0]}", table[unknown[0]], "unknown key",
                    f"{did_you_mean(unknown[0], sorted(known)).strip()} "
                    f"Known keys of [{prefix}]: {', '.join(sorted(known))}.".lstrip())


def _robot_paths(table: Mapping[str, Any], base: Path, source: Path | None
                 ) -> tuple[Path, Path | None]:
    _no_unknown(table, {"urdf", "example_robot_data", "sea"}, "robot", source)
    if "urdf" in table and "example_robot_data" in table:
        raise _fail(source, "robot", dict(table), "give either urdf or example_robot_data")
    base_is = ("the config file's folder" if source is not None else
               "the current folder" if base.resolve() == Path.cwd() else "the base folder")
    where = f"{source}: " if source is not None else ""
    if "example_robot_data" in table:
        urdf = _example_robot_data_urdf(str(table["example_robot_data"]), source)
    elif "urdf" in table:
        if not isinstance(table["urdf"], str):
            raise _fail(source, "robot.urdf", table["urdf"], "must be a path string")
        urdf = resolve_urdf(table["urdf"], base=base, key=f"{where}robot.urdf", base_is=base_is)
    else:
        urdf = shipped_urdf("sulpes_arm.urdf")
    sea = None
    if "sea" in table:
        if not isinstance(table["sea"], str):
            raise _fail(source, "robot.sea", table["sea"], "must be a path string")
        sea = resolve_sea(table["sea"], base=base, key=f"{where}robot.sea", base_is=base_is)
    return urdf, sea


def _example_robot_data_urdf(name: str, source: Path | None) -> Path:
    """The URDF that example-robot-data's loader ``name`` loads (e.g. ``ur5``, ``panda``)."""
    key = "robot.example_robot_data"
    return example_robot_data_urdf(name, key=f"{source}: {key}" if source is not None else key)


_INFINITY_ALLOWED = {"noise.clip"}
"""Keys where +inf is meaningful (no clipping)."""


def _scalar(value: Any, kind: type, key: str, source: Path | None) -> Any:
    if kind is bool:
        if not isinstance(value, bool):
            raise _fail(source, key, value, "must be true or false")
        return value
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise _fail(source, key, value, f"must be a {'whole number' if kind is int else 'number'}")
    if kind is int:
        if not isinstance(value, int):
            raise _fail(source, key, value, "must be a whole number")
        return value
    if not math.isfinite(value) and not (key in _INFINITY_ALLOWED and value == math.inf):
        raise _fail(source, key, value, "must be finite (NaN and inf are not allowed)")
    return float(value)


def _numbers(value: Any, key: str, source: Path | None) -> float | tuple[float, ...]:
    if isinstance(value, list):
        return tuple(_scalar(v, float, f"{key}[{i}]", source) for i, v in enumerate(value))
    return float(_scalar(value, float, key, source))


def _vector(table: Mapping[str, Any], key: str, prefix: str, source: Path | None
            ) -> tuple[float, ...] | None:
    if key not in table:
        return None
    value = _numbers(table[key], f"{prefix}.{key}", source)
    if not isinstance(value, tuple):
        raise _fail(source, f"{prefix}.{key}", value, "must be a list, one entry per joint")
    return value


def _field_kind(hint: Any) -> str:
    origin = typing.get_origin(hint)
    args = typing.get_args(hint)
    if hint is Any:
        return "numbers"
    if hint is bool:
        return "bool"
    if hint is int:
        return "int"
    if hint is float:
        return "float"
    if hint is str or origin is typing.Literal:
        return "str"
    if origin is tuple:
        return "tuple"
    if origin in (typing.Union, types.UnionType) and float in args:
        return "numbers"
    if dataclasses.is_dataclass(hint):
        return "dataclass"
    return "other"


def _dataclass(cls: type, table: Any, prefix: str, source: Path | None, default: Any,
               hidden: set[str] | frozenset[str] = frozenset(),
               also: set[str] | frozenset[str] = frozenset()) -> Any:
    """A dataclass instance: ``default`` with the fields ``table`` gives, each type-checked.

    ``hidden``: fields a config may not set (refused before this, left out of the "known
    keys"); ``also``: keys the caller has read already, listed among the known keys."""
    if not isinstance(table, dict):
        raise _fail(source, prefix, table, "must be a table", f"Write [{prefix}].")
    hints = typing.get_type_hints(cls)
    names = [f.name for f in dataclasses.fields(cls) if f.init and not f.name.startswith("_")
             and f.name not in hidden]
    _no_unknown(table, set(names) | set(also), prefix, source)
    changes: dict[str, Any] = {}
    for name, value in table.items():
        key = f"{prefix}.{name}"
        kind = _field_kind(hints[name])
        if kind == "numbers":
            changes[name] = _numbers(value, key, source)
        elif kind == "tuple":
            if not isinstance(value, list):
                raise _fail(source, key, value, "must be a list of numbers")
            changes[name] = tuple(_scalar(v, float, f"{key}[{i}]", source)
                                  for i, v in enumerate(value))
        elif kind in ("bool", "int", "float"):
            changes[name] = _scalar(value, {"bool": bool, "int": int, "float": float}[kind], key,
                                    source)
        elif kind == "str":
            if not isinstance(value, str):
                raise _fail(source, key, value, "must be a string")
            allowed = typing.get_args(hints[name])
            if allowed and value not in allowed:
                raise _fail(source, key, value, f"must be one of {', '.join(map(str, allowed))}")
            changes[name] = value
        elif kind == "dataclass":
            changes[name] = _dataclass(hints[name], value, key, source, getattr(default, name))
        else:
            raise _fail(source, key, value, "cannot be set from a config file")
    try:
        return dataclasses.replace(default, **changes)
    except ConfigError as err:
        raise _in_file(err, source, _under(prefix, err.key)) from err
    except (TypeError, ValueError) as err:
        raise _fail(source, prefix, table, str(err)) from err


def _task(table: Any, base: Path, source: Path | None, default: Any) -> Any:
    """The [task] table (see docs/tasks.md): ``kind`` picks the class in ``TASK_KINDS``
    (default: the case's circle); ``normal`` (with an optional ``axis_u``) gives a planar task's
    axes; a path's ``csv`` is relative to the config, its ``times`` and ``points`` are lists;
    every other key is a field of the class, checked like any table."""
    if not isinstance(table, dict):
        raise _fail(source, "task", table, "must be a table", "Write [task].")
    fields = dict(table)
    kind = fields.pop("kind", getattr(default, "kind", "circle"))
    if not isinstance(kind, str) or kind not in TASK_KINDS:
        raise _fail(source, "task.kind", kind, "unknown task kind",
                    f"{did_you_mean(kind, TASK_KINDS).strip()} "
                    f"Known: {', '.join(TASK_KINDS)}.".lstrip())
    cls = TASK_KINDS[kind]
    planar = "axis_u" in getattr(cls, "__dataclass_fields__", {})
    # Every key a [task] of this kind takes: kind, normal (planar kinds), the class's fields.
    read_here = {"kind", "normal"} if planar else {"kind"}
    known = {f.name for f in dataclasses.fields(typing.cast(Any, cls))
             if f.init and not f.name.startswith("_")}
    # (normal on a kind without a plane gets its own message below)
    _no_unknown({k: v for k, v in table.items() if k != "normal"}, known | read_here, "task",
                source)
    special: dict[str, Any] = {}
    try:
        if "normal" in fields:
            if "axis_u" not in getattr(cls, "__dataclass_fields__", {}):
                raise _fail(source, "task.normal", fields["normal"],
                            f"not a key of a {kind} task (it has no plane)",
                            f"Known keys of [task] for kind = \"{kind}\": "
                            f"{', '.join(sorted(known | read_here))}.")
            if "axis_v" in fields:
                raise _fail(source, "task.normal", fields["normal"], "give either normal "
                            "(with an optional axis_u) or axis_u and axis_v")
            normal = _numbers(fields.pop("normal"), "task.normal", source)
            axis_u = _numbers(fields.pop("axis_u"), "task.axis_u", source) \
                if "axis_u" in fields else None
            special["axis_u"], special["axis_v"] = plane_axes(normal, axis_u)
        if cls is SampledPathTask:
            if "csv" in fields:
                csv = fields.pop("csv")
                if not isinstance(csv, str):
                    raise _fail(source, "task.csv", csv, "must be a path string")
                special["csv"] = str((base / csv).resolve()) if csv else ""
            if "times" in fields:
                times = fields.pop("times")
                if not isinstance(times, list):
                    raise _fail(source, "task.times", times, "must be a list of times [s]")
                special["times"] = tuple(_scalar(v, float, f"task.times[{i}]", source)
                                         for i, v in enumerate(times))
            if "points" in fields:
                points = fields.pop("points")
                if not isinstance(points, list) or not all(isinstance(p, list) for p in points):
                    raise _fail(source, "task.points", points, "must be a list of [x, y, z]")
                special["points"] = tuple(_numbers(p, f"task.points[{i}]", source)
                                          for i, p in enumerate(points))
        start = dataclasses.replace(typing.cast(Any, default), **special) \
            if isinstance(default, cls) else cls(**special)
    except ConfigError as err:
        raise _in_file(err, source) from err
    return _dataclass(cls, fields, "task", source, start, also=read_here)


def _patient(table: Any, source: Path | None, default: Patient) -> Patient:
    if not isinstance(table, dict):
        raise _fail(source, "patient", table, "must be a table")
    _no_unknown(table, {"stiffness", "damping", "activity", "tremor", *PATIENT_LAW_KEYS},
                "patient", source)
    changes: dict[str, Any] = {}
    for key in ("stiffness", "damping"):
        if key in table:
            value = _numbers(table[key], f"patient.{key}", source)
            changes[key] = value if isinstance(value, tuple) else (value,) * len(default.stiffness)
    if "activity" in table:
        act = table["activity"]
        if act == "case2":
            changes["activity"] = case2_activity()
        elif isinstance(act, dict):
            _no_unknown(act, {"times", "values"}, "patient.activity", source)
            times = _numbers(act.get("times", []), "patient.activity.times", source)
            values = _numbers(act.get("values", []), "patient.activity.values", source)
            changes["activity"] = _wrap(source, "patient.activity", lambda: PiecewiseLinearActivity(
                tuple(np.atleast_1d(times)), tuple(np.atleast_1d(values))))
        else:
            value = _scalar(act, float, "patient.activity", source)
            changes["activity"] = _wrap(source, "patient.activity",
                                        lambda: ConstantActivity(value))
    if "tremor" in table:
        tremor = table["tremor"]
        if tremor is False:
            changes["tremor"] = None
        elif isinstance(tremor, dict):
            changes["tremor"] = _dataclass(SinusoidalTremor, tremor, "patient.tremor", source,
                                           SinusoidalTremor(amplitude=()))
        else:
            raise _fail(source, "patient.tremor", tremor, "must be a table or false")
    return _wrap(source, "patient", lambda: dataclasses.replace(default, **changes))


def _wrap(source: Path | None, key: str, build: typing.Callable[[], Any]) -> Any:
    try:
        return build()
    except ConfigError as err:
        raise _in_file(err, source, _under(key, err.key)) from err


def _under(prefix: str, key: str) -> str:
    """The config path of ``key``, an error's key from a dataclass read under ``prefix``:
    ``tremor.phase`` under ``patient.tremor`` is ``patient.tremor.phase``."""
    if key == prefix or key.startswith(f"{prefix}.") or not prefix:
        return key
    parent, _, last = prefix.rpartition(".")
    if key.split(".")[0] == last:
        return f"{parent}.{key}" if parent else key
    head = prefix.split(".")[0]
    if key.startswith(f"{head}."):  # a path from the top already (patient.slacking...)
        return key
    return f"{prefix}.{key}"
