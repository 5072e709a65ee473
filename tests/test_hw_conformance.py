"""The drive emulator against a CANopen master that sulpes did not write.

The master here is python canopen's own: :class:`canopen.Network`, :class:`canopen.BaseNode402`
(its CiA 402 state machine, statusword masks and transition table), its SDO client, NMT master,
SYNC producer and EMCY consumer, with the object dictionary read by :func:`canopen.import_od`
from the shipped EDS.  Nothing of sulpes' host side is used: no ``CanopenDrive``, no
``sulpes.hw.cia402`` constants, no PDO codec.  The expected bit patterns are written here from
CiA 402 (IEC 61800-7-201) and CiA 301; the bus is python-can's in-process ``virtual`` one.

Waits have generous deadlines (a loaded 2-core machine stalls for tens of ms); the asserts'
meaning never depends on them: a timing assert is a lower bound argued from the order of
events (a drive cannot act on a frame before it was sent).
"""

from __future__ import annotations

import dataclasses
import threading
import time
import uuid
from collections.abc import Callable, Iterator
from typing import Any

import pytest

can = pytest.importorskip("can", reason="the hw extra: pip install 'sulpes[hw]'")
canopen = pytest.importorskip("canopen", reason="the hw extra: pip install 'sulpes[hw]'")

from sulpes.hw.eds import EDS_PATH  # noqa: E402
from sulpes.hw.emulator import DriveEmulator  # noqa: E402
from sulpes.model.robot import load_robot, shipped_urdf  # noqa: E402
from sulpes.sim.setup import plant_setup  # noqa: E402
from sulpes.studies.scenarios import case1, plant_times  # noqa: E402
from sulpes.tasks import solve_joint_trajectory  # noqa: E402

# --------------------------------------------------------------------------- from the standard
# CiA 402, statusword state coding: (mask, value) of bits 0-6.
SW = {
    "NOT READY TO SWITCH ON": (0x004F, 0x0000),   # xxxx xxxx x0xx 0000
    "SWITCH ON DISABLED": (0x004F, 0x0040),       # xxxx xxxx x1xx 0000
    "READY TO SWITCH ON": (0x006F, 0x0021),       # xxxx xxxx x01x 0001
    "SWITCHED ON": (0x006F, 0x0023),              # xxxx xxxx x01x 0011
    "OPERATION ENABLED": (0x006F, 0x0027),        # xxxx xxxx x01x 0111
    "QUICK STOP ACTIVE": (0x006F, 0x0007),        # xxxx xxxx x00x 0111
    "FAULT REACTION ACTIVE": (0x004F, 0x000F),    # xxxx xxxx x0xx 1111
    "FAULT": (0x004F, 0x0008),                    # xxxx xxxx x0xx 1000
}
# CiA 402, controlword commands (bits 0-3 and 7).
SHUTDOWN = 0x0006
SWITCH_ON = 0x0007
ENABLE_OPERATION = 0x000F
DISABLE_OPERATION = 0x0007
DISABLE_VOLTAGE = 0x0000
QUICK_STOP = 0x0002
FAULT_RESET = 0x0080  # on its rising edge
CYCLIC_SYNCHRONOUS_TORQUE = 10  # 0x6060
# CiA 301, NMT states in the heartbeat / boot-up byte, and SDO abort codes.
BOOT_UP = 0x00
ABORT_READ_ONLY = 0x06010002
ABORT_VALUE_RANGE = 0x06090030
ABORT_TOO_HIGH = 0x06090031
ABORT_TOO_LOW = 0x06090032
ABORT_DEVICE_STATE = 0x08000022
ERROR_REGISTER_GENERIC = 0x01      # 0x1001 bit 0: set whenever any error is present
ERROR_REGISTER_COMMUNICATION = 0x10  # 0x1001 bit 4
EMCY_RPDO_TIMEOUT = 0x8250

WAIT = 3.0
"""Deadline of every wait for the drive [s] (generous: a loaded machine stalls)."""


def state_of(statusword: int) -> str:
    matches = [name for name, (mask, value) in SW.items() if statusword & mask == value]
    assert len(matches) == 1, f"statusword 0x{statusword:04X} codes {matches}"
    return matches[0]


