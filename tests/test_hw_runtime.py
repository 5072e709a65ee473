"""The real-time loop against the sim backend: the same controller as ``simulate``, the
missed-deadline policy, and every way out ending with the drive safe.

Rates are kept low (100-500 Hz) and runs short (≤ 1 s), so that a scheduler stall of a few ms on
a shared CI machine does not decide a test.  The one test of the rate itself runs at 1 kHz and
reads the run against the empty loop measured just before it in the same run (the floor), so
that what the machine does to both cancels; the timing targets are measured by ``sulpes hw
run``, never asserted.
"""

from __future__ import annotations

import dataclasses
import json
import signal
import threading
import time
from typing import Any

import numpy as np
import pytest

from sulpes.controllers import Controller
from sulpes.errors import ConfigError, MissingExtraError
from sulpes.hw.cia402 import DriveParams, State
from sulpes.hw.runtime import LoopParams, RealTimeLoop, timing_summary
from sulpes.hw.sim import SimDrive
from sulpes.model.robot import load_robot, shipped_urdf
from sulpes.signals import Command, Measurement, Reference
from sulpes.sim.setup import plant_setup
from sulpes.studies.scenarios import case1, make_controller, plant_times, run_scenario
from sulpes.tasks import solve_joint_trajectory

H = 5e-4
"""Plant step of these tests [s]."""
RATE = 100.0
"""Control rate of these tests [Hz]: 3 missed periods take a 20 ms stall."""


@pytest.fixture(scope="module")
def setup() -> dict[str, Any]:
    robot = load_robot(shipped_urdf("sulpes_arm.urdf"))
    scenario = dataclasses.replace(case1(1.0), dt=H, control_period=1.0 / RATE)
    trajectory = solve_joint_trajectory(robot, scenario.task, plant_times(scenario))
    return {"robot": robot, "scenario": scenario, "trajectory": trajectory,
            "plant": plant_setup(robot, scenario, trajectory)}


class Scripted(Controller):
    """A real controller with something done at chosen steps (sleep, raise, NaN)."""

    name = "scripted"

    def __init__(self, inner: Controller, actions: dict[int, Any]) -> None:
        self.inner = inner
        self.actions = actions
        self.k = 0
        self.called_at: dict[int, float] = {}

    def reset(self) -> None:
        self.inner.reset()
        self.k = 0

    def step(self, measurement: Measurement, reference: Reference, dt: float) -> Command:
        k, self.k = self.k, self.k + 1
        action = self.actions.get(k)
        command = self.inner.step(measurement, reference, dt)
        if action is not None:
            self.called_at[k] = time.perf_counter()
            result = action()
            if isinstance(result, Command):
                return result
        return command


def _loop(setup: dict[str, Any], controller: Controller, duration: float = 0.5,
          watchdog: int = 3, rate: float = RATE, **params: Any) -> tuple[RealTimeLoop, SimDrive]:
    """The loop on the sim backend; ``watchdog`` > 3 where the drive watchdog is not what
    the test is about (a stall of a loaded CI machine must not decide it)."""
    drive = SimDrive(setup["robot"], setup["plant"], setup["trajectory"],
                     params=DriveParams(torque_limit=tuple(setup["robot"].torque_limit),
                                        watchdog_periods=watchdog))
    loop = RealTimeLoop(drive, controller, setup["trajectory"],
                        LoopParams(rate_hz=rate, duration=duration, **params))
    return loop, drive


def _pd(setup: dict[str, Any]) -> Controller:
    return make_controller(setup["scenario"], "pd", setup["robot"].nq)


