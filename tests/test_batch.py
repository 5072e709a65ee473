"""A batch advances its runs in lockstep and gives each run's numbers alone."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from sulpes.controllers import Uppac, UppacParams
from sulpes.errors import ConfigError
from sulpes.model.plant import SensorNoise, droop_equilibrium
from sulpes.sim.batch import BatchRun, simulate_batch
from sulpes.studies.scenarios import case1, make_controller, plant_times, run_scenario
from sulpes.tasks import solve_joint_trajectory
from tests.test_loop import HandWrittenPD


@pytest.mark.parametrize("name", ["uppac", "nnsmc", "blftc", "pd"])
def test_a_batched_run_equals_the_same_run_alone(arm, name):
    base = dataclasses.replace(case1(0.3), noise=SensorNoise.case2())
    trajectory = solve_joint_trajectory(arm, base.task, plant_times(base))
    start = droop_equilibrium(arm, trajectory.reference(0))
    variants = [
        dataclasses.replace(base, seed=1),
        dataclasses.replace(base, seed=2, initial_offset=(0.01, -0.01)),  # guards, saturation
        dataclasses.replace(base, seed=3, admittance=dataclasses.replace(
            base.admittance, impedance_stiffness=2000.0)),
    ]
    alone = [run_scenario(arm, s, name, trajectory=trajectory) for s in variants]
    runs = [BatchRun(make_controller(s, name, 2), task=s.task, patient=s.patient,
                     initial_state=droop_equilibrium(
                         arm, trajectory.reference(0),
                         impedance_stiffness=s.admittance.impedance_stiffness,
                         offset=np.asarray(s.initial_offset, dtype=float)),
                     noise=s.noise, seed=s.seed, trajectory=trajectory) for s in variants]
    assert runs[0].initial_state is not None and np.allclose(
        runs[0].initial_state.theta_link, start.theta_link)
    batch = simulate_batch(arm, runs, duration=0.3)
    for a, b in zip(alone, batch, strict=True):
        for signal in ("theta_link", "theta_motor", "dtheta_motor", "motor_torque_cmd",
                       "motor_torque", "meas_theta_motor", "assist_torque_ref"):
            np.testing.assert_allclose(getattr(b, signal), getattr(a, signal), rtol=0,
                                       atol=1e-9, err_msg=signal)
        np.testing.assert_allclose(b.diagnostics["z1"], a.diagnostics["z1"], rtol=0, atol=1e-9)
        assert b.metadata["batch"]["runs"] == 3
    # The runs really differ (otherwise equality would prove little).
    assert not np.allclose(batch[0].motor_torque, batch[1].motor_torque)


def test_a_batch_refuses_what_it_cannot_step_together(arm):
    scenario = case1(0.01)
    with pytest.raises(ConfigError, match="compiled controllers"):
        simulate_batch(arm, [BatchRun(HandWrittenPD())], duration=0.01)
    with pytest.raises(ConfigError, match="one controller class"):
        simulate_batch(arm, [BatchRun(make_controller(scenario, "uppac", 2)),
                             BatchRun(make_controller(scenario, "pd", 2))], duration=0.01)
    with pytest.raises(ConfigError, match="cannot share a batch"):
        simulate_batch(arm, [BatchRun(Uppac(UppacParams(), 2)),
                             BatchRun(Uppac(UppacParams(rbf_nodes=7), 2))], duration=0.01)
    with pytest.raises(ConfigError, match="at least one run"):
        simulate_batch(arm, [], duration=0.01)


def test_a_single_run_views_its_log_and_a_batch_run_owns_its_columns(arm):
    # A single run's signals are views of the log allocated for it (no copy of ~100 MB per
    # 20 s run); a batch's run is copied out, so it does not keep the other runs alive.
    scenario = case1(0.05)
    trajectory = solve_joint_trajectory(arm, scenario.task, plant_times(scenario))
    alone = run_scenario(arm, scenario, "uppac", trajectory=trajectory)
    assert alone.theta_link.flags.c_contiguous and not alone.theta_link.flags.owndata
    assert alone.theta_link.base is alone.motor_torque_cmd.base is alone.diagnostics["z1"].base
    runs = [BatchRun(make_controller(scenario, "uppac", 2), seed=s, trajectory=trajectory)
            for s in (1, 2)]
    first, second = simulate_batch(arm, runs, duration=0.05)
    assert first.theta_link.flags.owndata and second.motor_torque_cmd.flags.owndata
    np.testing.assert_array_equal(first.theta_link, alone.theta_link)


@pytest.mark.parametrize("name", ["uppac", "nnsmc"])
def test_controllers_that_have_run_share_a_batch_and_keep_their_scratch(arm, name):
    """A law's scratch (its RBF inputs and features: :data:`~sulpes.controllers.base.SCRATCH`)
    holds the last call's numbers, which differ from run to run; runs still share a batch, the
    batch steps its own scratch, and a controller's scratch is not the batch's."""
    from sulpes.sim.batch import batch_key
    from sulpes.sim.loop_setup import stack_kernel_args

    scenario = case1(0.05)
    trajectory = solve_joint_trajectory(arm, scenario.task, plant_times(scenario))
    used = make_controller(scenario, name, 2)
    run_scenario(arm, scenario, used, trajectory=trajectory)  # its scratch now holds numbers
    fresh = make_controller(scenario, name, 2)
    scratch = used.kernel_args[-1]
    scratch[:] = 7.0  # other numbers than the fresh controller's (a call leaves its own)
    assert batch_key(arm, used, None) == batch_key(arm, fresh, None)  # type: ignore[arg-type]
    stacked = stack_kernel_args([used, fresh])
    assert stacked[-1] is not scratch and not np.any(stacked[-1])
    alone = run_scenario(arm, scenario, make_controller(scenario, name, 2), trajectory=trajectory)
    batch = simulate_batch(arm, [BatchRun(used, trajectory=trajectory, task=scenario.task),
                                 BatchRun(fresh, trajectory=trajectory, task=scenario.task)],
                           duration=0.05)
    for result in batch:
        np.testing.assert_allclose(result.motor_torque_cmd, alone.motor_torque_cmd, rtol=0,
                                   atol=1e-9)
