"""Reproduce the paper's case studies: run the three controllers, write metrics, report, figures.

``sulpes reproduce`` and ``notebooks/reproduce_case1.ipynb`` call :func:`reproduce_case`.  The
output folder of a case holds ``metrics.json`` (schema in the README), ``report.md`` and the
PNG figures; with ``save_runs`` also each controller's full log as ``<name>.npz``.

Compilation is timed apart from simulation: before the timed runs, :func:`warm_up` runs each
controller for :data:`WARM_UP_S` seconds, which compiles its numba kernels (or loads them from
numba's on-disk cache).  ``metrics.json`` reports that time as ``compile_time_s``; each run's
``wall_time_s`` is then simulation only.  The warm-up changes no number of the timed runs.
"""

from __future__ import annotations

import json
import math
import multiprocessing
import os
import time
from collections.abc import Callable, Mapping, Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from sulpes.atomic import staging_folder
from sulpes.errors import ResultFileError
from sulpes.model.robot import Robot, load_robot, shipped_urdf
from sulpes.sim.result import SimulationResult
from sulpes.studies.case_figures import figure_names
from sulpes.studies.figure_data import FigureData, figure_data
from sulpes.studies.metrics import compute_metrics
from sulpes.studies.report import case2_claims, case_claims, render_report, write_figures
from sulpes.studies.scenarios import (
    PAPER_CONTROLLERS,
    Scenario,
    plant_times,
    run_scenario,
    scenario,
)
from sulpes.tasks import solve_joint_trajectory

__all__ = ["CaseOutput", "reproduce_case", "reproduce_cases", "metrics_document",
           "write_metrics", "warm_up", "WARM_UP_S"]

OUTPUT_FILES = ("metrics.json", "report.md")
"""Files of a case folder that are never overwritten without force."""


@dataclass
class CaseOutput:
    """What :func:`reproduce_case` produced."""

    case: int
    folder: Path
    metrics: dict[str, Any]
    results: dict[str, SimulationResult]
    """The full logs, by controller, where ``save_runs`` or this case's figures needed them;
    else empty (each run's metrics are taken from its log, and the log is not kept: 110–150
    MB each).  :func:`reproduce_cases` with its pool of workers keeps them only for
    ``save_runs``: for the figures they send what the figures draw
    (:class:`~sulpes.studies.figure_data.FigureData`); on one core, or without ``fork``, it
    reproduces case by case, as this function does."""
    figures: list[str]


def metrics_document(scenario: Scenario, per_controller: dict[str, dict[str, Any]], *,
                     compile_time_s: float | None = None) -> dict[str, Any]:
    """The ``metrics.json`` document: ``{"case", "dt_s", "duration_s", "controllers"}``, and
    ``"compile_time_s"`` (seconds spent compiling before the timed runs) when it is given."""
    document: dict[str, Any] = {"case": scenario.case, "dt_s": scenario.dt,
                                "duration_s": scenario.duration}
    if compile_time_s is not None:
        document["compile_time_s"] = compile_time_s
    document["controllers"] = per_controller
    return document


WARM_UP_S = 0.01
"""Simulated seconds of the warm-up run that compiles a controller's kernels (100 samples)."""


def warm_up(robot: Robot, run_def: Scenario, controllers: Sequence[str]) -> float:
    """Run each controller of ``controllers`` for :data:`WARM_UP_S` seconds of ``run_def`` so
    that numba compiles (or loads from its cache) every kernel the full runs call; returns the
    seconds it took.  Compiled code stays in this process and in processes forked from it, so
    the timed runs that follow measure simulation only.  Nothing of the warm-up is kept."""
    started = time.perf_counter()
    short = run_def.with_duration(WARM_UP_S)
    trajectory = solve_joint_trajectory(robot, short.task, plant_times(short))
    for name in controllers:
        run_scenario(robot, short, name, trajectory=trajectory)
    return time.perf_counter() - started


def write_metrics(path: Path, document: dict[str, Any]) -> None:
    """Write ``metrics.json`` as strict JSON (no NaN or Infinity)."""
    path.write_text(json.dumps(document, indent=2, allow_nan=False) + "\n")


def _check_free(folder: Path, force: bool, names: Sequence[str]) -> None:
    taken = [folder / n for n in names if (folder / n).exists()]
    if taken and not force:
        raise ResultFileError(f"{taken[0]} exists; choose another output folder or pass "
                              "--force (force=True) to overwrite.")


