"""One loop: the results of a run do not depend on the entry point or the path through the loop."""

from __future__ import annotations

import dataclasses
import json
import math
import os
import subprocess
import sys
import textwrap

import numpy as np
import pytest

import sulpes
from sulpes.commands.cli import main
from sulpes.controllers import Controller, KernelController
from sulpes.jit import njit
from sulpes.model.plant import SensorNoise, droop_equilibrium
from sulpes.safety.supervisor import Supervisor, SupervisorParams
from sulpes.signals import ASSIST_TORQUE, IO_ROWS, MOTOR_TORQUE, TAU_S, THETA_D, THETA_L, Command
from sulpes.sim.result import SimulationResult
from sulpes.studies.scenarios import case1, make_controller, plant_times, run_scenario
from sulpes.tasks import solve_joint_trajectory
from tests.conftest import ROOT

SIGNALS = ("theta_link", "dtheta_link", "theta_motor", "dtheta_motor", "meas_theta_motor",
           "meas_spring_torque", "motor_torque_cmd", "motor_torque", "assist_torque_ref",
           "patient_torque")


def stressed(duration: float = 0.3):
    """A start 10 mrad off the droop equilibrium, with case-2 sensor noise: the reference
    jumps, both drives saturate, UPPAC's guards fire, and a supervisor stops the run."""
    return dataclasses.replace(case1(duration), initial_offset=(0.01, -0.01),
                               noise=SensorNoise.case2(), seed=3)


def assert_same(a: SimulationResult, b: SimulationResult, atol: float = 0.0) -> None:
    for name in SIGNALS:
        np.testing.assert_allclose(getattr(a, name), getattr(b, name), rtol=0, atol=atol,
                                   err_msg=name)
    for key in ("z1", "guard_events", "drive_command"):
        np.testing.assert_allclose(a.diagnostics[key], b.diagnostics[key], rtol=0, atol=atol,
                                   err_msg=key)


def test_the_stressed_run_really_is_stressed(arm):
    scenario = stressed()
    supervisor = Supervisor(SupervisorParams.for_robot(arm), arm.nq)
    result = run_scenario(arm, scenario, "uppac", supervisor=supervisor)
    assert result.diagnostics["guard_events"][-1] > 100
    assert np.any(np.abs(result.motor_torque_cmd) > arm.torque_limit)  # saturation
    assert np.any(result.meas_theta_motor != result.theta_motor)  # noise
    assert "stop" in [e["kind"] for e in result.metadata["events"]]
    assert result.diagnostics["supervisor_state"].max() > 0


def test_simulate_and_run_scenario_agree_sample_by_sample_with_a_supervisor(arm):
    scenario = stressed()
    trajectory = solve_joint_trajectory(arm, scenario.task, plant_times(scenario))
    start = droop_equilibrium(arm, trajectory.reference(0), offset=np.array([0.01, -0.01]))
    direct = sulpes.simulate(
        arm, make_controller(scenario, "uppac", 2), task=scenario.task,
        patient=scenario.patient, duration=scenario.duration, noise=scenario.noise, seed=3,
        initial_state=start, supervisor=Supervisor(SupervisorParams.for_robot(arm), arm.nq))
    via_scenario = run_scenario(arm, scenario, "uppac",
                                supervisor=Supervisor(SupervisorParams.for_robot(arm), arm.nq))
    assert_same(direct, via_scenario)
    assert direct.metadata["events"] == via_scenario.metadata["events"]


def test_cli_observer_and_direct_call_agree_sample_by_sample(arm, tmp_path):
    # `sulpes run` (config file, atomic folder, decimation off), a run watched by an observer
    # (the loop then calls sense, the law and actuate one by one) and a plain call (one fused
    # compiled call per sample) give the same numbers, bit for bit.
    config = tmp_path / "stressed.toml"
    config.write_text(textwrap.dedent(f"""\
        [robot]
        urdf = "{ROOT / 'urdf' / 'sulpes_arm.urdf'}"
        [run]
        case = 1
        controller = "uppac"
        duration = 0.3
        initial_offset = [0.01, -0.01]
        """))
    assert main(["run", "--config", str(config), "--out", str(tmp_path / "run"),
                 "--log-every", "1", "--quiet"]) == 0
    from_cli = SimulationResult.load(tmp_path / "run" / "result.npz")
    scenario = dataclasses.replace(case1(0.3), initial_offset=(0.01, -0.01))
    plain = run_scenario(arm, scenario, "uppac")
    watched = run_scenario(arm, scenario, "uppac", observer=lambda i, state: None)
    assert plain.diagnostics["guard_events"][-1] > 0 and np.any(
        np.abs(plain.motor_torque_cmd) > arm.torque_limit)
    assert_same(plain, from_cli)
    assert_same(plain, watched)