# --------------------------------------------------------------------------- fixtures
@pytest.fixture(scope="module")
def plant() -> dict[str, Any]:
    robot = load_robot(shipped_urdf("sulpes_arm.urdf"))
    scenario = dataclasses.replace(case1(3.0), dt=5e-4)
    trajectory = solve_joint_trajectory(robot, scenario.task, plant_times(scenario))
    return {"robot": robot, "setup": plant_setup(robot, scenario, trajectory),
            "trajectory": trajectory}


class Bus:
    """The independent master on a fresh virtual channel, connected before the drives boot."""

    def __init__(self, plant: dict[str, Any]) -> None:
        self.channel = f"conf-{uuid.uuid4().hex[:8]}"
        self.network = canopen.Network()
        self.network.NOTIFIER_CYCLE = 0.05
        self.network.connect(interface="virtual", channel=self.channel,
                             receive_own_messages=False)
        self.frames: list[tuple[float, int, bytes]] = []
        self._frames_lock = threading.Lock()
        self.network.notifier.add_listener(_Recorder(self))
        self.nodes: dict[int, Any] = {}
        for node_id in (1, 2):
            node = canopen.BaseNode402(node_id, canopen.import_od(str(EDS_PATH), node_id))
            self.network.add_node(node)
            node.sdo.RESPONSE_TIMEOUT = 1.0
            for name in ("TIMEOUT_SWITCH_STATE_FINAL", "TIMEOUT_SWITCH_STATE_SINGLE",
                         "TIMEOUT_CHECK_TPDO"):
                setattr(node, name, WAIT)
            self.nodes[node_id] = node
        try:
            self.emulator = DriveEmulator(plant["robot"], plant["setup"],
                                          plant["trajectory"], channel=self.channel).start()
        except BaseException:
            self.network.disconnect()
            raise

    def close(self) -> None:
        self.network.sync.stop()
        for node in self.nodes.values():
            node.rpdo.stop()
        self.network.disconnect()
        self.emulator.stop()

    def record(self, can_id: int, data: bytes) -> None:
        with self._frames_lock:
            self.frames.append((time.perf_counter(), can_id, bytes(data)))

    def seen(self, can_id: int, since: float = 0.0) -> list[bytes]:
        with self._frames_lock:
            return [d for t, c, d in self.frames if c == can_id and t >= since]

    def wait_for(self, what: Callable[[], bool], timeout: float = WAIT) -> bool:
        end = time.perf_counter() + timeout
        while time.perf_counter() < end:
            if what():
                return True
            time.sleep(2e-3)
        return what()


class _Recorder(can.Listener):  # type: ignore[misc]
    """Every frame on the bus, with the time it reached the master."""

    def __init__(self, bus: Bus) -> None:
        self.bus = bus

    def on_message_received(self, msg: Any) -> None:
        self.bus.record(msg.arbitration_id, msg.data)


@pytest.fixture
def bus(plant: dict[str, Any]) -> Iterator[Bus]:
    b = Bus(plant)
    try:
        yield b
    finally:
        b.close()


def _sw(node: Any) -> int:
    return int(node.sdo[0x6041].raw)


def _state(node: Any) -> str:
    return state_of(_sw(node))


def _abort(write: Callable[[], None]) -> int:
    with pytest.raises(canopen.SdoAbortedError) as err:
        write()
    return int(err.value.code)


def _var(node: Any, index: int, subindex: int = 0) -> Any:
    if isinstance(node.object_dictionary[index], canopen.objectdictionary.ODVariable):
        return node.sdo[index]
    return node.sdo[index][subindex]


def _write(node: Any, index: int, value: int, subindex: int = 0) -> None:
    _var(node, index, subindex).raw = value


def _enable_by_sdo(node: Any) -> None:
    for cw, want in ((SHUTDOWN, "READY TO SWITCH ON"), (SWITCH_ON, "SWITCHED ON"),
                     (ENABLE_OPERATION, "OPERATION ENABLED")):
        node.sdo[0x6040].raw = cw
        assert _state(node) == want


def _wait_boot(bus: Bus, node: Any, send: Callable[[], None]) -> list[bytes]:
    """Run ``send`` (an NMT command) and wait for the node's boot-up frame."""
    since = time.perf_counter()
    send()
    assert bus.wait_for(lambda: bool(bus.seen(0x700 + node.id, since))), \
        f"no boot-up from node {node.id}"
    return bus.seen(0x700 + node.id, since)


