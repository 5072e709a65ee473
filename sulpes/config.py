"""One TOML file describes a run completely; this module reads it strictly and writes it back.

A run config names the robot (a URDF, or an example-robot-data robot, plus an optional SEA
sidecar), and then overrides any field of the paper's case it starts from: task, patient, noise,
outer loop, each controller's gains, durations and seed.  Every key must be known, every number
finite and of the right type, and a few values are checked for plausible units; each error names
the file and the key.

:meth:`RunConfig.resolve` resolves a config for one robot once per run: the scenario sized and
scaled for its joints, the configured controller built once, and :func:`resolved_config`, the
*complete* configuration of the run (every key explicit, paths absolute), so that running that
file again reproduces the run bit for bit.

Times in ``[run]``: ``plant_dt`` is the plant step [s], ``control_period`` the controller's
period [s] (default: every plant step), ``duration`` the simulated time [s].
"""

from __future__ import annotations

import dataclasses
import math
import types
import typing
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import tomllib

from sulpes import gains as rule
from sulpes.controllers import Controller
from sulpes.controllers.registry import (
    controller_entry,
    controller_names,
    find_controller,
    unknown_controller_hint,
)
from sulpes.errors import ConfigError, did_you_mean
from sulpes.gains import PER_JOINT_KEYS
from sulpes.patient import (
    PATIENT_LAW_KEYS,
    ConstantActivity,
    Patient,
    PatientModel,
    PiecewiseLinearActivity,
    SinusoidalTremor,
    case2_activity,
    patient_model_from_table,
)
from sulpes.plant import SensorNoise
from sulpes.resources import (
    example_robot_data_urdf,
    resolve_config,
    resolve_sea,
    resolve_urdf,
    shipped_urdf,
)
from sulpes.robot import Robot, load_robot
from sulpes.scenarios import GAIN_TABLES, Scenario, make_controller, scenario
from sulpes.tasks import TASK_KINDS, SampledPathTask, plane_axes

__all__ = ["ResolvedRun", "RunConfig", "load_config", "parse_config", "read_toml",
           "resolved_config", "to_toml"]

_TOP_LEVEL = ("robot", "run", "ik", "task", "patient", "noise", "admittance", *GAIN_TABLES)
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