def reproduce_case(
    case: int,
    out: str | Path,
    *,
    duration: float | None = None,
    controllers: Sequence[str] = PAPER_CONTROLLERS,
    robot: Robot | None = None,
    force: bool = False,
    save_runs: bool = False,
    figures: bool = True,
    progress: Callable[[str, float], None] | None = None,
    workers: int | None = None,
    results: Mapping[str, SimulationResult | FigureData | None] | None = None,
    compile_time: float | None = None,
    metrics: dict[str, dict[str, Any]] | None = None,
    claims2: list[Any] | None = None,
) -> CaseOutput:
    """Run the paper's case ``case`` for each controller and write its outputs to ``out``.

    Args:
        case: 1 or 2.
        out: Output folder (created).
        duration: Simulated time [s]; default the case's (20 s, 25 s).
        controllers: Names from :data:`~sulpes.studies.scenarios.PAPER_CONTROLLERS` (and ``pd``).
        robot: The plant's robot; default the shipped ``sulpes_arm.urdf``.
        force: Overwrite existing outputs.
        save_runs: Also save each controller's full log as ``<name>.npz``.
        figures: Write the PNG figures (with ``force`` and without figures, those of an
            earlier run in ``out`` are removed: they would not be this run's).
        progress: ``(controller, fraction)`` callback (only when the controllers run in this
            process, ``workers=1``).
        workers: Processes that run the controllers side by side, then draw the figures
            (Linux fork); default one per core, at most one per controller for the runs;
            results do not depend on it.
        results: The runs, if already simulated (:func:`reproduce_cases` runs every case's
            controllers in one pool); then nothing is simulated here.  A None entry is a run
            whose log was not kept, a :class:`~sulpes.studies.figure_data.FigureData` one of
            which only what the figures draw was kept (its ``metrics`` are given).
        compile_time: With ``results``: the seconds their warm-up took (``compile_time_s``).
            Without, this function times its own :func:`warm_up`.
        metrics: With ``results``: their :func:`compute_metrics`, if already computed.
        claims2: Case 2's time-domain claims, if already computed from UPPAC's run (then
            ``results`` need not hold it).

    Raises:
        ResultFileError: An output exists and ``force`` is False.
    """
    folder = Path(out)
    _check_free(folder, force, [*OUTPUT_FILES, *(f"{n}.npz" for n in controllers if save_runs)])
    robot = robot if robot is not None else load_robot(shipped_urdf("sulpes_arm.urdf"))
    run_def = scenario(case, duration)
    per_controller: dict[str, dict[str, Any]] = {}
    known = dict(metrics or {})
    names = list(controllers)
    # The logs are kept only where something reads them after their metrics: the figures,
    # the saved runs.  Otherwise each is dropped once its metrics (and, for UPPAC on case 2,
    # the case's time-domain claims) are taken.
    keep = figures or save_runs
    if results is not None:
        results = dict(results)
        trajectory = None
        count = 0
    else:
        results = {}
        compile_time = warm_up(robot, run_def, names)
        trajectory = solve_joint_trajectory(robot, run_def.task, plant_times(run_def))
        count = min(workers or os.cpu_count() or 1, len(names))
    if count > 1 and "fork" in multiprocessing.get_all_start_methods():
        # Forked workers inherit the robot and the reference; only names and results travel.
        _SHARED.update(robot=robot, scenario=run_def, trajectory=trajectory,
                       send="log" if keep else None)
        context = multiprocessing.get_context("fork")
        try:
            with ProcessPoolExecutor(max_workers=count, mp_context=context) as pool:
                for name, (result, measured, claims) in zip(
                        names, pool.map(_run_shared, names), strict=True):
                    results[name] = result
                    known[name] = measured
                    if claims is not None:
                        claims2 = claims
        finally:
            _SHARED.clear()
    for name in controllers:
        callback = None if progress is None else (lambda f, n=name: progress(n, f))
        if name in results:
            result = results[name]
        else:
            result = run_scenario(robot, run_def, name, trajectory=trajectory,
                                  progress=callback)
        if callback is not None:
            callback(1.0)
        if isinstance(result, SimulationResult):
            per_controller[name] = (known[name] if name in known
                                    else compute_metrics(result, run_def))
            if case == 2 and name == "uppac" and claims2 is None:
                claims2 = case2_claims(result, run_def)
        else:  # no log here (None, or what the figures draw of it): its metrics are given
            per_controller[name] = known[name]
        results[name] = result if keep else None
        del result
    kept = {name: r for name in controllers if (r := results[name]) is not None}
    logs = {name: r for name, r in kept.items() if isinstance(r, SimulationResult)}
    document = metrics_document(run_def, per_controller, compile_time_s=compile_time)
    claims = case_claims(case, document)
    if case == 2 and claims2 is not None:
        claims += claims2
    # Every output goes into a temporary folder next to ``folder`` and is then renamed into
    # place (metrics.json and report.md last): an interrupted reproduce leaves no partial case.
    with staging_folder(folder, order=("metrics.json", "report.md")) as stage:
        if save_runs:
            for name, run in logs.items():
                run.save(stage / f"{name}.npz", overwrite=True)
        write_metrics(stage / "metrics.json", document)
        names = (write_figures(stage, case, kept, run_def,
                               workers=workers or os.cpu_count() or 1)
                 if figures else [])
        (stage / "report.md").write_text(render_report(case, run_def, document, claims, names))
    if force and not figures:  # the figures of an earlier run would not be this run's
        for name in figure_names(case):
            (folder / name).unlink(missing_ok=True)
    return CaseOutput(case, folder, document, logs, names)