def _heartbeat_state(node: Any) -> str:
    """The NMT state the node itself reports, by its producer heartbeat (0x1017)."""
    node.sdo[0x1017].raw = 20  # ms
    try:
        return str(node.nmt.wait_for_heartbeat(timeout=WAIT))
    finally:
        node.sdo[0x1017].raw = 0


def _tpdos_on_sync(bus: Bus, node: Any, expected: bool) -> bool:
    """Whether ``node`` answers a few SYNCs with TPDOs (waiting for them if ``expected``;
    else giving them 0.1 s, which no answer needs on this bus)."""
    since = time.perf_counter()

    def count() -> int:
        return sum(len(bus.seen(base + node.id, since)) for base in (0x180, 0x280, 0x380))

    for _ in range(3):
        bus.network.sync.transmit()
        time.sleep(0.01)
    if expected:
        return bus.wait_for(lambda: count() > 0)
    time.sleep(0.1)
    return count() > 0


# --------------------------------------------------------------------------- NMT (CiA 301)
def test_each_node_sends_its_boot_up_frame_and_is_pre_operational(bus: Bus) -> None:
    for node_id, node in bus.nodes.items():
        assert bus.wait_for(lambda n=node_id: bool(bus.seen(0x700 + n)))
        assert bus.seen(0x700 + node_id)[0] == bytes([BOOT_UP])
        assert node.nmt.state == "PRE-OPERATIONAL"  # canopen's master, from the boot-up
        assert node.sdo[0x1000].raw & 0xFFFF == 402  # SDO is served in PRE-OPERATIONAL
        assert _heartbeat_state(node) == "PRE-OPERATIONAL"
    assert not _tpdos_on_sync(bus, bus.nodes[1], False)  # no PDOs in PRE-OPERATIONAL


def test_reset_communication_boots_again_into_pre_operational(bus: Bus) -> None:
    node = bus.nodes[1]
    factory = node.sdo[0x6087].raw       # the drive's own value
    assert factory != 12345
    node.sdo[0x1006].raw = 4000          # communication object
    node.sdo[0x6087].raw = 12345         # application object
    node.nmt.state = "OPERATIONAL"
    assert _heartbeat_state(node) == "OPERATIONAL"
    assert _tpdos_on_sync(bus, node, True)
    frames = _wait_boot(bus, node, lambda: setattr(node.nmt, "state", "RESET COMMUNICATION"))
    assert frames[0] == bytes([BOOT_UP])
    assert _heartbeat_state(node) == "PRE-OPERATIONAL"
    assert node.sdo[0x1006].raw == node.object_dictionary[0x1006].default  # back to default
    assert node.sdo[0x6087].raw == 12345  # reset communication leaves the application alone
    assert not _tpdos_on_sync(bus, node, False)
    # Reset node: every object back to the drive's own values, boot-up, PRE-OPERATIONAL.
    frames = _wait_boot(bus, node, lambda: setattr(node.nmt, "state", "RESET"))
    assert frames[0] == bytes([BOOT_UP])
    assert _heartbeat_state(node) == "PRE-OPERATIONAL"
    assert node.sdo[0x6087].raw == factory


def test_no_sdo_answer_in_stopped(bus: Bus) -> None:
    node = bus.nodes[1]
    node.nmt.state = "STOPPED"
    node.sdo.RESPONSE_TIMEOUT = 0.3
    with pytest.raises(canopen.SdoCommunicationError):
        _ = node.sdo[0x1000].raw
    assert not _tpdos_on_sync(bus, node, False)
    # The heartbeat (NMT error control) is the one service left in STOPPED.
    node.sdo.RESPONSE_TIMEOUT = 1.0
    node.nmt.state = "PRE-OPERATIONAL"
    assert node.sdo[0x1000].raw & 0xFFFF == 402
    node.sdo[0x1017].raw = 20
    node.nmt.state = "STOPPED"
    assert node.nmt.wait_for_heartbeat(timeout=WAIT) == "STOPPED"
    node.nmt.state = "PRE-OPERATIONAL"
    node.sdo[0x1017].raw = 0


def test_an_rpdo_acts_only_in_operational(bus: Bus) -> None:
    node = bus.nodes[1]
    node.rpdo.read()  # the mapping, by SDO, as the drive reports it
    rpdo = node.rpdo[1]
    rpdo["Controlword"].raw = SHUTDOWN
    rpdo["Target torque"].raw = 0
    rpdo.transmit()
    bus.network.sync.transmit()
    time.sleep(0.1)
    assert _state(node) == "SWITCH ON DISABLED"  # PRE-OPERATIONAL: the RPDO is ignored
    node.nmt.state = "OPERATIONAL"
    rpdo.transmit()
    bus.network.sync.transmit()
    assert bus.wait_for(lambda: _state(node) == "READY TO SWITCH ON")


