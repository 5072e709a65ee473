"""The loopback udp bus, and the drive emulator in its own process behind it.

The bus: loopback addresses only; the hub delivers a frame to every other member whose
acceptance filters pass it (and to nobody else), in order, bursts included.  The emulator's
process: the canopen master configures it, enables it, exchanges process data with it on the
loop's own bus (no PDO reaches canopen's bus), states one SYNC period of delay, and leaves the
drive with its power stage off; the drive's events come back to the host.
"""

from __future__ import annotations

import dataclasses
import queue
import threading
import time
from typing import Any

import numpy as np
import pytest

can = pytest.importorskip("can", reason="the hw extra: pip install 'sulpes[hw]'")
pytest.importorskip("canopen", reason="the hw extra: pip install 'sulpes[hw]'")

from sulpes.errors import HardwareError  # noqa: E402
from sulpes.hw.cia402 import DriveParams, State  # noqa: E402
from sulpes.hw.udpbus import UdpBus, filters_accept  # noqa: E402


def _msg(can_id: int, data: bytes = b"") -> Any:
    return can.Message(arbitration_id=can_id, is_extended_id=False, data=data)


@pytest.fixture
def hub() -> Any:
    """A hub whose receiving (and so forwarding) runs in a thread, as its notifier would;
    what it hears itself collects in ``hub.heard``."""
    bus = UdpBus("hub:127.0.0.1:0")
    bus.heard = queue.Queue()
    done = threading.Event()

    def pump() -> None:
        while not done.is_set():
            msg = bus.recv(0.005)
            if msg is not None:
                bus.heard.put(msg)

    thread = threading.Thread(target=pump, daemon=True)
    thread.start()
    yield bus
    done.set()
    thread.join(1.0)
    bus.shutdown()


def test_only_loopback_addresses() -> None:
    with pytest.raises(HardwareError, match="loopback"):
        UdpBus("hub:10.0.0.1:0")
    with pytest.raises(HardwareError, match="HOST:PORT"):
        UdpBus("localhost")


def test_no_hub_is_a_hardware_error() -> None:
    probe = UdpBus("hub:127.0.0.1:0")
    port = probe.port
    probe.shutdown()  # nobody listens there now
    with pytest.raises(HardwareError, match="no udp bus hub"):
        UdpBus(f"127.0.0.1:{port}", join_timeout=0.3)


def test_filters() -> None:
    assert filters_accept((), 0x123)
    assert filters_accept(((0x180, 0x780),), 0x181)
    assert not filters_accept(((0x180, 0x780),), 0x201)
    assert filters_accept(((0x000, 0x7FF), (0x580, 0x780)), 0x5FF)


def test_the_hub_delivers_by_filter_in_order(hub: Any) -> None:
    pdo = UdpBus(f"127.0.0.1:{hub.port}", can_filters=[{"can_id": 0x181, "can_mask": 0x7FF},
                                                       {"can_id": 0x281, "can_mask": 0x7FF}])
    service = UdpBus(f"127.0.0.1:{hub.port}", can_filters=[{"can_id": 0x580, "can_mask": 0x780}])
    try:
        hub.send_burst([(0x181, b"\x01\x02"), (0x581, b"\x03"), (0x281, b"\x04" * 8)])
        hub.send(_msg(0x701, b"\x05"))  # nobody asked for it
        got = [pdo.recv(0.5), pdo.recv(0.5)]
        assert [(m.arbitration_id, bytes(m.data)) for m in got] == \
            [(0x181, b"\x01\x02"), (0x281, b"\x04" * 8)]
        assert pdo.recv(0.05) is None
        sdo = service.recv(0.5)
        assert (sdo.arbitration_id, bytes(sdo.data)) == (0x581, b"\x03")
        assert service.recv(0.05) is None
        # client to client, through the hub; the hub hears it too, the sender does not
        pdo.send(_msg(0x582, b"\x06"))
        assert hub.heard.get(timeout=0.5).arbitration_id == 0x582
        echoed = service.recv(0.5)
        assert echoed.arbitration_id == 0x582 and bytes(echoed.data) == b"\x06"
        assert pdo.recv(0.05) is None
    finally:
        pdo.shutdown()
        service.shutdown()


