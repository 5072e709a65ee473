"""One configured run, start to finish: robot, reference, simulation, and its output folder.

``sulpes run`` calls :func:`execute`; the paper's controllers run on the compiled fast path
(:mod:`sulpes.fast`, equal to the readable path to rounding) when numba is installed.  The
folder gets ``config.toml`` (the complete, resolved configuration: run it again to reproduce
the run bit for bit), ``metrics.json`` and the log ``result.npz``.  Nothing is overwritten
unless ``force`` is set.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from sulpes.config import RunConfig, resolved_config, to_toml
from sulpes.errors import ResultFileError
from sulpes.metrics import compute_metrics
from sulpes.reproduce import metrics_document, write_metrics
from sulpes.robot import Robot
from sulpes.scenarios import plant_times, run_scenario
from sulpes.simulate import SimulationResult
from sulpes.task import solve_joint_trajectory

__all__ = ["RunOutput", "RUN_FILES", "execute"]

RUN_FILES = ("config.toml", "metrics.json", "result.npz")
"""What a run folder holds."""


@dataclass
class RunOutput:
    """What :func:`execute` produced."""

    folder: Path
    robot: Robot
    result: SimulationResult
    metrics: dict[str, Any]


def execute(config: RunConfig, out: str | Path, *, force: bool = False,
            progress: Callable[[float], None] | None = None,
            observer: Callable[[int, Any], None] | None = None) -> RunOutput:
    """Run ``config`` and write its folder.

    Args:
        config: The run.
        out: Output folder.
        force: Overwrite an existing run folder.
        progress: Progress callback (fraction done).
        observer: Called as ``observer(sample, plant_state)`` during the run, e.g. a live
            viewer; it sees the true state but cannot change anything.

    Raises:
        ResultFileError: The folder already holds a run and ``force`` is False.
        WorkspaceError: The circle leaves the robot's workspace.
    """
    folder = Path(out)
    taken = [folder / name for name in RUN_FILES if (folder / name).exists()]
    if taken and not force:
        raise ResultFileError(f"{taken[0]} exists; choose another output folder or pass "
                              "--force to overwrite it.")
    robot = config.load_robot()
    scenario = config.scenario_for(robot)
    document = resolved_config(config, robot)
    trajectory = solve_joint_trajectory(robot, scenario.task, plant_times(scenario),
                                        posture=_array(config.posture),
                                        posture_weights=_array(config.posture_weights))
    from sulpes.fast import FAST_CONTROLLERS, numba_available, run_fast

    if numba_available() and config.controller in FAST_CONTROLLERS:
        result = run_fast(robot, scenario, config.controller, trajectory, observer=observer)
        if progress is not None:
            progress(1.0)
    else:
        result = run_scenario(robot, scenario, config.controller, trajectory=trajectory,
                              progress=progress, observer=observer)
    result.metadata["config"] = document
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "config.toml").write_text(to_toml(document))
    result.save(folder / "result.npz", overwrite=True)
    metrics = metrics_document(scenario, {config.controller: compute_metrics(result, scenario)})
    write_metrics(folder / "metrics.json", metrics)
    return RunOutput(folder, robot, result, metrics)


def _array(values: tuple[float, ...] | None) -> np.ndarray | None:
    return None if values is None else np.asarray(values, dtype=float)
