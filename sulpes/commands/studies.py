"""``sulpes reproduce``, ``faults``, ``sweep``, ``study`` and ``soak``: the commands that run
many simulations and write a verdict.
"""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any

from sulpes.commands.common import (
    EXIT_FAILED,
    EXIT_OK,
    announce_compile,
    mark_compiled,
    show_progress,
)
from sulpes.errors import SulpesError

if TYPE_CHECKING:
    pass

__all__ = ["cmd_faults", "cmd_reproduce", "cmd_soak", "cmd_study", "cmd_sweep"]


def cmd_reproduce(args: argparse.Namespace) -> int:
    """``sulpes reproduce``: the paper's cases, with their reports and figures; exit 1 when a
    case differs from SPEC §15's independent implementation."""
    from sulpes.studies.reproduce import OUTPUT_FILES, reproduce_case

    cases = [1, 2] if args.case == "all" else [int(args.case)]
    out = Path(args.out)
    folders = {case: out / f"case{case}" for case in cases}
    if not args.force:  # refuse before spending minutes on the first case
        for folder in folders.values():
            for name in OUTPUT_FILES:
                if (folder / name).exists():
                    raise SulpesError(f"{folder / name} exists; choose another --out or pass "
                                      "--force.")
    from sulpes.progress import Progress

    show = show_progress(args)
    bars: dict[str, Progress] = {}

    def progress(case: int) -> Callable[[str, float], None]:
        def update(name: str, fraction: float) -> None:
            key = f"case {case} {name}"
            if key not in bars:
                bars[key] = Progress(key, 100.0, unit="%", enabled=True)
            bars[key].to(round(100.0 * fraction, 3))
            if fraction >= 1.0:
                bars[key].close()
        return update

    announce_compile(args)
    started = time.perf_counter()
    try:
        if len(folders) > 1:  # every run of every case side by side (no progress bars)
            from sulpes.studies.reproduce import reproduce_cases

            outputs = reproduce_cases(folders, duration=args.duration, force=args.force,
                                      save_runs=args.save_runs, figures=not args.no_figures)
        else:
            outputs = [reproduce_case(case, folder, duration=args.duration, force=args.force,
                                      save_runs=args.save_runs, figures=not args.no_figures,
                                      progress=progress(case) if show else None,
                                      keep_logs=False)
                       for case, folder in folders.items()]
    finally:
        for bar in bars.values():
            bar.close()
    mark_compiled()
    status = EXIT_OK
    for output in outputs:
        case, folder = output.case, output.folder
        lines = (folder / "report.md").read_text().splitlines()
        verdict = next((line for line in lines if line.startswith("**")), "")
        print(f"case {case}: {verdict.strip('*')} -> {folder / 'report.md'}")
        if "compile_time_s" in output.metrics:
            print(f"  numba kernels ready in {output.metrics['compile_time_s']:.1f} s "
                  "(compiled, or loaded from the cache); then simulated:")
        for name, m in output.metrics["controllers"].items():
            print(f"  {name:6s} MAE z1 {m['motor_error_mae']}  max funnel ratio "
                  f"{m['max_funnel_ratio']}  guards {m['guard_events']}  "
                  f"({m['wall_time_s']:.1f} s)")
        if args.duration is not None:
            print(f"case {case}: a shortened run (--duration {args.duration:g}); the agreement "
                  "with the independent implementation is judged on the full case only")
            continue
        differs = _reference_disagreements(case, output.metrics)
        if differs:
            status = EXIT_FAILED
            print(f"case {case}: differs from the independent implementation (SPEC §15): "
                  f"{'; '.join(differs)}", file=sys.stderr)
    print(f"total wall time {time.perf_counter() - started:.1f} s")
    return status


def _reference_disagreements(case: int, metrics: dict[str, Any]) -> list[str]:
    """The metrics of ``case`` that differ from SPEC §15's independent implementation.

    The reproduction's verdict, and so its exit status, is this agreement: the paper's claims
    that do not reproduce are findings the report explains, not failures of the run."""
    from sulpes.studies.report import reference_claims

    return [f"{c.text}: {c.ours} vs {c.paper}" for c in reference_claims(case, metrics)
            if not c.reproduced]


