"""Speed figures of sulpes, each beside the baseline it is measured against, in the same run.

    python benchmarks/bench.py                     # (a) step latency, (b) closed loop, (c) sweep
    python benchmarks/bench.py --reproduce         # also (d): reproduce --case all
    python benchmarks/bench.py --faults            # also (e): the whole fault campaign
    python benchmarks/bench.py --soak 3600         # also (g): the one-hour soak
    python benchmarks/bench.py --duration 2 --steps 20000 --sweep-runs 8   # a quicker look

(a) Controller step latency through the ``Controller`` interface (``step()`` with a
    ``Measurement``, returning a ``Command``), p50/p99/p99.9 over warm steps on case-1
    measurements, with and without diagnostics, beside one empty Python method call.
(a') One forward-dynamics call on each path (the generated C ABA of sulpes.model.native, the
    numba ABA of sulpes.model.featherstone, from compiled code; ``pin.aba`` from Python), on
    the shipped arm and the 7-joint Panda.
(b) The closed loop, case 1, UPPAC, h = 1e-4 s: the whole ``run_scenario`` call (the loop,
    building the controller and the result, forward kinematics of the log) and the loop alone
    (the run's own ``wall_time_s``), as real-time factors and µs per step, on the generated C
    ABA and on the numba ABA (sulpes.model.dynamics, a whole block of samples per compiled
    call, ``SULPES_DYNAMICS=numba`` for the second) beside the baseline of the
    same run on ``pin.aba`` (``SULPES_DYNAMICS=pinocchio``: the four calls per step that RK4
    needs, from Python), and the four ``pin.aba`` calls alone.  Best of three each.  The loop's
    cost per step is also given as p50/p99/p99.9 over the ~100 stretches between its progress
    reports (a stretch's time over its steps; single steps are not timed inside the loop).
(b') The same for the Panda with 4 SEA joints on its tilted circle (configs/panda_circle.toml).
(c) A gain sweep of R runs of 2 s: the single-run rate (runs one after another in this
    process) against ``sulpes sweep`` (lockstep batches in each pool worker), with the sweep's
    fixed start-up cost (pool, imports, cache loads, the IK) measured by the same sweep at a
    tiny duration and subtracted.
(d) Wall time of ``sulpes reproduce --case all`` (a fresh process, as a user runs it).
(e) Wall time of ``sulpes faults`` (the whole campaign, a fresh process).
(e') Campaign rows through the compiled cycle (sulpes.sim.staged) beside the same rows through
    the Python cycle (``SULPES_CYCLE=python``), in this process.
(f) Cold start: ``sulpes run`` (its console script's entry point) in a fresh process with an
    empty numba cache (the first run after an install), then again (every later run), and the
    first run once more without the second-core helper (``SULPES_PREWARM=0``): the baseline.
(g) ``sulpes soak`` (``--soak 3600``: the hour) in a fresh process, with its memory after each
    chunk, beside a 30 s soak on the compiled and on the Python cycle.

Figures are printed, never asserted: this machine is shared and noisy.  Targets: (b) ≥ 50×
real time for the whole call, (b') ≥ 20×; (a) p50 ≤ 3 µs, p99 ≤ 10 µs; (c) ≥ 1.7× the
single-run rate on 2 cores, fixed cost ≤ 50 ms per run; (d) ≤ 10 s and < 500 MB; (e) ≤ 30 s;
(f) ≤ 10 s; (g) an hour in ≤ 5 min, with flat memory.
A sweep row whose runs failed is reported as FAILED, and the benchmark then exits 1.
"""

from __future__ import annotations

import argparse
import math
import os
import subprocess
import sys
import tempfile
import time
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import pinocchio as pin

from sulpes.model.plant import ABA_CONVENTION
from sulpes.model.robot import load_robot, shipped_urdf
from sulpes.signals import Measurement
from sulpes.studies.scenarios import case1, make_controller, plant_times, run_scenario
from sulpes.tasks import solve_joint_trajectory


def _percentiles(samples: np.ndarray) -> str:
    p50, p99, p999 = np.percentile(samples, [50, 99, 99.9])
    return f"{p50:6.2f} / {p99:6.2f} / {p999:6.2f}"


