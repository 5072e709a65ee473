"""Where one sample of the compiled run goes, part by part, for the paper's controllers.

    python benchmarks/tick_cost.py                    # case 1, every paper controller
    python benchmarks/tick_cost.py uppac --samples 50000 --repeats 9

A short case-1 run is made through :func:`sulpes.studies.scenarios.run_scenario`, and the
arguments of its first compiled block (:func:`sulpes.sim.runner.run_for`) are kept: the plant's
work array, the patient grid, the controller's packed gains and memory, the log.  Each part of
a sample is then timed on copies of them, alone, in a compiled loop of ``--samples`` calls
(best of ``--repeats``):

* ``law``: the controller's kernel, ``kernel(*kernel_args, io, t, dt)``;
* ``plant``: :func:`sulpes.sim.runner.integrate` (the four RK4 stages with the patient, the end
  stops and the forward dynamics), and inside it ``ABA x4``, the four forward-dynamics calls
  alone (:func:`sulpes.model.native.forward_rows`);
* ``sense + actuate``: :func:`sulpes.sim.ticks.sense` and :func:`sulpes.sim.ticks.actuate`
  (sensors, saturation, the log);
* ``whole``: the compiled run itself over the same number of samples (the captured run's
  samples in one call, again from its start until there are as many).

``whole`` less the sum of the parts is what the parts cost together and not alone (caches,
the loop).  The figures are µs per sample, printed, never asserted.  The plant state of the
timed copies drifts (the law is not closed around it), which changes no branch of the
arithmetic on case 1's short runs.
"""

from __future__ import annotations

import argparse
import time
from typing import Any

import numpy as np
from numba import njit

import sulpes.sim.loop_advance as loop
from sulpes.model.native import forward_rows
from sulpes.model.robot import load_robot, shipped_urdf
from sulpes.signals import MOTOR_TORQUE
from sulpes.sim.runner import integrate, run_for
from sulpes.sim.ticks import actuate, sense
from sulpes.studies.scenarios import case1, make_controller, plant_times, run_scenario
from sulpes.tasks import solve_joint_trajectory

_NAMES = ("i0", "i1", "first", "substeps", "period", "log_every", "noise", "w", "pat", "ring",
          "lag", "io", "log", "h", "accel", "const", "work", "entry", "n", "buf", "kernel_args")


def capture(robot: Any, name: str, duration: float) -> tuple[Any, dict[str, Any]]:
    """The kernel of controller ``name`` and the arguments of its run's first compiled block
    (copies), from a case-1 run of ``duration`` [s]."""
    scenario = case1(duration=duration)
    trajectory = solve_joint_trajectory(robot, scenario.task, plant_times(scenario))
    controller = make_controller(scenario, name, robot.nq)
    kept: dict[str, Any] = {}
    original = loop.run_for

    def keeping(kernel: Any) -> Any:
        run = original(kernel)

        def first_block(*args: Any) -> Any:
            if not kept:
                kept.update({key: a.copy() if isinstance(a, np.ndarray) else a
                             for key, a in zip(_NAMES, args, strict=True)})
                kept["kernel_args"] = tuple(a.copy() for a in args[-1])
            return run(*args)
        return first_block

    loop.run_for = keeping  # type: ignore[assignment]
    try:
        run_scenario(robot, scenario, controller, trajectory=trajectory)
    finally:
        loop.run_for = original  # type: ignore[assignment]
    if not kept:
        raise SystemExit(f"{name}: the run did not take the compiled run (sulpes.sim.runner); "
                         "is SULPES_DYNAMICS set to pinocchio?")
    return controller.kernel, kept


@njit
def _law(samples, kernel, kernel_args, io, period):  # type: ignore[no-untyped-def]
    for i in range(samples):
        kernel(*kernel_args, io, i * period, period)


@njit
def _plant(samples, substeps, h, w, pat, accel, const, work, entry, n, buf):  # type: ignore[no-untyped-def]
    for i in range(samples):
        integrate(substeps, i % 1000, h, w, pat, accel, const, work, entry, n, buf)


@njit
def _aba(samples, const, work, entry, buf):  # type: ignore[no-untyped-def]
    for _ in range(4 * samples):
        forward_rows(const, work, entry, buf)