@dataclass(frozen=True)
class RunConfig:
    """A parsed run config: where the robot comes from, the controller, and the scenario."""

    urdf: Path
    """The robot description."""
    sea: Path | None
    """The SEA sidecar, if any."""
    controller: str
    scenario: Scenario
    posture: tuple[float, ...] | None = None
    """IK rest posture for a three-joint arm [rad]."""
    posture_weights: tuple[float, ...] | None = None
    source: Path | None = None
    """The file it was read from."""
    spring_from_robot: tuple[bool, bool] = (True, True)
    """Whether the outer loop's nominal K_s, B_s are to be taken from the robot's drives."""
    raw: Mapping[str, Any] = field(default_factory=dict)
    gains: str = "auto"
    """``[run] gains``: "auto" scales the gains a config does not give from the model for any
    robot but the shipped arm (:mod:`sulpes.gains`), "scaled" always, "paper" never."""
    given: frozenset[str] = frozenset()
    """Dotted keys the config gives (``patient.stiffness``, ``uppac.funnel.upper_final``, ...);
    the gain rule never changes them."""

    def load_robot(self) -> Robot:
        """Load the configured robot (URDF plus sidecar)."""
        return load_robot(self.urdf, sea=self.sea)

    def scenario_for(self, robot: Robot) -> Scenario:
        """The scenario for ``robot``: per-joint values sized for its joints, the gains the
        config does not give scaled from its model (see ``gains``), and the outer loop's
        nominal spring taken from the robot's drives unless the config set it (the controller
        is *given* these numbers; it never reads the robot).

        It is checked as :meth:`resolve` checks it: every per-joint value of every gain table
        fits the robot's joints (one value, or one per joint, finite), and the configured
        controller accepts its gains.  A run calls :meth:`resolve` instead, which builds that
        controller once and keeps it.

        Raises:
            ConfigError: A value does not fit the robot, or the controller refuses a gain; the
                message names the file and the key's path in it (``uppac.c2``).
        """
        sc = self._sized(robot)
        self._controller(sc, robot)
        return sc

    def resolve(self, robot: Robot) -> ResolvedRun:
        """The run on ``robot``, resolved and validated once: its scenario
        (:meth:`scenario_for`), the configured controller, built once, and the complete
        configuration to write back (:func:`resolved_config`).  The other controllers' gain
        tables are checked against the robot's joints without building them.

        Raises:
            ConfigError: A value does not fit the robot, or the controller refuses a gain; the
                message names the file and the key's path in it (``uppac.funnel.lower_rate``).
        """
        sc = self._sized(robot)
        return ResolvedRun(config=self, robot=robot, scenario=sc,
                           controller=self._controller(sc, robot),
                           document=resolved_config(self, robot, scenario=sc))

    def _controller(self, sc: Scenario, robot: Robot) -> Controller:
        """The configured controller, built with ``sc``'s gains; its refusal names the file
        and the key's path in it."""
        try:
            return make_controller(sc, self.controller, robot.nq, robot=robot)
        except ConfigError as err:
            raise _in_file(err, self.source, _config_key(sc, self.controller, err.key)) \
                from err

    def _sized(self, robot: Robot) -> Scenario:
        """The scenario sized and scaled for ``robot``, its per-joint values checked."""
        for key, value in (("ik.posture", self.posture),
                           ("ik.posture_weights", self.posture_weights)):
            if value is not None and len(value) != robot.nq:
                raise _fail(self.source, key, list(value),
                            f"needs one entry per actuated joint of {robot.name} "
                            f"({robot.nq}: {', '.join(robot.joint_names)})")
        sc = self.scenario
        if self.gains == "scaled" or (self.gains == "auto" and not rule.is_shipped_arm(robot)):
            q0 = rule.start_posture(robot, sc, posture=_array(self.posture),
                                    posture_weights=_array(self.posture_weights))
            sc = rule.scale_scenario(sc, robot, rule.joint_inertia_ratio(robot, q0), self.given)
        else:
            sc = rule.extend_per_joint(sc, robot.nq, self.given)
        adm = sc.admittance
        k_s, b_s = self.spring_from_robot
        adm = dataclasses.replace(
            adm,
            spring_stiffness=tuple(robot.spring_stiffness.tolist()) if k_s
            else adm.spring_stiffness,
            spring_damping=tuple(robot.spring_damping.tolist()) if b_s else adm.spring_damping)
        sc = dataclasses.replace(sc, admittance=adm)
        _check_per_joint(sc, robot, self.source)
        return sc


@dataclass(frozen=True)
class ResolvedRun:
    """A :class:`RunConfig` resolved for one robot (:meth:`RunConfig.resolve`): what one run
    needs, computed once."""

    config: RunConfig
    robot: Robot
    scenario: Scenario
    """The scenario sized and scaled for ``robot``."""
    controller: Controller
    """The configured controller (``config.controller``), built with ``scenario``'s gains."""
    document: dict[str, Any]
    """The complete configuration (:func:`resolved_config`), for the run folder."""


def _check_per_joint(sc: Scenario, robot: Robot, source: Path | None) -> None:
    """Every per-joint value of ``sc`` (:data:`sulpes.gains.PER_JOINT_KEYS`) is one finite
    number or one per joint of ``robot``."""
    for key in PER_JOINT_KEYS:
        value: Any = sc
        for part in key.split("."):
            value = getattr(value, part)
        path = "run.initial_offset" if key == "initial_offset" else key
        arr = np.asarray(value, dtype=float)
        if arr.ndim > 1 or (arr.ndim == 1 and arr.shape != (robot.nq,)):
            raise _fail(source, path, _plain(value),
                        f"needs one value, or one per joint of {robot.name} ({robot.nq}: "
                        f"{', '.join(robot.joint_names)})")
        if not np.all(np.isfinite(arr)):
            raise _fail(source, path, _plain(value), "must be finite")