class HandWrittenPD(Controller):
    """A user's controller in plain Python against the Controller interface."""

    name = "hand_pd"

    def reset(self) -> None:
        self.calls = 0

    def step(self, measurement, reference, dt):
        self.calls += 1
        torque = measurement.spring_torque + 400.0 * (reference.theta - measurement.theta_link)
        return Command(torque, diagnostics={"calls": np.array(float(self.calls))})


def test_a_plain_python_controller_runs_in_the_same_loop(arm):
    controller = HandWrittenPD()
    result = sulpes.simulate(arm, controller, duration=0.05)
    assert controller.calls == 500
    assert np.all(np.isfinite(result.theta_link))
    np.testing.assert_array_equal(result.diagnostics["calls"], np.arange(1, 501))
    assert np.all(np.isnan(result.assist_torque_ref))


def test_numba_disabled_runs_the_same_code_as_plain_python(arm, tmp_path):
    # NUMBA_DISABLE_JIT=1 turns every kernel into plain Python (for a debugger); the numbers
    # must be those of the compiled run.
    script = textwrap.dedent("""\
        import dataclasses, json, sys
        import numba, numpy as np, sulpes
        from sulpes.model.plant import SensorNoise
        from sulpes.studies.scenarios import case1, run_scenario
        robot = sulpes.load_robot(sys.argv[1])
        scenario = dataclasses.replace(case1(0.02), initial_offset=(0.01, -0.01),
                                       noise=SensorNoise.case2())
        out = {}
        for name in ("uppac", "nnsmc", "blftc", "pd"):
            r = run_scenario(robot, scenario, name)
            out[name] = [r.motor_torque_cmd.tolist(), r.theta_motor.tolist()]
        out["jit"] = not numba.config.DISABLE_JIT
        print(json.dumps(out))
        """)
    path = tmp_path / "run.py"
    path.write_text(script)
    runs = {}
    for disabled in ("0", "1"):
        env = {**os.environ, "NUMBA_DISABLE_JIT": disabled}
        done = subprocess.run([sys.executable, str(path), str(ROOT / "urdf" / "sulpes_arm.urdf")],
                              env=env, capture_output=True, text=True, timeout=600, check=True)
        runs[disabled] = json.loads(done.stdout.strip().splitlines()[-1])
    assert runs["0"]["jit"] and not runs["1"]["jit"]
    for name in ("uppac", "nnsmc", "blftc", "pd"):
        for compiled, plain in zip(runs["0"][name], runs["1"][name], strict=True):
            np.testing.assert_allclose(compiled, plain, rtol=0, atol=1e-9, err_msg=name)


def test_bad_loop_arguments_are_typed_errors(arm):
    from sulpes.errors import ConfigError, TimeStepError

    controller = make_controller(case1(), "pd", 2)
    with pytest.raises(TimeStepError, match="measurement_delay"):
        sulpes.simulate(arm, controller, duration=0.01, measurement_delay=3e-5)
    with pytest.raises(TimeStepError, match="measurement_delay"):
        sulpes.simulate(arm, controller, duration=0.01, measurement_delay=-1e-4)
    with pytest.raises(ConfigError, match="log_every"):
        sulpes.simulate(arm, controller, duration=0.01, log_every=0)


def test_a_measurement_delay_delivers_old_samples(arm):
    scenario = dataclasses.replace(case1(0.05), control_period=2e-4, measurement_delay=6e-4)
    result = run_scenario(arm, scenario, "pd")
    assert result.metadata["measurement_delay_s"] == pytest.approx(6e-4)
    lag = 3  # samples of 0.2 ms
    np.testing.assert_array_equal(result.meas_theta_link[lag:], result.theta_link[:-lag])
    np.testing.assert_array_equal(result.meas_theta_link[:lag],
                                  np.repeat(result.theta_link[:1], lag, axis=0))


