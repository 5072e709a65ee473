"""One sweep point's run and summary (:func:`run_one`), and points that share a robot run
together as a batch (:func:`run_points`); a run that fails is a row with its error.
"""

from __future__ import annotations

import copy
import json
import math
import time
import traceback
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

from sulpes.errors import ConfigError

if TYPE_CHECKING:
    from sulpes.studies.config import ResolvedRun

__all__ = ["BATCH_BYTES", "SUMMARY_COLUMNS", "run_one", "run_points"]


SUMMARY_COLUMNS = ("run", "status", "error", "wall_time_s", "sum_motor_error_mae",
                   "max_funnel_ratio", "max_velocity_ratio", "guard_events",
                   "sum_endpoint_error_mae", "sum_input_std", "motor_error_mae",
                   "endpoint_error_mae")


def _apply(document: dict[str, Any], key: str, value: Any) -> None:
    parts = key.split(".")
    table = document
    for part in parts[:-1]:
        table = table.setdefault(part, {})
        if not isinstance(table, dict):
            raise ConfigError(key, value, f"{part} is not a table")
    table[parts[-1]] = value


def _build(base: Mapping[str, Any], base_dir: str, values: Mapping[str, Any],
           duration: float | None) -> tuple[ResolvedRun, dict[str, float]]:
    """One point's run, resolved once on the nominal robot (its controller built once), and
    its plant mismatch."""
    from sulpes.studies.config import parse_config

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
    return config.resolve(config.load_robot()), mismatch


def _summary(result: Any, scenario: Any, wall_time: float) -> dict[str, Any]:
    from sulpes.studies.metrics import compute_metrics

    m = compute_metrics(result, scenario)
    return {
        "status": "ok", "error": "", "wall_time_s": wall_time,
        "sum_motor_error_mae": float(sum(m["motor_error_mae"])),
        "max_funnel_ratio": _max(m["max_funnel_ratio"]),
        "max_velocity_ratio": _max(m["max_velocity_ratio"]),
        "guard_events": m["guard_events"],
        "sum_endpoint_error_mae": float(sum(m["endpoint_error_mae"])),
        "sum_input_std": float(sum(m["input_std"])),
        "motor_error_mae": json.dumps(m["motor_error_mae"]),
        "endpoint_error_mae": json.dumps(m["endpoint_error_mae"]),
    }


def _failure(err: BaseException, started: float) -> dict[str, Any]:
    last = traceback.format_exception_only(type(err), err)[-1].strip()
    return {"status": "error", "error": last[:500], "wall_time_s": time.perf_counter() - started}


def run_one(base: Mapping[str, Any], base_dir: str, values: Mapping[str, Any],
            duration: float | None) -> dict[str, Any]:
    """One run of a sweep, returning its summary (never raising: errors are recorded)."""
    started = time.perf_counter()
    try:
        run, mismatch = _build(base, base_dir, values, duration)
    except Exception as err:  # a failed run is data, not the end of the sweep
        return _failure(err, started)
    return _run_alone(run, mismatch, started)


def _run_alone(run: ResolvedRun, mismatch: Mapping[str, float], started: float
               ) -> dict[str, Any]:
    """One resolved point run by itself, on its plant (the nominal robot, perturbed by the
    mismatch); its summary, never raising."""
    try:
        from sulpes.safety.faults import perturbed_robot
        from sulpes.studies.scenarios import run_scenario

        plant = perturbed_robot(run.robot, **mismatch) if mismatch else run.robot
        result = run_scenario(plant, run.scenario, run.controller)
        return _summary(result, run.scenario, time.perf_counter() - started)
    except Exception as err:  # a failed run is data, not the end of the sweep
        return _failure(err, started)


BATCH_BYTES = 1.5e9
"""Largest log a batch of one worker may hold in memory [bytes]."""