def cmd_faults(args: argparse.Namespace) -> int:
    """``sulpes faults``: the fault campaign of FAULTS.md; exit 1 when a row FAILs."""
    from sulpes.model.robot import load_robot, shipped_urdf
    from sulpes.studies.campaign import (
        campaign_table,
        fault_cases,
        run_campaign,
        run_margins,
        write_campaign,
    )
    from sulpes.studies.scenarios import PAPER_CONTROLLERS, check_controller_name

    out = Path(args.out)
    if (out / "faults.md").exists() and not args.force:
        raise SulpesError(f"{out / 'faults.md'} exists; choose another --out or pass --force.")
    if args.controller:
        check_controller_name(args.controller, "--controller")
    controllers = [args.controller] if args.controller else list(PAPER_CONTROLLERS)
    cases = fault_cases(after=args.after)
    if args.only:
        wanted = [name.strip() for name in args.only.split(",") if name.strip()]
        unknown = [name for name in wanted if name not in {c.name for c in cases}]
        if unknown or not wanted:
            raise SulpesError(f"--only: unknown case {unknown[0] if unknown else args.only!r}; "
                              f"cases: {', '.join(c.name for c in cases)}")
        cases = [c for c in cases if c.name in set(wanted)]
    announce_compile(args)  # before the robot loads: its dynamics check compiles too
    robot = load_robot(shipped_urdf("sulpes_arm.urdf"))
    from sulpes.progress import Progress

    show = show_progress(args)
    workers = args.workers
    if workers is not None and workers < 1:
        raise SulpesError(f"--workers {workers}: must be at least 1 (1 runs the rows one after "
                          "another; leave it out for one process per core)")
    with Progress("faults", len(controllers) * len(cases), unit="row", enabled=show) as bar:
        outcomes = run_campaign(robot, controllers, cases=cases, workers=workers,
                                progress=(lambda label: bar.advance(0, label)) if show else None,
                                done=(lambda outcome: bar.advance(1)) if show else None)
    extras: dict[str, Any] = {}
    skipped = []
    if args.only:
        skipped.append(f"Cases not selected by --only ({len(fault_cases()) - len(cases)} of "
                       f"{len(fault_cases())}): not run, not listed.")
    if args.skip_margins:
        skipped.append("Critical durations and delay margins: skipped (--skip-margins).")
    else:
        with Progress("margins", 3 * len(controllers), unit="search", enabled=show) as bar:
            extras = run_margins(robot, controllers, workers=workers,
                                 done=(lambda label: bar.advance(1, label)) if show else None)
    mark_compiled()
    write_campaign(out, outcomes, extras, force=args.force, cases=cases, skipped=skipped)
    print(campaign_table(outcomes))
    for key, value in extras.items():
        print(f"{key}: {value}")
    failed = [o for o in outcomes if o.verdict == "FAIL"]
    print(f"{len(outcomes) - len(failed)} of {len(outcomes)} rows pass or report; "
          f"{len(failed)} FAIL")
    print(f"wrote {out / 'faults.md'} and {out / 'faults.json'}")
    return EXIT_FAILED if failed else EXIT_OK


def cmd_sweep(args: argparse.Namespace) -> int:
    """``sulpes sweep``: a grid or random search over run-config keys; exit 1 when a run failed."""
    from sulpes.sweep import load_sweep, run_sweep, with_duration

    spec = with_duration(load_sweep(args.config), args.duration)
    from sulpes.progress import Progress

    announce_compile(args)
    started = time.perf_counter()
    with Progress("sweep", None, unit="run", enabled=show_progress(args)) as bar:
        def progress(done: int, total: int) -> None:
            if bar.enabled:
                bar._bar.total = total  # known once the grid is expanded
                bar.to(done)

        rows = run_sweep(spec, args.out, backend=args.backend, workers=args.workers,
                         resume=args.resume, force=args.force, progress=progress)
    elapsed = time.perf_counter() - started
    failed = sum(1 for r in rows if r.get("status") != "ok")
    if failed < len(rows):  # a run that held compiled (or loaded) every kernel it needs
        mark_compiled()
    print(f"{len(rows)} runs ({failed} failed) in {elapsed:.1f} s with {args.backend}; "
          f"wrote {Path(args.out) / 'sweep.csv'}, sweep.json and sweep.png")
    return EXIT_FAILED if failed else EXIT_OK


