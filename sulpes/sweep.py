"""Parameter sweeps: a grid or a random search over any run-config key, on a pool or on Ray.

A sweep file (TOML) names a base run config and the keys to vary::

    [sweep]
    base = "double_pendulum.toml"   # a run config, relative to this file (default: case 1)
    mode = "grid"                   # or "random", with `samples` and `seed`
    duration = 2.0                  # overrides run.duration in every run (optional)

    [sweep.parameters]
    "uppac.c1" = [50.0, 100.0, 200.0]            # grid: a list of values
    "patient.activity" = [0.1, 0.5]
    "run.seed" = [0, 1]
    "mismatch.mass_scale" = [0.5, 1.0, 1.5]      # plant-only model mismatch
    # random: "uppac.c2" = {low = 200.0, high = 1000.0, log = true}

Keys are dotted paths into the run config (``[uppac.funnel] lower_rate`` is
``"uppac.funnel.lower_rate"``), plus ``mismatch.mass_scale``, ``mismatch.stiffness_scale``
and ``mismatch.motor_inertia_scale``, which perturb the plant's robot only (the controllers
keep the nominal numbers).  Each run returns a summary, not its log; a run that fails is
recorded with its error and the sweep goes on.  Rows are appended to ``sweep.csv`` as runs
finish, so an interrupted sweep resumes where it stopped (``resume=True``).
"""

from __future__ import annotations

import copy
import csv
import itertools
import json
import math
import os
import time
import traceback
from collections.abc import Callable, Mapping, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from sulpes.errors import ConfigError, ResultFileError

__all__ = ["SweepSpec", "load_sweep", "expand", "run_one", "run_sweep", "SUMMARY_COLUMNS"]

MISMATCH_KEYS = ("mass_scale", "stiffness_scale", "motor_inertia_scale")
SUMMARY_COLUMNS = ("run", "status", "error", "wall_time_s", "sum_motor_error_mae",
                   "max_funnel_ratio", "max_velocity_ratio", "guard_events",
                   "sum_endpoint_error_mae", "sum_input_std", "motor_error_mae",
                   "endpoint_error_mae")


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


def load_sweep(path: str | Path) -> SweepSpec:
    """Read and validate a sweep file.

    Raises:
        ConfigError: Unknown keys, wrong types, an empty grid, bad ranges; the message names
            the file and the key.
    """
    from sulpes.config import read_toml

    path = Path(path)
    document = read_toml(path)
    where = f"{path}: sweep"
    if set(document) != {"sweep"}:
        raise ConfigError(f"{path}", sorted(document), "a sweep file has one [sweep] table")
    table = document["sweep"]
    known = {"base", "mode", "samples", "seed", "duration", "parameters"}
    unknown = sorted(set(table) - known)
    if unknown:
        raise ConfigError(f"{where}.{unknown[0]}", table[unknown[0]], "unknown key",
                          f"Known: {', '.join(sorted(known))}.")
    base: dict[str, Any] = {}
    base_dir = path.parent
    if "base" in table:
        base_path = (path.parent / table["base"]).resolve()
        base = read_toml(base_path)
        base_dir = base_path.parent
    mode = table.get("mode", "grid")
    if mode not in ("grid", "random"):
        raise ConfigError(f"{where}.mode", mode, "must be 'grid' or 'random'")
    parameters = table.get("parameters", {})
    if not isinstance(parameters, dict) or not parameters:
        raise ConfigError(f"{where}.parameters", parameters, "needs at least one key to vary")
    for key, values in parameters.items():
        if mode == "grid" and (not isinstance(values, list) or not values):
            raise ConfigError(f"{where}.parameters.{key}", values,
                              "a grid needs a non-empty list of values")
        if mode == "random":
            if not isinstance(values, dict) or set(values) - {"low", "high", "log"} or \
                    not {"low", "high"} <= set(values):
                raise ConfigError(f"{where}.parameters.{key}", values,
                                  "random search needs {low = …, high = …, log = false}")
            low, high = values["low"], values["high"]
            if not (math.isfinite(low) and math.isfinite(high) and low < high):
                raise ConfigError(f"{where}.parameters.{key}", values, "needs low < high")
            if values.get("log") and low <= 0:
                raise ConfigError(f"{where}.parameters.{key}", values, "log needs low > 0")
        if key.startswith("mismatch.") and key.split(".", 1)[1] not in MISMATCH_KEYS:
            raise ConfigError(f"{where}.parameters.{key}", values,
                              f"mismatch keys: {', '.join(MISMATCH_KEYS)}")
    samples = table.get("samples", 0)
    if mode == "random" and (not isinstance(samples, int) or samples < 1):
        raise ConfigError(f"{where}.samples", samples, "random search needs samples >= 1")
    duration = table.get("duration")
    if duration is not None and not (isinstance(duration, (int, float)) and duration > 0):
        raise ConfigError(f"{where}.duration", duration, "must be a positive number")
    return SweepSpec(base=base, base_dir=base_dir, mode=mode, parameters=dict(parameters),
                     samples=samples, seed=int(table.get("seed", 0)),
                     duration=None if duration is None else float(duration), source=path)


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


