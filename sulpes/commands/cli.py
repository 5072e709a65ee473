"""The ``sulpes`` command line: thin wrappers around the library.

``main(argv)`` returns the exit status, so tests call it directly.  Exit statuses have one
meaning for every command:

- 0: everything held (the run completed, every verdict passed, every invariant held);
- 1: a verdict failed, an invariant broke, a protective stop ended a run, a run ended before
  its time, or a run failed (e.g. a non-finite command);
- 2: bad input (a file, a name, a value): the message says what is wrong and how to fix it;
- 3: an internal error of sulpes (a bug: the traceback is printed; please report it);
- 130: interrupted with Ctrl-C (no partial output is left that reads as a result).

This module parses the arguments and dispatches; the handlers are in :mod:`sulpes.commands`.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

import sulpes.future  # noqa: F401  (registers the future-work controllers by name)
from sulpes.commands.common import EXIT_FAILED, EXIT_INTERNAL, EXIT_INTERRUPTED, EXIT_OK, EXIT_USAGE
from sulpes.commands.hw import add_hw_parser
from sulpes.commands.robot import add_robot_parser
from sulpes.commands.run import cmd_animate, cmd_compare, cmd_export, cmd_run
from sulpes.commands.run import run_status as _run_status  # noqa: F401 (tests use it)
from sulpes.commands.studies import cmd_faults, cmd_reproduce, cmd_soak, cmd_study, cmd_sweep
from sulpes.errors import SulpesError, plain_warnings

__all__ = ["EXIT_FAILED", "EXIT_INTERNAL", "EXIT_INTERRUPTED", "EXIT_OK", "EXIT_USAGE", "main"]


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="sulpes", description="Model-driven control of SEA exoskeletons.")
    sub = parser.add_subparsers(dest="command", required=True)

    run = sub.add_parser("run", help="simulate one controller (any URDF, or a config) and save it")
    run.add_argument("--config", help="TOML file describing the whole run (see configs/)")
    run.add_argument("--urdf", help="robot description (default: the shipped sulpes_arm.urdf)")
    run.add_argument("--sea", help="SEA sidecar TOML for a URDF that declares no drives")
    run.add_argument("--case", type=int, choices=(1, 2), help="paper case (default 1)")
    run.add_argument("--controller", help="uppac, nnsmc, blftc, pd, or an extension: uppac_kf, "
                     "uppac_aan, uppac_speed, uppac_hw (default uppac)")
    run.add_argument("--duration", type=float, help="simulated time [s] (default: the case's)")
    run.add_argument("--out", required=True, help="output folder")
    run.add_argument("--viz", action="store_true", help="follow the run live in meshcat")
    run.add_argument("--log-every", type=int, default=10, metavar="N",
                     help="keep every N-th sample in result.npz (default 10: 1 kHz; 1 keeps "
                          "all; metrics.json always uses every sample)")
    run.add_argument("--compact", action="store_true",
                     help="store result.npz as float32, compressed")
    run.add_argument("--host", default="127.0.0.1",
                     help="address the viewer listens on (default 127.0.0.1: this machine only)")
    run.add_argument("--force", action="store_true", help="overwrite existing outputs")
    run.add_argument("--quiet", action="store_true", help="no progress bar")
    run.set_defaults(func=cmd_run)

    anim = sub.add_parser("animate", help="animate a saved run in meshcat (or export a page)")
    anim.add_argument("run_dir", help="a run folder (with result.npz) or a result .npz file")
    anim.add_argument("--html", help="write a self-contained offline HTML page instead")
    anim.add_argument("--fps", type=int, default=30, help="animation frames per second")
    anim.add_argument("--host", default="127.0.0.1",
                      help="address the viewer listens on (default 127.0.0.1: this machine only)")
    anim.add_argument("--force", action="store_true", help="overwrite the HTML file")
    anim.add_argument("--no-wait", action="store_true", help=argparse.SUPPRESS)
    anim.set_defaults(func=cmd_animate)

    cmp = sub.add_parser("compare", help="compare two or more runs: a table and an overlay plot")
    cmp.add_argument("runs", nargs="+", help="run folders (each with metrics.json, result.npz)")
    cmp.add_argument("--plot", default="compare.png", help="overlay plot (default compare.png)")
    cmp.add_argument("--force", action="store_true", help="overwrite the plot")
    cmp.set_defaults(func=cmd_compare)

    rep = sub.add_parser("reproduce", help="reproduce the paper's cases: metrics, report, figures")
    rep.add_argument("--case", choices=("1", "2", "all"), default="1")
    rep.add_argument("--out", default="runs/reproduce",
                     help="output folder (default runs/reproduce)")
    rep.add_argument("--duration", type=float, help="simulated time [s] (default: the case's)")
    rep.add_argument("--save-runs", action="store_true", help="also keep each run's full log")
    rep.add_argument("--no-figures", action="store_true",
                     help="write metrics and reports only (the figures take about half the "
                          "time; with --force, an earlier run's figures in --out are removed)")
    rep.add_argument("--force", action="store_true", help="overwrite existing outputs")
    rep.add_argument("--quiet", action="store_true", help="no progress bar")
    rep.set_defaults(func=cmd_reproduce)
    swp = sub.add_parser("sweep", help="a grid or random search over run-config keys")
    swp.add_argument("--config", required=True, help="sweep file (TOML, see configs/)")
    swp.add_argument("--out", default="runs/sweep", help="output folder (default runs/sweep)")
    swp.add_argument("--backend", choices=("pool", "ray"), default="pool",
                     help="local process pool (default) or Ray")
    swp.add_argument("--workers", type=int, help="processes (default: one per core)")
    swp.add_argument("--duration", type=float, help="simulated time of every run [s]")
    swp.add_argument("--resume", action="store_true", help="continue an interrupted sweep")
    swp.add_argument("--force", action="store_true", help="start afresh over an old sweep")
    swp.add_argument("--quiet", action="store_true", help="no progress bar")
    swp.set_defaults(func=cmd_sweep)

    flt = sub.add_parser("faults", help="the fault campaign of FAULTS.md: invariants, stops")
    flt.add_argument("--controller", help="uppac, nnsmc, blftc, pd, or an extension: uppac_kf, "
                     "uppac_aan, uppac_speed, uppac_hw (default: uppac, nnsmc and blftc)")
    flt.add_argument("--out", default="runs/faults", help="output folder (default runs/faults)")
    flt.add_argument("--after", type=float, default=2.0,
                     help="seconds simulated after each fault's start (default 2)")
    flt.add_argument("--only", help="comma-separated case names to run")
    flt.add_argument("--workers", type=int,
                     help="rows run side by side in this many processes (default: one per "
                          "core; 1 runs them one after another)")
    flt.add_argument("--skip-margins", action="store_true",
                     help="skip the critical-duration and delay-margin searches")
    flt.add_argument("--force", action="store_true", help="overwrite existing outputs")
    flt.add_argument("--quiet", action="store_true", help="no progress lines")
    flt.set_defaults(func=cmd_faults)

    soak = sub.add_parser("soak", help="a long run with random faults, the supervisor and "
                          "operator resets; writes soak.json")
    soak.add_argument("--duration", type=float, default=3600.0,
                      help="simulated time [s] (default 3600)")
    soak.add_argument("--seed", type=int, default=0, help="seed of the fault schedule")
    soak.add_argument("--controller", default="uppac",
                      help="uppac (default), nnsmc, blftc, pd, uppac_kf, uppac_aan or uppac_hw")
    soak.add_argument("--chunk", type=float, default=10.0,
                      help="simulated seconds held in memory at a time (default 10)")
    soak.add_argument("--fault-rate", type=float, default=0.05,
                      help="mean faults per simulated second (default 0.05)")
    soak.add_argument("--out", default="runs/soak", help="output folder (default runs/soak)")
    soak.add_argument("--force", action="store_true", help="overwrite an existing soak.json")
    soak.add_argument("--quiet", action="store_true", help="no progress lines")
    soak.set_defaults(func=cmd_soak)
    study = sub.add_parser("study", help="studies beyond the paper (future-work: noise, "
                                         "adaptive admittance and speed, hardware timing)")
    study.add_argument("name", choices=("future-work",), help="which study")
    study.add_argument("--out", default="runs/future", help="output folder (default runs/future)")
    length = study.add_mutually_exclusive_group()
    length.add_argument("--short", action="store_true",
                        help="CI length: 1.5 s of case 2, 50 ms timing runs")
    length.add_argument("--duration-scale", type=float, default=1.0,
                        help="scale case 2's 25 s and its k_p schedule (default 1)")
    study.add_argument("--timing-duration", type=float, default=2.0,
                       help="length of each timing run [s] (default 2)")
    study.add_argument("--force", action="store_true", help="overwrite existing outputs")
    study.add_argument("--quiet", action="store_true", help="no progress lines")
    study.set_defaults(func=cmd_study)
    exp = sub.add_parser("export", help="export a run to CSV, Parquet (pandas, polars) or MCAP "
                                        "(Foxglove, PlotJuggler)")
    exp.add_argument("run", help="a run folder (with result.npz) or a result .npz file")
    exp.add_argument("--format", required=True, choices=("csv", "parquet", "mcap"),
                     help="csv or parquet: one tidy table; mcap: signals, task and link poses")
    exp.add_argument("--out", required=True, help="file to write")
    exp.add_argument("--force", action="store_true", help="overwrite an existing file")
    exp.set_defaults(func=cmd_export)
    add_robot_parser(sub)
    add_hw_parser(sub)
    return parser


def _failure_of_run(err: SulpesError) -> bool:
    """True for an error that a run met (it started from valid input and then failed), as
    opposed to bad input."""
    from sulpes.errors import HardwareError
    from sulpes.model.plant import NonFiniteCommandError

    return isinstance(err, NonFiniteCommandError | HardwareError)


def main(argv: Sequence[str] | None = None) -> int:
    """Parse ``argv`` and run the command; returns the exit status (see the module text).  The
    ``sulpes`` console script enters through :func:`sulpes.commands.launch.main`, which calls
    this."""
    args = _parser().parse_args(argv)
    with plain_warnings():  # "sulpes: warning: ..." without the source line that raised it
        return _dispatch(args)


def _dispatch(args: argparse.Namespace) -> int:
    try:
        return int(args.func(args))
    except SulpesError as err:
        if _failure_of_run(err):
            print(f"sulpes: the run failed: {err}", file=sys.stderr)
            return EXIT_FAILED
        print(f"sulpes: error: {err}", file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:
        # Outputs are written to temporary files and renamed into place, so nothing
        # half-written is left behind that reads as a result.
        kept = ("sweep.csv keeps the finished runs; continue with --resume"
                if args.command == "sweep" else f"no partial {args.command} output was kept")
        print(f"\nsulpes: interrupted; {kept}", file=sys.stderr)
        return EXIT_INTERRUPTED
    except OSError as err:  # a file the system refused: a path, a permission, a full disk
        print(f"sulpes: error: {err}", file=sys.stderr)
        return EXIT_USAGE
    except Exception:  # a bug: say so, with the traceback, and an exit status of its own
        import traceback

        traceback.print_exc()
        print(f"sulpes: internal error in '{args.command}' (exit {EXIT_INTERNAL}); this is a "
              "bug in sulpes, please report it with the traceback above", file=sys.stderr)
        return EXIT_INTERNAL


if __name__ == "__main__":
    raise SystemExit(main())