def _replay(setup: dict[str, Any], controller: Controller, reads: list[int],
            writes: list[int], cycles: list[int], rate: float,
            params: DriveParams) -> dict[str, np.ndarray]:
    """Run the sim drive and the controller off the clock, at the given plant steps."""
    now = [0.0]
    drive = SimDrive(setup["robot"], setup["plant"], setup["trajectory"],
                     params=params, clock=lambda: now[0])
    period = 1.0 / rate
    drive.open(period)
    drive.enable(0.0)
    controller.reset()
    out: dict[str, list[np.ndarray]] = {"theta_link": [], "theta_motor": [], "command": []}
    previous, last = None, 0.0
    for k, r, w in zip(cycles, reads, writes, strict=True):
        now[0] = (r + 0.5) * H
        m = drive.read()
        # as the loop's cycle does: after skipped cycles, the time since the controller ran
        dt = period if previous is None else max(k - previous, 1) * period
        if previous is not None and abs(m.t - last - dt) > 0.01 * period:
            dt = m.t - last  # a late (or early) sample: the time that really passed (Cycle)
        previous, last = k, m.t
        # the reference at the sample's instant (the read's plant step), as the loop takes it
        command = controller.step(m, setup["trajectory"].reference(r), dt)
        now[0] = (w + 0.5) * H
        drive.write(command.motor_torque)
        drive.idle((k + 1) * period)
        out["theta_link"].append(m.theta_link)
        out["theta_motor"].append(m.theta_motor)
        out["command"].append(command.motor_torque)
    return {key: np.array(v) for key, v in out.items()}


def test_same_controller_through_simulate_and_the_loop(setup: dict[str, Any]) -> None:
    """The loop's run differs from ``simulate``'s by exactly what its measured timing
    explains: replaying the recorded sample and actuation instants (plant steps) through the
    same plant and controller reproduces the loop, and replaying ideal timing reproduces
    ``simulate``.  The deviation loop − simulate is then bounded by the replay of the measured
    timing, and it is zero where no read or write was late by a plant step."""
    rate = 500.0
    robot = setup["robot"]
    scenario = dataclasses.replace(setup["scenario"], control_period=1.0 / rate)
    local = {**setup, "scenario": scenario}
    controller = _pd(local)
    reference = run_scenario(robot, scenario, controller, trajectory=setup["trajectory"])
    loop, drive = _loop(local, controller, duration=scenario.duration, watchdog=20,
                        rate=rate, miss_limit=50)
    run = loop.run()
    ran = np.nonzero(run.ran)[0]
    assert len(ran) >= 0.5 * run.params.cycles, run.reason  # a CI stall must not end it early
    substeps = round(run.params.period / H)
    reads = drive.read_steps[:len(ran)]
    writes = drive.write_steps[:len(ran)]
    timed = _replay(local, controller, reads, writes, list(ran), rate, drive.params)
    np.testing.assert_allclose(timed["theta_link"], run.measurement["theta_link"][ran],
                               rtol=0, atol=1e-12)
    np.testing.assert_allclose(timed["command"], run.command[ran], rtol=0, atol=1e-9)
    ideal = _replay(local, controller, [k * substeps for k in ran],
                    [k * substeps for k in ran], list(ran), rate, drive.params)
    if len(ran) == run.params.cycles:
        np.testing.assert_allclose(ideal["theta_link"], reference.meas_theta_link,
                                   rtol=0, atol=1e-12)
        np.testing.assert_allclose(ideal["command"], reference.motor_torque_cmd,
                                   rtol=0, atol=1e-9)
    delay = np.array(writes) - ran * substeps
    late_reads = np.array(reads) - ran * substeps
    deviation = np.max(np.abs(run.measurement["theta_link"][ran] -
                              reference.meas_theta_link[ran]))
    if np.all(delay == 0) and np.all(late_reads == 0):
        assert deviation <= 1e-12
    error_loop = np.mean(np.abs(run.measurement["theta_link"][ran] - run.reference["theta"][ran]))
    error_sim = np.mean(np.abs(reference.theta_link - reference.theta_d))
    print(f"\nloop vs simulate at {rate:g} Hz ({len(ran)}/{run.params.cycles} cycles ran): "
          f"max |Δθ_l| {deviation:.3g} rad; tracking MAE |θ_l − θ_d| loop {error_loop:.3g} vs "
          f"simulate {error_sim:.3g} rad; commands on time {np.mean(delay == 0):.0%}, "
          f"max delay {delay.max() * H * 1e6:.0f} µs; jitter p99 "
          f"{timing_summary(run)['jitter_us']['p99']:.0f} µs")