@pytest.fixture(scope="module")
def setup() -> dict[str, Any]:
    from sulpes.model.robot import load_robot, shipped_urdf
    from sulpes.sim.setup import plant_setup
    from sulpes.studies.scenarios import case1, plant_times
    from sulpes.tasks import solve_joint_trajectory

    robot = load_robot(shipped_urdf("sulpes_arm.urdf"))
    scenario = dataclasses.replace(case1(3.0), dt=5e-4)
    trajectory = solve_joint_trajectory(robot, scenario.task, plant_times(scenario))
    return {"robot": robot, "plant": plant_setup(robot, scenario, trajectory),
            "trajectory": trajectory}


def test_the_emulator_in_its_own_process(setup: dict[str, Any]) -> None:
    from sulpes.hw.canopen_drive import CanopenDrive
    from sulpes.hw.emulator_process import EmulatorProcess

    robot = setup["robot"]
    params = DriveParams(torque_limit=tuple(robot.torque_limit.tolist()), watchdog_periods=20)
    period = 0.01
    with EmulatorProcess(robot, setup["plant"], setup["trajectory"], plant_dt=5e-4,
                         params=params) as emulator:
        assert emulator.channel.startswith("127.0.0.1:")
        drive = CanopenDrive(robot.nq, channel=emulator.channel, interface="udp")
        drive.open(period)
        try:
            assert drive.io_delay == pytest.approx(period)
            drive.enable(time.perf_counter())
            assert drive.operating
            target = np.array([1.5, -0.75])
            for _ in range(5):
                m = drive.read()
                drive.write(target)
                time.sleep(period)
            assert np.all(np.isfinite(m.theta_link)) and m.theta_link.shape == (robot.nq,)
            step = max(u.rated_torque / 1000 for u in drive.units)
            np.testing.assert_allclose(drive.read().applied_torque, target, rtol=0, atol=step)
        finally:
            drive.close()
        assert drive.close_report["states"] and all(
            s in (State.SWITCH_ON_DISABLED.name, State.FAULT.name)
            for s in drive.close_report["states"].values())
        events = emulator.events()
        assert State.OPERATION_ENABLED.name in [e.after for e in events]
    assert emulator.syncs >= 6
    assert CanopenDrive.delay_for(period, "receipt") == 0.0


def test_the_backend_delay_reaches_the_predictor(monkeypatch: pytest.MonkeyPatch) -> None:
    """``hw_run_config`` builds the controller for the backend's stated I/O delay: uppac_hw's
    predictor gets one SYNC period over canopen (sync actuation), as a delay of the actuation
    (the drive samples its torque report with its sensors), none on sim or on receipt; the
    plant's scenario keeps no measurement delay."""
    from sulpes.hw import run as hw_run_module
    from sulpes.model.robot import shipped_urdf
    from sulpes.studies.config import RunConfig
    from sulpes.studies.scenarios import case1

    built: list[tuple[Any, Any]] = []

    def capture(robot: Any, scenario: Any, controller: Any, out: Any, **options: Any) -> None:
        built.append((scenario, controller))

    monkeypatch.setattr(hw_run_module, "hw_run", capture)
    config = RunConfig(urdf=shipped_urdf("sulpes_arm.urdf"), sea=None, controller="uppac_hw",
                       scenario=dataclasses.replace(case1(1.0), control_period=2e-3))
    for backend, actuation, delay in (("canopen", "sync", 2e-3), ("canopen", "receipt", None),
                                      ("sim", "sync", None)):
        built.clear()
        hw_run_module.hw_run_config(config, "unused", backend=backend, actuation=actuation)
        scenario, controller = built[0]
        assert scenario.measurement_delay == 0
        predictor = controller.params.predictor
        assert predictor is not None  # uppac_hw always has one: it follows each sample's age
        if delay is None:
            assert predictor.delay == 0.0 and predictor.feedback_delay == 0.0
        else:
            assert predictor is not None and predictor.delay == pytest.approx(delay)
            # the delay is the actuation's: the drive's report sits that far back
            assert predictor.feedback_delay == pytest.approx(delay)
    assert hw_run_module.io_delay("canopen", 500.0) == pytest.approx(2e-3)
    assert hw_run_module.io_delay("sim", 1000.0) == 0.0