def run_points(base: Mapping[str, Any], base_dir: str, points: Sequence[Mapping[str, Any]],
               duration: float | None) -> list[dict[str, Any]]:
    """Several runs of a sweep in one worker, their summaries in order (never raising).

    Points that share the robot, the time grid and the controller class advance together as
    lockstep batches (:mod:`sulpes.sim.batch`); a point with a plant mismatch, a posture task or a
    plain Python controller runs alone, as :func:`run_one` does.
    """
    from sulpes.sim.batch import BatchRun, batch_key, simulate_batch
    from sulpes.sim.loop import Timing

    summaries: list[dict[str, Any] | None] = [None] * len(points)
    groups: dict[Any, list[tuple[int, Any, Any, Any]]] = {}
    alone: dict[int, ResolvedRun] = {}
    for index, values in enumerate(points):
        started = time.perf_counter()
        try:
            run, mismatch = _build(base, base_dir, values, duration)
            config, robot, scenario, controller = run.config, run.robot, run.scenario, \
                run.controller
            timing = Timing.of(scenario.duration, scenario.dt, scenario.control_period,
                               scenario.measurement_delay, 1)
            key = None if mismatch or config.posture is not None else \
                batch_key(robot, controller, timing)
        except Exception as err:  # recorded, the sweep goes on
            summaries[index] = _failure(err, started)
            continue
        alone[index] = run
        if key is None:
            summaries[index] = _run_alone(run, mismatch, started)
            continue
        # The robot object is part of the key: runs of one URDF share the first one loaded.
        urdf_key = (str(robot.path), robot.joint_names, timing, type(controller))
        shared = groups.setdefault(urdf_key, [])
        shared.append((index, shared[0][1] if shared else robot, scenario, controller))
    for members in groups.values():
        robot, first_scenario = members[0][1], members[0][2]
        timing = Timing.of(first_scenario.duration, first_scenario.dt,
                           first_scenario.control_period, first_scenario.measurement_delay, 1)
        per_run = 8 * 40 * robot.nq * timing.samples
        size = max(1, min(64, int(BATCH_BYTES // per_run)))
        for first in range(0, len(members), size):
            chunk = members[first:first + size]
            started = time.perf_counter()
            try:
                keys = {batch_key(robot, c, timing) for _, _, _, c in chunk}
                if len(keys) != 1:
                    raise ConfigError("sweep", len(keys), "runs differ in a shared controller "
                                                          "argument")
                references: dict[str, Any] = {}
                starts = [_start(robot, sc, references) for _, _, sc, _ in chunk]
                results = simulate_batch(robot, [
                    BatchRun(c, task=sc.task, patient=sc.patient, initial_state=start,
                             noise=sc.noise, seed=sc.seed, trajectory=trajectory)
                    for (_, _, sc, c), (trajectory, start) in zip(chunk, starts, strict=True)],
                    duration=timing.duration,
                    plant_dt=timing.plant_dt, control_period=timing.period,
                    measurement_delay=timing.measurement_delay)
            except Exception:  # one bad run must not sink its batch: run them alone
                for index, _, _, _ in chunk:
                    summaries[index] = _run_alone(alone[index], {}, time.perf_counter())
                continue
            wall = (time.perf_counter() - started) / len(chunk)
            for (index, _, sc, _), result in zip(chunk, results, strict=True):
                try:
                    summaries[index] = _summary(result, sc, wall)
                except Exception as err:
                    summaries[index] = _failure(err, started)
    return [s if s is not None else {"status": "error", "error": "not run",
                                     "wall_time_s": 0.0} for s in summaries]


def _start(robot: Any, scenario: Any, cache: dict[str, Any]) -> tuple[Any, Any]:
    """The joint reference (solved once per task) and the start of
    :func:`~sulpes.studies.scenarios.run_scenario`: the one recipe of :mod:`sulpes.sim.setup`
    (the droop equilibrium of SPEC §11 with the outer loop's K_a and the scenario's ε_0)."""
    from sulpes.sim.setup import droop_start, run_reference

    key = repr(scenario.task)
    if key not in cache:
        cache[key] = run_reference(robot, scenario)
    trajectory = cache[key]
    return trajectory, droop_start(robot, scenario, trajectory)


def _max(values: Sequence[float | None]) -> float:
    finite = [v for v in values if v is not None]
    return math.inf if len(finite) < len(values) else float(max(finite))