def test_three_late_cycles_in_a_row_make_a_protective_stop(setup: dict[str, Any]) -> None:
    slow = 1.3 / RATE
    controller = Scripted(_pd(setup), {k: (lambda: time.sleep(slow)) for k in (10, 11, 12)})
    loop, drive = _loop(setup, controller)
    run = loop.run()
    # The policy: the stop comes with the third miss in a row (here cycles 10-12, unless a
    # stall of the machine made three in a row earlier).  A stall on top of a late cycle can
    # starve the drive of targets for 3 periods first: then its own watchdog stops it.
    assert run.status in ("protective_stop", "drive_fault"), run.reason
    stop = run.cycles_run
    assert stop <= 14
    if run.status == "protective_stop":
        assert run.missed[stop - 3:stop].all()
    assert not run.ran[stop:].any()
    assert drive.safe
    assert run.events[-1]["kind"] == "protective_stop"


def test_one_late_cycle_is_counted_and_the_run_goes_on(setup: dict[str, Any]) -> None:
    controller = Scripted(_pd(setup), {10: lambda: time.sleep(1.3 / RATE)})
    loop, drive = _loop(setup, controller, duration=0.3, watchdog=20)
    run = loop.run()
    ran = np.nonzero(run.ran)[0]
    # a stall of the machine before cycle 10 stops the run earlier (three misses in a row):
    # then the late cycle never came, and that stop is what the run must say
    assert ran.size > 10 or (run.status == "protective_stop" and run.missed[ran[-3:]].all()), \
        (run.status, run.reason, ran.size)
    if ran.size > 10:
        assert run.missed[ran[10]]
    assert run.status in ("completed", "protective_stop")
    if run.status == "completed":  # (a CI stall elsewhere may add misses; never this one)
        assert run.cycles_run == run.params.cycles
    assert drive.safe


def test_a_hung_controller_ends_with_the_drive_safe_in_time(setup: dict[str, Any]) -> None:
    controller = Scripted(_pd(setup), {10: lambda: time.sleep(0.4)})
    loop, drive = _loop(setup, controller, miss_limit=50)
    run = loop.run()
    assert run.status == "controller_hang", run.reason
    hang_start = controller.called_at[10] - loop._t0
    # The loop's watchdog saw it within its stated detection time (+ scheduling slack) ...
    assert run.stop_time - hang_start <= loop.params.hang_detection_time() + 0.05
    # ... and the drive's own watchdog had already ramped the torque to zero, on the plant's
    # clock: last target + 3 periods + the ramp from the torque it held.
    bound = hang_start + 3 / RATE + drive.params.worst_stop_time() + 2 * H + 1 / RATE
    safe_at = drive.logic.safe_since()
    assert drive.safe and safe_at is not None and safe_at <= bound
    assert State.FAULT in drive.logic.states  # the watchdog's fault, sticky until reset


def test_ctrl_c_quick_stops_the_drive(setup: dict[str, Any]) -> None:
    # SIGINT raised in the main thread at cycle 10 (as Ctrl-C delivers it), with Python's
    # default handler: a timer thread that interrupts the main thread can come too late on a
    # loaded machine, after a 2 s run has completed.
    def press_ctrl_c() -> None:
        signal.raise_signal(signal.SIGINT)

    previous = signal.signal(signal.SIGINT, signal.default_int_handler)
    loop, drive = _loop(setup, Scripted(_pd(setup), {10: press_ctrl_c}), duration=2.0,
                        miss_limit=50, watchdog=20)
    try:
        run = loop.run()
    finally:
        signal.signal(signal.SIGINT, previous)
    assert run.status == "interrupted"
    assert drive.safe
    assert "quick stop requested" in [e.reason for e in drive.logic.events]
    assert run.cycles_run < 0.5 * run.params.cycles


def test_operator_stop_makes_the_drive_safe_within_the_ramp(setup: dict[str, Any]) -> None:
    asked: list[float] = []
    timers: list[threading.Timer] = []
    holder: dict[str, Any] = {}

    def stop() -> None:
        asked.append(holder["drive"].time)
        holder["loop"].request_stop()

    def operator_soon() -> None:
        timers.append(threading.Timer(0.02, stop))
        timers[-1].start()

    loop, drive = _loop(setup, Scripted(_pd(setup), {10: operator_soon}), duration=2.0,
                        miss_limit=50, watchdog=20)
    holder.update(loop=loop, drive=drive)
    try:
        run = loop.run()
    finally:
        for timer in timers:
            timer.cancel()
    assert run.status == "operator_stop"
    safe_at = drive.logic.safe_since()
    assert drive.safe and safe_at is not None
    assert safe_at - asked[0] <= drive.params.worst_stop_time() + 1 / RATE + 2 * H


