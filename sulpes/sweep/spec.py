"""A sweep file (:func:`load_sweep`, :class:`SweepSpec`) and the points it expands to
(:func:`expand`); the file's format is :mod:`sulpes.sweep`'s.
"""

from __future__ import annotations

import hashlib
import itertools
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from sulpes.errors import ConfigError

__all__ = ["MAX_RUNS", "MISMATCH_KEYS", "SweepSpec", "expand", "load_sweep"]

MISMATCH_KEYS = ("mass_scale", "stiffness_scale", "motor_inertia_scale")
MAX_RUNS = 100_000
"""The most runs a sweep may expand to."""


@dataclass(frozen=True)
class SweepSpec:
    """A parsed sweep file."""

    base: dict[str, Any]
    """The base run-config document."""
    base_dir: Path
    """Folder that the base config's relative paths are relative to."""
    mode: str
    parameters: dict[str, Any]
    samples: int = 0
    seed: int = 0
    duration: float | None = None
    source: Path | None = None
    sha256: str = ""
    """SHA-256 of the sweep file's bytes (and of its base config's); ``--resume`` refuses a
    folder started from a different one."""


def _number(value: Any) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool)


def load_sweep(path: str | Path) -> SweepSpec:
    """Read and validate a sweep file.

    Raises:
        ConfigError: Unreadable or non-TOML file, unknown keys, wrong types, an empty grid,
            bad ranges; the message names the file and the key.
    """
    import tomllib

    from sulpes.studies.config import read_toml

    path = Path(path)
    try:
        raw = path.read_bytes()
    except OSError as err:
        raise ConfigError(str(path), str(path), f"cannot be read: {err.strerror}") from err
    try:
        document = tomllib.loads(raw.decode("utf-8"))
    except UnicodeDecodeError as err:
        raise ConfigError(str(path), str(path), f"not UTF-8 text ({err.reason} at byte "
                          f"{err.start})") from err
    except tomllib.TOMLDecodeError as err:
        raise ConfigError(str(path), str(path), f"not valid TOML: {err}") from err
    where = f"{path}: sweep"
    if set(document) != {"sweep"} or not isinstance(document["sweep"], dict):
        raise ConfigError(f"{path}", sorted(document), "a sweep file has one [sweep] table")
    table = document["sweep"]
    known = {"base", "mode", "samples", "seed", "duration", "parameters"}
    unknown = sorted(set(table) - known)
    if unknown:
        raise ConfigError(f"{where}.{unknown[0]}", table[unknown[0]], "unknown key",
                          f"Known: {', '.join(sorted(known))}.")
    base: dict[str, Any] = {}
    base_dir = path.parent
    base_path: Path | None = None
    if "base" in table:
        if not isinstance(table["base"], str) or not table["base"]:
            raise ConfigError(f"{where}.base", table["base"],
                              "must be the path of a run config (a string)")
        base_path = (path.parent / table["base"]).resolve()
        if not base_path.is_file():
            raise ConfigError(f"{where}.base", table["base"], f"{base_path} is not a file")
        base = read_toml(base_path)
        base_dir = base_path.parent
    mode = table.get("mode", "grid")
    if mode not in ("grid", "random"):
        raise ConfigError(f"{where}.mode", mode, "must be 'grid' or 'random'")
    parameters = table.get("parameters", {})
    if not isinstance(parameters, dict) or not parameters:
        raise ConfigError(f"{where}.parameters", parameters, "needs at least one key to vary")
    for key, values in parameters.items():
        if not key or any(not part for part in key.split(".")):
            raise ConfigError(f"{where}.parameters.{key}", values,
                              "a key is a dotted path such as 'uppac.c1'")
        if mode == "grid":
            if not isinstance(values, list) or not values:
                raise ConfigError(f"{where}.parameters.{key}", values,
                                  "a grid needs a non-empty list of values")
            for value in values:
                if isinstance(value, float) and not math.isfinite(value):
                    raise ConfigError(f"{where}.parameters.{key}", value, "must be finite")
        if mode == "random":
            if not isinstance(values, dict) or set(values) - {"low", "high", "log"} or \
                    not {"low", "high"} <= set(values):
                raise ConfigError(f"{where}.parameters.{key}", values,
                                  "random search needs {low = …, high = …, log = false}")
            low, high = values["low"], values["high"]
            if not (_number(low) and _number(high) and math.isfinite(low)
                    and math.isfinite(high) and low < high):
                raise ConfigError(f"{where}.parameters.{key}", values,
                                  "needs finite numbers low < high")
            if not isinstance(values.get("log", False), bool):
                raise ConfigError(f"{where}.parameters.{key}.log", values["log"],
                                  "must be true or false")
            if values.get("log") and low <= 0:
                raise ConfigError(f"{where}.parameters.{key}", values, "log needs low > 0")
        if key.startswith("mismatch."):
            if key.split(".", 1)[1] not in MISMATCH_KEYS:
                raise ConfigError(f"{where}.parameters.{key}", values,
                                  f"mismatch keys: {', '.join(MISMATCH_KEYS)}")
            if mode == "grid" and not all(_number(v) and math.isfinite(v) and v > 0
                                          for v in values):
                raise ConfigError(f"{where}.parameters.{key}", values,
                                  "a mismatch scale is a finite number > 0")
    samples = table.get("samples", 0)
    if mode == "random" and (not isinstance(samples, int) or isinstance(samples, bool)
                             or not 1 <= samples <= MAX_RUNS):
        raise ConfigError(f"{where}.samples", samples,
                          f"random search needs 1 <= samples <= {MAX_RUNS}")
    seed = table.get("seed", 0)
    if not isinstance(seed, int) or isinstance(seed, bool) or not 0 <= seed < 2**63:
        raise ConfigError(f"{where}.seed", seed, "must be a whole number >= 0")
    duration = table.get("duration")
    if duration is not None and not (_number(duration) and math.isfinite(duration)
                                     and duration > 0):
        raise ConfigError(f"{where}.duration", duration, "must be a finite number > 0")
    if mode == "grid":
        count = math.prod(len(v) for v in parameters.values())
        if count > MAX_RUNS:
            raise ConfigError(f"{where}.parameters", count,
                              f"the grid has more than {MAX_RUNS} runs")
    digest = hashlib.sha256(raw)
    if base_path is not None:
        digest.update(base_path.read_bytes())
    return SweepSpec(base=base, base_dir=base_dir, mode=mode, parameters=dict(parameters),
                     samples=samples, seed=seed,
                     duration=None if duration is None else float(duration), source=path,
                     sha256=digest.hexdigest())


def expand(spec: SweepSpec) -> list[dict[str, Any]]:
    """Every run's parameter values, in a fixed order."""
    keys = list(spec.parameters)
    if spec.mode == "grid":
        return [dict(zip(keys, combo, strict=True))
                for combo in itertools.product(*(spec.parameters[k] for k in keys))]
    rng = np.random.default_rng(spec.seed)
    runs = []
    for _ in range(spec.samples):
        point = {}
        for key in keys:
            r = spec.parameters[key]
            if r.get("log"):
                point[key] = float(math.exp(rng.uniform(math.log(r["low"]), math.log(r["high"]))))
            else:
                point[key] = float(rng.uniform(r["low"], r["high"]))
        runs.append(point)
    return runs
