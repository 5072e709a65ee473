"""The future-work laws (issue 12): properties of each kernel, the trainer, and the study."""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys

import numpy as np
import pytest

from sulpes.controllers import Uppac, UppacParams
from sulpes.controllers.future_laws import (
    ASSIST_GAINS,
    ASSIST_STATE,
    ASSIST_SUMS,
    FILTER_GAINS,
    FILTER_STATE,
    PREDICTED,
    PREDICTOR_GAINS,
    PREDICTOR_STATE,
    WARP_STATE,
    assist_update,
    delay_predictor,
    position_filter,
    push_command,
    table_sample,
    warp_step,
)
from sulpes.controllers.layout import StaleKernelError
from sulpes.controllers.trainer import (
    AngleFilterParams,
    AssistParams,
    PhaseTable,
    SpeedParams,
    Trainer,
    TrainerParams,
)
from sulpes.errors import ConfigError
from sulpes.signals import Measurement, Reference


def _filter_run(x: np.ndarray, v: np.ndarray, dt: float, bandwidth: float) -> np.ndarray:
    gains = FILTER_GAINS.pack({"gain": 1.0 - math.exp(-bandwidth * dt)}, x.shape[1])
    state = FILTER_STATE.zeros(x.shape[1])
    out = np.empty_like(x)
    for k in range(len(x)):
        position_filter(gains, state, x[k], v[k], dt, out[k])
    return out


def test_angle_filter_passes_the_true_angle_without_lag() -> None:
    dt = 1e-4
    t = dt * np.arange(20000)
    x = np.column_stack([np.sin(2 * t), 0.3 * np.cos(5 * t)])
    v = np.column_stack([2 * np.cos(2 * t), -1.5 * np.sin(5 * t)])
    out = _filter_run(x, v, dt, 5.0)
    # a first-order low-pass of this bandwidth would lag by ~0.3 rad; the only error left is
    # the trapezoidal rule's O(h³) per step
    assert np.max(np.abs(out - x)) < 1e-7