# --------------------------------------------------------------------------- CiA 402
def test_state_machine_through_canopens_base_node_402(bus: Bus) -> None:
    """canopen's own CiA 402 client walks the states over PDOs (SYNC, RPDO, TPDO)."""
    node = bus.nodes[1]
    node.sdo[0x605A].raw = 6  # quick stop: ramp, then stay in QUICK STOP ACTIVE
    node.setup_402_state_machine()  # reads the PDO mapping; needs the boot-up to have come
    assert node.is_op_mode_supported("CYCLIC SYNCHRONOUS TORQUE")
    assert node.op_mode == "CYCLIC SYNCHRONOUS TORQUE"
    node.nmt.state = "OPERATIONAL"
    bus.network.sync.start(0.01)
    node.rpdo[1].start(0.01)
    node.state = "OPERATION ENABLED"
    assert state_of(node.statusword) == "OPERATION ENABLED"
    assert _state(node) == "OPERATION ENABLED"  # and by SDO
    node.state = "QUICK STOP ACTIVE"                                  # transition 11
    assert _state(node) == "QUICK STOP ACTIVE"
    node.state = "OPERATION ENABLED"                                  # transition 16
    node.state = "SWITCHED ON"                                        # transition 5
    assert state_of(node.check_statusword()) == "SWITCHED ON"
    node.state = "SWITCH ON DISABLED"
    assert _state(node) == "SWITCH ON DISABLED"


@pytest.mark.parametrize("path", [
    # (controlword, state it must reach); each path starts in SWITCH ON DISABLED.
    [(ENABLE_OPERATION, "SWITCH ON DISABLED"), (SWITCH_ON, "SWITCH ON DISABLED"),
     (SHUTDOWN, "READY TO SWITCH ON"), (SWITCH_ON, "SWITCHED ON"),                # 2, 3
     (ENABLE_OPERATION, "OPERATION ENABLED"), (DISABLE_OPERATION, "SWITCHED ON"),  # 4, 5
     (SHUTDOWN, "READY TO SWITCH ON"), (DISABLE_VOLTAGE, "SWITCH ON DISABLED")],   # 6, 7
    [(SHUTDOWN, "READY TO SWITCH ON"), (SWITCH_ON, "SWITCHED ON"),
     (ENABLE_OPERATION, "OPERATION ENABLED"), (SHUTDOWN, "READY TO SWITCH ON"),    # 8
     (SWITCH_ON, "SWITCHED ON"), (DISABLE_VOLTAGE, "SWITCH ON DISABLED"),          # 10
     (SHUTDOWN, "READY TO SWITCH ON"), (QUICK_STOP, "SWITCH ON DISABLED")],        # 7 (QS)
    [(SHUTDOWN, "READY TO SWITCH ON"), (ENABLE_OPERATION, "OPERATION ENABLED"),   # 3 + 4
     (DISABLE_VOLTAGE, "SWITCH ON DISABLED"),                                      # 9
     (SHUTDOWN, "READY TO SWITCH ON"), (SWITCH_ON, "SWITCHED ON"),
     (QUICK_STOP, "SWITCH ON DISABLED")],                                          # 10 (QS)
])
def test_controlword_transitions_give_the_standards_statuswords(
        bus: Bus, path: list[tuple[int, str]]) -> None:
    node = bus.nodes[1]
    assert _state(node) == "SWITCH ON DISABLED"
    for cw, want in path:
        node.sdo[0x6040].raw = cw
        sw = _sw(node)
        mask, value = SW[want]
        assert sw & mask == value, f"controlword 0x{cw:04X}: statusword 0x{sw:04X}, want {want}"
    assert _state(bus.nodes[2]) == "SWITCH ON DISABLED"  # the other node untouched


# --------------------------------------------------------------------------- written objects
def _writable(od: Any) -> dict[tuple[int, int], Any]:
    out = {}
    for obj in od.values():
        variables = [obj] if isinstance(obj, canopen.objectdictionary.ODVariable) \
            else list(obj.values())
        for var in variables:
            if var.writable:
                out[(var.index, var.subindex)] = var
    return out