def _config_key(sc: Scenario, controller: str, key: str) -> str:
    """The config path of a key that controller ``controller``'s parameters name
    (``funnel.lower_rate`` of UPPAC is ``uppac.funnel.lower_rate``, the outer loop's
    ``impedance_stiffness`` is ``admittance.impedance_stiffness``)."""
    table = controller_entry(controller).gains
    if key.startswith((f"{table}.", "admittance.")):
        return key
    if key in {f.name for f in dataclasses.fields(sc.admittance)}:
        return f"admittance.{key}"
    params = getattr(sc, table, None)
    if dataclasses.is_dataclass(params) and key.split(".")[0] in {
            f.name for f in dataclasses.fields(params)}:
        return f"{table}.{key}"
    return key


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


def load_config(path: str | Path) -> RunConfig:
    """Read and validate a run config file.

    A path to an existing file always wins; a name that is no file (relative to the current
    folder) and names a config shipped with sulpes reads that one, from any folder:
    ``ur5``, ``ur5.toml`` or ``configs/ur5.toml``
    (:func:`sulpes.resources.resolve_config`).

    Raises:
        ConfigError: The file does not exist and names no shipped config (the message lists
            them), cannot be read, is not TOML, or a key or value is invalid; the message names
            the file and the key.
    """
    path = Path(path)
    if not path.is_file():
        path = resolve_config(path, key=str(path))
    return parse_config(read_toml(path), base=path.parent, source=path)


def read_toml(path: Path) -> dict[str, Any]:
    """A TOML file as a dict.

    Raises:
        ConfigError: The file cannot be read or is not TOML (the message names the file).
    """
    try:
        return tomllib.loads(path.read_text())
    except OSError as err:
        raise ConfigError(str(path), str(path), f"cannot be read: {err.strerror}") from err
    except UnicodeDecodeError as err:
        raise ConfigError(str(path), str(path), f"is not UTF-8 text ({err.reason} at byte "
                                                f"{err.start}); save it as UTF-8") from err
    except tomllib.TOMLDecodeError as err:
        raise ConfigError(str(path), str(path), f"not valid TOML: {err}") from err


def _fail(source: Path | None, key: str, value: Any, problem: str, fix: str = "") -> ConfigError:
    where = f"{source}: {key}" if source is not None else key
    return ConfigError(where, value, problem, fix)


