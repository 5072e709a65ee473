"""The ``sulpes`` command line: thin wrappers around the library."""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from pathlib import Path

from sulpes.errors import SulpesError

__all__ = ["main"]


def _progress_bar(label: str):  # type: ignore[no-untyped-def]
    def show(fraction: float) -> None:
        width = 40
        filled = int(width * fraction)
        sys.stderr.write(f"\r{label} [{'#' * filled}{'.' * (width - filled)}] {fraction:6.1%}")
        if fraction >= 1.0:
            sys.stderr.write("\n")
        sys.stderr.flush()
    return show


def _cmd_run(args: argparse.Namespace) -> int:
    from sulpes.controllers import MotorPD, MotorPDParams
    from sulpes.robot import load_robot, shipped_urdf
    from sulpes.simulate import simulate

    out = Path(args.out)
    result_path = out / "result.npz"
    if result_path.exists() and not args.force:
        raise SulpesError(f"{result_path} exists; choose another --out or pass --force.")
    robot = load_robot(args.urdf or shipped_urdf("sulpes_arm.urdf"))
    if args.controller != "pd":
        raise SulpesError(f"unknown controller {args.controller!r}; available: pd")
    controller = MotorPD(MotorPDParams(), robot.nq)
    show = not args.quiet and sys.stderr.isatty()
    bar = _progress_bar(f"{args.controller} {args.duration:g} s") if show else None
    result = simulate(robot, controller, duration=args.duration, plant_dt=args.dt,
                      seed=args.seed, progress=bar)
    result.save(result_path, overwrite=args.force)
    summary = {"result": str(result_path), "wall_time_s": result.metadata["wall_time_s"],
               "duration_s": args.duration}
    (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    print(json.dumps(summary, indent=2))
    return 0


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="sulpes", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)
    run = sub.add_parser("run", help="simulate one controller on a URDF and save the result")
    run.add_argument("--urdf", help="robot description (default: the shipped sulpes_arm.urdf)")
    run.add_argument("--controller", default="pd", help="controller name (default: pd)")
    run.add_argument("--duration", type=float, default=20.0, help="simulated time [s]")
    run.add_argument("--dt", type=float, default=1e-4, help="plant and control step [s]")
    run.add_argument("--seed", type=int, default=0, help="sensor-noise seed")
    run.add_argument("--out", required=True, help="output folder")
    run.add_argument("--force", action="store_true", help="overwrite existing outputs")
    run.add_argument("--quiet", action="store_true", help="no progress bar")
    run.set_defaults(func=_cmd_run)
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