# Every writable object of the EDS: a value the drive takes (read back), and values it must
# refuse with their abort code.  The behaviour of the ones that matter is tested below.
WRITABLE: dict[tuple[int, int], tuple[int, list[tuple[int, int]]]] = {
    (0x1005, 0): (0x80, [(0x81, ABORT_VALUE_RANGE), (0x40000080, ABORT_VALUE_RANGE)]),
    (0x1006, 0): (10000, []),
    (0x1017, 0): (0, []),
    (0x1400, 2): (255, [(250, ABORT_VALUE_RANGE)]),
    (0x1800, 2): (2, [(0, ABORT_VALUE_RANGE), (254, ABORT_VALUE_RANGE)]),
    (0x1801, 2): (1, [(255, ABORT_VALUE_RANGE)]),
    (0x1802, 2): (1, [(252, ABORT_VALUE_RANGE)]),
    (0x2001, 0): (10, [(0, ABORT_TOO_LOW)]),
    (0x6007, 0): (3, [(0, ABORT_VALUE_RANGE), (4, ABORT_VALUE_RANGE),
                      (-1, ABORT_VALUE_RANGE)]),
    (0x6040, 0): (DISABLE_VOLTAGE, []),
    (0x605A, 0): (6, [(3, ABORT_VALUE_RANGE), (7, ABORT_VALUE_RANGE),
                      (9, ABORT_VALUE_RANGE)]),
    (0x605E, 0): (1, [(3, ABORT_VALUE_RANGE), (-2, ABORT_VALUE_RANGE)]),
    (0x6060, 0): (CYCLIC_SYNCHRONOUS_TORQUE, [(9, ABORT_VALUE_RANGE), (1, ABORT_VALUE_RANGE)]),
    (0x6071, 0): (0, []),
    (0x6072, 0): (1000, [(30001, ABORT_TOO_HIGH)]),
    (0x6087, 0): (20000, [(0, ABORT_TOO_LOW)]),
}


def test_every_writable_object_is_taken_or_refused_with_its_abort_code(bus: Bus) -> None:
    node = bus.nodes[1]
    assert set(_writable(node.object_dictionary)) == set(WRITABLE), \
        "a writable object of the EDS that this test does not cover"
    for (index, subindex), (good, bad) in WRITABLE.items():
        var = _var(node, index, subindex)
        for value, code in bad:
            before = var.raw
            got = _abort(lambda v=var, x=value: setattr(v, "raw", x))
            assert got == code, f"0x{index:04X}:{subindex} = {value}: abort 0x{got:08X}"
            assert var.raw == before  # a refused write changes nothing
        var.raw = good
        assert var.raw == good
    # Read-only objects: CiA 301 abort 0x06010002.
    for index, subindex in ((0x1000, 0), (0x1001, 0), (0x6041, 0), (0x603F, 0), (0x6076, 0),
                            (0x1A00, 1), (0x1600, 0), (0x1400, 1), (0x608F, 1), (0x6502, 0)):
        var = _var(node, index, subindex)
        value = var.raw
        assert _abort(lambda v=var, x=value: setattr(v, "raw", x)) == ABORT_READ_ONLY


def test_tpdo_transmission_type_n_sends_on_every_nth_sync(bus: Bus) -> None:
    node = bus.nodes[1]
    node.sdo[0x1800][2].raw = 3
    node.nmt.state = "OPERATIONAL"
    since = time.perf_counter()
    for _ in range(6):
        bus.network.sync.transmit()
        time.sleep(0.01)
    assert bus.wait_for(lambda: len(bus.seen(0x281, since)) == 6)
    time.sleep(0.05)
    assert len(bus.seen(0x181, since)) == 2  # TPDO1 on SYNC 3 and 6, TPDO2 on each


def test_quick_stop_option_6_stays_in_quick_stop_active(bus: Bus) -> None:
    node = bus.nodes[1]
    node.sdo[0x605A].raw = 6
    _enable_by_sdo(node)
    node.sdo[0x6040].raw = QUICK_STOP                                # transition 11
    time.sleep(0.05)
    assert _state(node) == "QUICK STOP ACTIVE"  # option 6: it does not switch off
    assert _abort(lambda: _write(node, 0x605A, 2)) == ABORT_DEVICE_STATE
    node.sdo[0x6040].raw = ENABLE_OPERATION                          # transition 16
    assert _state(node) == "OPERATION ENABLED"
    node.sdo[0x6040].raw = QUICK_STOP
    node.sdo[0x6040].raw = DISABLE_VOLTAGE                           # transition 12
    assert _state(node) == "SWITCH ON DISABLED"
    node.sdo[0x605A].raw = 2
    _enable_by_sdo(node)
    node.sdo[0x6040].raw = QUICK_STOP
    assert bus.wait_for(lambda: _state(node) == "SWITCH ON DISABLED")  # option 2: it does


