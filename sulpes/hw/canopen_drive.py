"""The ``canopen`` backend: CiA 402 SEA drives over CAN, cyclic synchronous torque mode.

One node per joint.  :meth:`CanopenDrive.open` first sends each node an NMT reset
communication and waits for its boot-up frame (the node is then PRE-OPERATIONAL, with its
communication objects at their defaults, whatever an earlier master left).  It then
configures each node by SDO: it checks the device type (0x1000: profile 402) and that cyclic
synchronous torque is supported (0x6502 bit 9), writes the communication cycle period
(0x1006), the mode (0x6060 = 10) and the RPDO's transmission type (0x1400:02), reads the
units (0x6076 rated torque, 0x6072 max torque, 0x608F encoder resolution, 0x2002 link
encoder) and reads the PDO mapping back from the drive, checking that it carries every object
the loop needs (:data:`sulpes.hw.eds.PROCESS_DATA`); last it starts the node (NMT
OPERATIONAL: PDOs act only there).  :meth:`~CanopenDrive.enable` walks the CiA 402 state
machine by SDO (shutdown → switch on → enable operation), checking the statusword at each
step.

The cyclic exchange runs on the loop's clock, in the loop's thread, on a bus of its own that
hears only the TPDOs (canopen's bus, for SDO/NMT/EMCY/heartbeat, hears no PDO; no callback
thread takes part).  Each cycle, :meth:`~CanopenDrive.read` drops TPDOs that came after an
earlier read gave up, sends a SYNC and receives the three TPDOs of every node (at most
``read_timeout`` · T; then :class:`~sulpes.errors.DriveTimeoutError`), and
:meth:`~CanopenDrive.write` sends one RPDO per node (controlword "enable operation" and the
target torque).  The drive actuates the target at the next SYNC, so a command computed from
the sample of SYNC k acts from SYNC k+1: one period of transport delay, inherent to
SYNC-driven CST.

:meth:`~CanopenDrive.quick_stop` sends controlword 0x0002 in the RPDO of every node (the drive
acts on the controlword at once); :meth:`~CanopenDrive.close` then waits, by SDO, for every
node to report a state with its power stage off, disables the voltage, and leaves the bus.
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from sulpes.errors import DriveTimeoutError, HardwareError
from sulpes.hw.cia402 import (
    CW_DISABLE_VOLTAGE,
    CW_ENABLE_OPERATION,
    CW_QUICK_STOP,
    CW_SHUTDOWN,
    CW_SWITCH_ON,
    MODE_CST,
    State,
    state_from_statusword,
)
from sulpes.hw.drive import Drive, require_extra
from sulpes.hw.eds import EDS_PATH, PROCESS_DATA, PdoCodec, Units, codec_for
from sulpes.signals import Measurement

_NOTIFIER_CYCLE = 0.05
"""Longest wait of the bus reader thread [s] (canopen's default, 1 s, delays every close)."""

__all__ = ["CanopenDrive"]

_SERVICE_FILTERS = ({"can_id": 0x000, "can_mask": 0x7FF},   # NMT
                    {"can_id": 0x080, "can_mask": 0x780},   # SYNC, EMCY 0x81-0xFF
                    {"can_id": 0x580, "can_mask": 0x780},   # SDO responses
                    {"can_id": 0x700, "can_mask": 0x780})   # boot-up, heartbeat
"""What canopen's own bus hears: no PDO (the cyclic exchange reads those itself)."""

_SAFE = (State.SWITCH_ON_DISABLED, State.FAULT, State.NOT_READY_TO_SWITCH_ON)


class CanopenDrive(Drive):
    """``n`` CiA 402 drives on one CAN bus, as one :class:`~sulpes.hw.drive.Drive`.

    Args:
        n: Number of joints (one node each).
        channel: Bus channel (``virtual``: the emulator's channel name; ``socketcan``: e.g.
            ``can0``).
        interface: python-can interface name.
        node_ids: Node ID of each joint, in joint order; default 1 … n.
        eds: The EDS describing the drives.
        read_timeout: How long :meth:`read` waits for the TPDOs, as a fraction of the period.
        stop_timeout: How long :meth:`close` waits for the drives to report safe [s].
        actuation: ``sync``: the RPDO is synchronous (0x1400:02 = 1), its target acts from
            the next SYNC (one period of delay); ``receipt``: asynchronous (255), the target
            acts when it arrives.
        boot_timeout: How long :meth:`open` waits for each node's boot-up frame after the
            NMT reset communication [s].
    """

    name = "canopen"

    def __init__(self, n: int, *, channel: str = "sulpes", interface: str = "virtual",
                 node_ids: Sequence[int] | None = None, eds: str | Path = EDS_PATH,
                 read_timeout: float = 0.8, stop_timeout: float = 1.0,
                 actuation: str = "sync", boot_timeout: float = 2.0,
                 clock: Callable[[], float] = time.perf_counter) -> None:
        self.n = n
        self.channel = channel
        self.interface = interface
        self.node_ids = tuple(node_ids) if node_ids is not None else tuple(range(1, n + 1))
        if len(self.node_ids) != n:
            raise HardwareError(f"{len(self.node_ids)} node IDs for {n} joints; give one per "
                                "joint.")
        self.eds = Path(eds)
        if actuation not in ("sync", "receipt"):
            raise HardwareError(f"actuation {actuation!r}: use 'sync' or 'receipt'.")
        self.actuation = actuation
        self.read_timeout = float(read_timeout)
        self.stop_timeout = float(stop_timeout)
        self.boot_timeout = float(boot_timeout)
        self._clock = clock
        self._network: Any = None
        self._nodes: list[Any] = []
        self.units: list[Units] = []
        self._tpdo: dict[int, tuple[int, PdoCodec]] = {}
        self._rpdo: list[PdoCodec] = []
        self._expected = 0
        self._frames: dict[int, Any] = {}
        self._cyclic: Any = None
        self._sync: Any = None
        self.late_frames = 0
        """TPDOs that arrived after their read had timed out (dropped at the next read)."""
        self._values: list[dict[tuple[int, int], int]] = [{} for _ in range(n)]
        self.period = math.nan
        self._t0 = math.nan
        self._status = [0] * n
        self._stopped = False
        self.close_report: dict[str, Any] = {}

    # ----------------------------------------------------------------- configuration
    def open(self, period: float) -> None:
        canopen = require_extra("canopen")
        require_extra("can")
        from sulpes.hw.udpbus import open_bus

        self.period = float(period)
        # canopen's bus (SDO, NMT, EMCY, heartbeat) hears no PDO: the cyclic exchange has a
        # bus of its own, read by the loop's thread (a socketcan socket with kernel filters;
        # the udp bus's hub filters the same way).
        network = canopen.Network(open_bus(self.interface, self.channel, _SERVICE_FILTERS))
        network.NOTIFIER_CYCLE = _NOTIFIER_CYCLE  # so that disconnect() does not wait 1 s
        network.connect()
        self._network = network
        try:
            nodes = [network.add_node(node_id, str(self.eds)) for node_id in self.node_ids]
            for node in nodes:
                self._reset_communication(node)
            for node_id, node in zip(self.node_ids, nodes, strict=True):
                self._nodes.append(self._configure(node, node_id))
            for axis, node in enumerate(self._nodes):
                for i in sorted(node.tpdo.map):
                    pdo = node.tpdo[i]
                    if pdo.enabled and pdo.map:
                        codec = codec_for(pdo)
                        self._tpdo[codec.cob_id] = (axis, codec)
                        network.unsubscribe(codec.cob_id)
                self._rpdo.append(codec_for(node.rpdo[1]))
            self._expected = len(self._tpdo)
            self._cyclic = open_bus(self.interface, self.channel,
                                    [{"can_id": c, "can_mask": 0x7FF} for c in self._tpdo])
            self._sync = can_message(0x80, b"")
            for node in self._nodes:
                node.nmt.state = "OPERATIONAL"
            self._warm_up()
        except BaseException:
            if self._cyclic is not None:
                self._cyclic.shutdown()
                self._cyclic = None
            network.disconnect()
            self._network = None
            raise

    def _reset_communication(self, node: Any) -> None:
        """NMT reset communication, then wait for the node's boot-up frame (0x700 + ID, 0x00).

        Raises:
            HardwareError: No boot-up within ``boot_timeout``.
        """
        booted = threading.Event()

        def heard(state: int) -> None:
            if state == 0:
                booted.set()

        node.nmt.add_heartbeat_callback(heard)
        node.nmt.state = "RESET COMMUNICATION"
        if not booted.wait(self.boot_timeout):
            raise HardwareError(
                f"CANopen node {node.id} on {self.interface}:{self.channel} sent no boot-up "
                f"frame within {self.boot_timeout:g} s of an NMT reset communication. Check "
                "that the drive is powered, its node ID and the bus (bit rate, termination).")

    def _warm_up(self, exchanges: int = 10) -> None:
        """A few SYNC/TPDO exchanges before the drive is enabled (it does not move): the first
        pass through the bus and decoding code is slow and must not be a cycle."""
        self._t0 = self._clock()
        period = self.period
        self.period = max(period, 0.05)
        try:
            for _ in range(exchanges):
                try:
                    self.read()
                except DriveTimeoutError:
                    continue
                time.sleep(1e-3)
        finally:
            self.period = period

    def _configure(self, node: Any, node_id: int) -> Any:
        sdo_error = require_extra("canopen.sdo").SdoCommunicationError
        aborted = require_extra("canopen.sdo").SdoAbortedError
        where = f"CANopen node {node_id} on {self.interface}:{self.channel}"
        node.sdo.RESPONSE_TIMEOUT = 0.2
        try:
            device_type = node.sdo[0x1000].raw
            if device_type & 0xFFFF != 402:
                raise HardwareError(f"{where}: device type 0x{device_type:08X} is not a CiA 402 "
                                    "drive (0x1000 low word must be 402).")
            if not node.sdo[0x6502].raw & (1 << 9):
                raise HardwareError(f"{where}: cyclic synchronous torque mode is not supported "
                                    "(0x6502 bit 9).")
            node.sdo[0x1006].raw = round(self.period * 1e6)
            node.sdo[0x6060].raw = MODE_CST
            rated = node.sdo[0x6076].raw / 1000.0
            if rated <= 0:
                raise HardwareError(f"{where}: motor rated torque 0x6076 is {rated} N·m.")
            increments = node.sdo[0x608F][1].raw / node.sdo[0x608F][2].raw
            gear = node.sdo[0x6091][1].raw / node.sdo[0x6091][2].raw
            self.units.append(Units(
                rated_torque=rated, max_torque_permille=int(node.sdo[0x6072].raw),
                motor_increments=increments * gear / (2 * math.pi),
                link_increments=node.sdo[0x2002].raw / (2 * math.pi)))
            node.sdo[0x1400][2].raw = 1 if self.actuation == "sync" else 255
            node.tpdo.read()
            node.rpdo.read()
        except (sdo_error, aborted) as err:
            raise HardwareError(f"{where}: SDO access failed ({err}). Check that the drive is "
                                "powered, its node ID and the bus.") from err
        mapped_tx = {(v.index, v.subindex) for i in node.tpdo.map for v in node.tpdo[i].map
                     if node.tpdo[i].enabled}
        mapped_rx = {(v.index, v.subindex) for v in node.rpdo[1].map}
        for kind, mapped in (("tpdo", mapped_tx), ("rpdo", mapped_rx)):
            missing = [o for o in PROCESS_DATA[kind] if o not in mapped]
            if missing:
                names = ", ".join(f"0x{i:04X}:{s:02X}" for i, s in missing)
                raise HardwareError(f"{where}: its {kind.upper()}s do not map {names}; map them "
                                    f"as in {self.eds.name} (docs/hardware.md).")
        return node

    # ----------------------------------------------------------------- state machine
    def _statusword(self, axis: int) -> int:
        return int(self._nodes[axis].sdo[0x6041].raw)

    def _command(self, axis: int, cw: int, want: State, timeout: float = 0.2) -> None:
        node = self._nodes[axis]
        node.sdo[0x6040].raw = cw
        end = self._clock() + timeout
        while True:
            state = state_from_statusword(self._statusword(axis))
            if state == want:
                return
            if self._clock() > end:
                raise HardwareError(f"CANopen node {self.node_ids[axis]}: controlword 0x{cw:04X}"
                                    f" should reach {want.name}, the drive reports "
                                    f"{state.name}.")
            time.sleep(1e-3)

    def enable(self, t0: float) -> None:
        self._t0 = float(t0)
        for axis in range(self.n):
            state = state_from_statusword(self._statusword(axis))
            if state == State.FAULT:
                raise HardwareError(f"CANopen node {self.node_ids[axis]} is in FAULT; reset it "
                                    "(controlword bit 7) after finding the cause.")
            self._command(axis, CW_SHUTDOWN, State.READY_TO_SWITCH_ON)
            self._command(axis, CW_SWITCH_ON, State.SWITCHED_ON)
            self._command(axis, CW_ENABLE_OPERATION, State.OPERATION_ENABLED)
            self._status[axis] = 0x0027

    # ----------------------------------------------------------------- cyclic exchange
    def _drain(self) -> None:
        """Drop frames that came after an earlier read gave up (they are a period old)."""
        recv = self._cyclic.recv
        while recv(0.0) is not None:
            self.late_frames += 1

    def read(self) -> Measurement:
        bus = self._cyclic
        self._drain()
        frames = self._frames
        frames.clear()
        sent = self._clock()
        bus.send(self._sync)
        wait = self.read_timeout * self.period
        end = sent + wait
        expected, tpdo = self._expected, self._tpdo
        while len(frames) < expected:
            left = end - self._clock()
            msg = bus.recv(left) if left > 0 else None
            if msg is None:
                raise DriveTimeoutError(f"{len(frames)} of {expected} TPDOs arrived within "
                                        f"{wait * 1e3:.2f} ms of the SYNC", wait)
            if msg.arbitration_id in tpdo:
                frames[msg.arbitration_id] = msg.data
        for cob_id, payload in frames.items():
            axis, codec = tpdo[cob_id]
            self._values[axis].update(zip(codec.objects, codec.unpack(payload), strict=True))
        n = self.n
        theta_m, dtheta_m = np.empty(n), np.empty(n)
        theta_l, dtheta_l = np.empty(n), np.empty(n)
        spring, applied = np.empty(n), np.empty(n)
        for axis in range(n):
            v, u = self._values[axis], self.units[axis]
            self._status[axis] = v[(0x6041, 0)]
            theta_m[axis] = v[(0x6064, 0)] / u.motor_increments
            dtheta_m[axis] = v[(0x606C, 0)] / u.motor_increments
            theta_l[axis] = v[(0x60E4, 1)] / u.link_increments
            dtheta_l[axis] = v[(0x60E5, 1)] / u.link_increments
            spring[axis] = v[(0x2000, 0)] * 1e-6
            applied[axis] = u.permille_to_torque(v[(0x6077, 0)])
        return Measurement(t=sent - self._t0, theta_motor=theta_m, dtheta_motor=dtheta_m,
                           theta_link=theta_l, dtheta_link=dtheta_l, spring_torque=spring,
                           applied_torque=applied)

    def write(self, motor_torque: np.ndarray) -> None:
        if self._stopped:
            return
        send = self._cyclic.send
        for axis in range(self.n):
            codec = self._rpdo[axis]
            target = self.units[axis].torque_to_permille(float(motor_torque[axis]))
            values = {(0x6040, 0): CW_ENABLE_OPERATION, (0x6071, 0): target}
            send(can_message(codec.cob_id, codec.pack(*(values[o] for o in codec.objects))))

    # ----------------------------------------------------------------- safety
    def quick_stop(self) -> None:
        self._stopped = True
        if self._network is None:
            return
        for axis in range(self.n):
            codec = self._rpdo[axis]
            values = {(0x6040, 0): CW_QUICK_STOP, (0x6071, 0): 0}
            try:
                self._network.send_message(codec.cob_id,
                                           codec.pack(*(values[o] for o in codec.objects)))
            except Exception:  # a dead bus must not stop the others from being told
                continue

    @property
    def operating(self) -> bool:
        return all(state_from_statusword(s) == State.OPERATION_ENABLED for s in self._status)

    @property
    def safe(self) -> bool:
        """Asks every node for its statusword (SDO)."""
        try:
            return all(state_from_statusword(self._statusword(a)) in _SAFE
                       for a in range(self.n))
        except Exception:
            return False

    def close(self) -> None:
        if self._network is None:
            return
        try:
            states = self._poll_states()
            if any(s not in _SAFE for s in states.values() if s is not None):
                self.quick_stop()
            end = self._clock() + self.stop_timeout
            while self._clock() < end:
                states = self._poll_states()
                if all(s in _SAFE for s in states.values() if s is not None):
                    break
                time.sleep(2e-3)
            self.close_report = {"states": {self.node_ids[a]: (s.name if s else "no answer")
                                            for a, s in states.items()}}
            for axis, state in states.items():
                if state is not None and state != State.FAULT:
                    try:
                        self._nodes[axis].sdo[0x6040].raw = CW_DISABLE_VOLTAGE
                    except Exception as err:
                        self.close_report[f"disable_{self.node_ids[axis]}"] = str(err)
            for node in self._nodes:
                node.nmt.state = "PRE-OPERATIONAL"
        finally:
            if self._cyclic is not None:
                self._cyclic.shutdown()
                self._cyclic = None
            self._network.disconnect()
            self._network = None

    def _poll_states(self) -> dict[int, State | None]:
        out: dict[int, State | None] = {}
        for axis in range(self.n):
            try:
                out[axis] = state_from_statusword(self._statusword(axis))
            except Exception:
                out[axis] = None  # the drive does not answer: its own watchdog stops it
        return out

    def describe(self) -> dict[str, Any]:
        return {"name": self.name, "joints": self.n, "interface": self.interface,
                "channel": self.channel, "node_ids": list(self.node_ids),
                "eds": self.eds.name, "read_timeout_periods": self.read_timeout,
                "actuation": self.actuation, "io_delay_s": self.io_delay,
                "late_frames": self.late_frames, "close": self.close_report}

    @property
    def io_delay(self) -> float:
        """One SYNC period with synchronous actuation (the target acts at the next SYNC), none
        on receipt (nan before :meth:`open` with ``sync``)."""
        return self.delay_for(self.period, self.actuation)

    @staticmethod
    def delay_for(period: float, actuation: str) -> float:
        """The I/O delay of this backend at ``period`` [s] with ``actuation``."""
        return float(period) if actuation == "sync" else 0.0


def can_message(can_id: int, data: bytes) -> Any:
    """A python-can message (standard ID unless above 0x7FF)."""
    import can

    return can.Message(arbitration_id=can_id, is_extended_id=can_id > 0x7FF, data=data)