def test_angle_filter_removes_most_of_the_angle_noise() -> None:
    dt, sigma = 1e-4, 1e-4 / 3
    rng = np.random.default_rng(1)
    t = dt * np.arange(40000)
    x = np.column_stack([np.sin(2 * t), np.cos(t)])
    v = np.column_stack([2 * np.cos(2 * t), -np.sin(t)])
    noisy_x = x + rng.normal(0, sigma, x.shape)
    noisy_v = v + rng.normal(0, sigma, v.shape)
    out = _filter_run(noisy_x, noisy_v, dt, 5.0)
    late = slice(len(t) // 2, None)
    assert np.std(out[late] - x[late]) < 0.1 * sigma


def _warp_table(step: float = 1e-3, horizon: float = 20.0) -> PhaseTable:
    s = step * np.arange(int(horizon / step) + 1)
    theta = np.column_stack([np.sin(s), 0.5 * np.cos(2 * s)])
    dtheta = np.column_stack([np.cos(s), -np.sin(2 * s)])
    ddtheta = np.column_stack([-np.sin(s), -2 * np.cos(2 * s)])
    return PhaseTable(step=step, theta=theta, dtheta=dtheta, ddtheta=ddtheta,
                      rate_cap=np.full(len(s), 1.4))


def test_table_sample_interpolates_a_smooth_table() -> None:
    table = _warp_table()
    out = [np.empty(2) for _ in range(3)]
    for s in (0.0, 0.1234, 3.3333, 7.77):
        table_sample(np.array([table.step]), table.theta, table.dtheta, table.ddtheta, s, *out)
        np.testing.assert_allclose(out[0], [np.sin(s), 0.5 * np.cos(2 * s)], atol=1e-9)
        np.testing.assert_allclose(out[1], [np.cos(s), -np.sin(2 * s)], atol=1e-8)
        np.testing.assert_allclose(out[2], [-np.sin(s), -2 * np.cos(2 * s)], atol=1e-5)


def test_warp_derivatives_match_finite_differences_and_respect_the_bounds() -> None:
    table = _warp_table()
    speed = SpeedParams(period_min=3.0, period_max=8.0, nominal_period=5.0, time_constant=0.5,
                        accel_max=0.5)
    g = speed.gains(table, 2)
    dt = 1e-3
    steps = 8000
    t = dt * np.arange(steps)
    ability = 0.5 + 0.5 * np.sin(0.8 * t)  # sweeps both ends
    state = WARP_STATE.pack({"phase": 0.0, "rate": 1.0, "accel": 0.0, "started": 0.0}, 2)
    rate, accel = WARP_STATE.row("rate"), WARP_STATE.row("accel")
    th, dth, ddth = np.empty((steps, 2)), np.empty((steps, 2)), np.empty((steps, 2))
    rates, accels = np.empty(steps), np.empty(steps)
    for k in range(steps):
        rates[k] = state[rate, 0]
        warp_step(g, state, table.theta, table.dtheta, table.ddtheta, table.rate_cap,
                  float(ability[k]), dt, th[k], dth[k], ddth[k])
        accels[k] = state[accel, 0]
    fd = np.gradient(th, dt, axis=0)
    fdd = np.gradient(dth, dt, axis=0)
    inner = slice(2, -2)
    np.testing.assert_allclose(fd[inner], dth[inner], atol=2e-5)
    np.testing.assert_allclose(fdd[inner], ddth[inner], atol=2e-3)
    assert np.all(np.abs(accels) <= speed.accel_max + 1e-12)
    # ṡ stays within the rate the period bounds and the cap allow (after leaving ṡ(0) = 1)
    assert np.max(rates) <= 1.4 + 1e-9
    assert np.min(rates) >= speed.nominal_period / speed.period_max - 1e-9


ERROR_MIN, ERROR_MAX = np.array([0.004, 0.003]), np.array([0.02, 0.015])
AS = ASSIST_STATE.index


def _assist_gains(n: int = 2) -> np.ndarray:
    return ASSIST_GAINS.pack({"error_min": ERROR_MIN, "error_max": ERROR_MAX, "gain_error": 2.0,
                              "error_time": 0.5, "calibration_time": 1.0, "share_full": 0.3,
                              "log_min": math.log(0.01), "log_max": 0.0, "rate_max": 1.0,
                              "ability_rate": 0.2, "fixed_reference": 0.0}, n)


def _assist_state(n: int = 2) -> np.ndarray:
    state = ASSIST_STATE.zeros(n)
    state[AS.target] = ERROR_MIN
    return state


def test_assist_update_keeps_bounds_and_rate_limits_on_random_input() -> None:
    rng = np.random.default_rng(3)
    dt = 1e-3
    gains, state = _assist_gains(), _assist_state()
    window = np.zeros((500, ASSIST_SUMS.size, 2))
    inputs = []
    for k in range(5000):
        before_scale = state[AS.log_scale].copy()
        before_ability = state[AS.ability, 0]
        e, tau = np.abs(rng.normal(0, 0.05, 2)), np.abs(rng.normal(5, 5, 2))
        inputs.append(np.stack([e, tau]))
        length = 100 + (k // 50) % 300  # a lap length that varies, as under the time warp
        assist_update(gains, state, window, e, tau, float(length), state[AS.time, 0], dt)
        if k % 97 == 0:
            recent = np.array(inputs[-min(length, len(inputs)):])
            np.testing.assert_allclose(state[AS.lap], recent.mean(axis=0), rtol=1e-9,
                                       atol=1e-12)
        log_scale, ability, target = state[AS.log_scale], state[AS.ability, 0], state[AS.target]
        assert np.all(log_scale <= 0.0 + 1e-12) and np.all(log_scale >= math.log(0.01) - 1e-12)
        assert np.all(np.abs(log_scale - before_scale) <= 1.0 * dt + 1e-12)
        assert 0.0 <= ability <= 1.0
        assert abs(ability - before_ability) <= 0.2 * dt + 1e-12
        assert np.all(target >= ERROR_MIN - 1e-12) and np.all(target <= ERROR_MAX + 1e-12)


def test_assist_ability_rises_when_the_assistive_torque_falls() -> None:
    dt = 1e-2
    gains, state = _assist_gains(), _assist_state()
    window = np.zeros((31, ASSIST_SUMS.size, 2))
    small = np.array([0.001, 0.001])
    for _ in range(100):  # calibration at 6 N·m
        assist_update(gains, state, window, small, np.array([6.0, 1.0]), 30.0,
                      state[AS.time, 0], dt)
    assert state[AS.ability, 0] == 0.0
    for _ in range(1000):  # the patient takes over 40 % of the torque, error within target
        assist_update(gains, state, window, small, 0.6 * np.array([6.0, 1.0]), 30.0,
                      state[AS.time, 0], dt)
    assert state[AS.ability, 0] == pytest.approx(1.0)  # 0.4 share / s_full 0.3, clipped
    assert np.all(state[AS.target] == pytest.approx(ERROR_MAX))


def test_future_kernels_refuse_arrays_of_other_layouts() -> None:
    # the namedtuple-era arrays (one row per gain of one joint) are not the packed rows
    gains, state = _assist_gains(), _assist_state()
    with pytest.raises(StaleKernelError):
        assist_update(gains[:-1], state, np.zeros((3, ASSIST_SUMS.size, 2)), np.zeros(2),
                      np.zeros(2), 2.0, 0.0, 1e-3)
    with pytest.raises(StaleKernelError):
        position_filter(FILTER_GAINS.zeros(2), np.zeros((2, 2)), np.zeros(2), np.zeros(2),
                        1e-3, np.empty(2))


def test_delay_predictor_is_exact_on_the_ultra_local_model() -> None:
    # ÿ = F + αu with constant F, ZOH input: the prediction over d periods is exact.
    alpha, f_true, dt, d = np.array([1.0, 0.8]), np.array([0.7, -1.3]), 1e-3, 3
    rng = np.random.default_rng(5)
    gains = PREDICTOR_GAINS.pack({"alpha": alpha, "delay_steps": float(d), "link_gain": 0.0,
                                  "spring_stiffness": 30.0, "spring_damping": 2.0,
                                  "sample_steps": 1.0}, 2)
    state, commands = PREDICTOR_STATE.zeros(2), np.zeros((d + 2, 2))
    y, v = np.zeros(2), np.zeros(2)
    history: list[tuple[np.ndarray, np.ndarray]] = []
    out = PREDICTED.zeros(2)
    po = PREDICTED.index
    previous = np.zeros(2)
    for k in range(40):
        history.append((y.copy(), v.copy()))
        ym, vm = history[max(k - d, 0)]
        delay_predictor(gains, state, commands, ym, vm, ym, vm, dt, out, dt)
        if k > d + 1:
            np.testing.assert_allclose(out[po.theta_motor], y, atol=1e-12)
            np.testing.assert_allclose(out[po.dtheta_motor], v, atol=1e-12)
            # the TDE input u' makes (v̂_k − v̂_{k−1})/h − αu' the true F
            np.testing.assert_allclose((out[po.dtheta_motor] - previous) / dt
                                       - alpha * out[po.applied_torque], f_true, atol=1e-8)
        previous = out[po.dtheta_motor].copy()
        u = rng.normal(0, 2, 2)
        push_command(commands, u)
        acc = f_true + alpha * u
        y = y + dt * v + 0.5 * dt * dt * acc
        v = v + dt * acc


def test_delay_predictor_link_model_follows_the_spring_torque() -> None:
    # Link θ̈_l = F_l + β τ_s, motor ÿ = F + αu − α τ_s, τ_s = K_s(θ_m − θ_l) + B_s(θ̇_m − θ̇_l):
    # a stiff spring and a light link (the K_a-mode regime).  Over 2 periods of 2 ms the link
    # model predicts the link many times better than a constant acceleration (β = 0), whose
    # error it was built to remove; both see the same delayed samples.
    alpha, beta, k_s, b_s = 1.25, 38.0, 30.0, 2.0
    f_l, dt, d, sub = -3.0, 2e-3, 2, 200
    po = PREDICTED.index
    errors = {}
    for link_gain in (beta, 0.0):
        gains = PREDICTOR_GAINS.pack({"alpha": alpha, "delay_steps": float(d),
                                      "link_gain": link_gain, "spring_stiffness": k_s,
                                      "spring_damping": b_s, "sample_steps": 1.0}, 1)
        state, commands = PREDICTOR_STATE.zeros(1), np.zeros((d + 2, 1))
        x = np.array([0.0, 0.2, 0.01, 0.0])  # θ_l, θ̇_l, θ_m, θ̇_m
        history, worst = [], 0.0
        out = PREDICTED.zeros(1)
        rng = np.random.default_rng(11)
        for k in range(60):
            history.append(x.copy())
            old = history[max(k - d, 0)]
            delay_predictor(gains, state, commands, old[2:3], old[3:4], old[0:1], old[1:2], dt,
                            out, dt)
            if k > d + 2:
                worst = max(worst, abs(float(out[po.dtheta_link, 0] - x[1])))
            u = float(rng.normal(0, 0.5))
            push_command(commands, np.array([u]))
            h = dt / sub
            for _ in range(sub):  # the true plant, fine Euler steps
                tau = k_s * (x[2] - x[0]) + b_s * (x[3] - x[1])
                acc = np.array([f_l + beta * tau, alpha * (u - tau)])
                x = x + h * np.array([x[1], acc[0], x[3], acc[1]])
        errors[link_gain] = worst
    assert errors[beta] < 0.2 * errors[0.0]


def _measurement(t: float = 0.0) -> Measurement:
    return Measurement(t=t, theta_motor=np.array([0.30, 1.32]), dtheta_motor=np.array([0.1, 0.0]),
                       theta_link=np.array([0.02, 1.30]), dtheta_link=np.array([0.1, 0.0]),
                       spring_torque=np.zeros(2), applied_torque=np.zeros(2))


def test_assist_scale_scales_the_impedance_torque() -> None:
    ref = Reference(t=0.0, theta=np.array([0.03, 1.302]), dtheta=np.array([0.12, 0.01]),
                    ddtheta=np.zeros(2))
    plain = Uppac(UppacParams(), 2).step(_measurement(), ref, 1e-4)
    scaled = Trainer(TrainerParams(assist=AssistParams(scale_initial=0.25)), 2).step(
        _measurement(), ref, 1e-4)
    np.testing.assert_allclose(scaled.assist_torque_ref, 0.25 * plain.assist_torque_ref,
                               rtol=1e-12)


def test_cue_load_makes_the_patient_follow_the_trainers_cue() -> None:
    from sulpes.future.setup import CueLoad
    from sulpes.model.patient import ConstantActivity, Patient
    from sulpes.tasks import JointTrajectory

    table = _warp_table()
    trainer = Trainer(TrainerParams(assist=AssistParams(), speed=SpeedParams(period_max=8.0),
                                    history=("phase", "period")), 2, phase_table=table)
    h = 1e-4
    t = h * np.arange(2001)
    grid = JointTrajectory(t=t, theta=np.column_stack([np.sin(t), np.cos(t)]),
                           dtheta=np.column_stack([np.cos(t), -np.sin(t)]),
                           ddtheta=np.column_stack([-np.sin(t), -np.cos(t)]))
    patient = Patient(activity=ConstantActivity(0.7))
    load = CueLoad(trainer, patient, grid, h)
    ref = Reference(t=0.0, theta=np.zeros(2), dtheta=np.zeros(2), ddtheta=np.zeros(2))
    for k in range(50):
        trainer.step(_measurement(k * h), ref, h)
    at = 49.5 * h
    theta, dtheta = np.array([0.1, 1.2]), np.array([0.2, -0.1])
    on_grid = patient.torque(at, theta, dtheta, np.array([np.sin(at), np.cos(at)]),
                             np.array([np.cos(at), -np.sin(at)]))
    cue, dcue = trainer.cue(at)
    np.testing.assert_allclose(on_grid + load.link_torque(at, theta, dtheta),
                               patient.torque(at, theta, dtheta, cue, dcue), atol=1e-9)
    assert trainer.history["phase"].shape == (50,)
    assert np.all(np.diff(trainer.history["phase"]) > 0)


def test_trainer_rejects_bad_settings() -> None:
    with pytest.raises(ConfigError):
        AssistParams(scale_min=0.0)
    with pytest.raises(ConfigError):
        SpeedParams(period_min=9.0, period_max=8.0)
    with pytest.raises(ConfigError):
        AngleFilterParams(bandwidth=-1.0)
    with pytest.raises(ConfigError):
        PhaseTable(step=1e-3, theta=np.zeros((5, 2)), dtheta=np.zeros((4, 2)),
                   ddtheta=np.zeros((5, 2)), rate_cap=np.ones(5))
    with pytest.raises(ConfigError):
        Trainer(TrainerParams(assist=AssistParams(), speed=SpeedParams()), 2)
    with pytest.raises(ConfigError):
        Trainer(TrainerParams(assist=AssistParams(error_min=0.1, error_max=0.01)), 2)


_KERNEL_SCRIPT = """
import json, math, numpy as np
from tests.test_future import _filter_run, _warp_table
from sulpes.controllers.future_laws import WARP_GAINS, WARP_STATE, warp_step
dt = 1e-4
t = dt * np.arange(3000)
rng = np.random.default_rng(0)
x = np.column_stack([np.sin(t), np.cos(t)]) + rng.normal(0, 1e-4, (3000, 2))
out = _filter_run(x, np.column_stack([np.cos(t), -np.sin(t)]), dt, 5.0)
tab = _warp_table()
state = WARP_STATE.pack({"phase": 0.0, "rate": 1.0, "accel": 0.0, "started": 0.0}, 2)
o = [np.empty(2) for _ in range(3)]
g = WARP_GAINS.pack({"period_min": 3.0, "period_max": 8.0, "nominal_period": 5.0,
                     "time_constant": 1.0, "accel_max": 0.2, "step": tab.step}, 2)
for k in range(500):
    warp_step(g, state, tab.theta, tab.dtheta, tab.ddtheta, tab.rate_cap, 0.3, 1e-3, *o)
print(json.dumps([out[-1].tolist(), state[:, 0].tolist(), o[2].tolist()]))
"""


def test_kernels_give_the_same_numbers_without_jit() -> None:
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    runs = []
    for flag in ("0", "1"):
        env = {**os.environ, "NUMBA_DISABLE_JIT": flag}
        done = subprocess.run([sys.executable, "-c", _KERNEL_SCRIPT], cwd=root, env=env,
                              capture_output=True, text=True, check=True)
        runs.append(json.loads(done.stdout.strip().splitlines()[-1]))
    for a, b in zip(runs[0], runs[1], strict=True):
        np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-15)


def test_study_short_writes_the_schema(tmp_path) -> None:
    from sulpes.commands.cli import main
    from sulpes.future.study import FUTURE_KEYS

    out = tmp_path / "fw"
    status = main(["study", "future-work", "--short", "--out", str(out), "--quiet"])
    verdicts = json.loads((out / "details.json").read_text())["verdicts"]
    assert verdicts and all(set(v) == {"target", "met", "measured"} for v in verdicts)
    # the exit status tells whether every target was met (0) or one was missed (1)
    assert status == (0 if all(v["met"] for v in verdicts) else 1)
    document = json.loads((out / "future.json").read_text())
    assert set(document) == set(FUTURE_KEYS)
    for section, keys in FUTURE_KEYS.items():
        assert set(document[section]) == set(keys), section
    timing = document["timing"]
    rows, cols = len(timing["control_period_s"]), len(timing["delay_s"])
    for key in ("paper_holds", "variant_holds"):
        assert len(timing[key]) == rows and all(len(r) == cols for r in timing[key])
        assert all(isinstance(v, bool) for r in timing[key] for v in r)
    assert len(document["noise"]["robust_input_std"]) == 2
    report = (out / "report.md").read_text()
    assert "## Verdicts" in report and "Timing: the variant holds" in report
    # refuses to overwrite what exists
    before = (out / "future.json").read_text()
    assert main(["study", "future-work", "--short", "--out", str(out), "--quiet"]) == 2
    assert (out / "future.json").read_text() == before


def test_run_config_takes_control_period_and_measurement_delay() -> None:
    from sulpes.studies.config import parse_config

    config = parse_config({"run": {"control_period": 1e-3, "measurement_delay": 2e-3}})
    assert config.scenario.control_period == 1e-3
    assert config.scenario.measurement_delay == 2e-3
    assert parse_config({}).scenario.control_period is None
    with pytest.raises(ConfigError, match="control_period"):
        parse_config({"run": {"control_period": 1.0}})  # seconds given as ms
    with pytest.raises(ConfigError, match="measurement_delay"):
        parse_config({"run": {"measurement_delay": -1e-3}})


# ------------------------------------------------------- the study's windows and verdicts
def _laps(shares: list[float], abilities: list[float]) -> dict[str, np.ndarray]:
    return {"lap": np.arange(1, len(shares) + 1), "share": np.asarray(shares),
            "ability": np.asarray(abilities)}


def test_lap_windows_are_whole_laps_of_the_phase() -> None:
    from sulpes.future.study import lap_windows

    t = 1e-3 * np.arange(12000)  # 12 s at 1 kHz: laps 0 and 1 of 5 s are whole, lap 2 is not
    laps = lap_windows(t, 5.0)
    assert [k for k, _ in laps] == [1]
    assert np.sum(laps[0][1]) == 5000 and t[laps[0][1]][0] == 5.0
    t = 1e-3 * np.arange(15000)  # the last sample stands for one period: 3 whole laps
    assert [k for k, _ in lap_windows(t, 5.0, first=0)] == [0, 1, 2]
    phase = 0.5 * t  # a warped phase at half speed: 7.5 s of phase, one whole lap
    assert [k for k, _ in lap_windows(phase, 5.0, first=0)] == [0]


def test_robot_share_and_effort_are_torque_fractions() -> None:
    from sulpes.future.study import patient_effort, robot_share

    record = {"robot": np.array([[3.0, 1.0], [-3.0, -1.0]]),
              "patient": np.array([[1.0, 0.0], [-1.0, 2.0]]),
              "voluntary": np.array([[1.0, 0.0], [1.0, 0.0]]),
              "need": np.array([[4.0, 1.0], [4.0, 1.0]])}
    everything = np.array([True, True])
    assert robot_share(record, everything) == pytest.approx(8.0 / 12.0)
    assert robot_share(record, np.array([True, False])) == pytest.approx(4.0 / 5.0)
    assert patient_effort(record, everything) == pytest.approx(2.0 / 10.0)


def test_the_baseline_fails_each_adaptation_verdict() -> None:
    from sulpes.future.study import beyond_verdict, share_verdict, speed_verdict

    # a session: weak, strong, strong, weak laps, with the baseline's shares drifting
    base = _laps([0.93, 0.95, 0.96, 0.97], [0.3, 0.8, 0.8, 0.3])
    adaptive = _laps([0.70, 0.40, 0.42, 0.75], [0.3, 0.8, 0.8, 0.3])
    assert beyond_verdict(adaptive, base)["met"]
    assert not beyond_verdict(base, base)["met"]  # the baseline against itself: nothing beyond
    flat = _laps([0.9, 0.9, 0.9, 0.9], [0.3, 0.8, 0.8, 0.3])
    assert not beyond_verdict(flat, flat)["met"]  # zero spread does not make zero enough
    assert not share_verdict(0.95, 0.95)[0] and share_verdict(0.4, 0.95)[0]
    t = np.linspace(0.0, 25.0, 2501)
    cal = 5.0
    constant = np.full_like(t, 5.0)  # UPPAC runs the task's own period
    assert not speed_verdict(t, constant, cal, 4.63, 8.0)["met"]
    # at 8 s only from the calibration, then down: the slow end is not reached by adaptation
    held = np.where(t < 12.0, 8.0, 4.6)
    v = speed_verdict(t, held, cal, 4.63, 8.0)
    assert not v["met"] and v["period_max_s"] == 4.6 and v["minimum_at_s"] == pytest.approx(12.0)
    # down to the limit and back to 8 s after calibration: reached by adaptation
    swing = np.interp(t, [0, 5, 12, 20, 25], [8.0, 8.0, 4.63, 8.0, 8.0])
    v = speed_verdict(t, swing, cal, 4.63, 8.0)
    assert v["met"] and v["period_min_s"] == pytest.approx(4.63, abs=1e-6)


def test_cue_stage_aims_the_acting_patient_at_the_trainers_cue() -> None:
    import pinocchio as pin

    from sulpes.future.setup import CueStage, need_tables, phase_table
    from sulpes.model.patient import ConstantActivity, Patient, PatientModel, Voluntary
    from sulpes.model.robot import load_robot, shipped_urdf
    from sulpes.studies.scenarios import case2, plant_times
    from sulpes.tasks import solve_joint_trajectory

    robot = load_robot(shipped_urdf("sulpes_arm.urdf"))
    sc = case2(0.02)
    traj = solve_joint_trajectory(robot, sc.task, plant_times(sc))
    table = phase_table(robot, sc.task, 0.3, look_ahead=0.1)
    trainer = Trainer(TrainerParams(assist=AssistParams(), speed=SpeedParams(period_max=8.0)), 2,
                      phase_table=table)
    model = PatientModel(base=Patient(activity=ConstantActivity(0.7)), voluntary=Voluntary(1.0))
    half = 2 * len(traj) - 1
    stage = CueStage(model, sc.dt, trainer, table, need_tables(robot, table), traj,
                     np.ones(half))
    ref = Reference(t=0.0, theta=np.zeros(2), dtheta=np.zeros(2), ddtheta=np.zeros(2))
    h = sc.dt
    for k in range(50):
        trainer.step(_measurement(k * h), ref, h)
    at = 49.5 * h
    theta, dtheta = np.array([0.1, 1.2]), np.array([0.2, -0.1])
    k = stage.index(at)
    cue, dcue = trainer.cue(at)
    theta_d, need = stage.intent(at, k)
    np.testing.assert_allclose(theta_d, cue, atol=1e-12)
    # τ_need of the cue: RNEA at θ_d(s), θ_d′ṡ, θ_d″ṡ² + θ_d′s̈ (tables linear in s: 1e-3 s grid)
    s, rate, accel = trainer.cue_phase(at)
    th, d1, d2 = (np.empty(2) for _ in range(3))
    table_sample(np.array([table.step]), table.theta, table.dtheta, table.ddtheta, s, th, d1, d2)
    data = robot.model.createData()
    exact = pin.rnea(robot.model, data, th, d1 * rate, d2 * rate * rate + d1 * accel)
    np.testing.assert_allclose(need, exact, rtol=1e-3, atol=1e-4)
    # (5) about the grid, which the plant evaluates, plus the stage's correction = (5) at the cue
    grid_theta = np.array(stage._grid[k])
    grid_dtheta = np.array(stage._dgrid[k])
    on_grid = model.base.torque(at, theta, dtheta, grid_theta, grid_dtheta)
    more = stage.extra(at, theta, dtheta)
    assert more is not None
    np.testing.assert_allclose(on_grid + more, model.base.torque(at, theta, dtheta, cue, dcue),
                               atol=1e-9)


def test_uppac_hw_holds_case_2_at_1_ms_with_a_period_of_delay() -> None:
    # SPEC case 2 (the paper's measurement noise) at a 1 ms control period with 1 ms of delay,
    # 20 s: the predictor's history once held the asked-for torques, whose TDE estimate grew
    # without bound while the drive saturated (inf − inf = NaN at 8.43 s); then B_a = 10 left
    # the K_a mode of the shoulder too lightly damped and the link-encoder noise rang it up
    # until z_1 left the funnel at 1.85 s.  Holds: finite, both constraint ratios < 1 against
    # the funnel and lens the controller enforces (the paper's), no guard, no saturation.
    import dataclasses

    from sulpes.future.measures import holds
    from sulpes.model.robot import load_robot
    from sulpes.studies.scenarios import case2, run_scenario

    robot = load_robot("sulpes_arm")
    scenario = dataclasses.replace(case2(20.0), control_period=1e-3, measurement_delay=1e-3)
    result = run_scenario(robot, scenario, "uppac_hw")
    assert np.all(np.isfinite(result.motor_torque_cmd))
    assert np.all(np.isfinite(result.diagnostics["F_hat"]))
    assert float(np.max(np.abs(result.diagnostics["F_hat"]))) < 1e4
    ok, info = holds(result, scenario)
    assert ok, info
    assert max(info["max_funnel_ratio"]) < 0.8 and max(info["max_velocity_ratio"]) < 0.95


def test_uppac_hw_holds_case_1_at_the_canopen_timing() -> None:
    # Over CANopen the I/O delay is one SYNC period: 2 ms at 500 Hz.  The constant-acceleration
    # link extrapolation left the elbow's K_a mode unstable there (funnel left at 0.06 s); the
    # link model θ̈_l = F_l + τ_s/M_jj and the B_a cap hold it.
    import dataclasses

    from sulpes.future.measures import holds
    from sulpes.model.robot import load_robot
    from sulpes.studies.scenarios import case1, run_scenario

    robot = load_robot("sulpes_arm")
    scenario = dataclasses.replace(case1(5.0), control_period=2e-3, measurement_delay=2e-3)
    ok, info = holds(run_scenario(robot, scenario, "uppac_hw"), scenario)
    assert ok, info