def test_a_controller_exception_stops_the_drive_and_is_kept(setup: dict[str, Any]) -> None:
    def boom() -> None:
        raise RuntimeError("controller bug")

    loop, drive = _loop(setup, Scripted(_pd(setup), {10: boom}), miss_limit=50,
                        watchdog=20)
    run = loop.run()
    assert run.status == "error" and isinstance(run.error, RuntimeError)
    assert drive.safe


def test_a_nan_command_never_reaches_the_motor(setup: dict[str, Any]) -> None:
    """The cycle's guard (one policy with ``simulate``, tests/test_cycle.py): the NaN is not
    written, the drive is quick-stopped, and the run ends with status ``error``."""
    from sulpes.model.plant import NonFiniteCommandError

    nan = Command(np.full(2, np.nan))
    loop, drive = _loop(setup, Scripted(_pd(setup), {10: lambda: nan}), duration=0.2,
                        miss_limit=50, watchdog=20)
    run = loop.run()
    assert run.status == "error" and isinstance(run.error, NonFiniteCommandError), run.reason
    ran = np.nonzero(run.ran)[0]
    refused = ran[-1] + 1  # the controller's 11th step: never written
    assert np.isnan(run.command[refused]).all() and np.isnan(run.drive_command[refused]).all()
    assert np.isfinite(run.drive_command[ran]).all()
    assert drive.safe


def test_loop_params_are_checked() -> None:
    with pytest.raises(ConfigError, match="hw.rate_hz"):
        LoopParams(rate_hz=0.0, duration=1.0)
    with pytest.raises(ConfigError, match="hw.miss_limit"):
        LoopParams(rate_hz=100.0, duration=1.0, miss_limit=0)
    with pytest.raises(ConfigError, match="hw.realtime"):
        LoopParams(rate_hz=100.0, duration=1.0, realtime=100)


def test_missing_hw_extra_names_the_install(monkeypatch: pytest.MonkeyPatch) -> None:
    import builtins

    from sulpes.hw.drive import require_extra

    real = builtins.__import__

    def refuse(name: str, *args: Any, **kwargs: Any) -> Any:
        if name.startswith("canopen"):
            raise ImportError(name)
        return real(name, *args, **kwargs)

    monkeypatch.setattr(builtins, "__import__", refuse)
    monkeypatch.delitem(__import__("sys").modules, "canopen", raising=False)
    with pytest.raises(MissingExtraError, match=r"pip install 'sulpes\[hw\]'"):
        require_extra("canopen")


def test_cli_hw_run_sim_writes_the_run_folder(tmp_path: Any) -> None:
    from sulpes.commands.cli import main

    out = tmp_path / "run"
    status = main(["hw", "run", "--backend", "sim", "--controller", "pd", "--rate", "100",
                   "--duration", "0.3", "--out", str(out)])
    for name in ("config.toml", "metrics.json", "result.npz", "timing.json", "timing.png"):
        assert (out / name).is_file(), name
    timing = json.loads((out / "timing.json").read_text())
    for key in ("rate_hz", "cycles", "missed", "latency_us", "jitter_us", "histogram"):
        assert key in timing
    assert set(timing["latency_us"]) >= {"p50", "p99", "max"}
    assert timing["rate_hz"] == 100.0
    from sulpes.hw.run import run_held

    assert status == (0 if run_held(timing) else 1)  # 0 only when the run held
    assert "[hw]" in (out / "config.toml").read_text()
    assert main(["hw", "run", "--backend", "sim", "--controller", "pd", "--rate", "100",
                 "--duration", "0.3", "--out", str(out)]) == 2  # refuses to overwrite


