"""What every command shares: the exit statuses (one meaning for every command, see
:mod:`sulpes.commands.cli`), whether to show progress, the first run's compile notice, and the run
config of ``run`` and ``hw run``.
"""

from __future__ import annotations

import argparse
import sys
from typing import TYPE_CHECKING

from sulpes.errors import SulpesError

if TYPE_CHECKING:
    from sulpes.studies.config import RunConfig

__all__ = ["EXIT_FAILED", "EXIT_INTERNAL", "EXIT_INTERRUPTED", "EXIT_OK", "EXIT_USAGE",
           "announce_compile", "mark_compiled", "run_config", "show_progress"]


EXIT_OK = 0
"""Everything held."""
EXIT_FAILED = 1
"""A verdict failed, an invariant broke, a protective stop ended a run, or a run ended early."""
EXIT_USAGE = 2
"""Bad input."""
EXIT_INTERNAL = 3
"""An internal error (a bug in sulpes)."""
EXIT_INTERRUPTED = 130
"""Ctrl-C."""


def show_progress(args: argparse.Namespace) -> bool:
    """Whether the command shows progress (a terminal, and no ``--quiet``)."""
    from sulpes.progress import wanted

    return wanted(getattr(args, "quiet", False))


def announce_compile(args: argparse.Namespace) -> None:
    """Print the first run's compile notice (:func:`sulpes.jit.compile_notice`) to stderr,
    unless ``--quiet``: a command calls it before its first simulation, and
    :func:`mark_compiled` once its runs succeeded, so that the line shows once per install."""
    from sulpes.jit import compile_notice

    line = compile_notice()
    if line is not None and not getattr(args, "quiet", False):
        print(line, file=sys.stderr, flush=True)


def mark_compiled() -> None:
    """Record that this install's kernels are compiled (:func:`sulpes.jit.mark_compiled`): the
    compile notice is not printed again."""
    from sulpes.jit import mark_compiled as _mark

    _mark()


def run_config(args: argparse.Namespace) -> RunConfig:
    """The run config of ``run`` and ``hw run``: ``--config``, else ``--urdf``/``--sea``/
    ``--case``, with ``--controller`` and ``--duration`` applied."""
    import dataclasses

    from sulpes.model.resources import resolve_config, resolve_sea, resolve_urdf
    from sulpes.studies.config import load_config, parse_config
    from sulpes.studies.scenarios import check_controller_name

    if args.config:
        if args.urdf or args.sea or args.case is not None:
            raise SulpesError("--config describes the robot and the case; put urdf, sea and "
                              "case in the config file instead of on the command line.")
        config = load_config(resolve_config(args.config))
    else:
        # A path that exists wins; otherwise a shipped robot or sidecar of that name.
        robot: dict[str, str] = {}
        if args.urdf:
            robot["urdf"] = str(resolve_urdf(args.urdf))
        if args.sea:
            robot["sea"] = str(resolve_sea(args.sea))
        config = parse_config({"robot": robot, "run": {"case": args.case or 1}})
    if args.controller:
        config = dataclasses.replace(
            config, controller=check_controller_name(args.controller, "--controller"))
    if args.duration is not None:
        config = dataclasses.replace(
            config, scenario=dataclasses.replace(config.scenario, duration=args.duration))
    return config