@njit
def _sense_actuate(samples, w, pat, noise, ring, lag, io, log, h, accel, period):  # type: ignore[no-untyped-def]
    rows = min(log.shape[1], noise.shape[0], 1000)
    for i in range(samples):
        b = i % rows
        sense(b + 1, b, w, pat, noise, b, ring, lag, io, log, b, h, accel, b * period, period)
        actuate(b, b, w, io, io[MOTOR_TORQUE], pat, log, h, accel)


def _best(call: Any, repeats: int) -> float:
    best = np.inf
    for _ in range(repeats):
        begin = time.perf_counter()
        call()
        best = min(best, time.perf_counter() - begin)
    return float(best)


def parts(kernel: Any, a: dict[str, Any], samples: int, repeats: int) -> dict[str, float]:
    """µs per sample of each part (module docstring), on copies of the captured arguments."""
    def fresh(key: str) -> Any:
        return a[key].copy()

    def args_copy() -> tuple[np.ndarray, ...]:
        return tuple(x.copy() for x in a["kernel_args"])

    block = a["log"].shape[1] * a["log_every"]  # every sample of the captured run
    law_args, law_io = args_copy(), fresh("io")
    plant_w, plant_accel, plant_buf = fresh("w"), fresh("accel"), fresh("buf")
    sa_w, sa_io, sa_log, sa_ring = fresh("w"), fresh("io"), fresh("log"), fresh("ring")
    run = run_for(kernel)

    def whole() -> int:
        w, io, log, accel = fresh("w"), fresh("io"), fresh("log"), fresh("accel")
        kernel_args = args_copy()
        done = 0
        while done < samples:  # the captured run again and again, in one call each
            run(0, block, a["first"], a["substeps"], a["period"], a["log_every"],
                a["noise"], w, a["pat"], fresh("ring"), a["lag"], io, log, a["h"], accel,
                a["const"], a["work"], a["entry"], a["n"], a["buf"], kernel_args)
            done += block
        return done

    calls = {
        "law": lambda: _law(samples, kernel, law_args, law_io, a["period"]),
        "plant": lambda: _plant(samples, a["substeps"], a["h"], plant_w, a["pat"], plant_accel,
                                a["const"], a["work"], a["entry"], a["n"], plant_buf),
        "ABA x4": lambda: _aba(samples, a["const"], a["work"], a["entry"], plant_buf),
        "sense + actuate": lambda: _sense_actuate(samples, sa_w, a["pat"], a["noise"], sa_ring,
                                                  a["lag"], sa_io, sa_log, a["h"], plant_accel,
                                                  a["period"]),
        "whole": whole,
    }
    for call in calls.values():  # compile, and warm the caches
        call()
    whole_samples = -(-samples // block) * block  # whole() runs whole copies of the run
    per_sample = {key: np.inf for key in calls}
    for _ in range(repeats):  # interleaved, so that a noisy moment costs every part alike
        for key, call in calls.items():
            count = whole_samples if key == "whole" else samples
            per_sample[key] = min(per_sample[key], 1e6 * _best(call, 1) / count)
    return per_sample


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("controllers", nargs="*", default=["uppac", "nnsmc", "blftc", "pd"])
    parser.add_argument("--samples", type=int, default=20000, help="calls per timing")
    parser.add_argument("--repeats", type=int, default=7, help="timings per part (best kept)")
    parser.add_argument("--duration", type=float, default=0.2,
                        help="simulated time of the run whose first block is kept [s]")
    args = parser.parse_args()
    robot = load_robot(shipped_urdf())
    print(f"one sample of the compiled run, case 1, {robot.nq} joints; µs per sample, best of "
          f"{args.repeats} x {args.samples} calls, parts interleaved")
    print(f"    {'controller':10s} {'law':>7s} {'plant':>7s} {'(ABA x4)':>9s} "
          f"{'sense+act':>10s} {'sum':>7s} {'whole':>7s} {'rest':>7s}")
    for name in args.controllers:
        kernel, captured = capture(robot, name, args.duration)
        p = parts(kernel, captured, args.samples, args.repeats)
        total = p["law"] + p["plant"] + p["sense + actuate"]
        print(f"    {name:10s} {p['law']:7.3f} {p['plant']:7.3f} {p['ABA x4']:9.3f} "
              f"{p['sense + actuate']:10.3f} {total:7.3f} {p['whole']:7.3f} "
              f"{p['whole'] - total:7.3f}")


if __name__ == "__main__":
    main()
