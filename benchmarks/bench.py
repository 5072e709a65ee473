"""Speed figures of sulpes, each beside a baseline measured in the same run.

    python benchmarks/bench.py                 # (a) controller latency, (b) closed loop vs ABA
    python benchmarks/bench.py --reproduce     # also (c): the wall time of reproduce --case all
    python benchmarks/bench.py --steps 20000 --duration 2   # a quicker look

(a) Controller step latency p50/p99/p99.9 for UPPAC, NN-SMC and BLFTC over warm steps on case-1
    measurements, beside the cost of one empty Python call (the floor of any step).
(b) The closed-loop real-time factor of case 1 (UPPAC, h = 1e-4 s, RK4), on the readable and
    on the fast path, beside the floor measured in the same run: the 4 ``pin.aba`` calls per
    step that RK4 needs, alone.
(c) The wall time of ``sulpes reproduce --case all`` (optional).
(d) Sweep throughput in runs per second: one worker against the process pool (all cores).

Figures are printed, never asserted: this machine is shared and noisy.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import pinocchio as pin

from sulpes.robot import load_robot, shipped_urdf
from sulpes.scenarios import case1, make_controller, plant_times, run_scenario
from sulpes.task import solve_joint_trajectory


def controller_latency(steps: int) -> None:
    robot = load_robot(shipped_urdf())
    scenario = case1(duration=0.2)
    trajectory = solve_joint_trajectory(robot, scenario.task, plant_times(scenario))
    log = run_scenario(robot, scenario, "pd", trajectory=trajectory)
    from sulpes.signals import Measurement

    samples = [Measurement(float(log.t[k]), log.theta_motor[k], log.dtheta_motor[k],
                           log.theta_link[k], log.dtheta_link[k], log.spring_torque[k],
                           log.motor_torque[k]) for k in range(len(log.t))]
    references = [trajectory.reference(k) for k in range(len(log.t))]

    def empty(m: object, r: object, dt: float) -> None:
        return None

    print(f"(a) controller step latency, {steps} warm steps [µs]")
    print(f"    {'controller':14s} {'p50':>8s} {'p99':>8s} {'p99.9':>8s}")
    from sulpes.fast import FastController

    names = ["empty call", "uppac", "nnsmc", "blftc", "uppac fast", "nnsmc fast", "blftc fast",
             "uppac fast -d", "nnsmc fast -d", "blftc fast -d"]
    for name in names:
        base = name.split()[0]
        if name == "empty call":
            step = empty
        elif "fast" in name:
            step = FastController(make_controller(scenario, base, robot.nq), 1e-4,
                                  diagnostics=not name.endswith("-d")).step
        else:
            step = make_controller(scenario, base, robot.nq).step
        times = np.empty(steps)
        count = len(samples)
        for k in range(min(1000, steps)):  # warm-up
            step(samples[k % count], references[k % count], 1e-4)
        clock = time.perf_counter_ns
        for k in range(steps):
            m, r = samples[k % count], references[k % count]
            start = clock()
            step(m, r, 1e-4)
            times[k] = clock() - start
        p50, p99, p999 = np.percentile(times, [50, 99, 99.9]) / 1e3
        print(f"    {name:14s} {p50:8.1f} {p99:8.1f} {p999:8.1f}")
    print("    (fast: FastController.step; -d: without returning diagnostics)")
    print("    targets (issue 6): p50 <= 5 µs, p99 <= 20 µs")


def closed_loop(duration: float) -> None:
    robot = load_robot(shipped_urdf())
    scenario = case1(duration=duration)
    started = time.perf_counter()
    trajectory = solve_joint_trajectory(robot, scenario.task, plant_times(scenario))
    ik = time.perf_counter() - started
    result = run_scenario(robot, scenario, "uppac", trajectory=trajectory)
    loop = result.metadata["wall_time_s"]
    steps = len(result.t)
    from sulpes.fast import run_fast

    run_fast(robot, case1(duration=0.01), "uppac")  # compile (or load the cache) first
    fast = run_fast(robot, scenario, "uppac", trajectory).metadata["wall_time_s"]
    model, data = robot.model, robot.model.createData()
    q, v, tau = result.theta_link[0], result.dtheta_link[0], result.spring_torque[0]
    started = time.perf_counter()
    for _ in range(steps):
        for _ in range(4):
            pin.aba(model, data, q, v, tau)
    floor = time.perf_counter() - started
    print(f"(b) closed loop, case 1, UPPAC, {duration:g} s at h = 1e-4 ({steps} steps)")
    print(f"    reference IK (knots + Hermite):  {ik:8.2f} s")
    print(f"    readable loop:                   {loop:8.2f} s   "
          f"real-time factor {duration / loop:6.2f}×   {1e6 * loop / steps:6.1f} µs/step")
    print(f"    fast loop:                       {fast:8.2f} s   "
          f"real-time factor {duration / fast:6.2f}×   {1e6 * fast / steps:6.1f} µs/step")
    print(f"    floor, 4 pin.aba per step alone: {floor:8.2f} s   "
          f"real-time factor {duration / floor:6.2f}×   {1e6 * floor / steps:6.1f} µs/step")
    print(f"    readable / floor = {loop / floor:.1f}, fast / floor = {fast / floor:.1f}   "
          "(targets: >= 10× real time, <= 3× the floor)")


def sweep_throughput(runs: int, duration: float) -> None:
    import os

    from sulpes.sweep import SweepSpec, run_sweep

    spec = SweepSpec(base={}, base_dir=Path("."), mode="grid", duration=duration,
                     parameters={"uppac.c2": list(np.linspace(300.0, 800.0, runs))})
    rates = {}
    for label, workers in (("serial (1 worker)", 1), (f"pool ({os.cpu_count()} workers)",
                                                      os.cpu_count())):
        with tempfile.TemporaryDirectory() as folder:
            started = time.perf_counter()
            run_sweep(spec, folder, workers=workers)
            rates[label] = runs / (time.perf_counter() - started)
    print(f"(d) sweep of {runs} runs of {duration:g} s (UPPAC, case 1)")
    for label, rate in rates.items():
        print(f"    {label:22s} {rate:6.2f} runs/s")
    values = list(rates.values())
    print(f"    pool / serial = {values[1] / values[0]:.2f}")


def reproduce_wall_time() -> None:
    with tempfile.TemporaryDirectory() as folder:
        started = time.perf_counter()
        subprocess.run([sys.executable, "-m", "sulpes.cli", "reproduce", "--case", "all",
                        "--out", str(Path(folder) / "out"), "--quiet"], check=True,
                       stdout=subprocess.DEVNULL)
        print(f"(c) sulpes reproduce --case all: {time.perf_counter() - started:.1f} s "
              "(target <= 30 s)")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=100_000, help="controller steps for (a)")
    parser.add_argument("--duration", type=float, default=20.0, help="simulated time for (b)")
    parser.add_argument("--reproduce", action="store_true", help="also run (c)")
    parser.add_argument("--sweep-runs", type=int, default=8, help="runs in (d); 0 skips it")
    args = parser.parse_args()
    print(f"python {sys.version.split()[0]}, pinocchio {pin.__version__}, numpy {np.__version__}")
    controller_latency(args.steps)
    closed_loop(args.duration)
    if args.reproduce:
        reproduce_wall_time()
    if args.sweep_runs:
        sweep_throughput(args.sweep_runs, 1.0)


if __name__ == "__main__":
    main()
