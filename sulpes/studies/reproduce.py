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

import contextlib
import json
import math
import multiprocessing
import os
import sys
import tempfile
import time
from collections.abc import Callable, Iterator, Mapping, Sequence
from concurrent.futures import Future, ProcessPoolExecutor, as_completed
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from sulpes.atomic import staging_folder
from sulpes.errors import ResultFileError
from sulpes.model.robot import Robot, load_robot, shipped_urdf
from sulpes.sim.result import SimulationResult
from sulpes.studies.case_figures import draw_figure, drawing_order, figure_names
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
    """The full logs, by controller, where ``save_runs`` or this case's figures needed them
    (:func:`reproduce_case`'s ``keep_logs``); else empty (each run's metrics are taken from
    its log, and the log is not kept: 110–150 MB each).  :func:`reproduce_cases` and
    ``sulpes reproduce`` keep them only for ``save_runs``: for the figures they keep what the
    figures draw (:class:`~sulpes.studies.figure_data.FigureData`)."""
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
    keep_logs: bool = True,
    drawn: Path | None = None,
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
        progress: ``(controller, fraction)`` callback: as each run goes where the controllers
            run in this process (``workers=1``), else when each run is done.
        workers: Processes that run the controllers side by side and draw the figures in
            the same pool once the runs are done (Linux fork; :func:`reproduce_cases`' way);
            default one per core, at most one per run or figure; results and files do not
            depend on it.  The reference is then solved in the pool beside the warm-up, so
            ``compile_time_s`` is measured beside it.
        results: The runs, if already simulated (:func:`reproduce_cases` runs every case's
            controllers in one pool); then nothing is simulated here.  A None entry is a run
            whose log was not kept, a :class:`~sulpes.studies.figure_data.FigureData` one of
            which only what the figures draw was kept (its ``metrics`` are given).
        compile_time: With ``results``: the seconds their warm-up took (``compile_time_s``).
            Without, this function times its own :func:`warm_up`.
        metrics: With ``results``: their :func:`compute_metrics`, if already computed.
        claims2: Case 2's time-domain claims, if already computed from UPPAC's run (then
            ``results`` need not hold it).
        keep_logs: Keep each run's full log for the figures and return it in
            :attr:`CaseOutput.results`.  False draws the figures from what they draw of each
            run (:class:`~sulpes.studies.figure_data.FigureData`, a few MB, the same files) and
            keeps no log past its metrics (110–150 MB each): ``sulpes reproduce``'s way.
            ``save_runs`` keeps the logs either way.
        drawn: With ``results``: a folder that holds this case's figures, already drawn
            (the pool of :func:`reproduce_cases`, and of this function with ``workers`` > 1,
            draws them while other runs go on); they are moved into ``out`` instead of drawn
            here.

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
    # The logs are kept only where something reads them after their metrics: the saved runs,
    # the figures (unless they draw from FigureData), the caller.  Otherwise each is dropped
    # once its metrics (and, for UPPAC on case 2, the case's time-domain claims) are taken.
    keep = save_runs or (figures and keep_logs)
    light = figures and not keep  # what the figures draw of each run is kept instead
    trajectory = None
    if results is not None:
        results = dict(results)
    else:
        # at most a process per run, or per figure where they are drawn in the same pool
        count = min(workers or os.cpu_count() or 1,
                    max(len(names), len(figure_names(case)) if figures else 0))
        if count > 1 and "fork" in multiprocessing.get_all_start_methods():
            return _reproduce_pooled({case: folder}, {case: run_def}, names, robot, count,
                                     force=force, save_runs=save_runs, figures=figures,
                                     keep_logs=keep_logs, progress=progress)[0]
        results = {}
        compile_time = warm_up(robot, run_def, names)
        trajectory = solve_joint_trajectory(robot, run_def.task, plant_times(run_def))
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
            results[name] = (result if keep else figure_data(result, run_def) if light
                             else None)
        else:  # no log here (None, or what the figures draw of it): its metrics are given
            per_controller[name] = known[name]
            results[name] = result if figures else None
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
        if not figures:
            names = []
        elif drawn is not None:
            names = figure_names(case)
            for name in names:
                os.replace(drawn / name, stage / name)
        else:
            names = write_figures(stage, case, kept, run_def,
                                  workers=workers or os.cpu_count() or 1)
        (stage / "report.md").write_text(render_report(case, run_def, document, claims, names))
    if force and not figures:  # the figures of an earlier run would not be this run's
        for name in figure_names(case):
            (folder / name).unlink(missing_ok=True)
    return CaseOutput(case, folder, document, logs, names)


def reproduce_cases(folders: dict[int, Path], *, duration: float | None = None,
                    force: bool = False, save_runs: bool = False, figures: bool = True,
                    workers: int | None = None) -> list[CaseOutput]:
    """Reproduce several cases, every (case, controller) run side by side in one pool.

    The joint references of all cases are solved first (in parallel, while this process loads
    or compiles the controllers' kernels), then all runs go to one pool of forked workers,
    longest first.  On Linux the same pool draws each case's figures, one job each, as soon
    as the case's runs are done, into a hidden folder next to the case's
    (``.<case folder>.partial-figures-*``, removed when the command ends, Ctrl-C included).
    Then each case's outputs are written as :func:`reproduce_case` writes them.  The numbers
    and the files do not depend on it.  ``compile_time_s`` is measured while the references
    are solved beside it.

    Raises:
        ResultFileError: An output exists and ``force`` is False.
    """
    for folder in folders.values():
        _check_free(folder, force, [*OUTPUT_FILES, *(f"{n}.npz" for n in PAPER_CONTROLLERS
                                                     if save_runs)])
    robot = load_robot(shipped_urdf("sulpes_arm.urdf"))
    definitions = {case: scenario(case, duration) for case in folders}
    count = workers or os.cpu_count() or 1
    if count < 2 or "fork" not in multiprocessing.get_all_start_methods():
        return [reproduce_case(case, folder, duration=duration, force=force,
                               save_runs=save_runs, robot=robot, workers=1, figures=figures,
                               keep_logs=False)
                for case, folder in folders.items()]
    return _reproduce_pooled(folders, definitions, PAPER_CONTROLLERS, robot, count, force=force,
                             save_runs=save_runs, figures=figures, keep_logs=False)


def _reproduce_pooled(folders: Mapping[int, Path], definitions: Mapping[int, Scenario],
                      controllers: Sequence[str], robot: Robot, count: int, *, force: bool,
                      save_runs: bool, figures: bool, keep_logs: bool,
                      progress: Callable[[str, float], None] | None = None
                      ) -> list[CaseOutput]:
    """:func:`reproduce_case` for each case of ``folders`` with ``controllers``, every run in
    one pool of ``count`` forked workers (longest first) that also draws each case's figures
    once its runs are done (Linux); then each case's outputs are written as
    :func:`reproduce_case` writes them (``progress`` is told when each run is done)."""
    context = multiprocessing.get_context("fork")
    jobs = sorted(((case, name) for case in folders for name in controllers),
                  key=lambda job: -definitions[job[0]].duration)
    keep = save_runs or (figures and keep_logs)
    # A worker sends its run's log only where it is kept; for the figures, what they draw of
    # it (a few MB instead of 110-150 MB: the parent holds every case's runs at once).
    _SHARED.update(robot=robot, definitions=definitions,
                   send="log" if keep else "figures" if figures else None)
    pooled = figures and sys.platform.startswith("linux")  # pyplot after fork: Linux only
    with contextlib.ExitStack() as stack:
        # Each case's figures are drawn, one job each, in the same pool as the runs, as soon as
        # the case's runs are done, into a hidden folder next to the case's; reproduce_case
        # moves them in.  A folder made for them here goes again if the command fails.
        drawn: dict[int, Path] = {}
        if pooled:
            for case, folder in folders.items():
                stack.enter_context(_made_folder(folder.parent))
                drawn[case] = Path(stack.enter_context(tempfile.TemporaryDirectory(
                    prefix=f".{folder.name}.partial-figures-", dir=folder.parent)))
        try:
            with ProcessPoolExecutor(max_workers=count, mp_context=context) as pool:
                solving = pool.map(_solve_shared, list(folders))
                # While the references are solved: compile once here, and import pyplot,
                # before the second fork, so that every worker inherits both.
                compiled = {case: warm_up(robot, definitions[case], controllers)
                            for case in folders}
                if pooled:
                    import matplotlib

                    matplotlib.use("Agg")
                    import matplotlib.pyplot
                references = dict(zip(folders, solving, strict=True))
                _SHARED["trajectories"] = references
            with ProcessPoolExecutor(max_workers=count, mp_context=context) as pool:
                runs = _run_and_draw(pool, jobs, definitions, drawn, controllers,
                                     done=None if progress is None
                                     else lambda job: progress(job[1], 1.0))
        finally:
            _SHARED.clear()
        return [reproduce_case(case, folder, duration=definitions[case].duration, force=force,
                               controllers=controllers, save_runs=save_runs, robot=robot,
                               compile_time=compiled[case], figures=figures, workers=count,
                               results={name: runs[(case, name)][0] for name in controllers},
                               metrics={name: runs[(case, name)][1] for name in controllers},
                               claims2=runs.get((case, "uppac"), (None, None, None))[2],
                               keep_logs=keep_logs, drawn=drawn.get(case))
                for case, folder in folders.items()]


@contextlib.contextmanager
def _made_folder(folder: Path) -> Iterator[None]:
    """``folder`` (and its missing parents) exists in the block; those this made are removed
    again if the block raises and they are still empty."""
    missing = [p for p in (folder, *folder.parents) if not p.exists()]
    folder.mkdir(parents=True, exist_ok=True)
    try:
        yield
    except BaseException:
        for made in missing:  # the deepest first
            with contextlib.suppress(OSError):
                made.rmdir()
        raise


def _run_and_draw(pool: ProcessPoolExecutor, jobs: Sequence[tuple[int, str]],
                  definitions: Mapping[int, Scenario], drawn: Mapping[int, Path],
                  controllers: Sequence[str],
                  done: Callable[[tuple[int, str]], None] | None = None
                  ) -> dict[tuple[int, str], Outcome]:
    """Run ``jobs`` in ``pool`` (``done(job)`` as each ends); as soon as every run of a case is
    done, draw its figures in the same pool (the longest first) into ``drawn[case]`` (no
    figures where ``drawn`` has no folder for it), ``controllers`` in their order.  Returns
    the runs' outcomes once every figure is drawn.  On an error (or a Ctrl-C) the jobs not
    yet started are cancelled."""
    futures = {pool.submit(_run_job, job): job for job in jobs}
    left = {case: sum(1 for job in jobs if job[0] == case) for case in definitions}
    runs: dict[tuple[int, str], Outcome] = {}
    drawing: list[Future[str]] = []
    try:
        for future in as_completed(futures):
            job = futures[future]
            runs[job] = future.result()
            if done is not None:
                done(job)
            case = job[0]
            left[case] -= 1
            if left[case] == 0 and case in drawn:
                definition = definitions[case]
                data = {name: figure_data(run, definition)  # in their order: each keeps
                        for name in controllers                  # its colour
                        if (run := runs[(case, name)][0]) is not None}
                drawing += [pool.submit(draw_figure, drawn[case], case, data, definition, offset)
                            for offset in drawing_order(case)]
        for figure in drawing:
            figure.result()
    except BaseException:
        pool.shutdown(wait=True, cancel_futures=True)
        raise
    return runs


_SHARED: dict[str, Any] = {}
"""What the forked workers of :func:`_reproduce_pooled` inherit (set just before the fork)."""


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


def total_wall_time(outputs: Sequence[CaseOutput]) -> float:
    """Seconds spent simulating, summed over cases and controllers (compilation excluded)."""
    return math.fsum(m["wall_time_s"] for o in outputs
                     for m in o.metrics["controllers"].values())


def total_compile_time(outputs: Sequence[CaseOutput]) -> float:
    """Seconds spent compiling before the timed runs, summed over cases."""
    return math.fsum(o.metrics.get("compile_time_s", 0.0) for o in outputs)
