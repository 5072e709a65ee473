"""The canopen backend against the drive emulator on python-can's virtual bus.

CiA 402 state machine over SDO, the PDO mapping read back from the drive against the shipped
EDS, the process data through the bus, the drive watchdog, quick stop, and the faults through
the seam (dropped PDOs, a drive that stops answering, a hung controller, an operator stop),
each ending with the drive's power stage off within a stated time.  Each test keeps well under
a second of bus traffic.

Stated times (docs/hardware.md): the drive watchdog faults at most 3 T + max(h, T/4) after the
last target (its thread looks every T/4), then ramps |τ| to zero at the torque slope.  The
tests add ``SLACK`` for the scheduler of a shared CI machine.
"""

from __future__ import annotations

import dataclasses
import time
import uuid
from typing import Any

import numpy as np
import pytest

canopen = pytest.importorskip("canopen", reason="the hw extra: pip install 'sulpes[hw]'")

from sulpes.controllers import Controller  # noqa: E402
from sulpes.errors import DriveTimeoutError, HardwareError  # noqa: E402
from sulpes.hw.canopen_drive import CanopenDrive  # noqa: E402
from sulpes.hw.cia402 import (  # noqa: E402
    CW_ENABLE_OPERATION,
    CW_QUICK_STOP,
    CW_SHUTDOWN,
    CW_SWITCH_ON,
    DriveParams,
    State,
    state_from_statusword,
)
from sulpes.hw.eds import EDS_PATH, PROCESS_DATA  # noqa: E402
from sulpes.hw.emulator import DriveEmulator  # noqa: E402
from sulpes.hw.runtime import LoopParams, RealTimeLoop  # noqa: E402
from sulpes.model.robot import load_robot, shipped_urdf  # noqa: E402
from sulpes.signals import Command, Measurement, Reference  # noqa: E402
from sulpes.sim.setup import plant_setup  # noqa: E402
from sulpes.studies.scenarios import case1, plant_times  # noqa: E402
from sulpes.tasks import solve_joint_trajectory  # noqa: E402

H = 5e-4
RATE = 100.0
T = 1.0 / RATE
SLACK = 0.05
"""Scheduling allowance of a shared machine [s] (bare sleep loops stall up to ~12 ms here)."""


@pytest.fixture(scope="module")
def setup() -> dict[str, Any]:
    robot = load_robot(shipped_urdf("sulpes_arm.urdf"))
    scenario = dataclasses.replace(case1(3.0), dt=H)
    trajectory = solve_joint_trajectory(robot, scenario.task, plant_times(scenario))
    return {"robot": robot, "plant": plant_setup(robot, scenario, trajectory),
            "trajectory": trajectory}


def _emulator(setup: dict[str, Any], watchdog: int) -> Any:
    params = DriveParams(torque_limit=tuple(setup["robot"].torque_limit),
                         watchdog_periods=watchdog)
    return DriveEmulator(setup["robot"], setup["plant"], setup["trajectory"],
                         channel=f"test-{uuid.uuid4().hex[:8]}", params=params).start()


@pytest.fixture
def emulator(setup: dict[str, Any]) -> Any:
    """The emulator with the shipped watchdog (3 periods)."""
    emu = _emulator(setup, 3)
    yield emu
    emu.stop()


@pytest.fixture
def lenient(setup: dict[str, Any]) -> Any:
    """The emulator with a 20-period watchdog, for tests not about the watchdog (a stall of a
    loaded CI machine must not decide them)."""
    emu = _emulator(setup, 20)
    yield emu
    emu.stop()


class Hold(Controller):
    """Motor torque = measured spring torque: holds the arm, stable at any rate (a stand-in
    for a real controller in fault tests); with actions at chosen steps."""

    name = "hold"

    def __init__(self, actions: dict[int, Any] | None = None) -> None:
        self.actions = actions or {}
        self.k = 0
        self.at: dict[int, float] = {}

    def reset(self) -> None:
        self.k = 0

    def step(self, measurement: Measurement, reference: Reference, dt: float) -> Command:
        k, self.k = self.k, self.k + 1
        if k in self.actions:
            self.at[k] = time.perf_counter()
            self.actions[k]()
        return Command(np.array(measurement.spring_torque, dtype=float))


def _master(emulator: Any, **kwargs: Any) -> CanopenDrive:
    return CanopenDrive(emulator.n, channel=emulator.channel, **kwargs)


