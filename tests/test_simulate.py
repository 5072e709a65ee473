"""The closed loop and its result file."""

from __future__ import annotations

import numpy as np
import pytest

from sulpes.controllers import MotorPD, MotorPDParams
from sulpes.errors import ConfigError, ResultFileError, TimeStepError
from sulpes.model.patient import Patient
from sulpes.sim.loop import simulate
from sulpes.sim.result import SimulationResult


@pytest.fixture(scope="module")
def pd_run(arm):
    return simulate(arm, MotorPD(MotorPDParams(), 2), duration=0.5, seed=3)


def test_closed_loop_tracks_the_circle(pd_run):
    r = pd_run
    assert r.t.shape == (5000,) and r.theta_link.shape == (5000, 2)
    for name in ("theta_link", "motor_torque", "spring_torque", "assist_torque_ref", "p_endpoint"):
        assert np.all(np.isfinite(getattr(r, name))), name
    # The start is an equilibrium: no initial torque step and a small motor error throughout.
    assert np.max(np.abs(r.diagnostics["z1"])) < 5e-3
    assert np.max(np.abs(r.endpoint_error)) < 5e-3
    np.testing.assert_allclose(r.spring_torque[0], r.assist_torque_ref[0], atol=1e-9)
    assert np.std(r.motor_torque[:, 0]) > 0.01  # the arm is really being driven


def test_true_and_measured_states_agree_without_noise(pd_run):
    np.testing.assert_array_equal(pd_run.theta_motor, pd_run.meas_theta_motor)
    np.testing.assert_allclose(pd_run.spring_torque, pd_run.meas_spring_torque, atol=1e-12)


def test_result_round_trip(pd_run, tmp_path):
    path = pd_run.save(tmp_path / "run.npz")
    back = SimulationResult.load(path)
    np.testing.assert_array_equal(back.theta_link, pd_run.theta_link)
    np.testing.assert_array_equal(back.diagnostics["z1"], pd_run.diagnostics["z1"])
    assert back.metadata == {**pd_run.metadata, "storage": "float64"}
    assert back.metadata["seed"] == 3
    assert back.metadata["versions"]["pin"]
    assert back.metadata["controller"]["name"] == "pd"
    with pytest.raises(ResultFileError, match="exists"):
        pd_run.save(path)
    pd_run.save(path, overwrite=True)


def test_loading_a_foreign_file_fails_clearly(tmp_path):
    path = tmp_path / "x.npz"
    np.savez(path, a=np.zeros(3))
    with pytest.raises(ResultFileError, match="not a readable sulpes result"):
        SimulationResult.load(path)


def test_same_seed_same_log_with_noise(arm):
    from sulpes.model.plant import SensorNoise

    def run(seed):
        return simulate(arm, MotorPD(MotorPDParams(), 2), duration=0.05, noise=SensorNoise.case2(),
                        seed=seed)

    a, b, c = run(1), run(1), run(2)
    np.testing.assert_array_equal(a.motor_torque, b.motor_torque)
    assert not np.array_equal(a.motor_torque, c.motor_torque)


def test_slower_controller_period_holds_the_command(arm):
    r = simulate(arm, MotorPD(MotorPDParams(), 2), duration=0.02, control_period=5e-4)
    assert r.t.shape == (40,)
    np.testing.assert_allclose(np.diff(r.t), 5e-4)
    assert r.metadata["control_period_s"] == 5e-4


@pytest.mark.parametrize(("kwargs", "match"), [
    ({"duration": 0.0}, "duration"),
    ({"duration": -1.0}, "duration"),
    ({"plant_dt": 0.0}, "plant_dt"),
    ({"control_period": 1.5e-4}, "control_period: must be a whole, positive multiple"),
    ({"duration": 0.01005}, "duration: must be a whole"),
])
def test_bad_timing_is_rejected(arm, kwargs, match):
    with pytest.raises(TimeStepError, match=match):
        simulate(arm, MotorPD(MotorPDParams(), 2), **{"duration": 0.01, **kwargs})


def test_patient_must_fit_the_robot(arm):
    with pytest.raises(ConfigError, match="patient"):
        simulate(arm, MotorPD(MotorPDParams(), 2), duration=0.01,
                 patient=Patient(stiffness=(1.0, 1.0, 1.0), damping=(1.0, 1.0, 1.0)))
