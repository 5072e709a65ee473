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


def test_compare_draws_the_metrics_z1_and_a_run_without_a_reference(tmp_path, monkeypatch):
    """``sulpes compare`` overlays the z₁ that the metrics take (the true state,
    :func:`true_motor_error`; with case 2's sensor noise it differs from θ_m − θ_r), and a
    run whose controller logged no motor reference is a row of the table with nothing drawn
    for z₁."""
    import shutil

    import matplotlib.axes

    from sulpes.commands.cli import main as cli
    from sulpes.sim.result import SimulationResult
    from sulpes.studies import compare as compare_module
    from sulpes.studies.metrics import true_motor_error

    for name in ("uppac", "pd"):
        assert cli(["run", "--controller", name, "--case", "2", "--duration", "0.05",
                    "--log-every", "1", "--out", str(tmp_path / name), "--quiet"]) == 0
    shutil.copytree(tmp_path / "pd", tmp_path / "bare")
    bare = SimulationResult.load(tmp_path / "bare" / "result.npz")
    for key in ("theta_r", "deflection"):
        bare.diagnostics.pop(key, None)
    bare.save(tmp_path / "bare" / "result.npz", overwrite=True)
    drawn: list[np.ndarray] = []
    original = matplotlib.axes.Axes.plot

    def plot(self, *args, **kwargs):  # type: ignore[no-untyped-def]
        drawn.append(np.asarray(args[1]))
        return original(self, *args, **kwargs)

    monkeypatch.setattr(matplotlib.axes.Axes, "plot", plot)
    folders = [tmp_path / "uppac", tmp_path / "pd", tmp_path / "bare"]
    table, path = compare_module.compare_runs(folders, tmp_path / "compare.png")
    assert path is not None and path.is_file() and table.count("\n") >= 4
    for k, name in enumerate(("uppac", "pd")):  # per run: z₁ of each joint, the end point
        run = SimulationResult.load(tmp_path / name / "result.npz")
        step = max(len(run.t) // 5000, 1)
        for j in range(2):
            np.testing.assert_array_equal(drawn[3 * k + j], true_motor_error(run)[::step, j])
    assert np.all(np.isnan(drawn[6])) and np.all(np.isnan(drawn[7]))