def test_the_torque_slope_written_sets_the_ramp(bus: Bus) -> None:
    node = bus.nodes[1]
    target = 3000  # per mille of the rated torque
    ramp = 0.5     # [s] at the slope written below; the shipped slope takes ~0.04 s
    node.sdo[0x6087].raw = round(target / ramp)
    _enable_by_sdo(node)
    node.sdo[0x6071].raw = target  # by SDO: acts at once
    sent = time.perf_counter()
    node.sdo[0x6040].raw = QUICK_STOP
    # The drive cannot have received the quick stop before it was sent, so it ramps until
    # at least `sent + ramp`: every answer that arrives before then says QUICK STOP ACTIVE.
    early = _states_until(node, sent + 0.8 * ramp)
    assert early and {state for _, state in early} == {"QUICK STOP ACTIVE"}, early
    assert bus.wait_for(lambda: _state(node) == "SWITCH ON DISABLED")
    assert time.perf_counter() - sent >= ramp


def _states_until(node: Any, end: float) -> list[tuple[float, str]]:
    """The states the drive answers with (and when each answer arrived) until ``end``."""
    out = []
    while True:
        sw = _sw(node)
        answered = time.perf_counter()
        if answered >= end:
            return out
        out.append((answered, state_of(sw)))


def test_the_slope_cannot_change_during_a_ramp(bus: Bus) -> None:
    node = bus.nodes[1]
    node.sdo[0x6087].raw = 1000  # 3000 per mille: a 3 s ramp
    _enable_by_sdo(node)
    node.sdo[0x6071].raw = 3000
    node.sdo[0x6040].raw = QUICK_STOP
    assert _abort(lambda: _write(node, 0x6087, 50000)) == ABORT_DEVICE_STATE
    assert node.sdo[0x6087].raw == 1000
    node.sdo[0x6040].raw = DISABLE_VOLTAGE  # transition 12: off at once
    assert _state(node) == "SWITCH ON DISABLED"


def test_watchdog_periods_written_take_effect_and_the_fault_is_reported(bus: Bus) -> None:
    node = bus.nodes[1]
    period = 0.01
    periods = 40  # 0.4 s; the shipped 3 would fault after 0.03 s
    node.sdo[0x1006].raw = round(period * 1e6)
    node.sdo[0x2001].raw = periods
    node.rpdo.read()
    node.nmt.state = "OPERATIONAL"
    rpdo = node.rpdo[1]
    rpdo["Target torque"].raw = 0
    for cw, want in ((SHUTDOWN, "READY TO SWITCH ON"), (SWITCH_ON, "SWITCHED ON"),
                     (ENABLE_OPERATION, "OPERATION ENABLED")):
        rpdo["Controlword"].raw = cw
        rpdo.transmit()
        assert bus.wait_for(lambda w=want: _state(node) == w)
    # The cyclic exchange: SYNC (arms the watchdog) and an RPDO per period, sent by hand.
    last = time.perf_counter()
    for _ in range(5):
        bus.network.sync.transmit()
        last = time.perf_counter()
        rpdo.transmit()
        time.sleep(period)
    # No more RPDOs: SYNCs go on.  Until `last + periods * period` the drive cannot fault.
    bus.network.sync.start(period)
    limit = last + periods * period
    early = _states_until(node, last + 0.8 * periods * period)
    assert {state for _, state in early} <= {"OPERATION ENABLED"}, \
        [(round(t - last, 3), state) for t, state in early]
    assert bus.wait_for(lambda: _state(node) == "FAULT")
    assert time.perf_counter() >= limit
    # In FAULT the error register and the error code say why (CiA 301, CiA 402).
    register = node.sdo[0x1001].raw
    assert register & ERROR_REGISTER_GENERIC
    assert register & ERROR_REGISTER_COMMUNICATION
    assert node.sdo[0x603F].raw == EMCY_RPDO_TIMEOUT
    assert bus.wait_for(lambda: any(e.code == EMCY_RPDO_TIMEOUT for e in node.emcy.active))
    # Fault reset (rising edge of bit 7) clears them and sends the EMCY "error reset".
    node.sdo[0x6040].raw = FAULT_RESET
    assert _state(node) == "SWITCH ON DISABLED"
    assert node.sdo[0x1001].raw == 0 and node.sdo[0x603F].raw == 0
    assert bus.wait_for(lambda: not node.emcy.active and node.emcy.log[-1].code == 0)