def parse_config(document: Mapping[str, Any], *, base: Path = Path("."),
                 source: Path | None = None) -> RunConfig:
    """Build a :class:`RunConfig` from a parsed TOML document.

    Relative paths (``robot.urdf``, ``robot.sea``, ``task.csv``) start from ``base``: the config
    file's folder when ``source`` names the file, else ``base`` as given (the current folder
    by default), and error messages say which.  A robot or sidecar path that exists nowhere but
    names a shipped file (``sulpes_arm_3dof.urdf``, ``panda.sea.toml``) reads the shipped one.
    """
    unknown = sorted(set(document) - set(_TOP_LEVEL))
    if unknown:
        raise _fail(source, unknown[0], document[unknown[0]], "unknown table or key",
                    f"{did_you_mean(unknown[0], _TOP_LEVEL).strip()} "
                    f"Known: {', '.join(_TOP_LEVEL)}.".lstrip())
    for key, value in document.items():
        if not isinstance(value, dict):
            raise _fail(source, key, value, "must be a table", f"Write [{key}].")
    robot = _robot_paths(document.get("robot", {}), base, source)
    run = dict(document.get("run", {}))
    if "dt" in run:
        old = run["dt"]
        value = _toml_value(old) if isinstance(old, (int, float)) else "SECONDS"
        raise _fail(source, "run.dt", old, "renamed: the plant step is plant_dt",
                    f"Write plant_dt = {value} in [run] instead (the plant step [s]; the "
                    "controller's period is control_period).")
    run_keys = {"case", "controller", "duration", "plant_dt", "seed", "initial_offset", "gains",
                "control_period", "measurement_delay"}
    _no_unknown(run, run_keys, "run", source)
    case = run.get("case", 1)
    if case not in (1, 2) or isinstance(case, bool):
        raise _fail(source, "run.case", case, "must be 1 or 2 (the paper case whose defaults "
                    "fill every key not given)")
    controller = run.get("controller", "uppac")
    if find_controller(controller) is None:
        raise _fail(source, "run.controller", controller,
                    f"unknown controller; available: {', '.join(controller_names())}",
                    unknown_controller_hint(controller))
    gains = run.get("gains", "auto")
    if gains not in _GAIN_MODES:
        raise _fail(source, "run.gains", gains, f"must be one of {', '.join(_GAIN_MODES)}",
                    f"{did_you_mean(gains, _GAIN_MODES).strip()} \"auto\" scales the gains not "
                    "given from the model for any robot but the shipped arm (sulpes.gains), "
                    "\"scaled\" always, \"paper\" never.".lstrip())
    sc = scenario(case)
    changes: dict[str, Any] = {}
    for key, field_name, kind in (("duration", "duration", float), ("plant_dt", "dt", float),
                                  ("seed", "seed", int), ("control_period", "control_period",
                                                          float),
                                  ("measurement_delay", "measurement_delay", float)):
        if key in run:
            changes[field_name] = _scalar(run[key], kind, f"run.{key}", source)
    if "initial_offset" in run:
        changes["initial_offset"] = _numbers(run["initial_offset"], "run.initial_offset", source)
    if "task" in document:
        changes["task"] = _task(document["task"], base, source, sc.task)
    if "patient" in document:
        changes["patient"] = _patient(document["patient"], source, sc.patient)
        base_patient = changes["patient"]
        model = _wrap(source, "patient",
                      lambda: patient_model_from_table(document["patient"], base_patient))
        changes["patient_model"] = model if model.acts else None
    if "noise" in document:
        noise = _dataclass(SensorNoise, document["noise"], "noise", source,
                           sc.noise or SensorNoise())
        changes["noise"] = noise if noise.enabled else None
    adm_table = document.get("admittance", {})
    if adm_table:
        changes["admittance"] = _dataclass(type(sc.admittance), adm_table, "admittance", source,
                                           sc.admittance)
    for name in GAIN_TABLES:
        if name in document:
            table = document[name]
            if "outer" in table:
                raise _fail(source, f"{name}.outer", table["outer"], "not settable here",
                            "Set the shared outer loop in [admittance].")
            changes[name] = _dataclass(type(getattr(sc, name)), table, name, source,
                                       getattr(sc, name), hidden={"outer"})
    for key, (low, high, unit, why) in _PLAUSIBLE.items():
        table, _, leaf = key.partition(".")
        raw = document.get(table, {}).get(leaf)
        if raw is not None and not low <= raw <= high:
            raise _fail(source, key, raw, f"implausible: {why}", f"Give it in {unit}.")
    ik = dict(document.get("ik", {}))
    _no_unknown(ik, {"posture", "posture_weights"}, "ik", source)
    posture = _vector(ik, "posture", "ik", source)
    weights = _vector(ik, "posture_weights", "ik", source)
    try:
        built = dataclasses.replace(sc, **changes)
    except ConfigError as err:
        raise _in_file(err, source) from err
    return RunConfig(
        urdf=robot[0], sea=robot[1], controller=controller, scenario=built,
        posture=posture, posture_weights=weights, source=source,
        spring_from_robot=("spring_stiffness" not in adm_table, "spring_damping" not in adm_table),
        raw=dict(document), gains=gains, given=_given_keys(document))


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


# ============================================================================= writing


