"""One configured run, start to finish: robot, reference, simulation, and its output folder.

``sulpes run`` calls :func:`execute`, which runs the one simulation loop
(:func:`sulpes.simulate`).  The folder gets ``config.toml`` (the complete, resolved
configuration: run it again to reproduce the run bit for bit), ``metrics.json`` and the log
``result.npz``.  Nothing is overwritten unless ``force`` is set.

Outputs are atomic: every file is first written in a hidden temporary folder (or file) next
to its target, then renamed into place (:func:`staging_folder`, :func:`atomic_write_text`), so
an interrupted command leaves either the old outputs or the new ones, never a half-written file
that reads as a result.  Left-overs of a killed process are hidden (``.<name>.partial-*``).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from sulpes.atomic import atomic_write_bytes, atomic_write_text, staging_folder, uninterrupted
from sulpes.controllers import Controller
from sulpes.model.robot import Robot
from sulpes.outputs import refuse_overwrite
from sulpes.sim.result import SimulationResult
from sulpes.studies.config import RunConfig, to_toml
from sulpes.studies.metrics import compute_metrics
from sulpes.studies.reproduce import WARM_UP_S, metrics_document, write_metrics
from sulpes.studies.scenarios import Scenario, plant_times, run_scenario
from sulpes.tasks import solve_joint_trajectory

__all__ = ["RunOutput", "RUN_FILES", "execute", "atomic_write_text", "atomic_write_bytes",
           "staging_folder", "uninterrupted"]

RUN_FILES = ("config.toml", "metrics.json", "result.npz")
"""What a run folder holds."""


@dataclass
class RunOutput:
    """What :func:`execute` produced."""

    folder: Path
    robot: Robot
    result: SimulationResult
    metrics: dict[str, Any]
    ik_time_s: float = 0.0
    """Seconds spent solving the joint reference (IK) of the task."""


LOG_EVERY = 10
"""Default decimation of ``result.npz``: every 10th control sample (1 kHz on the paper's 10 kHz
loop), so a 20 s run's file stays near 12 MB.  ``metrics.json`` is always computed from every
sample, before decimation."""


def execute(config: RunConfig, out: str | Path, *, force: bool = False,
            progress: Callable[[float], None] | None = None,
            observer: Callable[[int, Any], None] | None = None,
            log_every: int = LOG_EVERY, compact: bool = False) -> RunOutput:
    """Run ``config`` and write its folder.

    Args:
        config: The run.
        out: Output folder.
        force: Overwrite an existing run folder.
        log_every: Keep every N-th sample in ``result.npz`` (1 keeps all).
        compact: Store ``result.npz`` as float32, compressed.
        progress: Progress callback (fraction done).
        observer: Called as ``observer(sample, plant_state)`` during the run, e.g. a live
            viewer; it sees the true state but cannot change anything.

    Raises:
        ResultFileError: The folder already holds a run and ``force`` is False.
        WorkspaceError: The circle leaves the robot's workspace.
    """
    folder = Path(out)
    refuse_overwrite([folder / name for name in RUN_FILES], force=force,
                     instead="another output folder")
    robot = config.load_robot()
    # Resolved and validated once: the scenario, the controller (built once) and the document.
    run = config.resolve(robot)
    scenario, controller, document = run.scenario, run.controller, run.document
    started = time.perf_counter()
    trajectory = solve_joint_trajectory(robot, scenario.task, plant_times(scenario),
                                        posture=_array(config.posture),
                                        posture_weights=_array(config.posture_weights))
    ik_time = time.perf_counter() - started
    # numba compiles (or loads from its cache) before the timed run, so that wall_time_s is
    # simulation only and compile_time_s is reported apart.  The warm-up runs the same
    # controller object; simulate resets it before the run.
    compile_time = _warm_up(robot, scenario, controller)
    result = run_scenario(robot, scenario, controller, trajectory=trajectory,
                          progress=progress, observer=observer)
    result.metadata["config"] = document
    metrics = metrics_document(scenario, {config.controller: compute_metrics(result, scenario)},
                               compile_time_s=compile_time)
    # The log first, the config last: a folder with config.toml holds a complete run.
    with staging_folder(folder, order=("result.npz", "metrics.json", "config.toml")) as stage:
        result.save(stage / "result.npz", overwrite=True, log_every=log_every, compact=compact)
        write_metrics(stage / "metrics.json", metrics)
        (stage / "config.toml").write_text(to_toml(document))
    return RunOutput(folder, robot, result, metrics, ik_time)


def _warm_up(robot: Robot, scenario: Scenario, controller: Controller) -> float:
    """:func:`sulpes.studies.reproduce.warm_up` for the run's own controller object (so that a run
    builds its controller once): it runs :data:`~sulpes.studies.reproduce.WARM_UP_S` seconds of
    ``scenario``, and the run that follows resets it; returns the seconds it took."""
    started = time.perf_counter()
    short = scenario.with_duration(WARM_UP_S)
    run_scenario(robot, short, controller,
                 trajectory=solve_joint_trajectory(robot, short.task, plant_times(short)))
    return time.perf_counter() - started


def _array(values: tuple[float, ...] | None) -> np.ndarray | None:
    return None if values is None else np.asarray(values, dtype=float)