def _loop(emulator: Any, setup: dict[str, Any], controller: Controller,
          duration: float = 0.4, miss_limit: int = 3) -> tuple[RealTimeLoop, CanopenDrive]:
    drive = _master(emulator)
    loop = RealTimeLoop(drive, controller, setup["trajectory"],
                        LoopParams(rate_hz=RATE, duration=duration, miss_limit=miss_limit))
    return loop, drive


def _event_time(emulator: Any, after: str) -> float:
    times = [e.t for e in emulator.logic.events if e.after == after]
    assert times, f"no transition to {after}: {emulator.logic.events}"
    return min(times)


def _torque_at_stop(emulator: Any) -> float:
    return float(np.max(np.abs(emulator.logic._ramp_from)))


def _wait_safe(emulator: Any, timeout: float) -> None:
    end = time.perf_counter() + timeout
    while time.perf_counter() < end and emulator.safe_time() is None:
        time.sleep(5e-3)


# --------------------------------------------------------------------------- mapping, data
def test_pdo_mapping_read_from_the_drive_matches_the_eds(emulator: Any) -> None:
    drive = _master(emulator)
    drive.open(T)
    try:
        eds = canopen.import_od(str(EDS_PATH), 1)
        for axis, node in enumerate(drive._nodes):
            node_id = drive.node_ids[axis]
            for number, (_com, mapping, base) in enumerate(
                    ((0x1800, 0x1A00, 0x180), (0x1801, 0x1A01, 0x280), (0x1802, 0x1A02, 0x380))):
                pdo = node.tpdo[number + 1]
                assert pdo.cob_id == base + node_id
                assert pdo.trans_type == 1  # synchronous: sent on every SYNC
                from_eds = [eds[mapping][s].default for s in range(1, eds[mapping][0].default + 1)]
                from_drive = [(v.index << 16) | (v.subindex << 8) | v.length for v in pdo.map]
                assert from_drive == from_eds
            rpdo = node.rpdo[1]
            assert rpdo.cob_id == 0x200 + node_id
            assert [(v.index, v.subindex) for v in rpdo.map] == list(PROCESS_DATA["rpdo"])
            mapped = {(v.index, v.subindex) for i in node.tpdo.map for v in node.tpdo[i].map}
            assert set(PROCESS_DATA["tpdo"]) <= mapped
            assert drive.units[axis].rated_torque == pytest.approx(
                emulator.units[axis].rated_torque)
            assert node.sdo[0x1006].raw == round(T * 1e6)
            assert node.sdo[0x6061].raw == 10  # cyclic synchronous torque
    finally:
        drive.close()


def test_process_data_through_the_bus_is_the_plant_to_its_resolution(emulator: Any) -> None:
    drive = _master(emulator)
    drive.open(T)
    try:
        m = drive.read()  # not enabled yet: the brake holds the plant still
        truth = emulator.plant.measure()
        resolution = 2 * np.pi / (1 << 20)
        for name in ("theta_motor", "theta_link", "dtheta_motor", "dtheta_link"):
            np.testing.assert_allclose(getattr(m, name), getattr(truth, name), rtol=0,
                                       atol=resolution)
        np.testing.assert_allclose(m.spring_torque, truth.spring_torque, rtol=0, atol=1e-6)
        assert not drive.operating
        drive.enable(time.perf_counter())
        target = np.array([7.5, -3.25])
        drive.write(target)
        time.sleep(T)
        drive.read()          # this SYNC actuates the target (synchronous RPDO)
        drive.write(target)
        time.sleep(T)
        m = drive.read()      # and this one reports the torque applied over the period
        step = max(u.rated_torque / 1000 for u in drive.units)
        np.testing.assert_allclose(m.applied_torque, target, rtol=0, atol=step)
        assert drive.operating
    finally:
        drive.close()
    assert all(s in (State.SWITCH_ON_DISABLED, State.FAULT) for s in emulator.states)


def test_state_machine_over_sdo(emulator: Any) -> None:
    network = canopen.Network()
    network.NOTIFIER_CYCLE = 0.05
    network.connect(interface="virtual", channel=emulator.channel, receive_own_messages=False)
    try:
        node = network.add_node(1, str(EDS_PATH))

        def state() -> State:
            return state_from_statusword(node.sdo[0x6041].raw)

        assert state() == State.SWITCH_ON_DISABLED
        node.sdo[0x6040].raw = CW_ENABLE_OPERATION   # not allowed from SWITCH_ON_DISABLED
        assert state() == State.SWITCH_ON_DISABLED
        node.sdo[0x6040].raw = CW_SHUTDOWN
        assert state() == State.READY_TO_SWITCH_ON
        node.sdo[0x6040].raw = CW_SWITCH_ON
        assert state() == State.SWITCHED_ON
        node.sdo[0x6040].raw = CW_ENABLE_OPERATION
        assert state() == State.OPERATION_ENABLED
        node.sdo[0x6040].raw = CW_QUICK_STOP
        assert state() in (State.QUICK_STOP_ACTIVE, State.SWITCH_ON_DISABLED)
        time.sleep(0.05)  # zero torque: the ramp is done at once
        assert state() == State.SWITCH_ON_DISABLED
        assert emulator.states[1] == State.SWITCH_ON_DISABLED  # node 2 untouched
        with pytest.raises(canopen.SdoAbortedError):
            node.sdo[0x6060].raw = 9  # only cyclic synchronous torque (10) is offered
    finally:
        network.disconnect()