def controller_latency(steps: int) -> None:
    robot = load_robot(shipped_urdf())
    scenario = case1(duration=0.2)
    trajectory = solve_joint_trajectory(robot, scenario.task, plant_times(scenario))
    log = run_scenario(robot, scenario, "pd", trajectory=trajectory)
    count = len(log.t)
    measurements = [Measurement(float(log.t[k]), log.theta_motor[k], log.dtheta_motor[k],
                                log.theta_link[k], log.dtheta_link[k], log.spring_torque[k],
                                log.motor_torque[k]) for k in range(count)]
    references = [trajectory.reference(k) for k in range(count)]

    class Empty:
        def step(self, m: object, r: object, dt: float) -> None:
            return None

    def timed(step: object) -> np.ndarray:
        out = np.empty(steps)
        clock = time.perf_counter_ns
        for s in range(steps):
            k = s % count
            m, r = measurements[k], references[k]
            start = clock()
            step(m, r, 1e-4)  # type: ignore[operator]
            out[s] = clock() - start
        return out / 1e3

    print(f"(a) controller step latency through Controller.step, {steps} warm steps, "
          "p50 / p99 / p99.9 [µs]")
    print(f"    empty Python method call            {_percentiles(timed(Empty().step))}")
    for name in ("uppac", "nnsmc", "blftc", "pd"):
        for diagnostics in (True, False):
            controller = make_controller(scenario, name, robot.nq)
            controller.diagnostics = diagnostics  # type: ignore[attr-defined]
            controller.reset()
            timed(controller.step)  # warm up (numba's cache loads, branch predictors)
            controller.reset()
            label = f"{name}{'' if diagnostics else ' (no diagnostics)'}"
            print(f"    {label:36s}{_percentiles(timed(controller.step))}")
    print("    target: UPPAC p50 <= 3 µs, p99 <= 10 µs")


