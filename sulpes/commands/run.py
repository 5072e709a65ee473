"""``sulpes run``, ``animate``, ``compare`` and ``export``: one run, its view, its
comparison with others, its log in other formats.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from sulpes.commands.common import (
    EXIT_FAILED,
    EXIT_OK,
    announce_compile,
    mark_compiled,
    run_config,
    show_progress,
)
from sulpes.errors import SulpesError

if TYPE_CHECKING:
    from sulpes.studies.config import RunConfig

__all__ = ["cmd_animate", "cmd_compare", "cmd_export", "cmd_run", "run_status"]


def cmd_run(args: argparse.Namespace) -> int:
    """``sulpes run``: simulate one controller and write its run folder."""
    from sulpes.commands import prewarm

    # a cold cache: the kernels every run shares compile in a second process meanwhile (it
    # starts first, so that it is done with them before this one needs them)
    helper = prewarm.start()
    try:
        return _run(args)
    finally:
        prewarm.stop(helper)


def _run(args: argparse.Namespace) -> int:
    from sulpes.progress import Progress
    from sulpes.studies.runs import execute

    config = run_config(args)
    label = f"{config.urdf.stem} case {config.scenario.case} {config.controller}"
    duration = config.scenario.duration
    announce_compile(args)
    observer = _live_viewer(config, args.host) if args.viz else None
    with Progress(label, duration, unit="s", enabled=show_progress(args)) as bar:
        bar.note("solving the reference (IK), then compiling")
        try:
            output = execute(config, args.out, force=args.force,
                             progress=(lambda f: bar.to(round(f * duration, 6), "simulating"))
                             if bar.enabled else None,
                             observer=observer, log_every=args.log_every, compact=args.compact)
        finally:
            if observer is not None:
                observer.close()
    mark_compiled()
    m = output.metrics["controllers"][config.controller]
    if output.metrics.get("compile_time_s") is not None:
        print(f"numba kernels ready in {output.metrics['compile_time_s']:.1f} s (compiled, or "
              f"loaded from the cache); reference (IK) solved in {output.ik_time_s:.1f} s")
    print(f"{label}: {duration:g} s simulated in {m['wall_time_s']:.1f} s; "
          f"MAE z1 {m['motor_error_mae']}, max funnel ratio {m['max_funnel_ratio']}, "
          f"max velocity ratio {m['max_velocity_ratio']}, guard events {m['guard_events']}")
    print(f"wrote {output.folder}/config.toml, metrics.json and result.npz")
    return run_status(output.result, duration)


def run_status(result: Any, duration: float) -> int:
    """EXIT_FAILED when the run ends in a protective stop (the supervisor is not back in its
    normal state at the last sample) or its log ends before ``duration``."""
    state = result.diagnostics.get("supervisor_state")
    last = np.asarray(state, dtype=float).ravel()[-1:] if state is not None else np.zeros(0)
    if last.size and last[0] != 0:
        stops = [e for e in result.metadata.get("events", []) if e.get("kind") == "stop"]
        when = f" at t = {stops[-1]['t']:.4f} s ({stops[-1].get('reason', '')})" if stops else ""
        print(f"sulpes: the run ended in a protective stop{when}", file=sys.stderr)
        return EXIT_FAILED
    period = float(result.metadata.get("control_period_s", 0.0))
    log_every = int(result.metadata.get("log_every", 1))
    if len(result.t) and result.t[-1] + (log_every + 1) * period + 1e-9 < duration:
        print(f"sulpes: the run ended at t = {result.t[-1]:.4f} s, before its {duration:g} s",
              file=sys.stderr)
        return EXIT_FAILED
    return EXIT_OK


def _live_viewer(config: RunConfig, host: str = "127.0.0.1") -> Any:
    """A live meshcat view for ``--viz``, or None (with a warning) when meshcat cannot start."""
    try:
        from sulpes.viz import LiveView, serve

        robot = config.load_robot()
        vis, url = serve(robot, host=host, task=config.scenario.task)
        print(f"meshcat: {url}", flush=True)
        return LiveView(robot, vis, every=100)
    except Exception as err:  # any viewer failure must leave the run headless, not stop it
        print(f"sulpes: warning: meshcat could not start ({type(err).__name__}: {err}); "
              "running headless", file=sys.stderr)
        return None


def cmd_animate(args: argparse.Namespace) -> int:
    """``sulpes animate``: show a saved run in meshcat, or export it as an offline page."""
    from sulpes.model.robot import load_robot
    from sulpes.sim.result import SimulationResult

    folder = Path(args.run_dir)
    result = SimulationResult.load(folder / "result.npz" if folder.is_dir() else folder)
    robot_meta = result.metadata.get("robot", {})
    config = result.metadata.get("config", {}).get("robot", {})
    ee = robot_meta.get("end_effector", {})
    robot = load_robot(robot_meta["path"], sea=config.get("sea"),
                       end_effector=ee.get("frame"), end_effector_offset=ee.get("offset"))
    from sulpes.viz import export_html, serve

    if args.html:
        try:
            path = export_html(robot, result, args.html, fps=args.fps, overwrite=args.force)
        except FileExistsError as err:
            raise SulpesError(str(err)) from err
        print(f"wrote {path} (self-contained; open it in a browser, offline)")
        return 0
    viewer, url = serve(robot, result, fps=args.fps, host=args.host)
    print(f"meshcat: {url}  (press Ctrl-C to stop)", flush=True)
    try:
        while not args.no_wait:
            time.sleep(3600)
    except KeyboardInterrupt:
        pass
    from sulpes.viz import close_viewer

    close_viewer(viewer)
    return 0


def cmd_compare(args: argparse.Namespace) -> int:
    """``sulpes compare``: a table and an overlay plot of two or more runs."""
    from sulpes.studies.compare import compare_runs

    table, figure = compare_runs([Path(p) for p in args.runs], args.plot, force=args.force)
    print(table)
    if figure is not None:
        print(f"wrote {figure}")
    return 0


def cmd_export(args: argparse.Namespace) -> int:
    """``sulpes export``: a run's log as CSV, Parquet or MCAP."""
    from sulpes.export import export_run

    path = export_run(args.run, args.format, args.out, force=args.force)
    print(f"wrote {path}")
    return EXIT_OK
