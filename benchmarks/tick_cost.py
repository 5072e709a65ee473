"""Cost of one tick (sense, the controller's kernel, actuate) for the paper's controllers.

    python benchmarks/tick_cost.py                 # 1 s runs, best of 3
    python benchmarks/tick_cost.py --duration 0.5 --calls 20000

For each controller, two ticks built around the same kernel are compared in the same process:

* ``cached``: the tick :func:`sulpes.sim.ticks.tick_for` gives (the one the loop uses);
* ``factory``: a tick built by :func:`sulpes.sim.ticks.make_tick` (the closure factory any user
  kernel gets), or, on a checkout without it, the tick ``tick_for`` builds once the paper's
  cached tick is taken out of ``PAPER_TICKS``.

Two figures each: (1) the tick alone, called from Python on a frozen plant state (µs per call:
the call crossing plus the law), best of 3; (2) the closed loop, case 1, the run's own
``wall_time_s`` per control step (µs per step), best of 3.  Printed, never asserted.
"""

from __future__ import annotations

import argparse
import time
from typing import Any

import numpy as np

import sulpes.sim.loop_advance as loop
from sulpes.model.robot import load_robot, shipped_urdf
from sulpes.sim import ticks
from sulpes.studies.scenarios import case1, make_controller, plant_times, run_scenario
from sulpes.tasks import solve_joint_trajectory

_MADE: dict[Any, Any] = {}


def _factory(kernel: Any, arity: int) -> Any:
    make = getattr(ticks, "make_tick", None)
    if make is not None:
        if kernel not in _MADE:  # one closure per kernel, compiled once, as tick_for keeps it
            _MADE[kernel] = make(kernel, arity)
        return _MADE[kernel]
    paper = getattr(ticks, "PAPER_TICKS", {})
    saved = paper.pop(kernel, None)
    try:
        return ticks.tick_for(kernel, arity)
    finally:
        if saved is not None:
            paper[kernel] = saved


def _run(robot: Any, scenario: Any, name: str, trajectory: Any, variant: str) -> float:
    """One run with the ``variant`` tick; returns the loop's wall time [s]."""
    original = loop.tick_for

    def chooser(kernel: Any, arity: int) -> Any:
        return original(kernel, arity) if variant == "cached" else _factory(kernel, arity)

    loop.tick_for = chooser  # type: ignore[assignment]
    try:
        result = run_scenario(robot, scenario, name, trajectory=trajectory)
    finally:
        loop.tick_for = original  # type: ignore[assignment]
    return float(result.metadata["wall_time_s"])


def _capture(robot: Any, name: str, variant: str) -> tuple[Any, list[Any]]:
    scenario = case1(duration=0.01)
    trajectory = solve_joint_trajectory(robot, scenario.task, plant_times(scenario))
    captured: list[Any] = []
    original = loop.tick_for

    def chooser(kernel: Any, arity: int) -> Any:
        tick = original(kernel, arity) if variant == "cached" else _factory(kernel, arity)

        def recording(*args: Any) -> bool:
            if not captured:
                captured.append([a.copy() if isinstance(a, np.ndarray) else a for a in args])
            return bool(tick(*args))
        captured_tick.append(tick)
        return recording

    captured_tick: list[Any] = []
    loop.tick_for = chooser  # type: ignore[assignment]
    try:
        run_scenario(robot, scenario, make_controller(scenario, name, robot.nq),
                     trajectory=trajectory)
    finally:
        loop.tick_for = original  # type: ignore[assignment]
    return captured_tick[0], captured[0]


def tick_alone(tick: Any, args: list[Any], calls: int) -> float:
    """µs per call of ``tick`` on the frozen first sample (i = 0, nothing logged), one batch."""
    a = [x.copy() if isinstance(x, np.ndarray) else x for x in args]
    a[3] = -1  # k: log nothing
    begin = time.perf_counter()
    for _ in range(calls):
        tick(*a)
    return 1e6 * (time.perf_counter() - begin) / calls


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=0.5)
    parser.add_argument("--calls", type=int, default=2000)
    parser.add_argument("--repeats", type=int, default=15)
    parser.add_argument("controllers", nargs="*", default=["uppac", "nnsmc", "blftc", "pd"])
    args = parser.parse_args()
    robot = load_robot(shipped_urdf())
    scenario = case1(duration=args.duration)
    trajectory = solve_joint_trajectory(robot, scenario.task, plant_times(scenario))
    steps = round(args.duration / (scenario.control_period or scenario.dt))
    variants = ("cached", "factory")
    print(f"tick cost, case 1, {args.duration:g} s runs; best of {args.repeats}, variants "
          "interleaved")
    print("    controller  variant   tick alone [µs/call]   closed loop [µs/step]")
    for name in args.controllers:
        captured = {v: _capture(robot, name, v) for v in variants}
        alone = {v: np.inf for v in variants}
        loop_us = {v: np.inf for v in variants}
        for _ in range(args.repeats):
            for v in variants:
                alone[v] = min(alone[v], tick_alone(*captured[v], args.calls))
                loop_us[v] = min(loop_us[v], 1e6 * _run(robot, scenario, name, trajectory, v)
                                 / steps)
        for v in variants:
            print(f"    {name:10s}  {v:8s}  {alone[v]:10.3f}             {loop_us[v]:8.3f}")


if __name__ == "__main__":
    main()