def test_sim_drive_refuses_a_trajectory_off_its_grid(setup: dict[str, Any]) -> None:
    drive = SimDrive(setup["robot"], setup["plant"], setup["trajectory"], plant_dt=1e-4,
                     params=DriveParams(torque_limit=(200.0, 150.0)))
    with pytest.raises(ConfigError, match="plant grid"):
        drive.open(1e-3)


# ----------------------------------------------------------------- how a run ended, honestly
class Push(Controller):
    """A planted diverging controller: a constant motor torque, whatever the arm does (it
    reports a funnel of ±0.01 rad, as UPPAC does)."""

    name = "push"

    def __init__(self, torque: tuple[float, ...]) -> None:
        self.torque = np.asarray(torque, dtype=float)

    def reset(self) -> None:
        pass

    def step(self, measurement: Measurement, reference: Reference, dt: float) -> Command:
        bound = np.full(len(self.torque), 0.01)
        return Command(self.torque.copy(), diagnostics={
            "z1": measurement.theta_link - reference.theta, "mu_zl": bound, "mu_zu": bound})


def _supervised(setup: dict[str, Any], controller: Controller, duration: float = 0.5,
                watchdog: int = 20, **params: Any) -> tuple[RealTimeLoop, SimDrive]:
    from sulpes.safety import Supervisor, SupervisorParams

    robot = setup["robot"]
    drive = SimDrive(robot, setup["plant"], setup["trajectory"],
                     params=DriveParams(torque_limit=tuple(robot.torque_limit),
                                        watchdog_periods=watchdog))
    loop = RealTimeLoop(drive, controller, setup["trajectory"],
                        LoopParams(rate_hz=RATE, duration=duration, **params),
                        supervisor=Supervisor(SupervisorParams.for_robot(robot), robot.nq),
                        joint_names=robot.joint_names)
    return loop, drive


def test_a_supervisor_stop_is_the_status_even_when_every_cycle_ran(
        setup: dict[str, Any]) -> None:
    """40 N·m on the elbow, held: the supervisor stops it for overspeed (about 0.11 s).  With a
    miss limit and watchdogs too loose to end the loop, the loop runs every cycle with the
    assist at zero; the run is still a protective stop, never ``completed``."""
    from sulpes.hw.runtime import loop_held

    loop, drive = _supervised(setup, Push((0.0, 40.0)), miss_limit=100000, watchdog=255,
                              hang_periods=100)
    run = loop.run()
    assert run.loop_status == "completed", run.loop_reason  # (hang limit 1 s, miss limit 1e5)
    assert run.status == "protective_stop", run.reason
    assert run.stop is not None
    assert run.stop["by"] == "supervisor" and run.stop["kind"] == "overspeed"
    assert run.stop["joint"] == 1 and run.stop["joint_name"] == setup["robot"].joint_names[1]
    assert run.reason.startswith("overspeed on joint 2 (")
    assert "link speed" in run.reason
    stop_t = run.stop["t_s"]
    assert 0.0 < stop_t < 0.3
    # The supervisor's own record agrees: the stop's cause is its overspeed event.
    kinds = [e["kind"] for e in run.supervisor_events]
    assert kinds[kinds.index("stop") - 1] == "overspeed"
    # The assist was off from the stop to the planned end, to one period.
    assert run.assist_held_s == pytest.approx(run.params.duration - stop_t, abs=1.5 / RATE)
    assert run.stop["assist_zero_s"] is not None and run.stop["assist_zero_s"] >= stop_t
    assert not run.held
    timing = timing_summary(run)
    assert timing["status"] == "protective_stop" and not timing["held"]
    assert not loop_held(timing)
    assert timing["loop_end"]["status"] == "completed"
    assert timing["supervisor"]["stops"] == 1
    controller = timing["controller"]
    assert controller["ran"] and controller["last_command"] == [0.0, 40.0]
    assert controller["last_command_finite"] is True
    assert controller["funnel"]["ratio_max"][1] > 1.0  # it left its funnel ...
    assert controller["funnel"]["first_exit_s"] <= stop_t  # ... before the stop
    json.dumps(timing, allow_nan=False)  # timing.json holds no NaN
    from sulpes.hw.run import summary_lines

    lines = summary_lines(timing)
    assert "push: protective_stop: overspeed on joint 2" in lines[0]
    assert any(line.startswith("no assist for ") for line in lines)
    assert any(line.startswith("funnel ratio max") for line in lines)
    assert drive.safe


