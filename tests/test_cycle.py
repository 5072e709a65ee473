"""One per-cycle pipeline (``sulpes.safety.cycle``): ``simulate`` and the real-time loop run the
same stages (fault injection → supervisor check → controller → supervisor command → drive) and
the same guard.

The real-time loop is run here on a clock that moves one microsecond per read, so that every
read and write of the sim backend falls on its cycle's deadline (ideal timing), through the
loop's own code: the loop then reproduces ``simulate`` with a supervisor and planted faults.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import numpy as np
import pytest

from sulpes.controllers import Controller, KernelController
from sulpes.errors import ConfigError
from sulpes.hw.cia402 import DriveParams
from sulpes.hw.runtime import LoopParams, RealTimeLoop
from sulpes.hw.sim import SimDrive
from sulpes.jit import njit
from sulpes.model.plant import NonFiniteCommandError
from sulpes.model.robot import load_robot, shipped_urdf
from sulpes.safety import (
    Fault,
    FaultInjector,
    Operator,
    Rejoin,
    Supervisor,
    SupervisorParams,
)
from sulpes.safety.cycle import Cycle
from sulpes.signals import (
    IO_ROWS,
    MOTOR_TORQUE,
    TAU_S,
    THETA_D,
    THETA_M,
    Command,
    Measurement,
    Reference,
)
from sulpes.sim.setup import plant_setup
from sulpes.studies.scenarios import case1, make_controller, plant_times, run_scenario
from sulpes.tasks import solve_joint_trajectory

H = 5e-4
RATE = 100.0


class Ticking:
    """A clock that moves ``step`` seconds each time it is read: the loop's active wait ends
    at each deadline, and the drive reads and writes a few microseconds after it."""

    def __init__(self, step: float = 1e-6) -> None:
        self.now = 0.0
        self.step = step

    def __call__(self) -> float:
        self.now += self.step
        return self.now


class NanAt(Controller):
    """A real controller whose command is NaN from step ``at`` on."""

    name = "nan_at"

    def __init__(self, inner: Controller, at: int) -> None:
        self.inner, self.at, self.k = inner, at, 0

    def reset(self) -> None:
        self.inner.reset()
        self.k = 0

    def step(self, measurement: Measurement, reference: Reference, dt: float) -> Command:
        self.k += 1
        command = self.inner.step(measurement, reference, dt)
        if self.k > self.at:
            return Command(np.full_like(command.motor_torque, np.nan))
        return command


@pytest.fixture(scope="module")
def setup() -> dict[str, Any]:
    robot = load_robot(shipped_urdf("sulpes_arm.urdf"))
    scenario = dataclasses.replace(case1(1.0), dt=H, control_period=1.0 / RATE)
    trajectory = solve_joint_trajectory(robot, scenario.task, plant_times(scenario))
    return {"robot": robot, "scenario": scenario, "trajectory": trajectory}


def _faults(n: int) -> FaultInjector:
    return FaultInjector([
        Fault("bias", start=0.203, duration=0.2, channel="theta_link", joint=0, magnitude=0.01),
        Fault("partial_torque", start=0.304, duration=0.2, joint=1, magnitude=0.5),
        Fault("missed_cycles", start=0.605, duration=0.05),
    ], n, 1.0 / RATE, seed=3)


def _ideal_loop(setup: dict[str, Any], controller: Controller, **kwargs: Any) -> RealTimeLoop:
    robot = setup["robot"]
    clock = Ticking()
    drive = SimDrive(robot, plant_setup(robot, setup["scenario"], setup["trajectory"]),
                     setup["trajectory"], clock=clock,
                     params=DriveParams(torque_limit=tuple(robot.torque_limit),
                                        watchdog_periods=255))
    params = LoopParams(rate_hz=RATE, duration=setup["scenario"].duration, spin=1e-4,
                        floor_duration=0.0, miss_limit=1000, hang_periods=1000)
    return RealTimeLoop(drive, controller, setup["trajectory"], params, clock=clock,
                        joint_names=robot.joint_names, **kwargs)


@pytest.mark.parametrize("resets", [(), (0.8,)], ids=["stop", "stop_and_rejoin"])
def test_the_loop_and_simulate_run_one_pipeline_with_a_supervisor_and_faults(
        setup: dict[str, Any], resets: tuple[float, ...]) -> None:
    """PD with the supervisor and three planted faults (a sensor bias, a partial-torque drive,
    missed controller cycles), and with an operator's restart through :class:`Rejoin`: the
    real-time loop on ideal timing gives ``simulate``'s measurements, controller commands and
    drive commands (before the injector), and the injector acted in both."""
    robot, scenario, n = setup["robot"], setup["scenario"], setup["robot"].nq

    def supervisor() -> Supervisor:
        return Supervisor(SupervisorParams.for_robot(robot), n)

    def controller() -> Controller:
        pd = make_controller(scenario, "pd", n)
        return Rejoin(pd) if resets else pd

    sim_faults, hw_faults = _faults(n), _faults(n)
    reference = run_scenario(robot, scenario, controller(), trajectory=setup["trajectory"],
                             supervisor=supervisor(), faults=sim_faults,
                             supervisor_resets=resets)
    loop = _ideal_loop(setup, controller(), supervisor=supervisor(), faults=hw_faults,
                       supervisor_resets=resets)
    run = loop.run()
    # The faults make the supervisor stop the arm (overspeed): the same stop in both loops.
    assert run.loop_status == "completed", run.loop_reason
    assert run.ran.all()
    cycles = run.params.cycles
    np.testing.assert_allclose(run.measurement["theta_link"], reference.meas_theta_link[:cycles],
                               rtol=0, atol=1e-12)
    # Commands to 1e-9 relative: the loop's cycle times are the plant's (steps · h), simulate's
    # k · T; they differ in the last bit, which a rejoin's time-shaped offset carries on.
    np.testing.assert_allclose(run.command, reference.motor_torque_cmd[:cycles], rtol=1e-9,
                               atol=1e-9, equal_nan=True)
    np.testing.assert_allclose(run.drive_command,
                               reference.diagnostics["drive_command"][:cycles], rtol=1e-9,
                               atol=1e-9)
    np.testing.assert_array_equal(run.diagnostics["controller_ran"],
                                  reference.diagnostics["controller_ran"][:cycles])
    assert sorted(hw_faults.acted) == sorted(sim_faults.acted) == [0, 1, 2]
    skipped = run.diagnostics["controller_ran"] == 0.0
    assert 4 <= skipped.sum() <= 6  # 50 ms of missed cycles at 100 Hz
    assert np.isnan(run.command[skipped]).all()
    kinds = [e["kind"] for e in run.supervisor_events]
    assert "stop" in kinds
    if resets:
        assert "reset" in kinds or "restart" in kinds, kinds
        after = run.measurement["t"] > resets[0] + 0.1
        assert np.abs(run.drive_command[after]).max() > 0  # the assist came back
    print(f"\nloop vs simulate, supervisor and 3 faults: status {run.status} ({run.reason}); "
          f"max |Δ drive command| "
          f"{np.max(np.abs(run.drive_command - reference.diagnostics['drive_command'][:cycles])):.3g}")


def test_a_nan_command_ends_the_run_in_both_loops_with_the_drive_stopped(
        setup: dict[str, Any]) -> None:
    """One policy: a command that is not finite never reaches the motor.  ``simulate`` raises
    :class:`NonFiniteCommandError` with the log up to the refusal; the real-time loop
    quick-stops the drive and ends with status ``error``, the same error kept, and the NaN is
    never written (the drive's last command is the one before)."""
    robot, scenario, n = setup["robot"], setup["scenario"], setup["robot"].nq
    with pytest.raises(NonFiniteCommandError, match="is not finite") as caught:
        run_scenario(robot, scenario, NanAt(make_controller(scenario, "pd", n), 10),
                     trajectory=setup["trajectory"])
    assert caught.value.result is not None and len(caught.value.result.t) == 11
    loop = _ideal_loop(setup, NanAt(make_controller(scenario, "pd", n), 10))
    run = loop.run()
    assert run.status == "error" and isinstance(run.error, NonFiniteCommandError), run.reason
    assert "is not finite" in run.reason
    assert np.isnan(run.command[10]).all()
    assert np.isnan(run.drive_command[10]).all()  # nothing was written at that cycle
    np.testing.assert_array_equal(run.drive_command[9], run.command[9])
    assert loop.drive.safe


def test_the_guard_is_one_function_of_the_cycle() -> None:
    """The cycle refuses a NaN that a planted drive fault makes after the supervisor's last
    word (the only way one can get past a supervisor), with the error the loops use."""

    class Bad:
        has_link_torque = False

        def corrupt(self, m: Measurement) -> Measurement:
            return m

        def controller_runs(self, t: float) -> bool:
            return True

        def actuate(self, t: float, torque: np.ndarray) -> np.ndarray:
            return np.full_like(torque, np.nan)

    controller = make_controller(case1(0.1), "pd", 2)
    io = np.zeros((IO_ROWS + len(controller.diagnostic_names), 2))
    cycle = Cycle(controller, faults=Bad())
    with pytest.raises(NonFiniteCommandError, match="is not finite") as caught:
        cycle(0.0, 1e-3, io, None, np.zeros(2))
    assert np.isnan(caught.value.drive).all()
    np.testing.assert_array_equal(caught.value.sent, io[MOTOR_TORQUE])
    assert np.isfinite(caught.value.sent).all()


def test_resets_need_a_supervisor() -> None:
    with pytest.raises(ConfigError, match="supervisor"):
        Cycle(make_controller(case1(0.1), "pd", 2), resets=(1.0,))


def test_the_hardware_loop_refuses_faults_it_cannot_plant(setup: dict[str, Any]) -> None:
    """Link faults act in the plant, which the hardware loop does not own: refused, not
    ignored."""
    n = setup["robot"].nq
    faults = FaultInjector([Fault("link_torque", start=0.1, duration=0.1, magnitude=5.0)], n,
                           1.0 / RATE)
    with pytest.raises(ConfigError, match="link"):
        _ideal_loop(setup, make_controller(setup["scenario"], "pd", n), faults=faults)


@njit
def _torque_only(p, s, io, t, dt):  # type: ignore[no-untyped-def]
    for i in range(io.shape[1]):
        io[MOTOR_TORQUE, i] = p[0, i] * (io[THETA_D, i] - io[THETA_M, i]) + io[TAU_S, i]


class TorqueOnly(KernelController):
    """A compiled controller that writes τ_m and no τ_r."""

    name = "torque_only"
    kernel = staticmethod(_torque_only)

    def __init__(self, n: int) -> None:
        super().__init__(n)
        self.kernel_args = (np.full((1, n), 300.0), np.zeros((1, n)))

    def reset(self) -> None:
        pass


class PlainTorqueOnly(Controller):
    """The same law in plain Python: its command has no τ_r."""

    name = "plain_torque_only"

    def reset(self) -> None:
        pass

    def step(self, measurement: Measurement, reference: Reference, dt: float) -> Command:
        return Command(300.0 * (reference.theta - measurement.theta_motor)
                       + measurement.spring_torque)


def test_a_controller_without_a_tau_r_logs_none_compiled_or_plain(
        setup: dict[str, Any]) -> None:
    """τ_r is NaN in the log whether a compiled controller writes none or a plain one returns
    None, and both give the same run."""
    robot, scenario = setup["robot"], setup["scenario"]
    compiled = run_scenario(robot, scenario, TorqueOnly(robot.nq),
                            trajectory=setup["trajectory"])
    plain = run_scenario(robot, scenario, PlainTorqueOnly(), trajectory=setup["trajectory"])
    assert np.isnan(compiled.assist_torque_ref).all()
    assert np.isnan(plain.assist_torque_ref).all()
    np.testing.assert_allclose(compiled.motor_torque_cmd, plain.motor_torque_cmd, rtol=1e-12)


class Recording(Controller):
    """A controller that records the ``dt`` it is given and asks for nothing."""

    name = "recording"

    def __init__(self) -> None:
        self.calls: list[tuple[float, float]] = []

    def reset(self) -> None:
        self.calls.append((math.nan, math.nan))

    def step(self, measurement: Measurement, reference: Reference, dt: float) -> Command:
        self.calls.append((measurement.t, dt))
        return Command(np.zeros_like(measurement.theta_motor))


def test_a_controller_after_skipped_cycles_is_given_the_time_since_it_last_ran() -> None:
    """Its last command was held over every period it missed: its differences and integrals
    (UPPAC's TDE, the admittance, the adaptive laws) span that time, not one period."""
    period = 1e-3
    controller = Recording()
    faults = FaultInjector([Fault("missed_cycles", start=0.0035, duration=0.003)], 2, period)
    supervisor = _arm_supervisor()
    cycle = Cycle(controller, supervisor=supervisor, faults=faults, resets=(0.0095,))
    io = np.zeros((IO_ROWS, 2))
    for k in range(14):
        t = k * period
        true = Measurement(t=t, theta_motor=np.zeros(2), dtheta_motor=np.zeros(2),
                           theta_link=np.zeros(2), dtheta_link=np.zeros(2),
                           spring_torque=np.zeros(2))
        cycle(t, period, io, true, np.zeros(2))
    ran = [(round(t / period), round(dt / period)) for t, dt in controller.calls
           if not math.isnan(t)]
    assert [k for k, _ in ran] == [0, 1, 2, 3, 7, 8, 9, 10, 11, 12, 13]
    # 4, 5 and 6 were skipped: the call at 7 spans 4 periods; the operator's restart at 10
    # starts the controller afresh (one period, no history).
    assert dict(ran) == {0: 1, 1: 1, 2: 1, 3: 1, 7: 4, 8: 1, 9: 1, 10: 1, 11: 1, 12: 1, 13: 1}


def test_an_operator_s_restart_starts_the_controller_s_dt_afresh_as_a_reset_does() -> None:
    period = 1e-3
    controller = Recording()
    faults = FaultInjector([Fault("missed_cycles", start=0.0015, duration=0.004)], 2, period)
    supervisor = _arm_supervisor()
    operator = Operator(supervisor, controller, 1.0)
    operator.due = 0.0045  # a stop has come to rest: the operator resets at 4.5 ms
    cycle = Cycle(controller, supervisor=operator, faults=faults)
    io = np.zeros((IO_ROWS, 2))
    for k in range(8):
        true = Measurement(t=k * period, theta_motor=np.zeros(2), dtheta_motor=np.zeros(2),
                           theta_link=np.zeros(2), dtheta_link=np.zeros(2),
                           spring_torque=np.zeros(2))
        cycle(k * period, period, io, true, np.zeros(2))
    ran = {round(t / period): round(dt / period) for t, dt in controller.calls
           if not math.isnan(t)}
    assert operator.resets == [0.005]
    # 2–5 skipped, the restart at 5: the call at 6 spans the one period since the restart
    assert ran == {0: 1, 1: 1, 6: 2, 7: 1}


def test_reset_times_must_be_finite() -> None:
    supervisor = _arm_supervisor()
    for bad in (math.nan, math.inf):
        with pytest.raises(ConfigError, match="supervisor_resets"):
            Cycle(Recording(), supervisor=supervisor, resets=(0.5, bad))


def test_the_controller_s_dt_counts_periods_not_the_jittery_sample_times() -> None:
    """A real-time loop's samples come late by varying amounts: a sample 0.6 of a period late
    after one on time is no skipped cycle.  The periods the loop itself skipped (woke a whole
    period late, a read timed out) come in as ``skipped``."""
    period = 1e-3
    controller = Recording()
    cycle = Cycle(controller)
    io = np.zeros((IO_ROWS, 2))
    late = {3: 0.6, 4: 0.05, 8: 0.9}
    for k in (0, 1, 2, 3, 4, 5, 8, 9):
        t = (k + late.get(k, 0.0)) * period
        true = Measurement(t=t, theta_motor=np.zeros(2), dtheta_motor=np.zeros(2),
                           theta_link=np.zeros(2), dtheta_link=np.zeros(2),
                           spring_torque=np.zeros(2))
        cycle(t, period, io, true, np.zeros(2), skipped=2 if k == 8 else 0)
    dts = [round(dt / period, 9) for t, dt in controller.calls if not math.isnan(t)]
    assert dts == [1, 1, 1, 1, 1, 1, 3, 1]


def _arm_supervisor() -> Supervisor:
    """The supervisor of the shipped arm, with its own limits."""
    return Supervisor(SupervisorParams.for_robot(load_robot(shipped_urdf("sulpes_arm.urdf"))), 2)


def _sample(t: float) -> Measurement:
    return Measurement(t=t, theta_motor=np.zeros(2), dtheta_motor=np.zeros(2),
                       theta_link=np.zeros(2), dtheta_link=np.zeros(2), spring_torque=np.zeros(2))


def test_with_a_tolerance_a_late_sample_gives_the_time_that_passed() -> None:
    """The real-time loop's cycle (``sample_tolerance``): a sample off its whole periods by
    more than the tolerance gives the time since the sample the controller last ran on; within
    it (the bus's jitter), whole periods; a sample not newer than the last, whole periods."""
    period = 1e-3
    controller = Recording()
    cycle = Cycle(controller, sample_tolerance=0.01)
    io = np.zeros((IO_ROWS, 2))
    times = [0.0, 1.0, 2.005, 3.6, 4.0, 7.0, 7.0]
    skipped = {5: 2}
    for k, t in enumerate(times):
        cycle(t * period, period, io, _sample(t * period), np.zeros(2), skipped=skipped.get(k, 0))
    dts = [round(dt / period, 9) for t, dt in controller.calls]
    assert dts == [1, 1, 1, 1.595, 0.4, 3, 1]


def test_a_late_sample_after_an_idle_controller_spans_the_time_since_it_ran() -> None:
    # the controller skipped (a timing fault) at 3.7 ms: at 4 ms its dt is the 2 ms since the
    # sample it last ran on (2 ms), not the 0.3 ms since the late one it did not run on
    period = 1e-3
    controller = Recording()
    faults = FaultInjector([Fault("missed_cycles", start=0.0035, duration=0.0003)], 2, period)
    supervisor = _arm_supervisor()
    cycle = Cycle(controller, supervisor=supervisor, faults=faults, sample_tolerance=0.01)
    io = np.zeros((IO_ROWS, 2))
    for t in (0.0, 1.0, 2.0, 3.7, 4.0):
        cycle(t * period, period, io, _sample(t * period), np.zeros(2))
    calls = [(round(t / period, 9), round(dt / period, 9)) for t, dt in controller.calls
             if not math.isnan(t)]
    assert calls == [(0, 1), (1, 1), (2, 1), (4, 2)]


def test_uppac_s_time_delay_estimate_spans_the_skipped_cycles() -> None:
    """UPPAC's TDE (10) through the cycle: the motor accelerating at a constant rate, a call
    after two skipped periods estimates F̂ = θ̈_m − α u_{k−1} as the calls before it do (with
    one period's dt it read twice the acceleration)."""
    period, accel = 1e-3, 5.0
    controller = make_controller(case1(0.1), "uppac", 2)
    faults = FaultInjector([Fault("missed_cycles", start=0.0045, duration=0.002)], 2, period)
    cycle = Cycle(controller, faults=faults)
    io = np.zeros((IO_ROWS + len(controller.diagnostic_names), 2))
    f_hat_row = IO_ROWS + list(controller.diagnostic_names).index("F_hat")
    estimates, last_command = {}, np.zeros(2)
    for k in range(10):
        t = k * period
        true = Measurement(t=t, theta_motor=np.full(2, 0.5 * accel * t * t),
                           dtheta_motor=np.full(2, accel * t), theta_link=np.zeros(2),
                           dtheta_link=np.zeros(2), spring_torque=np.zeros(2))
        sent, _, diagnostics, ran = cycle(t, period, io, true, last_command)
        if ran:
            f_hat = io[f_hat_row] if diagnostics is None else diagnostics["F_hat"]
            estimates[k] = np.asarray(f_hat, dtype=float) + controller.params.alpha * last_command
            last_command = sent
    assert 5 not in estimates and 6 not in estimates
    for k in (3, 4, 7, 8):
        np.testing.assert_allclose(estimates[k], accel, rtol=1e-9)


def _every_controller() -> list[str]:
    import sulpes.future  # noqa: F401  (registers the extensions)
    from sulpes.studies.scenarios import CONTROLLERS, EXTENSIONS

    return list(dict.fromkeys([*CONTROLLERS, *EXTENSIONS]))


@pytest.mark.parametrize("name", _every_controller())
def test_every_controller_in_the_loop_on_ideal_timing_is_simulate(
        setup: dict[str, Any], name: str) -> None:
    """Every registered controller, with the supervisor, at 1 kHz: the real-time loop on ideal
    timing gives ``simulate``'s commands (to 1e-9: the loop's sample times are the plant's
    steps · h, simulate's k · T).  ``uppac_speed``'s patient follows the trainer's cue in
    ``run_scenario``, which the sim backend's patient does not: it is compared with
    ``simulate`` on the backend's own patient."""
    from sulpes.sim.loop import simulate

    robot, n = setup["robot"], setup["robot"].nq
    scenario = dataclasses.replace(setup["scenario"], control_period=1e-3)
    local = {**setup, "scenario": scenario}

    def supervisor() -> Supervisor:
        return Supervisor(SupervisorParams.for_robot(robot), n)

    if name == "uppac_speed":
        plant = plant_setup(robot, scenario, setup["trajectory"])
        reference = simulate(robot, make_controller(scenario, name, n, robot=robot),
                             trajectory=setup["trajectory"], duration=scenario.duration,
                             plant_dt=scenario.dt, control_period=scenario.control_period,
                             patient=plant.patient, initial_state=plant.initial_state,
                             noise=plant.noise, seed=plant.seed, supervisor=supervisor())
    else:
        reference = run_scenario(robot, scenario, make_controller(scenario, name, n,
                                                                  robot=robot),
                                 trajectory=setup["trajectory"], supervisor=supervisor())
    loop = _ideal_loop(local, make_controller(scenario, name, n, robot=robot),
                       supervisor=supervisor())
    loop.params = dataclasses.replace(loop.params, rate_hz=1000.0)
    run = loop.run()
    assert run.loop_status == "completed", run.loop_reason
    cycles = run.params.cycles
    np.testing.assert_allclose(run.command, reference.motor_torque_cmd[:cycles], rtol=1e-9,
                               atol=1e-9, equal_nan=True)
    np.testing.assert_allclose(run.measurement["theta_link"],
                               reference.meas_theta_link[:cycles], rtol=0, atol=1e-9)
