from __future__ import annotations

import math

import numpy as np
import pytest

from sulpes.errors import ConfigError
from sulpes.patient import (
    ConstantActivity,
    Patient,
    PiecewiseLinearActivity,
    case2_activity,
    case2_tremor,
)


def test_patient_torque_is_spec_eq5():
    patient = Patient(activity=ConstantActivity(0.1))
    tau = patient.torque(0.0, np.array([0.1, 0.2]), np.array([0.0, 1.0]),
                         np.array([0.2, 0.2]), np.array([0.5, 0.0]))
    np.testing.assert_allclose(tau, 0.1 * np.array([85 * 0.1 + 15 * 0.5, 85 * 0.0 - 15 * 1.0]))


def test_case2_schedule_and_tremor():
    kp = case2_activity()
    assert [kp(t) for t in (0, 4.9, 5, 10, 15, 20, 25, 30)] == pytest.approx(
        [0.1, 0.1, 0.1, 0.55, 1.0, 0.55, 0.1, 0.1])
    tremor = case2_tremor()
    np.testing.assert_allclose(tremor(0.3), [0.15 * math.sin(3.0), 0.05 * math.cos(3.0)])
    patient = Patient(activity=kp, tremor=tremor)
    zero = np.zeros(2)
    np.testing.assert_allclose(patient.torque(0.3, zero, zero, zero, zero), tremor(0.3))


def test_user_schedule_is_any_callable():
    patient = Patient(activity=lambda t: 0.5 if t > 1 else 0.0)
    x = np.array([0.1, 0.1])
    assert np.all(patient.torque(0.5, x, x, x + 1, x) == 0)
    assert np.all(patient.torque(2.0, x, x, x + 1, x) > 0)


@pytest.mark.parametrize("build", [
    lambda: ConstantActivity(1.5),
    lambda: PiecewiseLinearActivity((0.0, 0.0), (0.1, 0.2)),
    lambda: Patient(stiffness=(85.0,), damping=(15.0, 15.0)),
    lambda: Patient(stiffness=(85.0, float("nan"))),
])
def test_bad_patient_parameters(build):
    with pytest.raises(ConfigError):
        build()