def test_a_drive_fault_after_a_supervisor_stop_does_not_hide_it(
        setup: dict[str, Any]) -> None:
    """The user's run: the supervisor stops a diverging controller, later a stall lets the
    drive's watchdog fault (5 periods without a target).  The status is the supervisor's
    stop, and the reason says what ended the loop after it."""
    controller = Scripted(Push((0.0, 40.0)), {20: lambda: time.sleep(10 / RATE)})
    loop, drive = _supervised(setup, controller, miss_limit=50, watchdog=5, hang_periods=30)
    run = loop.run()
    assert run.status == "protective_stop", run.reason
    assert run.stop is not None and run.stop["by"] == "supervisor"
    assert run.stop["kind"] == "overspeed"
    assert run.loop_status == "drive_fault", run.loop_reason
    assert "watchdog" in run.loop_reason
    assert "then" in run.reason and "drive_fault" in run.reason
    assert not run.held
    assert drive.safe


def test_a_drive_fault_says_the_drives_reason(setup: dict[str, Any]) -> None:
    """No supervisor: a 100 ms stall starves the drive for 10 periods; its watchdog (5
    periods) faults and the status is ``drive_fault`` with the firmware's reason (not a bare
    "left OPERATION_ENABLED").  The loop's hang limit (300 ms) is kept out of the way."""
    controller = Scripted(_pd(setup), {10: lambda: time.sleep(10 / RATE)})
    loop, drive = _loop(setup, controller, miss_limit=50, watchdog=5, hang_periods=30)
    run = loop.run()
    assert run.status == "drive_fault", run.reason
    assert "watchdog: no target" in run.reason
    assert run.stop is not None and run.stop["by"] == "drive"
    assert run.cycles_run < run.params.cycles and run.assist_held_s > 0
    assert not run.held
    assert drive.safe


def test_a_healthy_pd_run_completed_and_held(setup: dict[str, Any], tmp_path: Any) -> None:
    from sulpes.hw.run import STATUSES, hw_run, run_held, summary_lines

    robot, scenario = setup["robot"], setup["scenario"]
    output = hw_run(robot, scenario, _pd(setup), tmp_path / "run", backend="sim",
                    rate_hz=RATE, duration=0.3, miss_limit=50, watchdog_periods=50,
                    hang_periods=100, realtime=50)
    # (SCHED_FIFO where the OS grants it: under the normal scheduler a loaded machine wakes
    # the loop milliseconds late, and PD at 100 Hz with that much delay is not a healthy run;
    # a stall of the machine is not a hang here)
    timing = json.loads((tmp_path / "run" / "timing.json").read_text())
    assert timing["status"] == "completed", timing["reason"]
    assert timing["status"] in STATUSES
    assert timing["reason"] == f"all {timing['cycles_planned']} cycles"
    assert timing["cycles"] == timing["cycles_planned"] == 30
    assert timing["stop"] is None and timing["assist_held_s"] == 0.0
    assert timing["supervisor"]["state_at_end"] == "normal"
    assert timing["controller"]["ran"] and timing["controller"]["last_command_finite"]
    assert timing["held"] is True and run_held(timing)
    lines = summary_lines(timing)
    assert lines[0] == f"sim at {RATE:g} Hz, pd: completed: all 30 cycles"
    assert lines[1].startswith("30 of 30 cycles") and len(lines) == 3
    assert lines[2].startswith("floor (an empty loop just before, 0.3 s): ")
    assert output.run.held
    # Any sign that it did not hold makes it not held; a document without the keys too.
    for key, value in (("status", "protective_stop"), ("cycles", 29),
                       ("stop", {"by": "supervisor"}), ("assist_held_s", 0.01)):
        assert not run_held({**timing, key: value}), key
    assert not run_held({"status": "completed", "reason": "all cycles"})