def test_log_every_keeps_every_nth_sample_and_the_default_file_is_small(arm, tmp_path):
    full = run_scenario(arm, case1(0.1), "uppac")
    thin = run_scenario(arm, case1(0.1), "uppac", log_every=10)
    np.testing.assert_array_equal(thin.t, full.t[::10])
    np.testing.assert_array_equal(thin.theta_motor, full.theta_motor[::10])
    np.testing.assert_array_equal(thin.diagnostics["z1"], full.diagnostics["z1"][::10])
    # What save writes is what load reads, for both formats.
    for compact in (False, True):
        path = full.save(tmp_path / f"r{compact}.npz", log_every=10, compact=compact)
        back = SimulationResult.load(path)
        dtype = np.float32 if compact else np.float64
        np.testing.assert_array_equal(back.theta_motor, full.theta_motor[::10].astype(dtype))
        assert back.metadata["log_every"] == 10
    # The run folder's default: a 20 s run is ~ 200 bytes per 10 kHz sample before
    # decimation; at the default 1 kHz the file stays far under 25 MB.
    assert main(["run", "--controller", "pd", "--duration", "2", "--out",
                 str(tmp_path / "two"), "--quiet"]) == 0
    two_seconds = (tmp_path / "two" / "result.npz").stat().st_size
    assert 10 * two_seconds < 25e6


@njit
def _spring_p_step(p, s, io, t, dt):  # a user's law: spring feed-forward plus P on θ_d − θ_l
    for i in range(io.shape[1]):
        io[MOTOR_TORQUE, i] = io[TAU_S, i] + p[0, i] * (io[THETA_D, i] - io[THETA_L, i])
        io[ASSIST_TORQUE, i] = math.nan
        s[0, i] += 1.0
        io[IO_ROWS, i] = s[0, i]


class CompiledSpringP(KernelController):
    """The same law as :class:`HandWrittenPD`, written as a kernel."""

    name = "compiled_p"
    diagnostic_names = ("calls",)
    kernel = staticmethod(_spring_p_step)
    joint_axes = (1, 1)

    def __init__(self, n: int) -> None:
        super().__init__(n)
        self.kernel_args = (np.full((1, n), 400.0), np.zeros((1, n)))

    def reset(self) -> None:
        self.kernel_args[1][:] = 0.0


def test_a_users_compiled_controller_runs_fused_and_matches_its_python_twin(arm):
    compiled = sulpes.simulate(arm, CompiledSpringP(2), duration=0.05)
    python = sulpes.simulate(arm, HandWrittenPD(), duration=0.05)
    staged = sulpes.simulate(arm, CompiledSpringP(2), duration=0.05,
                             observer=lambda i, state: None)
    for name in ("theta_link", "motor_torque_cmd", "motor_torque"):
        np.testing.assert_allclose(getattr(compiled, name), getattr(python, name), rtol=0,
                                   atol=1e-12, err_msg=name)
        np.testing.assert_array_equal(getattr(compiled, name), getattr(staged, name))
    np.testing.assert_array_equal(compiled.diagnostics["calls"][:, 0], np.arange(1, 501))
    # Its step() is the same kernel behind the Command interface.
    from sulpes.signals import Measurement, Reference

    controller = CompiledSpringP(2)
    command = controller.step(
        Measurement(0.0, np.zeros(2), np.zeros(2), np.zeros(2), np.zeros(2), np.ones(2)),
        Reference(0.0, np.full(2, 0.01), np.zeros(2), np.zeros(2)), 1e-4)
    np.testing.assert_allclose(command.motor_torque, [5.0, 5.0])


@njit
def _spring_p_allocating(p, s, io, t, dt):  # the same law, through a temporary array
    error = np.empty(io.shape[1])
    for i in range(io.shape[1]):
        error[i] = io[THETA_D, i] - io[THETA_L, i]
    for i in range(io.shape[1]):
        io[MOTOR_TORQUE, i] = io[TAU_S, i] + p[0, i] * error[i]
        io[ASSIST_TORQUE, i] = math.nan
        s[0, i] += 1.0
        io[IO_ROWS, i] = s[0, i]


@njit(counted=False)
def _spring_p_uncounted(p, s, io, t, dt):  # the same law, in a kernel compiled uncounted
    _spring_p_step(p, s, io, t, dt)


def test_a_kernel_that_allocates_runs_and_an_uncounted_one_runs_uncounted(arm):
    """A run is compiled without numba's reference counting only for a kernel compiled so
    (which cannot allocate); a user's kernel that allocates keeps it and runs as before, and
    both give the numbers of the plain kernel."""
    from sulpes.controllers.uppac import uppac_step
    from sulpes.sim.runner import counted

    assert not counted(uppac_step) and counted(_spring_p_step)
    assert counted(_spring_p_allocating) and not counted(_spring_p_uncounted)
    plain = sulpes.simulate(arm, CompiledSpringP(2), duration=0.05)
    for kernel in (_spring_p_allocating, _spring_p_uncounted):
        controller = CompiledSpringP(2)
        controller.kernel = kernel  # type: ignore[assignment]
        result = sulpes.simulate(arm, controller, duration=0.05)
        assert result.metadata["cycle"] == "kernel"
        for name in ("theta_link", "motor_torque_cmd", "motor_torque"):
            np.testing.assert_array_equal(getattr(result, name), getattr(plain, name))