def test_the_controller_is_built_for_the_rate_the_loop_runs_at(
        monkeypatch: pytest.MonkeyPatch) -> None:
    """``--rate`` without a config's ``[run] control_period``: the controller is built for the
    loop's period, not the plant step (uppac_hw caps its impedance damping by the period; built
    for 0.1 ms over a 2 ms CANopen loop it kept B_a = 20 on the elbow and left its funnel in
    30 ms)."""
    from sulpes.hw import run as hw_run_module
    from sulpes.model.robot import load_robot, shipped_urdf
    from sulpes.studies.config import RunConfig
    from sulpes.studies.scenarios import case1, make_controller

    built: list[Any] = []
    monkeypatch.setattr(hw_run_module, "hw_run",
                        lambda robot, scenario, controller, out, **o: built.append(controller))
    import sulpes.studies.config as config_module

    timings: list[Any] = []
    make = config_module.make_controller

    def capture(scenario: Any, *args: Any, **kwargs: Any) -> Any:
        timings.append((scenario.control_period, scenario.measurement_delay))
        return make(scenario, *args, **kwargs)

    monkeypatch.setattr(config_module, "make_controller", capture)
    urdf = shipped_urdf("sulpes_arm.urdf")
    config = RunConfig(urdf=urdf, sea=None, controller="uppac_hw", scenario=case1(1.0))
    assert config.scenario.control_period is None
    robot = load_robot(urdf)
    for backend, delay in (("canopen", 2e-3), ("sim", 0.0)):
        built.clear()
        hw_run_module.hw_run_config(config, "unused", backend=backend, rate_hz=500.0)
        expected = make_controller(dataclasses.replace(case1(1.0), control_period=2e-3,
                                                       measurement_delay=delay),
                                   "uppac_hw", 2, robot=robot)
        got = built[0].params.uppac.outer.impedance_damping
        assert np.allclose(got, expected.params.uppac.outer.impedance_damping), backend
        assert timings[-1] == pytest.approx((2e-3, delay)), backend  # built for the loop
        if delay:
            assert np.asarray(got)[1] < 20.0  # the elbow's cap at 2 ms


def _registered() -> list[str]:
    import sulpes.future  # noqa: F401  (registers the extensions)
    from sulpes.studies.scenarios import CONTROLLERS

    return list(CONTROLLERS)


@pytest.mark.parametrize("backend", ["sim", "canopen"])
@pytest.mark.parametrize("name", _registered())
def test_every_registered_controller_runs_a_second_on_the_seam(
        tmp_path: Any, name: str, backend: str) -> None:
    """Every controller of the registry that ``sulpes run`` uses runs one second on each
    backend as ``sulpes hw run`` runs it (the config's controller built for the backend's rate
    and delay, the supervisor in front, the emulator in its own process over loopback).  At
    100 Hz the paper's laws diverge (they are built for 10 kHz): the supervisor must then stop
    them and say why.  No run may end in an exception, and the drive is left safe."""
    from sulpes.hw.run import hw_run_config
    from sulpes.model.robot import shipped_urdf
    from sulpes.studies.config import RunConfig
    from sulpes.studies.scenarios import case1

    config = RunConfig(urdf=shipped_urdf("sulpes_arm.urdf"), sea=None, controller=name,
                       scenario=dataclasses.replace(case1(1.0), control_period=0.01))
    options: dict[str, Any] = {"floor_duration": 0.2, "watchdog_periods": 5}
    if backend == "canopen":
        options["interface"] = "udp"
    out = hw_run_config(config, tmp_path / "run", backend=backend, **options)
    run = out.run
    assert run.error is None, run.reason
    assert run.status in ("completed", "protective_stop"), (run.status, run.reason)
    assert run.ran.any() and run.cycles_run >= 1
    if run.status == "protective_stop":
        assert run.reason  # says why (a supervisor monitor, or missed deadlines)
    assert (tmp_path / "run" / "timing.json").is_file()
    assert out.timing["status"] == run.status


