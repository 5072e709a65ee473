"""One recipe for a run's start (sulpes.sim.setup): the reference on the plant grid, the droop
equilibrium with the outer loop's K_a and the scenario's ε_0, and the plant setup the hardware
sim backend takes instead of a whole scenario."""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np
import pytest

from sulpes.controllers import AdmittanceParams
from sulpes.errors import ConfigError
from sulpes.hw.sim import SimDrive, sim_plant
from sulpes.model.plant import PlantState, SensorNoise
from sulpes.sim.setup import PlantSetup, droop_start, plant_grid, plant_setup, run_reference
from sulpes.studies.scenarios import case1, run_scenario


@pytest.fixture(scope="module")
def scenario() -> Any:
    return dataclasses.replace(case1(0.05), initial_offset=(0.004, -0.002),
                               admittance=AdmittanceParams(impedance_stiffness=2000.0),
                               noise=SensorNoise.case2(), seed=11)


def test_run_scenario_starts_where_the_recipe_says(arm: Any, scenario: Any) -> None:
    trajectory = run_reference(arm, scenario)
    setup = plant_setup(arm, scenario, trajectory)
    result = run_scenario(arm, scenario, "pd", trajectory=trajectory)
    start = result.metadata["initial_state"]
    for key, value in dataclasses.asdict(setup.initial_state).items():
        assert np.array_equal(np.asarray(start[key]), value), key
    assert result.metadata["seed"] == setup.seed == 11
    # K_a and ε_0 are the scenario's: the link droops G/K_a below θ_d, offset by ε_0.
    g = arm.gravity_torque(trajectory.theta[0])
    np.testing.assert_allclose(setup.initial_state.theta_link,
                               trajectory.theta[0] - g / 2000.0 + np.array([0.004, -0.002]),
                               rtol=0, atol=1e-15)
    assert np.array_equal(droop_start(arm, scenario, trajectory).theta_motor,
                          setup.initial_state.theta_motor)


def test_the_grid_from_t0_holds_the_numbers_of_the_grid_from_0() -> None:
    whole = plant_grid(1.0, 1e-4)
    assert np.array_equal(plant_grid(0.5, 1e-4, t0=0.5), whole[5000:])
    assert whole[-1] == pytest.approx(1.0) and len(whole) == 10001


def test_the_sim_backend_takes_a_plant_setup(arm: Any, scenario: Any) -> None:
    trajectory = run_reference(arm, scenario)
    with pytest.raises(ConfigError, match="PlantSetup"):
        SimDrive(arm, scenario, trajectory)
    given = PlantState(theta_link=np.array([0.1, 0.2]), dtheta_link=np.zeros(2),
                       theta_motor=np.array([0.1, 0.2]), dtheta_motor=np.zeros(2))
    setup = plant_setup(arm, scenario, trajectory, initial_state=given)
    assert isinstance(setup, PlantSetup) and setup.initial_state is given
    plant = sim_plant(arm, setup, trajectory, scenario.dt)
    assert np.array_equal(plant.true_state().theta_link, given.theta_link)
    with pytest.raises(ConfigError, match="plant grid"):
        sim_plant(arm, setup, trajectory, 5e-4)
