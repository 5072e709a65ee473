"""The timing over CANopen with SYNC actuation: what the drive samples and when a target acts,
and what the trainer's predictor is told of it.

A drive in cyclic synchronous torque mode samples its sensors at SYNC k and makes the targets
received before it active from SYNC k: the command computed from the sample of SYNC k acts from
SYNC k+1, one period after its sample, and the torque actual value (0x6077) at SYNC k is the
one that acted from SYNC k-1, the command of SYNC k-2.  The emulator steps its plant in whole
steps h, so the SYNC's sample and its switch of targets are one plant-step boundary; these tests
pin that they are the same one, that a late first SYNC does not move it, and that uppac_hw holds
case 1 at 500 Hz with the report where the drive puts it.
"""

from __future__ import annotations

import dataclasses
import time
import uuid
from typing import Any

import numpy as np
import pytest

canopen = pytest.importorskip("canopen", reason="the hw extra: pip install 'sulpes[hw]'")

import sulpes.future  # noqa: E402, F401  (registers uppac_hw)
from sulpes.controllers.funnels import Funnel, Lens  # noqa: E402
from sulpes.hw.canopen_drive import CanopenDrive  # noqa: E402
from sulpes.hw.cia402 import DriveParams  # noqa: E402
from sulpes.hw.emulator import DriveEmulator  # noqa: E402
from sulpes.hw.run import reference_for  # noqa: E402
from sulpes.hw.sim import sim_plant  # noqa: E402
from sulpes.model.robot import load_robot, shipped_urdf  # noqa: E402
from sulpes.signals import Measurement, Reference  # noqa: E402
from sulpes.sim.setup import plant_setup  # noqa: E402
from sulpes.studies.scenarios import case1, make_controller  # noqa: E402

H = 5e-4
T = 10e-3
"""The master's period in the bus tests: long enough that no read times out on a loaded machine
(the emulator runs on a fake clock, so the physics does not depend on it)."""
SETTLE = 0.02
"""Real time left to the emulator's firmware thread to catch up with the fake clock [s]."""


@pytest.fixture(scope="module")
def setup() -> dict[str, Any]:
    robot = load_robot(shipped_urdf("sulpes_arm.urdf"))
    scenario = case1(1.0)
    trajectory = reference_for(robot, scenario, 1.0, H)
    return {"robot": robot, "scenario": scenario, "trajectory": trajectory,
            "plant": plant_setup(robot, scenario, trajectory)}


@pytest.fixture
def bus(setup: dict[str, Any]) -> Any:
    """An emulator on a fake clock and an enabled master: ``(emulator, drive, clock)``, where
    ``clock[0]`` is the drive time the emulator sees."""
    clock = [0.0]
    robot = setup["robot"]
    emulator = DriveEmulator(robot, setup["plant"], setup["trajectory"],
                             channel=f"timing-{uuid.uuid4().hex[:8]}", plant_dt=H,
                             params=DriveParams(torque_limit=tuple(robot.torque_limit)),
                             clock=lambda: clock[0]).start()
    drive = CanopenDrive(robot.nq, channel=emulator.channel, read_timeout=5.0)
    try:
        drive.open(T)
        drive.enable(time.perf_counter())
        yield emulator, drive, clock
    finally:
        drive.close()
        emulator.stop()


def _sync_at(bus: Any, t: float, target: np.ndarray | None = None) -> Measurement:
    """Let the firmware run up to drive time ``t``, send a SYNC there and the next target."""
    emulator, drive, clock = bus
    clock[0] = t
    time.sleep(SETTLE)
    m = drive.read()
    drive.write(np.zeros(emulator.n) if target is None else target)
    return m


def test_a_sync_reports_the_state_from_which_its_targets_act(bus: Any) -> None:
    """The sample of a SYNC is the plant's state where the targets it makes active begin: the
    firmware does not run the step that holds the SYNC with the old torque before the SYNC
    comes (it did: the sample was then a step older than the switch, and at 500 Hz the targets
    acted 2.5 ms after their sample on two cycles of three)."""
    emulator, drive, _ = bus
    t0 = 1.0
    _sync_at(bus, t0, np.array([6.0, -4.0]))  # the physics starts; the target waits a SYNC
    m = _sync_at(bus, t0 + T)                 # this SYNC makes it active
    present = emulator.plant.measure()
    resolution = [1.0 / u.motor_increments for u in drive.units]
    np.testing.assert_allclose(m.dtheta_motor, present.dtheta_motor, rtol=0,
                               atol=max(resolution))
    np.testing.assert_allclose(m.theta_motor, present.theta_motor, rtol=0,
                               atol=max(resolution))
    # the motor moves within a step, so an older sample would not pass the checks above
    with emulator._lock:
        emulator.plant.step(emulator.plant.last_applied())
        moved = emulator.plant.measure().dtheta_motor - present.dtheta_motor
    assert np.max(np.abs(moved)) > 100 * max(resolution)