def resolved_config(config: RunConfig, robot: Robot, *, scenario: Scenario | None = None
                    ) -> dict[str, Any]:
    """The complete configuration of a run (every key explicit, paths absolute).

    ``scenario``: ``config.scenario_for(robot)`` when it is computed already
    (:meth:`RunConfig.resolve` passes it; by default it is computed here)."""
    sc = config.scenario_for(robot) if scenario is None else scenario
    doc: dict[str, Any] = {
        "robot": {"urdf": str(config.urdf.resolve())},
        "run": {"case": sc.case, "controller": config.controller, "gains": config.gains,
                "duration": sc.duration,
                "plant_dt": sc.dt, "seed": sc.seed, "initial_offset": _plain(sc.initial_offset),
                "measurement_delay": sc.measurement_delay,
                **({} if sc.control_period is None else
                   {"control_period": sc.control_period})},
        "task": _plain(dataclasses.asdict(sc.task)),
        "patient": _patient_table(sc.patient, sc.patient_model),
        "noise": _plain(dataclasses.asdict(sc.noise or SensorNoise())),
        "admittance": _plain(dataclasses.asdict(sc.admittance)),
    }
    if config.sea is not None:
        doc["robot"]["sea"] = str(config.sea.resolve())
    if config.posture is not None:
        doc.setdefault("ik", {})["posture"] = list(config.posture)
    if config.posture_weights is not None:
        doc.setdefault("ik", {})["posture_weights"] = list(config.posture_weights)
    for name in GAIN_TABLES:
        table = _plain(dataclasses.asdict(getattr(sc, name)))
        table.pop("outer", None)
        doc[name] = table
    return doc


def _schedule_table(schedule: Any, key: str) -> Any:
    if isinstance(schedule, ConstantActivity):
        return schedule.value
    if isinstance(schedule, PiecewiseLinearActivity):
        return {"times": list(schedule.times), "values": list(schedule.values)}
    raise ConfigError(key, repr(schedule),
                      "a custom schedule callable cannot be written to a config file")


def _patient_table(patient: Patient, model: PatientModel | None = None) -> dict[str, Any]:
    table: dict[str, Any] = {"stiffness": _plain(patient.stiffness),
                             "damping": _plain(patient.damping)}
    table["activity"] = _schedule_table(patient.activity, "patient.activity")
    for law in ("voluntary", "slacking", "fatigue", "spasticity"):
        part = getattr(model, law, None) if model is not None else None
        if part is None:
            continue
        values = {f.name: getattr(part, f.name) for f in dataclasses.fields(part)}
        if law == "voluntary":
            values["ability"] = _schedule_table(values["ability"], "patient.voluntary.ability")
        table[law] = _plain(values)
    if patient.tremor is None:
        table["tremor"] = False
    elif isinstance(patient.tremor, SinusoidalTremor):
        table["tremor"] = _plain(dataclasses.asdict(patient.tremor))
    else:
        raise ConfigError("patient.tremor", repr(patient.tremor),
                          "a custom tremor callable cannot be written to a config file")
    return table


def _plain(value: Any) -> Any:
    if isinstance(value, dict):
        return {k: _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple, np.ndarray)):
        return [_plain(v) for v in value]
    if isinstance(value, np.generic):
        return value.item()
    return value


def to_toml(document: Mapping[str, Any]) -> str:
    """Write a config document as TOML (tables of scalars, lists, strings and sub-tables)."""
    lines: list[str] = []

    def emit(prefix: str, table: Mapping[str, Any]) -> None:
        scalars = {k: v for k, v in table.items() if not isinstance(v, dict)}
        tables = {k: v for k, v in table.items() if isinstance(v, dict)}
        if prefix:
            lines.append(f"[{prefix}]")
        lines.extend(f"{k} = {_toml_value(v)}" for k, v in scalars.items())
        if prefix:
            lines.append("")
        for k, v in tables.items():
            emit(f"{prefix}.{k}" if prefix else k, v)

    emit("", document)
    return "\n".join(lines).rstrip() + "\n"


def _toml_value(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        if not math.isfinite(value):
            return "inf" if value > 0 else ("-inf" if value < 0 else "nan")
        return repr(value)
    if isinstance(value, str):
        return '"' + value.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    raise ConfigError("config", value, "cannot be written to TOML")