def _apply(document: dict[str, Any], key: str, value: Any) -> None:
    parts = key.split(".")
    table = document
    for part in parts[:-1]:
        table = table.setdefault(part, {})
        if not isinstance(table, dict):
            raise ConfigError(key, value, f"{part} is not a table")
    table[parts[-1]] = value


def run_one(base: Mapping[str, Any], base_dir: str, values: Mapping[str, Any],
            duration: float | None) -> dict[str, Any]:
    """One run of a sweep, returning its summary (never raising: errors are recorded)."""
    started = time.perf_counter()
    try:
        from sulpes.config import parse_config
        from sulpes.metrics import compute_metrics
        from sulpes.safety.faults import perturbed_robot
        from sulpes.scenarios import run_scenario

        document = copy.deepcopy(dict(base))
        mismatch = {}
        for key, value in values.items():
            if key.startswith("mismatch."):
                mismatch[key.split(".", 1)[1]] = float(value)
            else:
                _apply(document, key, value)
        if duration is not None:
            _apply(document, "run.duration", duration)
        config = parse_config(document, base=Path(base_dir))
        nominal = config.load_robot()
        scenario = config.scenario_for(nominal)
        plant = perturbed_robot(nominal, **mismatch) if mismatch else nominal
        from sulpes.fast import FAST_CONTROLLERS, numba_available, run_fast

        if numba_available() and config.controller in FAST_CONTROLLERS and config.posture is None:
            result = run_fast(plant, scenario, config.controller)
        else:
            result = run_scenario(plant, scenario, config.controller)
        m = compute_metrics(result, scenario)
        return {
            "status": "ok", "error": "", "wall_time_s": time.perf_counter() - started,
            "sum_motor_error_mae": float(sum(m["motor_error_mae"])),
            "max_funnel_ratio": _max(m["max_funnel_ratio"]),
            "max_velocity_ratio": _max(m["max_velocity_ratio"]),
            "guard_events": m["guard_events"],
            "sum_endpoint_error_mae": float(sum(m["endpoint_error_mae"])),
            "sum_input_std": float(sum(m["input_std"])),
            "motor_error_mae": json.dumps(m["motor_error_mae"]),
            "endpoint_error_mae": json.dumps(m["endpoint_error_mae"]),
        }
    except Exception as err:  # a failed run is data, not the end of the sweep
        last = traceback.format_exception_only(type(err), err)[-1].strip()
        return {"status": "error", "error": last[:500],
                "wall_time_s": time.perf_counter() - started}


def _max(values: Sequence[float | None]) -> float:
    finite = [v for v in values if v is not None]
    return math.inf if len(finite) < len(values) else float(max(finite))


def _read_rows(path: Path) -> list[dict[str, str]]:
    with path.open(newline="") as handle:
        return list(csv.DictReader(handle))


