"""The ``sulpes`` command line: thin wrappers around the library.

``main(argv)`` returns the exit status, so tests call it directly.
"""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path

from sulpes.errors import SulpesError

__all__ = ["main"]


def _progress_bar(label: str) -> Callable[[float], None]:
    def show(fraction: float) -> None:
        width = 40
        filled = int(width * fraction)
        sys.stderr.write(f"\r{label:<22} [{'#' * filled}{'.' * (width - filled)}] {fraction:6.1%}")
        if fraction >= 1.0:
            sys.stderr.write("\n")
        sys.stderr.flush()
    return show


def _show_progress(args: argparse.Namespace) -> bool:
    return not args.quiet and sys.stderr.isatty()


def _cmd_run(args: argparse.Namespace) -> int:
    from sulpes.metrics import compute_metrics
    from sulpes.reproduce import metrics_document, write_metrics
    from sulpes.robot import load_robot, shipped_urdf
    from sulpes.scenarios import CONTROLLERS, run_scenario, scenario

    if args.controller not in CONTROLLERS:
        raise SulpesError(f"unknown controller {args.controller!r}; available: "
                          f"{', '.join(CONTROLLERS)}")
    out = Path(args.out)
    targets = [out / "metrics.json", out / "result.npz"]
    taken = [p for p in targets if p.exists()]
    if taken and not args.force:
        raise SulpesError(f"{taken[0]} exists; choose another --out or pass --force.")
    robot = load_robot(args.urdf or shipped_urdf("sulpes_arm.urdf"))
    run_def = scenario(args.case, args.duration)
    label = f"case {args.case} {args.controller}"
    bar = _progress_bar(label) if _show_progress(args) else None
    result = run_scenario(robot, run_def, args.controller, progress=bar)
    out.mkdir(parents=True, exist_ok=True)
    result.save(out / "result.npz", overwrite=args.force)
    document = metrics_document(run_def, {args.controller: compute_metrics(result, run_def)})
    write_metrics(out / "metrics.json", document)
    m = document["controllers"][args.controller]
    print(f"{label}: {run_def.duration:g} s simulated in {m['wall_time_s']:.1f} s; "
          f"MAE z1 {m['motor_error_mae']}, max funnel ratio {m['max_funnel_ratio']}, "
          f"max velocity ratio {m['max_velocity_ratio']}, guard events {m['guard_events']}")
    print(f"wrote {out / 'metrics.json'} and {out / 'result.npz'}")
    return 0


def _cmd_reproduce(args: argparse.Namespace) -> int:
    from sulpes.reproduce import OUTPUT_FILES, reproduce_case

    cases = [1, 2] if args.case == "all" else [int(args.case)]
    out = Path(args.out)
    folders = {case: out / f"case{case}" for case in cases}
    if not args.force:  # refuse before spending minutes on the first case
        for folder in folders.values():
            for name in OUTPUT_FILES:
                if (folder / name).exists():
                    raise SulpesError(f"{folder / name} exists; choose another --out or pass "
                                      "--force.")
    show = _show_progress(args)
    bars: dict[str, Callable[[float], None]] = {}

    def progress(case: int) -> Callable[[str, float], None]:
        def update(name: str, fraction: float) -> None:
            key = f"case {case} {name}"
            if key not in bars:
                bars[key] = _progress_bar(key)
            bars[key](fraction)
        return update

    started = time.perf_counter()
    for case, folder in folders.items():
        output = reproduce_case(case, folder, duration=args.duration, force=args.force,
                                save_runs=args.save_runs,
                                progress=progress(case) if show else None)
        lines = (folder / "report.md").read_text().splitlines()
        verdict = next((line for line in lines if line.startswith("**")), "")
        print(f"case {case}: {verdict.strip('*')} -> {folder / 'report.md'}")
        for name, m in output.metrics["controllers"].items():
            print(f"  {name:6s} MAE z1 {m['motor_error_mae']}  max funnel ratio "
                  f"{m['max_funnel_ratio']}  guards {m['guard_events']}  "
                  f"({m['wall_time_s']:.1f} s)")
    print(f"total wall time {time.perf_counter() - started:.1f} s")
    return 0


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="sulpes", description="Model-driven control of SEA exoskeletons.")
    sub = parser.add_subparsers(dest="command", required=True)

    run = sub.add_parser("run", help="simulate one controller through a case and save it")
    run.add_argument("--case", type=int, choices=(1, 2), default=1, help="paper case (default 1)")
    run.add_argument("--controller", default="uppac",
                     help="uppac, nnsmc, blftc or pd (default uppac)")
    run.add_argument("--urdf", help="robot description (default: the shipped sulpes_arm.urdf)")
    run.add_argument("--duration", type=float, help="simulated time [s] (default: the case's)")
    run.add_argument("--out", required=True, help="output folder")
    run.add_argument("--force", action="store_true", help="overwrite existing outputs")
    run.add_argument("--quiet", action="store_true", help="no progress bar")
    run.set_defaults(func=_cmd_run)

    rep = sub.add_parser("reproduce", help="reproduce the paper's cases: metrics, report, figures")
    rep.add_argument("--case", choices=("1", "2", "all"), default="1")
    rep.add_argument("--out", default="runs/reproduce",
                     help="output folder (default runs/reproduce)")
    rep.add_argument("--duration", type=float, help="simulated time [s] (default: the case's)")
    rep.add_argument("--save-runs", action="store_true", help="also keep each run's full log")
    rep.add_argument("--force", action="store_true", help="overwrite existing outputs")
    rep.add_argument("--quiet", action="store_true", help="no progress bar")
    rep.set_defaults(func=_cmd_reproduce)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``sulpes`` command; returns the exit status."""
    args = _parser().parse_args(argv)
    try:
        return int(args.func(args))
    except SulpesError as err:
        print(f"sulpes: error: {err}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    raise SystemExit(main())