# --------------------------------------------------------------------------- watchdog, stop
def test_drive_watchdog_faults_when_targets_stop(emulator: Any) -> None:
    drive = _master(emulator)
    drive.open(T)
    try:
        drive.enable(time.perf_counter())
        for _ in range(10):
            m = drive.read()
            drive.write(m.spring_torque + 2.0)
            time.sleep(T)
        _wait_safe(emulator, 1.0)
        last = emulator.logic.last_target_time
        fault = _event_time(emulator, "FAULT_REACTION_ACTIVE")
        assert 3 * T <= fault - last <= 3 * T + max(H, T / 4) + SLACK
        assert emulator.states == [State.FAULT, State.FAULT]
        assert emulator.safe_time() - fault <= _torque_at_stop(emulator) / \
            emulator.params.torque_slope + 1e-6
        assert any("watchdog" in e.reason for e in emulator.logic.events)
    finally:
        drive.close()


def test_quick_stop_over_the_bus_ramps_to_switch_on_disabled(emulator: Any) -> None:
    drive = _master(emulator)
    drive.open(T)
    try:
        drive.enable(time.perf_counter())
        for _ in range(6):
            m = drive.read()
            drive.write(m.spring_torque + 5.0)
            time.sleep(T)
        asked = emulator.now()
        drive.quick_stop()
        m = drive.read()
        assert state_from_statusword(drive._status[0]) in (State.QUICK_STOP_ACTIVE,
                                                            State.SWITCH_ON_DISABLED)
        _wait_safe(emulator, 1.0)
        stop = _event_time(emulator, "QUICK_STOP_ACTIVE")
        assert stop - asked <= SLACK
        ramp = _torque_at_stop(emulator) / emulator.params.torque_slope
        assert _torque_at_stop(emulator) > 1.0  # it did hold a torque to ramp from
        assert emulator.safe_time() == pytest.approx(stop + ramp, abs=1e-3)
        assert emulator.states == [State.SWITCH_ON_DISABLED] * 2
    finally:
        drive.close()


# --------------------------------------------------------------------------- faults via loop
def test_a_dropped_measurement_pdo_is_one_miss_and_the_run_goes_on(
        lenient: Any, setup: dict[str, Any]) -> None:
    emulator = lenient
    loop, _ = _loop(emulator, setup, Hold({10: lambda: emulator.drop_measurements(1)}),
                    miss_limit=50)
    run = loop.run()
    # The read of the next SYNC timed out: one miss, the last command written again.
    timeouts = [e for e in run.events if e["kind"] == "read_timeout"]
    assert len(timeouts) >= 1
    first = round(timeouts[0]["t"] * RATE)
    assert run.missed[first] and not run.ran[first]
    assert run.status == "completed", run.reason
    assert emulator.states == [State.SWITCH_ON_DISABLED] * 2  # closed: quick stopped


def test_dropped_target_pdos_trip_the_drive_watchdog(emulator: Any,
                                                     setup: dict[str, Any]) -> None:
    loop, _drive = _loop(emulator, setup, Hold({10: lambda: emulator.drop_targets(8)}))
    run = loop.run()
    assert run.status in ("drive_fault", "protective_stop"), run.reason
    _wait_safe(emulator, 1.0)
    fault = _event_time(emulator, "FAULT_REACTION_ACTIVE")
    assert any("watchdog" in e.reason for e in emulator.logic.events)
    assert emulator.safe_time() - fault <= _torque_at_stop(emulator) / \
        emulator.params.torque_slope + 1e-6
    assert State.FAULT in emulator.states