def reproduce_cases(folders: dict[int, Path], *, duration: float | None = None,
                    force: bool = False, save_runs: bool = False, figures: bool = True,
                    workers: int | None = None) -> list[CaseOutput]:
    """Reproduce several cases, every (case, controller) run side by side in one pool.

    The joint references of all cases are solved first (in parallel), then all runs go to one
    pool of forked workers, longest first, then each case's outputs are written as
    :func:`reproduce_case` writes them.  The numbers do not depend on it.

    Raises:
        ResultFileError: An output exists and ``force`` is False.
    """
    for folder in folders.values():
        _check_free(folder, force, [*OUTPUT_FILES, *(f"{n}.npz" for n in PAPER_CONTROLLERS
                                                     if save_runs)])
    robot = load_robot(shipped_urdf("sulpes_arm.urdf"))
    definitions = {case: scenario(case, duration) for case in folders}
    count = workers or os.cpu_count() or 1
    jobs = sorted(((case, name) for case in folders for name in PAPER_CONTROLLERS),
                  key=lambda job: -definitions[job[0]].duration)
    if count < 2 or "fork" not in multiprocessing.get_all_start_methods():
        return [reproduce_case(case, folder, duration=duration, force=force,
                               save_runs=save_runs, robot=robot, workers=1, figures=figures)
                for case, folder in folders.items()]
    context = multiprocessing.get_context("fork")
    # A worker sends its run's log only for save_runs; for the figures, what they draw of it
    # (a few MB instead of 110-150 MB: the parent holds every case's runs at once).
    _SHARED.update(robot=robot, definitions=definitions,
                   send="log" if save_runs else "figures" if figures else None)
    try:
        with ProcessPoolExecutor(max_workers=count, mp_context=context) as pool:
            references = dict(zip(folders, pool.map(_solve_shared, list(folders)),
                                  strict=True))
            _SHARED["trajectories"] = references
        # Compile once here, before the fork: every worker inherits the compiled kernels.
        compiled = {case: warm_up(robot, definitions[case], PAPER_CONTROLLERS)
                    for case in folders}
        with ProcessPoolExecutor(max_workers=count, mp_context=context) as pool:
            runs = dict(zip(jobs, pool.map(_run_job, jobs), strict=True))
    finally:
        _SHARED.clear()
    return [reproduce_case(case, folder, duration=duration, force=force, save_runs=save_runs,
                           robot=robot, compile_time=compiled[case], figures=figures,
                           workers=count,
                           results={name: runs[(case, name)][0] for name in PAPER_CONTROLLERS},
                           metrics={name: runs[(case, name)][1] for name in PAPER_CONTROLLERS},
                           claims2=runs.get((case, "uppac"), (None, None, None))[2])
            for case, folder in folders.items()]


_SHARED: dict[str, Any] = {}
"""What forked workers of :func:`reproduce_case` inherit (set just before the fork)."""


def _solve_shared(case: int) -> Any:
    definition = _SHARED["definitions"][case]
    return solve_joint_trajectory(_SHARED["robot"], definition.task, plant_times(definition))


Outcome = tuple[SimulationResult | FigureData | None, dict[str, Any], list[Any] | None]
"""A worker's run: its log (``_SHARED["send"]`` "log"), what the figures draw of it
("figures"), or None where nothing reads it later (a log is 110–150 MB to send back and
hold); its metrics; and, for UPPAC on case 2, the case's time-domain claims."""


def _outcome(name: str, definition: Scenario, result: SimulationResult) -> Outcome:
    claims = case2_claims(result, definition) if definition.case == 2 and name == "uppac" \
        else None
    send = _SHARED.get("send", "log")
    kept = result if send == "log" else figure_data(result, definition) \
        if send == "figures" else None
    return kept, compute_metrics(result, definition), claims


def _run_job(job: tuple[int, str]) -> Outcome:
    """One (case, controller) run, its metrics and claims, computed in the worker."""
    case, name = job
    definition = _SHARED["definitions"][case]
    result = run_scenario(_SHARED["robot"], definition, name,
                          trajectory=_SHARED["trajectories"][case])
    return _outcome(name, definition, result)


def _run_shared(name: str) -> Outcome:
    result = run_scenario(_SHARED["robot"], _SHARED["scenario"], name,
                          trajectory=_SHARED["trajectory"])
    return _outcome(name, _SHARED["scenario"], result)


def total_wall_time(outputs: Sequence[CaseOutput]) -> float:
    """Seconds spent simulating, summed over cases and controllers (compilation excluded)."""
    return math.fsum(m["wall_time_s"] for o in outputs
                     for m in o.metrics["controllers"].values())


def total_compile_time(outputs: Sequence[CaseOutput]) -> float:
    """Seconds spent compiling before the timed runs, summed over cases."""
    return math.fsum(o.metrics.get("compile_time_s", 0.0) for o in outputs)