def run_sweep(spec: SweepSpec, out: str | Path, *, backend: str = "pool",
              workers: int | None = None, resume: bool = False, force: bool = False,
              progress: Callable[[int, int], None] | None = None) -> list[dict[str, Any]]:
    """Run every point of ``spec``; write ``sweep.csv``, ``sweep.json`` and ``sweep.png``.

    Args:
        spec: The sweep.
        out: Output folder.
        backend: ``"pool"`` (local processes, one per core by default) or ``"ray"``.
        workers: Pool size (``pool`` only).
        resume: Skip the runs ``sweep.csv`` already holds.
        force: Start afresh over an existing ``sweep.csv``.

    Raises:
        ResultFileError: ``sweep.csv`` exists and neither ``resume`` nor ``force`` is set.
        ConfigError: Unknown backend, or Ray is not installed.
    """
    folder = Path(out)
    table = folder / "sweep.csv"
    points = expand(spec)
    columns = [*SUMMARY_COLUMNS[:2], *spec.parameters, *SUMMARY_COLUMNS[2:]]
    done: dict[int, dict[str, Any]] = {}
    if table.exists():
        if force:
            table.unlink()
        elif resume:
            done = {int(row["run"]): row for row in _read_rows(table)}
        else:
            raise ResultFileError(f"{table} exists; pass --resume to continue it or --force "
                                  "to start afresh.")
    folder.mkdir(parents=True, exist_ok=True)
    todo = [(i, p) for i, p in enumerate(points) if i not in done]
    new = not table.exists()
    with table.open("a", newline="") as handle:
        writer = csv.DictWriter(handle, fieldnames=columns, extrasaction="ignore")
        if new:
            writer.writeheader()
        base_dir = str(spec.base_dir)

        def record(index: int, summary: dict[str, Any]) -> None:
            row = {"run": index, **points[index], **summary}
            writer.writerow(row)
            handle.flush()
            done[index] = row
            if progress is not None:
                progress(len(done), len(points))

        if backend == "pool":
            count = workers or os.cpu_count() or 1
            with ProcessPoolExecutor(max_workers=count) as pool:
                futures = {pool.submit(run_one, spec.base, base_dir, p, spec.duration): i
                           for i, p in todo}
                for future in as_completed(futures):
                    record(futures[future], future.result())
        elif backend == "ray":
            try:
                import ray
            except ImportError as err:
                raise ConfigError("backend", "ray", "Ray is not installed",
                                  "pip install 'sulpes[ray]'") from err
            started_here = not ray.is_initialized()
            if started_here:
                ray.init(num_cpus=workers or os.cpu_count() or 1, include_dashboard=False,
                         log_to_driver=False)
            try:
                remote = ray.remote(run_one)
                pending = {remote.remote(spec.base, base_dir, p, spec.duration): i
                           for i, p in todo}
                while pending:
                    ready, _ = ray.wait(list(pending), num_returns=1)
                    for ref in ready:
                        record(pending.pop(ref), ray.get(ref))
            finally:
                if started_here:
                    ray.shutdown()
        else:
            raise ConfigError("backend", backend, "must be 'pool' or 'ray'")
    rows = [done[i] for i in sorted(done)]
    (folder / "sweep.json").write_text(json.dumps(
        {"parameters": spec.parameters, "mode": spec.mode, "rows": rows}, indent=2,
        default=str) + "\n")
    _plot(folder / "sweep.png", rows, list(spec.parameters))
    return rows


def _plot(path: Path, rows: Sequence[Mapping[str, Any]], keys: Sequence[str]) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ok = [r for r in rows if r.get("status") == "ok"]
    fig, axes = plt.subplots(1, len(keys), figsize=(4.2 * len(keys), 3.4), squeeze=False)
    for ax, key in zip(axes[0], keys, strict=True):
        x = [float(r[key]) for r in ok]
        y = [float(r["sum_motor_error_mae"]) for r in ok]
        ax.scatter(x, y, s=18)
        ax.set_xlabel(key)
        ax.set_ylabel("Σ MAE z₁ [rad]")
        ax.set_yscale("log")
        ax.grid(alpha=0.3)
    failed = len(rows) - len(ok)
    fig.suptitle(f"{len(ok)} runs" + (f", {failed} failed" if failed else ""))
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def with_duration(spec: SweepSpec, duration: float | None) -> SweepSpec:
    """The same sweep with every run's duration set."""
    return spec if duration is None else replace(spec, duration=duration)