def forward_dynamics_candidates(calls: int = 200_000) -> None:
    """(a') One forward-dynamics call on each path, on the shipped arm and on the 7-joint
    Panda (its fingers locked), from compiled code (a numba loop) and ``pin.aba`` from Python."""
    from numba import njit

    from sulpes.model.dynamics import CompiledDynamics
    from sulpes.model.featherstone import aba_entry
    from sulpes.model.native import build, forward
    from sulpes.model.resources import example_robot_data_urdf

    @njit
    def loop(const, work, entry, q, v, tau, out, count):  # type: ignore[no-untyped-def]
        for _ in range(count):
            q[0] += 1e-12
            forward(const, work, entry, q, v, tau, out)

    panda = pin.buildModelFromUrdf(str(example_robot_data_urdf("panda")))
    panda = pin.buildReducedModel(panda, [panda.getJointId("panda_finger_joint1"),
                                          panda.getJointId("panda_finger_joint2")],
                                  pin.neutral(panda))
    print(f"(a') forward dynamics per call [µs], {calls} calls (best of 3)")
    for label, model in (("shipped 2-joint arm", load_robot(shipped_urdf()).model),
                         ("Panda, 7 joints", panda)):
        numba_path = CompiledDynamics.from_model(model)
        started = time.perf_counter()
        library = build(numba_path.const)
        built = time.perf_counter() - started
        n = model.nq
        q, v, tau, out = np.full(n, 0.3), np.full(n, 0.1), np.ones(n), np.zeros(n)
        figures = {}
        for name, entry in (("numba ABA", aba_entry()), ("generated C ABA", library.entry)):
            loop(numba_path.const, numba_path.work, entry, q, v, tau, out, 10)
            best = math.inf
            for _ in range(3):
                begin = time.perf_counter()
                loop(numba_path.const, numba_path.work, entry, q, v, tau, out, calls)
                best = min(best, time.perf_counter() - begin)
            figures[name] = 1e6 * best / calls
        data = model.createData()
        best = math.inf
        for _ in range(3):
            begin = time.perf_counter()
            for _ in range(calls // 10):
                pin.aba(model, data, q, v, tau, ABA_CONVENTION)
            best = min(best, time.perf_counter() - begin)
        figures["pin.aba from Python (baseline)"] = 1e6 * best / (calls // 10)
        line = ", ".join(f"{k} {v:.3f}" for k, v in figures.items())
        print(f"    {label}: {line}; generated C / numba "
              f"{figures['numba ABA'] / figures['generated C ABA']:.1f}× faster "
              f"({'compiled' if library.compiled else 'loaded'} in {built:.2f} s)")


def _dynamics(choice: str) -> None:
    """Choose the plant's forward dynamics for the runs that follow (sulpes.model.dynamics)."""
    os.environ["SULPES_DYNAMICS"] = choice


def _timed_runs(robot: object, scenario: object, trajectory: object, repeats: int = 3
                ) -> tuple[float, float, np.ndarray]:
    """Best whole call [s], best loop [s] and the per-step cost of the best loop's stretches."""
    steps = round(scenario.duration / scenario.dt)  # type: ignore[attr-defined]
    loops, calls = [], []
    stretches: list[np.ndarray] = []
    for _ in range(repeats):
        marks: list[tuple[float, float]] = []
        begin = time.perf_counter()
        result = run_scenario(robot, scenario, "uppac", trajectory=trajectory,  # type: ignore[arg-type]
                              progress=lambda f, marks=marks: marks.append(
                                  (f, time.perf_counter())))
        calls.append(time.perf_counter() - begin)
        loops.append(result.metadata["wall_time_s"])
        fractions, times = np.array(marks).T
        stretches.append(np.diff(times) / np.maximum(np.diff(fractions) * steps, 1) * 1e6)
    best = int(np.argmin(loops))
    return min(calls), loops[best], stretches[best]


def closed_loop(duration: float) -> None:
    robot = load_robot(shipped_urdf())
    scenario = case1(duration=duration)
    started = time.perf_counter()
    trajectory = solve_joint_trajectory(robot, scenario.task, plant_times(scenario))
    ik = time.perf_counter() - started
    steps = round(duration / scenario.dt)
    model, data = robot.model, robot.model.createData()
    q, v, tau = np.zeros(robot.nq), np.zeros(robot.nq), np.ones(robot.nq)
    aba = pin.aba

    def floor() -> float:
        begin = time.perf_counter()
        for _ in range(steps):
            aba(model, data, q, v, tau, ABA_CONVENTION)
            aba(model, data, q, v, tau, ABA_CONVENTION)
            aba(model, data, q, v, tau, ABA_CONVENTION)
            aba(model, data, q, v, tau, ABA_CONVENTION)
        return time.perf_counter() - begin

    figures = {}
    for choice in ("compiled", "numba", "pinocchio"):
        _dynamics(choice)
        run_scenario(robot, case1(0.01), "uppac")  # numba's cache loads
        figures[choice] = _timed_runs(robot, scenario, trajectory)
    _dynamics("compiled")
    best_floor = min(floor() for _ in range(3))
    print(f"(b) closed loop, case 1, UPPAC, {duration:g} s at h = 1e-4 ({steps} steps), "
          "best of 3")
    print(f"    reference IK (solved once per task): {ik:7.2f} s")
    for choice, label in (("compiled", "generated C ABA"), ("numba", "numba ABA"),
                          ("pinocchio", "pin.aba (baseline)")):
        call, loop, per_step = figures[choice]
        print(f"    {label}:")
        print(f"      whole run_scenario call: {call:7.2f} s   real-time factor "
              f"{duration / call:6.1f}×   {1e6 * call / steps:6.2f} µs/step")
        print(f"      loop alone:              {loop:7.2f} s   real-time factor "
              f"{duration / loop:6.1f}×   {1e6 * loop / steps:6.2f} µs/step")
        print(f"      loop per step over its stretches, p50 / p99 / p99.9 [µs]: "
              f"{_percentiles(per_step)}")
    print(f"    4 pin.aba from Python alone: {best_floor:7.2f} s   real-time factor "
          f"{duration / best_floor:6.1f}×   {1e6 * best_floor / steps:6.2f} µs/step")
    compiled_call, pin_call = figures["compiled"][0], figures["pinocchio"][0]
    print(f"    compiled / pin.aba speed-up of the whole call: {pin_call / compiled_call:.2f}×"
          f"   (target: >= 50× real time for the whole call: "
          f"{'met' if duration / compiled_call >= 50 else 'not met'})")


def panda_loop(duration: float) -> None:
    """(b') The Panda with 4 SEA joints on its tilted circle (configs/panda_circle.toml)."""
    from sulpes.studies.config import load_config

    config = load_config("panda_circle")
    robot = config.load_robot()
    resolved = config.resolve(robot)
    scenario = resolved.scenario.with_duration(duration)
    trajectory = solve_joint_trajectory(robot, scenario.task, plant_times(scenario))
    print(f"(b') Panda, 4 SEA joints, tilted circle, UPPAC, {duration:g} s at h = "
          f"{scenario.dt:g}, best of 3")
    calls = {}
    for choice in ("compiled", "pinocchio"):
        _dynamics(choice)
        run_scenario(robot, scenario.with_duration(0.01), "uppac")
        calls[choice] = _timed_runs(robot, scenario, trajectory)[0]
        print(f"    {choice:9s}: whole call {calls[choice]:6.2f} s   real-time factor "
              f"{duration / calls[choice]:6.1f}×")
    _dynamics("compiled")
    print(f"    compiled / pin.aba = {calls['pinocchio'] / calls['compiled']:.2f}×   (target: "
          f">= 20× real time: {'met' if duration / calls['compiled'] >= 20 else 'not met'})")


def cold_start(duration: float) -> None:
    """(f) `sulpes run` in a fresh process with an empty numba cache (the first run after an
    install), then again with the cache it left (every later run); the baseline, in the same
    run: the first run without the second-core helper (``SULPES_PREWARM=0``)."""
    times = {}
    with tempfile.TemporaryDirectory() as folder:
        for attempt, cache, helper in (("cold", "a", "1"), ("warm", "a", "1"),
                                       ("no helper", "b", "0")):
            env = dict(os.environ, NUMBA_CACHE_DIR=str(Path(folder) / cache / "numba"),
                       SULPES_PREWARM=helper)
            started = time.perf_counter()
            done = subprocess.run([sys.executable, "-m", "sulpes.commands.launch", "run",
                                   "--duration", f"{duration:g}", "--out",
                                   str(Path(folder) / attempt.replace(" ", "_")), "--quiet"],
                                  env=env, stdout=subprocess.DEVNULL)
            times[attempt] = time.perf_counter() - started
            if done.returncode != 0:
                raise SystemExit(f"(f) sulpes run ({attempt}): exited {done.returncode}")
    print(f"(f) sulpes run --duration {duration:g}, a fresh process: first after an install "
          f"(empty numba cache) {times['cold']:.1f} s, without the second-core helper "
          f"{times['no helper']:.1f} s, later runs {times['warm']:.1f} s   (target: first "
          f"<= 10 s: {'met' if times['cold'] <= 10 else 'not met'})")


def sweep_speedup(runs: int, duration: float) -> bool:
    """Prints the sweep's figures; False when a run of the sweep failed."""
    from sulpes.sweep import SweepSpec, run_sweep

    robot = load_robot(shipped_urdf())
    gains = list(np.linspace(300.0, 800.0, runs))
    scenario = case1(duration=duration)
    trajectory = solve_joint_trajectory(robot, scenario.task, plant_times(scenario))
    run_scenario(robot, case1(0.01), "uppac")
    started = time.perf_counter()
    singles = 4
    for c2 in gains[:singles]:
        import dataclasses

        s = dataclasses.replace(scenario, uppac=dataclasses.replace(scenario.uppac, c2=c2))
        run_scenario(robot, s, "uppac", trajectory=trajectory)
    single_rate = singles / (time.perf_counter() - started)

    failures: list[str] = []

    def sweep(seconds: float) -> float:
        spec = SweepSpec(base={}, base_dir=Path("."), mode="grid", duration=seconds,
                         parameters={"uppac.c2": gains})
        with tempfile.TemporaryDirectory() as folder:
            begin = time.perf_counter()
            rows = run_sweep(spec, folder, workers=os.cpu_count())
            elapsed = time.perf_counter() - begin
        failures.extend(f"{seconds:g} s run {r.get('run')}: {r.get('error')}" for r in rows
                        if r.get("status") != "ok")
        return elapsed

    fixed = sweep(0.001)
    total = sweep(duration)
    rate = runs / max(total - fixed, 1e-9)
    print(f"(c) gain sweep of {runs} UPPAC runs of {duration:g} s (case 1), "
          f"{os.cpu_count()} cores")
    print(f"    single runs, one after another:      {single_rate:6.2f} runs/s")
    print(f"    sulpes sweep (batched, pool):        {total:6.2f} s in all, fixed start-up "
          f"{fixed:.2f} s -> {rate:6.2f} runs/s")
    print(f"    fixed cost per run: {1e3 * fixed / runs:.0f} ms   (target <= 50 ms)")
    print(f"    sweep / single = {rate / single_rate:.2f}   (target >= 1.7 on 2 cores)")
    for failure in failures:
        print(f"    FAILED {failure}")
    return not failures


def command_wall_time(label: str, args: list[str], target: str,
                      env: dict[str, str] | None = None) -> float:
    """The command's wall time in a fresh process, and its peak resident memory (the
    largest of the process and its workers); its exit status is printed (1: a verdict of the
    command failed, which says nothing of its speed); any other status stops the benchmark.
    Returns the wall time [s]."""
    with tempfile.TemporaryDirectory() as folder:
        started = time.perf_counter()
        done = subprocess.run([sys.executable, "-c", _PEAK, *args, "--out",
                               str(Path(folder) / "out"), "--quiet"], stdout=subprocess.PIPE,
                              text=True, env=None if env is None else {**os.environ, **env})
        elapsed = time.perf_counter() - started
        if done.returncode not in (0, 1):
            raise SystemExit(f"{label}: exited {done.returncode}")
        peak = done.stdout.strip().splitlines()[-1] if done.stdout.strip() else "?"
        print(f"{label}: {elapsed:.1f} s, peak memory {peak} MB ({target}; exit status "
              f"{done.returncode})")
    return elapsed


_PEAK = """
import resource, sys
from sulpes.commands.cli import main
try:
    code = main(sys.argv[1:])
except SystemExit as stop:
    code = stop.code
try:  # this process's own peak since it started (ru_maxrss would count the parent's, forked)
    with open("/proc/self/status") as status:
        own = next(int(line.split()[1]) for line in status if line.startswith("VmHWM:"))
except (OSError, StopIteration):
    own = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
peak = max(own, resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss)
print(f"{peak / 1024:.0f}")
sys.exit(code if isinstance(code, int) else 1)
"""
"""A command run in a fresh process that prints its peak resident memory [MB] (its own and
its workers', in KiB from Linux) as its last line."""


def staged_cycle(rows: Sequence[str] = ("nominal", "encoder_spike", "dropout_ten",
                                        "missed_cycles")) -> None:
    """(e') Campaign rows (3 s, UPPAC, supervisor and faults) through the compiled cycle
    (sulpes.sim.staged) and through the Python cycle (``SULPES_CYCLE=python``), in this
    process, best of 3 each."""
    from sulpes.studies.campaign_cases import fault_cases
    from sulpes.studies.campaign_run import simulate_case

    robot = load_robot(shipped_urdf())
    cases = [case for case in fault_cases() if case.name in rows]
    figures: dict[str, float] = {}
    for choice in ("compiled", "python"):
        os.environ["SULPES_CYCLE"] = choice
        simulate_case(robot, cases[0], "uppac")  # compiled once, or loaded from the cache
        best = math.inf
        for _ in range(3):
            started = time.perf_counter()
            for case in cases:
                simulate_case(robot, case, "uppac")
            best = min(best, time.perf_counter() - started)
        figures[choice] = best
    os.environ.pop("SULPES_CYCLE", None)
    simulated = sum(case.duration for case in cases)
    print(f"(e') {len(cases)} campaign rows ({simulated:g} s simulated, UPPAC, supervisor and "
          "faults), best of 3")
    for choice, label in (("compiled", "compiled cycle"), ("python", "Python cycle (baseline)")):
        print(f"    {label:24s} {figures[choice]:6.2f} s   real-time factor "
              f"{simulated / figures[choice]:6.1f}×")
    print(f"    compiled / Python = {figures['python'] / figures['compiled']:.1f}×")


def soak_time(duration: float) -> None:
    """(g) ``sulpes soak`` in a fresh process (target for an hour: <= 5 min, flat memory),
    beside a 30 s soak on the Python cycle and on the compiled one in this process."""
    import json

    from sulpes.studies.soak import SoakParams, run_soak

    robot = load_robot(shipped_urdf())
    short = {}
    for choice in ("compiled", "python"):
        os.environ["SULPES_CYCLE"] = choice
        short[choice] = run_soak(robot, SoakParams(duration=30.0, seed=1))["wall_time_s"]
    os.environ.pop("SULPES_CYCLE", None)
    print(f"(g) soak, UPPAC, seed 1: 30 s on the compiled cycle {short['compiled']:.1f} s, on the "
          f"Python cycle (baseline) {short['python']:.1f} s: "
          f"{short['python'] / short['compiled']:.1f}×")
    with tempfile.TemporaryDirectory() as folder:
        started = time.perf_counter()
        done = subprocess.run([sys.executable, "-m", "sulpes.commands.cli", "soak", "--duration",
                               f"{duration:g}", "--seed", "1", "--out", folder, "--quiet"],
                              stdout=subprocess.DEVNULL)
        elapsed = time.perf_counter() - started
        if done.returncode not in (0, 1):
            raise SystemExit(f"(g) sulpes soak: exited {done.returncode}")
        document = json.loads((Path(folder) / "soak.json").read_text())
    memory = document["memory"]
    resident = memory["resident_mb_after_chunk"]
    target = 300.0 * duration / 3600.0
    print(f"    sulpes soak --duration {duration:g}: {elapsed:.1f} s ({duration / elapsed:.1f}× "
          f"real time; target <= {target:.0f} s: {'met' if elapsed <= target else 'not met'}); "
          f"resident memory {min(resident):.0f}–{max(resident):.0f} MB over "
          f"{len(resident)} chunks, growth without the reference cache "
          f"{memory['growth_without_ik_cache_mb']:.1f} MB; {document['stops']} stops")


def main() -> int:
    parser = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    parser.add_argument("--steps", type=int, default=100_000, help="controller steps for (a)")
    parser.add_argument("--duration", type=float, default=20.0, help="simulated time for (b)")
    parser.add_argument("--sweep-runs", type=int, default=32, help="runs in (c); 0 skips it")
    parser.add_argument("--reproduce", action="store_true", help="also run (d)")
    parser.add_argument("--faults", action="store_true", help="also run (e) and (e')")
    parser.add_argument("--soak", type=float, default=0.0, metavar="SECONDS",
                        help="also run (g): a soak of this simulated time (3600 for the "
                             "target)")
    parser.add_argument("--quick", action="store_true",
                        help="skip (b') the Panda and (f) the cold start")
    args = parser.parse_args()
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    print(f"python {sys.version.split()[0]}, pinocchio {pin.__version__}, numpy {np.__version__},"
          f" {os.cpu_count()} cores, load average {load:.1f} at the start")
    controller_latency(args.steps)
    forward_dynamics_candidates()
    closed_loop(args.duration)
    if not args.quick:
        panda_loop(args.duration)
        cold_start(args.duration)
    ok = True
    if args.sweep_runs:
        ok = sweep_speedup(args.sweep_runs, 2.0)
    if args.reproduce:
        command_wall_time("(d) sulpes reproduce --case all --no-figures",
                          ["reproduce", "--case", "all", "--no-figures"],
                          "target <= 10 s, < 500 MB")
        command_wall_time("(d) sulpes reproduce --case all (with its figures)",
                          ["reproduce", "--case", "all"], "target <= 10 s, < 500 MB")
    if args.faults:
        staged_cycle()
        command_wall_time("(e) sulpes faults", ["faults"], "target <= 30 s")
    if args.soak:
        soak_time(args.soak)
    return 0 if ok else 1


if __name__ == "__main__":
    raise SystemExit(main())