def test_a_late_first_sync_does_not_move_the_later_ones_across_steps(bus: Any) -> None:
    """The first SYNC of the cyclic exchange 1.3 ms late (a slow first cycle) and the others on
    the master's grid with up to 0.2 ms of jitter: from the second SYNC after it (two SYNCs
    agree that the first was late) every period is T/h plant steps from one SYNC's switch to
    the next (without following the SYNC, the others fell at 0.9 of their step and the jitter
    moved the switch by a step on one cycle of three)."""
    emulator = bus[0]
    grid = 1.0
    _sync_at(bus, grid + 1.3e-3)
    steps = []
    for k, jitter in enumerate([0.0, 0.2e-3, 0.0, 0.1e-3, 0.2e-3, 0.0, 0.05e-3, 0.2e-3],
                               start=1):
        _sync_at(bus, grid + k * T + jitter)
        steps.append(emulator._steps)
    assert np.diff(steps[1:]).tolist() == [round(T / H)] * (len(steps) - 2)


def test_one_sync_more_than_half_a_period_late_does_not_move_the_step_grid(bus: Any) -> None:
    """A SYNC 6.4 ms late (T = 10 ms) reads as 3.6 ms early on the grid; the on-time SYNC after
    it does not, so the grid stays: every later period is T/h steps, jitter of 0.2 ms included
    (moved by 3.6 ms mod h = 0.1 ms, the SYNCs sat at 0.7 of their step and the jitter carried
    them across)."""
    emulator = bus[0]
    grid = 1.0
    for k in range(3):
        _sync_at(bus, grid + k * T)
    _sync_at(bus, grid + 3 * T + 6.4e-3)
    steps = []
    for k, jitter in enumerate([0.0, 0.2e-3, 0.0, 0.2e-3, 0.2e-3, 0.0, 0.2e-3], start=4):
        _sync_at(bus, grid + k * T + jitter)
        steps.append(emulator._steps)
    assert np.diff(steps).tolist() == [round(T / H)] * (len(steps) - 1)


def test_uppac_hw_holds_case_1_with_the_canopen_io(setup: dict[str, Any]) -> None:
    """500 Hz with the I/O of SYNC actuation, without a bus: the plant sampled at SYNC k, the
    command acting from SYNC k+1, the drive's report the torque of the period before the
    sample.  uppac_hw built as ``sulpes hw run`` builds it (2 ms period, 2 ms delay, the delay
    the actuation's) holds its funnel; with the report taken as the command of the period just
    gone (``simulate``'s measurement delay) it left it at 0.05 s."""
    robot, scenario, trajectory = setup["robot"], setup["scenario"], setup["trajectory"]
    period, duration = 2e-3, 0.3
    controller = make_controller(dataclasses.replace(scenario, control_period=period,
                                                     measurement_delay=period),
                                 "uppac_hw", robot.nq, robot=robot)
    controller = controller.with_actuation_delay()
    assert controller.params.predictor.feedback_delay == pytest.approx(period)
    controller.reset()
    plant = sim_plant(robot, setup["plant"], trajectory, H)
    funnel, lens = Funnel(scenario.uppac.funnel, robot.nq), Lens(scenario.uppac.lens, robot.nq)
    limit = np.asarray(robot.torque_limit, dtype=float)
    active = np.zeros(robot.nq)
    ratios = []
    for k in range(round(duration / period)):
        t = k * period
        m = plant.measure()  # the SYNC's sample; its applied torque is the period before it
        j = round(t / H)
        reference = Reference(t=t, theta=trajectory.theta[j], dtheta=trajectory.dtheta[j],
                              ddtheta=trajectory.ddtheta[j])
        command = controller.step(dataclasses.replace(m, t=t), reference, period)
        z1 = m.theta_motor - (m.theta_link + command.diagnostics["deflection"])
        ratios.append((float(np.max(funnel.ratio(np.array([t]), z1[None]))),
                       float(np.max(lens.ratio(z1[None], m.dtheta_motor[None])))))
        for _ in range(round(period / H)):
            plant.step(active)   # this period: the command of the SYNC before
        active = np.clip(np.asarray(command.motor_torque, dtype=float), -limit, limit)
    funnel_max, velocity_max = np.max(ratios, axis=0)
    assert funnel_max < 0.2, funnel_max
    assert velocity_max < 1.0, velocity_max


@pytest.mark.parametrize("bad", [-1e-3, 3e-3, float("nan")])
def test_a_feedback_delay_outside_the_delay_is_refused(bad: float) -> None:
    from sulpes.controllers.trainer_params import PredictorParams
    from sulpes.errors import ConfigError

    with pytest.raises(ConfigError, match="predictor.feedback_delay"):
        PredictorParams(delay=2e-3, feedback_delay=bad)
    assert PredictorParams(delay=2e-3, feedback_delay=2e-3).feedback_delay == 2e-3