def cmd_study(args: argparse.Namespace) -> int:
    """``sulpes study future-work``: the four studies; exit 1 when a target is not met."""
    from sulpes.future.study import StudyOptions, run_future_work

    options = StudyOptions.short() if args.short else StudyOptions(
        duration_scale=args.duration_scale, timing_duration=args.timing_duration)
    from sulpes.progress import Progress

    announce_compile(args)
    with Progress("study", None, unit="step", enabled=show_progress(args)) as bar:
        def say(message: str) -> None:
            if bar.enabled:
                bar.advance(1, message)
            elif not args.quiet:
                print(message, file=sys.stderr, flush=True)

        run_future_work(args.out, options, force=args.force, progress=say)
    mark_compiled()
    report = (Path(args.out) / "report.md").read_text()
    start = report.index("## Verdicts")
    print(report[start:report.index("\n## ", start + 1)].strip())
    print(f"wrote {Path(args.out) / 'report.md'}, future.json and details.json")
    import json

    verdicts = json.loads((Path(args.out) / "details.json").read_text())["verdicts"]
    missed = [v["target"] for v in verdicts if not v["met"]]
    if missed:
        print(f"sulpes: {len(missed)} of {len(verdicts)} targets not met: {'; '.join(missed)}",
              file=sys.stderr)
    return EXIT_FAILED if missed else EXIT_OK


def cmd_soak(args: argparse.Namespace) -> int:
    """``sulpes soak``: a long run with random faults; exit 1 when an invariant broke."""
    from sulpes.model.robot import load_robot, shipped_urdf
    from sulpes.studies.scenarios import check_controller_name
    from sulpes.studies.soak import SoakParams, run_soak, write_soak

    out = Path(args.out)
    if (out / "soak.json").exists() and not args.force:
        raise SulpesError(f"{out / 'soak.json'} exists; choose another --out or pass --force.")
    check_controller_name(args.controller, "--controller")
    params = SoakParams(duration=args.duration, seed=args.seed, controller=args.controller,
                        chunk=args.chunk, fault_rate=args.fault_rate)
    from sulpes.progress import Progress

    announce_compile(args)
    with Progress("soak", params.duration, unit="s", enabled=show_progress(args)) as bar:
        def progress(fraction: float, status: dict[str, Any]) -> None:
            bar.to(round(status["simulated_s"], 6),
                   f"{status['faults']} faults, {status['stops']} stops")

        document = run_soak(load_robot(shipped_urdf("sulpes_arm.urdf")), params,
                            progress=progress if bar.enabled else None)
    mark_compiled()
    path = write_soak(out, document, force=args.force)
    held = ", ".join(f"{k} {'held' if v['held'] else 'BROKEN'}"
                     for k, v in document["invariants"].items())
    print(f"soak: {document['simulated_s']:.0f} s simulated in {document['wall_time_s']:.0f} s; "
          f"{sum(document['faults_injected'].values())} faults, {document['stops']} stops, "
          f"{document['resets']} resets; {held}; log complete: {document['log_complete']}")
    print(f"wrote {path}")
    # The soak's verdict (FAULTS.md): I1, I3, I4 and I5 hold, and I1 and I2 hold on the drive
    # layer; the controller's own command beyond the limit (I2 on the command) is what the
    # supervisor clips, printed above but not a broken invariant of the system.
    layers = document.get("invariant_layers", {})
    broken = [k for k in ("I1", "I3", "I4", "I5") if not document["invariants"][k]["held"]]
    broken += [k for k in ("I1.drive", "I2.drive") if k in layers and not layers[k]["held"]]
    if broken or not document["log_complete"]:
        print(f"sulpes: soak failed: {', '.join(broken) or 'no invariant'} broken; log complete: "
              f"{document['log_complete']}", file=sys.stderr)
        return EXIT_FAILED
    return EXIT_OK