def test_every_status_is_documented() -> None:
    from pathlib import Path

    from sulpes.hw.runtime import STATUS_MEANINGS, STATUSES

    assert tuple(STATUS_MEANINGS) == STATUSES
    text = (Path(__file__).parent.parent / "docs" / "hardware.md").read_text()
    for status in STATUSES:
        assert f"`{status}`" in text, status


# ----------------------------------------------------------------- the rate, against the floor
def test_timing_figures_count_misses_and_their_runs() -> None:
    from sulpes.hw.floor import timing_figures

    missed = np.array([False, True, True, True, False, True, False, False, True, True])
    latency = np.array([1e-4, np.nan, np.nan, np.nan, 2e-4, 3e-4, 1e-4, 1e-4, np.nan, np.nan])
    figures = timing_figures(latency, latency, missed, miss_limit=3)
    assert figures["cycles"] == 10 and figures["missed"] == 6
    assert figures["missed_per_10k"] == pytest.approx(6000.0)
    assert figures["longest_miss_run"] == 3
    assert figures["miss_runs_at_limit"] == 1  # the run of 3; not the runs of 1 and 2
    assert figures["latency_us"]["max"] == pytest.approx(300.0)
    assert figures["latency_us"]["p50"] == pytest.approx(100.0)
    none = timing_figures(latency[:1], latency[:1], missed[:1], miss_limit=3)
    assert none["longest_miss_run"] == 0 and none["miss_runs_at_limit"] == 0


def test_the_floor_is_measured_in_the_same_run(setup: dict[str, Any]) -> None:
    loop, _drive = _loop(setup, _pd(setup), duration=0.3, watchdog=20, floor_duration=0.2)
    run = loop.run()
    floor = run.floor
    assert floor is not None and len(floor.missed) == round(0.2 * RATE)
    assert floor.rate_hz == RATE and floor.spin == loop.params.spin
    timing = timing_summary(run)
    doc = timing["floor"]
    assert doc["cycles"] == 20 and doc["missed"] == int(np.sum(floor.missed))
    finite = floor.jitter[np.isfinite(floor.jitter)] * 1e6
    assert doc["jitter_us"]["max"] == pytest.approx(float(np.max(finite)))
    assert doc["duration_s"] == pytest.approx(0.2)
    versus = timing["versus_floor"]
    assert versus["extra_missed_per_10k"] == pytest.approx(
        timing["missed_per_10k"] - doc["missed_per_10k"])
    assert versus["within_1_per_10k"] == (versus["extra_missed_per_10k"] <= 1.0)
    json.dumps(timing, allow_nan=False)
    quiet, _ = _loop(setup, _pd(setup), duration=0.1, watchdog=20, floor_duration=0.0)
    bare = quiet.run()
    assert bare.floor is None
    assert timing_summary(bare)["floor"] is None and timing_summary(bare)["versus_floor"] is None


