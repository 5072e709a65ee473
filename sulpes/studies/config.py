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
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import tomllib

from sulpes.controllers import Controller
from sulpes.controllers.registry import (
    controller_entry,
    controller_names,
    find_controller,
    unknown_controller_hint,
)
from sulpes.errors import ConfigError, did_you_mean
from sulpes.model.patient import patient_model_from_table
from sulpes.model.plant import SensorNoise
from sulpes.model.resources import resolve_config
from sulpes.model.robot import Robot, load_robot
from sulpes.studies import gains as rule
from sulpes.studies.config_tables import (
    _GAIN_MODES,
    _PLAUSIBLE,
    _array,
    _dataclass,
    _fail,
    _given_keys,
    _in_file,
    _no_unknown,
    _numbers,
    _patient,
    _robot_paths,
    _scalar,
    _task,
    _vector,
    _wrap,
)
from sulpes.studies.config_toml import _plain, _toml_value, resolved_config, to_toml
from sulpes.studies.gains import PER_JOINT_KEYS
from sulpes.studies.scenarios import GAIN_TABLES, Scenario, make_controller, scenario

__all__ = ["ResolvedRun", "RunConfig", "load_config", "parse_config", "read_toml",
           "resolved_config", "to_toml"]


_TOP_LEVEL = ("robot", "run", "ik", "task", "patient", "noise", "admittance", *GAIN_TABLES)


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
    robot but the shipped arm (:mod:`sulpes.studies.gains`), "scaled" always, "paper" never."""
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
        self.build_controller(sc, robot)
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
                           controller=self.build_controller(sc, robot),
                           document=resolved_config(self, robot, scenario=sc))

    def build_controller(self, sc: Scenario, robot: Robot) -> Controller:
        """The configured controller, built with ``sc``'s gains and timing (``sulpes hw run``
        builds it for the loop's period and the backend's delay); its refusal names the file
        and the key's path in it.

        Raises:
            ConfigError: The controller refuses a value; the message names the config file.
        """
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
    """Every per-joint value of ``sc`` (:data:`sulpes.studies.gains.PER_JOINT_KEYS`) is one finite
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


def load_config(path: str | Path) -> RunConfig:
    """Read and validate a run config file.

    A path to an existing file always wins; a name that is no file (relative to the current
    folder) and names a config shipped with sulpes reads that one, from any folder:
    ``ur5``, ``ur5.toml`` or ``configs/ur5.toml``
    (:func:`sulpes.model.resources.resolve_config`).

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
                    "given from the model for any robot but the shipped arm "
                    "(sulpes.studies.gains), "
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
