"""SPEC §13 metrics computed from a result, and their constraint ratios."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

from sulpes.studies.metrics import METRIC_KEYS, compute_metrics, signals_for_metrics
from sulpes.studies.scenarios import case1, run_scenario


@pytest.fixture(scope="module")
def short_run(arm):
    scenario = case1(duration=2.5)
    return run_scenario(arm, scenario, "nnsmc"), scenario


def test_metric_definitions(short_run):
    result, scenario = short_run
    m = compute_metrics(result, scenario)
    z1 = result.theta_motor - result.diagnostics["theta_r"]
    np.testing.assert_allclose(m["motor_error_mae"], np.mean(np.abs(z1), axis=0))
    np.testing.assert_allclose(m["motor_error_std"], np.std(z1, axis=0))
    np.testing.assert_allclose(m["input_std"], np.std(result.motor_torque, axis=0))
    np.testing.assert_allclose(m["input_rate_std"],
                               np.std(np.diff(result.motor_torque, axis=0) / 1e-4, axis=0))
    ep = (result.p_desired - result.p_endpoint)[:, [0, 2]]  # world x and z are the plane's x, y
    np.testing.assert_allclose(m["endpoint_error_mae"], np.mean(np.abs(ep), axis=0))
    # With exact sensors τ_r on the true state is the controller's τ_r.
    np.testing.assert_allclose(m["torque_error_mae"],
                               np.mean(np.abs(result.assist_torque_ref - result.spring_torque), axis=0),
                               rtol=1e-9)
    steady = result.t > 2.0
    np.testing.assert_allclose(m["steady"]["motor_error_mae"], np.mean(np.abs(z1[steady]), axis=0))
    assert set(METRIC_KEYS) <= set(m) and set(METRIC_KEYS) <= set(m["steady"])
    json.dumps(m, allow_nan=False)


def test_constraint_ratios_see_a_violation(short_run):
    result, scenario = short_run
    broken = dataclasses.replace(result, theta_motor=result.theta_motor.copy(),
                                 dtheta_motor=result.dtheta_motor.copy())
    broken.theta_motor[100, 0] += 0.02          # outside the 0.01 rad funnel, and the lens
    broken.dtheta_motor[200, 1] = 5.0            # faster than μ_a = 1 rad/s
    m = compute_metrics(broken, scenario)
    assert m["max_funnel_ratio"][0] > 1 and m["funnel_violations"][0] == 1
    assert m["max_velocity_ratio"][0] is None    # the lens closed there: ratio infinite
    assert m["max_velocity_ratio"][1] > 4 and m["velocity_violations"] == [1, 1]
    signals = signals_for_metrics(broken, scenario)
    assert np.isinf(signals["velocity_ratio"][100, 0])
    json.dumps(m, allow_nan=False)


def test_true_motor_error_takes_the_logged_deflection_first(short_run):
    """z_1 on the true state: θ_m − (θ_l + Δθ), with the controller's own Δθ when it logs one
    (a trainer, whose inner UPPAC sees filtered angles), else θ_r minus the link angle it got."""
    from sulpes.errors import ConfigError
    from sulpes.studies.metrics import true_motor_error

    result, _ = short_run
    measured = result.diagnostics["theta_r"] - result.meas_theta_link
    np.testing.assert_array_equal(true_motor_error(result),
                                  result.theta_motor - (result.theta_link + measured))
    logged = dataclasses.replace(result, diagnostics={**result.diagnostics,
                                                      "deflection": measured + 1e-3})
    np.testing.assert_allclose(true_motor_error(logged), true_motor_error(result) - 1e-3,
                               rtol=0, atol=1e-12)
    bare = dataclasses.replace(result, diagnostics={})
    with pytest.raises(ConfigError, match="logged no motor reference theta_r"):
        true_motor_error(bare)