def test_the_rate_holds_against_the_floor_of_the_same_run(setup: dict[str, Any]) -> None:
    """1 kHz, 2 s of PD on the sim backend after 2 s of the empty loop, in one run.

    A loaded shared machine stalls both for milliseconds at random (on this project's machine
    the hypervisor stalls even a SCHED_FIFO thread for up to 100 ms), so the run is read
    against its floor: each stall counts once (a run of misses in a row), and the run may not
    have more of them than the empty loop had, beyond what chance gives two equally long
    samples of the same rare events (≤ 2F + 4: a Poisson count of mean F exceeds it with
    probability < 10⁻³ for means up to 2).  With the normal scheduler (SCHED_FIFO refused) other
    processes also preempt the cycle's work, which the empty loop has none of; the bound
    is then 10 (F + 1).  The asserts always run: a late cycle is a figure here, not a skip.
    """
    from sulpes.hw.floor import miss_runs
    from sulpes.hw.run import reference_for

    rate, duration = 1000.0, 2.0
    robot = setup["robot"]
    scenario = dataclasses.replace(setup["scenario"], control_period=1.0 / rate,
                                   duration=duration)
    trajectory = reference_for(robot, scenario, duration, H)
    drive = SimDrive(robot, plant_setup(robot, scenario, trajectory), trajectory,
                     params=DriveParams(torque_limit=tuple(robot.torque_limit),
                                        watchdog_periods=255))
    params = LoopParams(rate_hz=rate, duration=duration, floor_duration=duration, realtime=50,
                        miss_limit=10**6, hang_periods=10**4)
    loop = RealTimeLoop(drive, make_controller(scenario, "pd", robot.nq), trajectory, params)
    before = {t.name for t in threading.enumerate()}
    run = loop.run()
    assert run.loop_status == "completed", run.loop_reason
    assert run.cycles_run == params.cycles and run.floor is not None
    # Only the loop and its watchdog run in this interpreter, and the watchdog sleeps: it woke
    # about once per hang limit, not every few ms.
    assert set(run.threads) - before == {"sulpes-hw-watchdog"}
    assert run.watchdog_wakes <= duration / params.hang_limit + 2
    # The cycle's work and the physics fit the period, with room (median over the cycles).
    assert float(np.nanmedian(run.busy)) < 0.75 / rate
    stalls_run = len(miss_runs(run.missed))
    stalls_floor = len(miss_runs(run.floor.missed))
    timing = timing_summary(run)
    fifo = run.scheduler.startswith("SCHED_FIFO")
    bound = 2 * stalls_floor + 4 if fifo else 10 * (stalls_floor + 1)
    print(f"\n1 kHz ({run.scheduler}): run {timing['missed']} missed in {stalls_run} runs, "
          f"floor {timing['floor']['missed']} in {stalls_floor}; latency p50/p99 "
          f"{timing['latency_us']['p50']:.0f}/{timing['latency_us']['p99']:.0f} µs, floor "
          f"jitter p99 {timing['floor']['jitter_us']['p99']:.0f} µs")
    assert stalls_run <= bound, (stalls_run, stalls_floor, run.scheduler)


class _StallingDrive(SimDrive):
    """The sim backend with the machine stalling in the slack before chosen cycles: the
    loop wakes ``stall`` seconds late there, so its read sees a later plant step."""

    def __init__(self, *args: Any, stall_before: tuple[int, ...], stall: float,
                 **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self.stall_before, self.stall, self.idles = stall_before, stall, 0

    def idle(self, until: float) -> None:
        super().idle(until)
        self.idles += 1
        if self.idles in self.stall_before:
            end = until + self.stall
            while time.perf_counter() < end:
                pass


def test_a_late_sample_is_given_the_time_that_passed(setup: dict[str, Any]) -> None:
    """A stall of the machine makes the loop wake 0.7 ms late at 1 kHz, so the read (and on a
    bus the SYNC) sees the arm a plant step later.  The cycle is told the time that really
    passed and the reference of that instant; told the nominal period, uppac_hw's time-delay
    estimate and admittance derivative turned each such sample into a ~100 N·m kick (funnel
    ratio 0.63 against 0.02 here)."""
    import sulpes.future  # noqa: F401  (registers uppac_hw)

    rate = 1000.0
    robot = setup["robot"]
    scenario = dataclasses.replace(setup["scenario"], control_period=1.0 / rate)
    controller = make_controller(scenario, "uppac_hw", robot.nq, robot=robot)
    drive = _StallingDrive(robot, setup["plant"], setup["trajectory"],
                           params=DriveParams(torque_limit=tuple(robot.torque_limit),
                                              watchdog_periods=20),
                           stall_before=(400, 600, 800), stall=0.7e-3)
    loop = RealTimeLoop(drive, controller, setup["trajectory"],
                        LoopParams(rate_hz=rate, duration=1.0, miss_limit=50,
                                   floor_duration=0.0))
    run = loop.run()
    ran = np.nonzero(run.ran)[0]
    reads = np.array(drive.read_steps[:len(ran)])
    late = reads - 2 * ran
    assert np.count_nonzero(late > 0) >= 3, np.unique(late)  # the planted stalls happened
    # the reference of the sample's instant
    np.testing.assert_array_equal(run.reference["theta"][ran],
                                  setup["trajectory"].theta[reads])
    funnel = np.nanmax(np.abs(run.diagnostics["z1"]) / run.diagnostics["mu_zu"])
    kick = np.nanmax(np.abs(np.diff(run.command[ran], axis=0)))
    assert funnel < 0.1, funnel
    assert kick < 30.0, kick