@pytest.mark.parametrize(("option", "quick_stop_option", "after"), [
    (1, 2, "FAULT"),                 # fault signal
    (2, 2, "SWITCH ON DISABLED"),    # disable voltage
    (3, 6, "QUICK STOP ACTIVE"),     # quick stop, by 0x605A = 6: it stays there
    (3, 2, "SWITCH ON DISABLED"),    # quick stop, by 0x605A = 2
])
def test_entering_stopped_applies_the_abort_connection_option_code(
        bus: Bus, option: int, quick_stop_option: int, after: str) -> None:
    node = bus.nodes[1]
    node.sdo[0x6007].raw = option
    node.sdo[0x605A].raw = quick_stop_option
    _enable_by_sdo(node)
    node.nmt.state = "STOPPED"
    time.sleep(0.05)
    node.nmt.state = "PRE-OPERATIONAL"
    assert bus.wait_for(lambda: _state(node) == after)
    if after == "FAULT":
        assert node.sdo[0x1001].raw & ERROR_REGISTER_GENERIC
        assert node.sdo[0x603F].raw != 0
    else:
        assert node.sdo[0x1001].raw == 0
    assert _state(bus.nodes[2]) == "SWITCH ON DISABLED"  # addressed to node 1 only


def test_fault_reaction_and_fault_reset_on_the_rising_edge_only(bus: Bus) -> None:
    node = bus.nodes[1]
    target, ramp = 3000, 0.6
    node.sdo[0x6087].raw = round(target / ramp)
    _enable_by_sdo(node)
    node.sdo[0x6071].raw = target
    node.sdo[0x6040].raw = FAULT_RESET  # no command outside FAULT: it stays enabled
    assert _state(node) == "OPERATION ENABLED"
    sent = time.perf_counter()
    node.nmt.state = "STOPPED"  # 0x6007 = 1: fault; 0x605E = 2: ramp at the slope
    node.nmt.state = "PRE-OPERATIONAL"
    early = _states_until(node, sent + 0.8 * ramp)
    assert early and {state for _, state in early} == {"FAULT REACTION ACTIVE"}, early
    assert bus.wait_for(lambda: _state(node) == "FAULT")
    assert time.perf_counter() - sent >= ramp
    node.sdo[0x6040].raw = FAULT_RESET  # bit 7 was already 1: no rising edge
    assert _state(node) == "FAULT"
    node.sdo[0x6040].raw = SHUTDOWN     # no other command leaves FAULT
    assert _state(node) == "FAULT"
    node.sdo[0x6040].raw = FAULT_RESET  # 0 -> 1
    assert _state(node) == "SWITCH ON DISABLED"
    assert node.sdo[0x1001].raw == 0 and node.sdo[0x603F].raw == 0


def test_max_torque_written_limits_the_torque(bus: Bus) -> None:
    """0x6072 takes effect: the torque actual value (0x6077, TPDO1) stays within it."""
    for n in bus.nodes.values():
        n.sdo[0x6072].raw = 500  # per mille
        n.tpdo.read()
        n.nmt.state = "OPERATIONAL"
        _enable_by_sdo(n)
        n.sdo[0x6071].raw = 2000
    node = bus.nodes[1]
    # Both axes enabled: the brake opens at the next SYNC, and the torque acts.
    for _ in range(4):
        bus.network.sync.transmit()
        time.sleep(0.02)
        for n in bus.nodes.values():
            n.sdo[0x6071].raw = 2000
    tpdo = node.tpdo[1]
    assert [v.index for v in tpdo.map] == [0x6041, 0x6064, 0x6077]  # as the drive reports
    since = time.perf_counter()
    bus.network.sync.transmit()
    assert bus.wait_for(lambda: bool(bus.seen(0x181, since)))
    assert state_of(tpdo["Statusword"].raw) == "OPERATION ENABLED"
    assert tpdo["Torque actual value"].raw == 500  # clipped at 0x6072, not the 2000 asked
