"""The compiled fast path gives the readable path's results."""

from __future__ import annotations

import numpy as np
import pytest

from sulpes.fast import FAST_CONTROLLERS, run_fast
from sulpes.metrics import compute_metrics
from sulpes.scenarios import case1, case2, plant_times, run_scenario
from sulpes.task import solve_joint_trajectory

SIGNALS = ("theta_link", "dtheta_link", "theta_motor", "dtheta_motor", "meas_theta_motor",
           "meas_spring_torque", "motor_torque_cmd", "motor_torque", "assist_torque_ref",
           "patient_torque", "spring_torque", "p_endpoint")


@pytest.fixture(scope="module")
def case1_1s(arm):
    scenario = case1(duration=1.0)
    return scenario, solve_joint_trajectory(arm, scenario.task, plant_times(scenario))


@pytest.mark.parametrize("name", FAST_CONTROLLERS)
def test_fast_equals_readable_over_one_second(arm, case1_1s, name):
    scenario, trajectory = case1_1s
    fast = run_fast(arm, scenario, name, trajectory)
    readable = run_scenario(arm, scenario, name, trajectory=trajectory)
    for signal in SIGNALS:
        np.testing.assert_allclose(getattr(fast, signal), getattr(readable, signal), rtol=0,
                                   atol=1e-9, err_msg=signal)
    for key, value in fast.diagnostics.items():
        np.testing.assert_allclose(value, readable.diagnostics[key], rtol=1e-6, atol=1e-8,
                                   err_msg=key)
    a, b = compute_metrics(fast, scenario), compute_metrics(readable, scenario)
    np.testing.assert_allclose(a["motor_error_mae"], b["motor_error_mae"], rtol=1e-6)
    assert a["guard_events"] == b["guard_events"]


def test_fast_path_with_noise_tremor_and_schedule(arm):
    scenario = case2(duration=0.3)
    trajectory = solve_joint_trajectory(arm, scenario.task, plant_times(scenario))
    fast = run_fast(arm, scenario, "uppac", trajectory)
    readable = run_scenario(arm, scenario, "uppac", trajectory=trajectory)
    np.testing.assert_array_equal(fast.meas_theta_motor - fast.theta_motor,
                                  readable.meas_theta_motor - readable.theta_motor)
    for signal in ("theta_link", "theta_motor", "motor_torque", "patient_torque"):
        np.testing.assert_allclose(getattr(fast, signal), getattr(readable, signal), rtol=0,
                                   atol=1e-7, err_msg=signal)


def test_fast_path_rejects_what_it_does_not_run(arm):
    from sulpes.errors import ConfigError

    with pytest.raises(ConfigError, match="fast path runs"):
        run_fast(arm, case1(duration=0.01), "pd")


@pytest.mark.parametrize("name", FAST_CONTROLLERS)
def test_fast_controller_object_matches_the_readable_one(arm, name):
    from sulpes.fast import FastController
    from sulpes.scenarios import make_controller

    scenario = case1(duration=0.05)
    log = run_scenario(arm, scenario, "pd")
    readable = make_controller(scenario, name, 2)
    fast = FastController(make_controller(scenario, name, 2), 1e-4)
    from sulpes.signals import Measurement, Reference

    for k in range(len(log.t)):
        m = Measurement(float(log.t[k]), log.theta_motor[k], log.dtheta_motor[k],
                        log.theta_link[k], log.dtheta_link[k], log.spring_torque[k],
                        log.motor_torque[k - 1] if k else np.zeros(2))
        r = Reference(float(log.t[k]), log.theta_d[k], log.dtheta_d[k], log.ddtheta_d[k])
        a, b = readable.step(m, r, 1e-4), fast.step(m, r, 1e-4)
        np.testing.assert_allclose(b.motor_torque, a.motor_torque, rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(b.assist_torque_ref, a.assist_torque_ref, rtol=1e-12)