def test_the_metrics_compare_each_measurement_with_the_deflection_of_its_instant() -> None:
    """A hardware run's metrics take z₁ on the measured state against the controller's Δθ of
    the measurement's own instant (``deflection_at_sample``): the cycle's own where the sample
    is of the cycle's instant and the controller does not predict; the previous cycle's for a
    trainer that predicts one period ahead (CANopen's synchronous actuation); the first
    cycle's before any."""
    import numpy as np

    from sulpes.hw.run_files import _deflection_at_samples

    period = 0.002
    t = np.arange(6) * period
    deflection = np.arange(12, dtype=float).reshape(6, 2)
    sent = t + 1e-4  # the SYNC's send time, a little after the deadline
    own = _deflection_at_samples({"deflection": deflection}, np.zeros((6, 2)), t, sent, period)
    np.testing.assert_array_equal(own, deflection)
    ahead = {"deflection": deflection, "state_time": np.repeat((sent + period)[:, None], 2, 1)}
    shifted = _deflection_at_samples(ahead, np.zeros((6, 2)), t, sent, period)
    np.testing.assert_array_equal(shifted, np.vstack([deflection[:1], deflection[:-1]]))
    unknown = _deflection_at_samples({"deflection": deflection}, np.zeros((6, 2)), t,
                                     np.full(6, np.nan), period)
    np.testing.assert_array_equal(unknown, deflection)
    stale = sent.copy()
    stale[2] = stale[1]  # a sample that came again: its own cycle's Δθ still
    at_sample = {"deflection": deflection, "state_time": np.repeat(stale[:, None], 2, 1)}
    np.testing.assert_array_equal(
        _deflection_at_samples(at_sample, np.zeros((6, 2)), t, stale, period), deflection)
    ahead_stale = {"deflection": deflection,
                   "state_time": np.repeat((stale + period)[:, None], 2, 1)}
    np.testing.assert_array_equal(  # the repeated sample's instant is the cycle 0's Δθ's
        _deflection_at_samples(ahead_stale, np.zeros((6, 2)), t, stale, period),
        deflection[[0, 0, 0, 2, 3, 4]])
    from_reference = _deflection_at_samples({"theta_r": deflection + 1.0}, np.ones((6, 2)), t,
                                            sent, period)
    np.testing.assert_array_equal(from_reference, deflection)
    assert _deflection_at_samples({}, np.zeros((6, 2)), t, sent, period) is None


def test_a_canopen_run_of_the_trainer_logs_the_instant_of_its_state(tmp_path: Any) -> None:
    """Over CANopen the trainer predicts over the actuation's period: its state is for the
    next SYNC, and the run's metrics take each measurement against the previous cycle's Δθ."""
    import numpy as np

    from sulpes import SimulationResult
    from sulpes.hw.run import hw_run_config
    from sulpes.model.robot import shipped_urdf
    from sulpes.studies.config import RunConfig
    from sulpes.studies.scenarios import case1

    config = RunConfig(urdf=shipped_urdf("sulpes_arm.urdf"), sea=None, controller="uppac_hw",
                       scenario=dataclasses.replace(case1(1.0), control_period=0.002))
    out = hw_run_config(config, tmp_path / "run", backend="canopen", interface="udp",
                        floor_duration=0.2, watchdog_periods=5)
    result = SimulationResult.load(tmp_path / "run" / "result.npz")
    d = result.diagnostics
    ahead = d["state_time"][:, 0] - result.t
    assert np.median(ahead) == pytest.approx(0.002, abs=5e-4), out.run.reason
    previous = np.all(d["deflection_at_sample"][1:] == d["deflection"][:-1], axis=1)
    assert previous.mean() > 0.9, previous.mean()
