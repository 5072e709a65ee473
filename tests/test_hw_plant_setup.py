"""The drive emulator takes its plant as the sim backend does: a
:class:`~sulpes.sim.setup.PlantSetup` (``plant_setup``, run_scenario's start); a whole scenario
is refused with a typed error, in this process and before a child process is spawned; and its
plant starts where ``SimDrive``'s does."""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np
import pytest

pytest.importorskip("canopen", reason="the hw extra: pip install 'sulpes[hw]'")

from sulpes.errors import ConfigError
from sulpes.hw.cia402 import DriveParams
from sulpes.hw.emulator import DriveEmulator
from sulpes.hw.emulator_process import EmulatorProcess
from sulpes.hw.sim import SimDrive
from sulpes.sim.setup import plant_setup
from sulpes.studies.scenarios import case2, plant_times
from sulpes.tasks import solve_joint_trajectory


@pytest.fixture(scope="module")
def plant(arm: Any) -> dict[str, Any]:
    scenario = dataclasses.replace(case2(0.05), dt=5e-4, initial_offset=(0.01, -0.02))
    trajectory = solve_joint_trajectory(arm, scenario.task, plant_times(scenario))
    return {"scenario": scenario, "trajectory": trajectory,
            "setup": plant_setup(arm, scenario, trajectory)}


def test_the_emulator_refuses_a_scenario(arm: Any, plant: dict[str, Any]) -> None:
    with pytest.raises(ConfigError, match="DriveEmulator takes a PlantSetup"):
        DriveEmulator(arm, plant["scenario"], plant["trajectory"])
    params = DriveParams(torque_limit=tuple(arm.torque_limit.tolist()))
    with pytest.raises(ConfigError, match="EmulatorProcess takes a PlantSetup"):
        EmulatorProcess(arm, plant["scenario"], plant["trajectory"], plant_dt=5e-4,
                        params=params)


def test_the_emulator_and_the_sim_backend_start_the_same_plant(arm: Any,
                                                               plant: dict[str, Any]) -> None:
    emulator = DriveEmulator(arm, plant["setup"], plant["trajectory"])  # not started: no bus
    drive = SimDrive(arm, plant["setup"], plant["trajectory"])
    drive.open(1e-3)
    ours, theirs = emulator.plant.true_state(), drive.true_state()
    start = plant["setup"].initial_state
    for name in ("theta_link", "dtheta_link", "theta_motor", "dtheta_motor"):
        np.testing.assert_array_equal(getattr(ours, name), getattr(theirs, name), err_msg=name)
        np.testing.assert_array_equal(getattr(ours, name), getattr(start, name), err_msg=name)
    # the case-2 patient and noise came with the setup: the offset start is not the reference
    assert not np.allclose(start.theta_link, plant["trajectory"].theta[0])
    m1, m2 = emulator.plant.measure(), drive._plant().measure()
    np.testing.assert_array_equal(m1.theta_link, m2.theta_link)