def test_a_drive_that_stops_answering_ends_in_a_protective_stop(
        emulator: Any, setup: dict[str, Any]) -> None:
    muted: list[float] = []

    def mute() -> None:
        muted.append(emulator.now())
        emulator.mute()

    loop, _drive = _loop(emulator, setup, Hold({10: mute}))
    run = loop.run()
    assert run.status == "protective_stop", run.reason
    assert run.missed_count >= loop.params.miss_limit
    _wait_safe(emulator, 1.0)
    # Its own watchdog stopped it: the last target came just before the mute.
    fault = _event_time(emulator, "FAULT_REACTION_ACTIVE")
    assert fault - muted[0] <= 3 * T + max(H, T / 4) + SLACK
    assert emulator.safe_time() is not None


def test_a_hung_controller_leaves_the_drive_safe_in_time(emulator: Any,
                                                         setup: dict[str, Any]) -> None:
    hung: list[float] = []

    def hang() -> None:
        hung.append(emulator.now())
        time.sleep(0.4)

    loop, _ = _loop(emulator, setup, Hold({10: hang}), miss_limit=50)
    run = loop.run()
    assert run.status == "controller_hang", run.reason
    _wait_safe(emulator, 1.0)
    fault = _event_time(emulator, "FAULT_REACTION_ACTIVE")
    assert fault - hung[0] <= 3 * T + max(H, T / 4) + SLACK
    bound = hung[0] + 3 * T + max(H, T / 4) + SLACK + \
        _torque_at_stop(emulator) / emulator.params.torque_slope
    assert emulator.safe_time() <= bound


def test_operator_quick_stop_through_the_loop(lenient: Any, setup: dict[str, Any]) -> None:
    emulator = lenient
    holder: dict[str, Any] = {}
    asked: list[float] = []

    def operator() -> None:
        asked.append(emulator.now())
        holder["loop"].request_stop()

    loop, _ = _loop(emulator, setup, Hold({10: operator}), miss_limit=50)
    holder["loop"] = loop
    run = loop.run()
    assert run.status == "operator_stop"
    _wait_safe(emulator, 1.0)
    stop = _event_time(emulator, "QUICK_STOP_ACTIVE")
    assert stop - asked[0] <= SLACK
    assert emulator.safe_time() <= stop + _torque_at_stop(emulator) / \
        emulator.params.torque_slope + 1e-6
    assert emulator.states == [State.SWITCH_ON_DISABLED] * 2


def test_read_times_out_without_a_drive(setup: dict[str, Any], emulator: Any) -> None:
    drive = _master(emulator)
    drive.open(T)
    try:
        drive.enable(time.perf_counter())
        emulator.mute()
        with pytest.raises(DriveTimeoutError, match="TPDOs arrived"):
            drive.read()
    finally:
        drive.close()


# --------------------------------------------------------------------------- NMT, actuation
def test_open_waits_for_the_boot_up_and_names_a_node_that_sends_none() -> None:
    drive = CanopenDrive(2, channel=f"empty-{uuid.uuid4().hex[:8]}", boot_timeout=0.2)
    with pytest.raises(HardwareError, match="node 1 .* no boot-up"):
        drive.open(T)
    assert drive._network is None  # it left the bus


def test_open_starts_the_nodes_and_close_leaves_them_pre_operational(emulator: Any) -> None:
    drive = _master(emulator)
    drive.open(T)
    try:
        assert [emulator.nmt_state(a) for a in range(2)] == ["OPERATIONAL"] * 2
    finally:
        drive.close()
    assert [emulator.nmt_state(a) for a in range(2)] == ["PRE-OPERATIONAL"] * 2


@pytest.mark.parametrize("actuation", ["sync", "receipt"])
def test_actuation_written_to_the_rpdo_takes_effect(emulator: Any, actuation: str) -> None:
    drive = _master(emulator, actuation=actuation)
    drive.open(T)
    try:
        drive.enable(time.perf_counter())
        drive.read()  # a SYNC: the cyclic exchange starts
        target = np.array([4.0, -2.0])
        received = emulator.logic.targets_received
        drive.write(target)
        end = time.perf_counter() + 1.0
        while emulator.logic.targets_received < received + 2 and time.perf_counter() < end:
            time.sleep(1e-3)
        torque = emulator.logic.torque(emulator.now()).copy()
        step = max(u.rated_torque / 1000 for u in drive.units)
        if actuation == "receipt":  # transmission type 255: acts on arrival
            np.testing.assert_allclose(torque, target, rtol=0, atol=step)
        else:                       # type 1: waits for the next SYNC
            np.testing.assert_array_equal(torque, [0.0, 0.0])
            drive.read()
            np.testing.assert_allclose(emulator.logic.torque(emulator.now()), target, rtol=0,
                                       atol=step)
    finally:
        drive.close()
