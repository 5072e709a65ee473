"""Writing a run back: the complete configuration of a run, as TOML (:mod:`sulpes.studies.config`).

:func:`resolved_config` gives every key of a run explicitly (paths absolute), so that running
the file :func:`to_toml` writes reproduces the run bit for bit.  Everything here is also
importable from :mod:`sulpes.studies.config`.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from typing import Any

import numpy as np

from sulpes.errors import ConfigError
from sulpes.model.patient import (
    ConstantActivity,
    Patient,
    PatientModel,
    PiecewiseLinearActivity,
    SinusoidalTremor,
)
from sulpes.model.plant import SensorNoise
from sulpes.model.robot import Robot
from sulpes.studies.scenarios import GAIN_TABLES, Scenario

__all__ = ["resolved_config", "to_toml"]


def resolved_config(config: Any, robot: Robot, *, scenario: Scenario | None = None
                    ) -> dict[str, Any]:
    """The complete configuration of a run (every key explicit, paths absolute).

    ``config`` is a :class:`sulpes.studies.config.RunConfig` (not imported here: that module imports
    this one).  ``scenario``: ``config.scenario_for(robot)`` when it is computed already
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