@njit
def _spring_p_fails_late(p, s, io, t, dt):  # the spring P law, NaN from t = 0.0103 s on
    _spring_p_step(p, s, io, t, dt)
    if t >= 0.0103:
        io[MOTOR_TORQUE, 1] = math.nan


@pytest.mark.parametrize("log_every", [1, 3])
def test_the_compiled_run_writes_every_row_of_its_unfilled_log(arm, monkeypatch, log_every):
    """The compiled run's log is not filled before the run: filled here with a sentinel
    instead, no row of the result (a whole run, and one refused part-way) may still hold it."""
    import sulpes.sim.loop_advance as loop
    from sulpes.model.plant import NonFiniteCommandError

    sentinel = 7.25e77
    original, used = loop.new_log, []

    def planted(shape, *, every_row_written):  # type: ignore[no-untyped-def]
        used.append(every_row_written)
        log = original(shape, every_row_written=every_row_written)
        if every_row_written:
            log[...] = sentinel
        return log

    monkeypatch.setattr(loop, "new_log", planted)

    def rows(result):  # type: ignore[no-untyped-def]
        arrays = [getattr(result, f.name) for f in dataclasses.fields(result)
                  if isinstance(getattr(result, f.name), np.ndarray)]
        return arrays + [np.asarray(v) for v in result.diagnostics.values()]

    whole = sulpes.simulate(arm, CompiledSpringP(2), duration=0.0317, log_every=log_every)
    assert used == [True] and len(whole.t) == -(-317 // log_every)
    assert not any(np.any(a == sentinel) for a in rows(whole))
    controller = CompiledSpringP(2)
    controller.kernel = _spring_p_fails_late  # type: ignore[assignment]
    with pytest.raises(NonFiniteCommandError) as caught:
        sulpes.simulate(arm, controller, duration=0.0317, log_every=log_every)
    refused = caught.value.result
    assert refused is not None and 0.0 < refused.t[-1] <= 0.0103 + 1e-12
    assert not any(np.any(a == sentinel) for a in rows(refused))


def test_an_uncounted_function_that_allocates_is_refused_when_it_compiles():
    from numba import config
    from numba.core.errors import TypingError

    if config.DISABLE_JIT:
        pytest.skip("NUMBA_DISABLE_JIT: nothing is compiled")

    @njit(counted=False)
    def allocates(n):  # type: ignore[no-untyped-def]
        return np.zeros(n)

    with pytest.raises(TypingError):
        allocates(3)


@pytest.mark.parametrize("compiled", [True, False])
def test_a_refused_command_is_logged_before_the_run_ends(arm, compiled):
    """The plant refuses a NaN command; the error carries the log up to and including the
    refused sample, so I1 fails on the drive layer in the log itself."""
    from sulpes import simulate
    from sulpes.controllers import MotorPD, MotorPDParams
    from sulpes.controllers.base import Controller
    from sulpes.model.plant import NonFiniteCommandError
    from sulpes.safety import check_invariants
    from sulpes.signals import Command

    class Bad(Controller):  # a plain Python controller: the loop's Python path
        name = "bad"

        def reset(self) -> None:
            pass

        def step(self, measurement, reference, dt):
            torque = measurement.spring_torque.copy()
            if measurement.t >= 0.01 - 1e-12:
                torque[1] = float("nan")
            return Command(torque)

    controller = MotorPD(MotorPDParams(), 2) if compiled else Bad()
    if compiled:  # a compiled kernel that returns NaN: poison its gains
        controller.kernel_args[0][:] = float("nan")
    with pytest.raises(NonFiniteCommandError) as caught:
        simulate(arm, controller, duration=0.05)
    result = caught.value.result
    assert result is not None
    k = len(result.t) - 1
    assert np.isclose(result.t[k], 0.0 if compiled else 0.01)
    assert np.isnan(result.diagnostics["drive_command"][k]).any()
    assert np.isnan(result.motor_torque[k]).all()  # nothing was applied
    report = check_invariants(result, torque_limit=arm.torque_limit,
                              spring_torque_rate_limit=500.0,
                              position_lower=arm.position_lower,
                              position_upper=arm.position_upper)
    assert not report.held["I1.drive"] and report.first_violation["I1.drive"] == result.t[k]
