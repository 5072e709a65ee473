"""uppac_hw's own limits (LimitParams); its campaign rows are in test_faults.py."""

from __future__ import annotations

import math

import numpy as np
import pytest

import sulpes.future  # noqa: F401  (registers uppac_hw)
from sulpes.controllers import LimitParams
from sulpes.errors import ConfigError
from sulpes.future.setup import make_trainer
from sulpes.studies.scenarios import case1, run_scenario


@pytest.mark.parametrize("kwargs", [{"torque_limit": 0.0}, {"torque_limit": math.nan},
                                    {"torque_limit": [[1.0]]}, {"start_time": -0.1},
                                    {"start_time": math.inf}])
def test_bad_limits_are_refused(kwargs):
    with pytest.raises(ConfigError):
        LimitParams(**kwargs)


def test_uppac_hw_command_stays_inside_the_drive_limit(arm):
    # A 0.05 rad bias asks the bare law for several times the limit; the limit inside the
    # law keeps the command at the drive's limit at most (I2 on the command).
    scenario = case1(0.4)
    trainer = make_trainer("uppac_hw", scenario, arm.nq, robot=arm)
    from sulpes.safety import Fault, FaultInjector

    faults = FaultInjector((Fault("bias", 0.2, 0.0, "theta_motor", 0, 0.05),), arm.nq,
                           scenario.dt)
    result = run_scenario(arm, scenario, trainer, faults=faults)
    limit = np.asarray(arm.torque_limit, dtype=float)
    assert np.all(np.abs(result.motor_torque_cmd) <= limit + 1e-12)
    asked = result.diagnostics["motor_torque_law"]
    assert np.max(np.abs(asked[:, 0])) > 0.1 * limit[0]  # the law did move the motor


def test_uppac_hw_without_the_robot_has_no_limits():
    trainer = make_trainer("uppac_hw", case1(1.0), 2)
    assert trainer.params.limits is None


def test_start_at_the_admittance_balance_removes_the_reference_jump(arm):
    # A −30 % spring: the measured deflection reads K_sΔθ(0) = 1.43 τ_s(0) in the nominal model;
    # without the balance the motor reference starts 1.67 rad/s away from the motor (beyond
    # the lens's 1.5 rad/s), with it at the motor's own speed.
    import dataclasses

    from sulpes.controllers import Trainer
    from sulpes.safety.faults import perturbed_robot

    plant = perturbed_robot(arm, stiffness_scale=0.7)
    scenario = case1(0.01)
    gaps = {}
    for start_time in (0.0, 0.5):
        hw = make_trainer("uppac_hw", scenario, arm.nq, robot=arm)
        params = dataclasses.replace(hw.params, limits=dataclasses.replace(
            hw.params.limits, start_time=start_time))
        result = run_scenario(plant, scenario, Trainer(params, arm.nq))
        gaps[start_time] = float(abs(result.diagnostics["dtheta_r"][0, 0]
                                     - result.meas_dtheta_motor[0, 0]))
    assert gaps[0.0] > 1.0
    assert gaps[0.5] < 1e-6
