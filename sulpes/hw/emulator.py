"""A CiA 402 SEA drive emulator on a CAN bus: the plant behind the real protocol.

:class:`DriveEmulator` holds one ``canopen`` :class:`~canopen.LocalNode` per joint, each with
the shipped EDS (:mod:`sulpes.hw.eds`), and runs the SEA plant of the scenario
(:func:`sulpes.hw.sim.scenario_plant`) behind them.  It answers on python-can's ``virtual``
bus (in this process) or on Linux ``socketcan`` (``vcan0``) where that exists.

What it does, as a drive would:

* SDO access to every object of the EDS; the controlword (0x6040) drives the CiA 402 state
  machine of :class:`~sulpes.hw.cia402.DriveLogic`, which acts on it at once;
* on each SYNC (0x80): the physics is stepped to the SYNC's arrival in whole plant steps, the
  target torques received since the last SYNC become active (synchronous RPDO, CiA 301), and
  the three TPDOs of each axis are sent with the values sampled at that SYNC;
* the drive watchdog: a thread that looks every half period; when no target has arrived for
  0x2001 × 0x1006 (3 periods) it raises a fault (abort connection option code 0x6007 = 1):
  the torque ramps to zero at the torque slope 0x6087 and the power stage switches off.  That
  thread also steps the physics while SYNCs are missing, so the ramp happens in time;
* the holding brake opens at the first SYNC with every axis in OPERATION_ENABLED (the plant does
  not move before the cyclic exchange starts).

Faults to inject (tests): :meth:`DriveEmulator.drop_targets` (RPDOs lost on the bus),
:meth:`DriveEmulator.drop_measurements` (TPDOs lost), :meth:`DriveEmulator.mute` (the drive
stops answering entirely; its firmware goes on).

Limitation: the emulator shares the Python interpreter with the loop.  A controller that hangs
while holding the GIL (native code that never releases it) stops the emulator's threads too;
a real drive is unaffected by that.
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from sulpes.hw.cia402 import MODE_CST, DriveLogic, DriveParams, State
from sulpes.hw.drive import require_extra
from sulpes.hw.eds import EDS_PATH, PdoCodec, Units, codec_for
from sulpes.hw.sim import scenario_plant
from sulpes.robot import Robot
from sulpes.scenarios import Scenario
from sulpes.task import JointTrajectory

_NOTIFIER_CYCLE = 0.05
"""Longest wait of the bus reader thread [s] (canopen's default, 1 s, delays every close)."""

__all__ = ["DriveEmulator"]

SYNC_COB_ID = 0x80


class DriveEmulator:
    """``n`` emulated CiA 402 SEA drives (node IDs ``node_ids``) sharing one plant.

    Args:
        robot, scenario, trajectory: The plant, as for :class:`~sulpes.hw.sim.SimDrive`.
        channel: Bus channel (``virtual``: any name shared with the master; ``socketcan``:
            e.g. ``vcan0``).
        interface: python-can interface.
        node_ids: One node ID per joint; default 1 … n.
        plant_dt: Plant step h [s]; default the trajectory's grid step.
        params: Firmware limits; default the robot's torque limits.
        eds: The EDS the nodes hold.
    """

    def __init__(self, robot: Robot, scenario: Scenario, trajectory: JointTrajectory, *,
                 channel: str = "sulpes", interface: str = "virtual",
                 node_ids: Sequence[int] | None = None, plant_dt: float | None = None,
                 params: DriveParams | None = None, eds: str | Path = EDS_PATH,
                 clock: Callable[[], float] = time.perf_counter) -> None:
        self.robot = robot
        self.n = robot.nq
        self.scenario = scenario
        self.trajectory = trajectory
        self.channel = channel
        self.interface = interface
        self.node_ids = tuple(node_ids) if node_ids is not None else tuple(range(1, self.n + 1))
        self.plant_dt = float(trajectory.t[1] - trajectory.t[0]) if plant_dt is None \
            else float(plant_dt)
        self.params = params if params is not None else DriveParams(
            torque_limit=tuple(robot.torque_limit.tolist()))
        self.eds = Path(eds)
        self._clock = clock
        self.logic = DriveLogic(self.params, self.n)
        self.units = [Units.for_limit(float(limit)) for limit in self.params.torque_limit]
        self._lock = threading.RLock()
        self._network: Any = None
        self._nodes: list[Any] = []
        self._tpdo: list[list[PdoCodec]] = []
        self._rpdo: list[PdoCodec] = []
        self._rpdo_axis: dict[int, int] = {}
        self._on_receipt: list[bool] = []
        self._t_start = math.nan
        self._physics_start: float | None = None
        self._steps = 0
        self._tau = np.zeros(self.n)
        self._values: list[dict[tuple[int, int], int]] = [{} for _ in range(self.n)]
        self._armed = False
        self._drop_targets = 0
        self._drop_measurements = 0
        self._muted = False
        self._stop = threading.Event()
        self._watchdog: threading.Thread | None = None
        self.syncs = 0
        """SYNCs received."""
        self.plant, _ = scenario_plant(robot, scenario, trajectory, self.plant_dt)

    # ----------------------------------------------------------------- life cycle
    def start(self) -> DriveEmulator:
        """Connect to the bus, create the nodes, start the watchdog thread."""
        canopen = require_extra("canopen")
        warm, _ = scenario_plant(self.robot, self.scenario, self.trajectory, self.plant_dt)
        for _ in range(3):  # compile what compiles before any SYNC has to wait for it
            warm.step(np.zeros(self.n))
            warm.measure()
        self._t_start = self._clock()
        network = canopen.Network()
        network.NOTIFIER_CYCLE = _NOTIFIER_CYCLE  # so that disconnect() does not wait 1 s
        network.connect(interface=self.interface, channel=self.channel,
                        receive_own_messages=False)
        self._network = network
        for axis, node_id in enumerate(self.node_ids):
            od = canopen.import_od(str(self.eds), node_id)
            node = canopen.LocalNode(node_id, od)
            network.add_node(node)
            units = self.units[axis]
            self._set(node, 0x6076, 0, round(units.rated_torque * 1000))
            self._set(node, 0x6072, 0, units.max_torque_permille)
            self._set(node, 0x6087, 0,
                      round(self.params.torque_slope / units.rated_torque * 1000))
            self._set(node, 0x2001, 0, self.params.watchdog_periods)
            node.add_read_callback(self._reader(axis))
            node.add_write_callback(self._writer(axis))
            node.tpdo.read(from_od=True)
            node.rpdo.read(from_od=True)
            self._tpdo.append([codec_for(node.tpdo[i]) for i in sorted(node.tpdo.map)
                               if node.tpdo[i].enabled and node.tpdo[i].map])
            rpdo = codec_for(node.rpdo[1])
            self._on_receipt.append(node.rpdo[1].trans_type >= 254)
            self._rpdo.append(rpdo)
            self._rpdo_axis[rpdo.cob_id] = axis
            network.unsubscribe(rpdo.cob_id)
            network.subscribe(rpdo.cob_id, self._on_rpdo)
            node.nmt.state = "PRE-OPERATIONAL"
            self._nodes.append(node)
        network.subscribe(SYNC_COB_ID, self._on_sync)
        self._sample()
        self._watchdog = threading.Thread(target=self._watch, name="sulpes-drive-watchdog",
                                          daemon=True)
        self._watchdog.start()
        return self

    def stop(self) -> None:
        """Stop the watchdog thread and leave the bus."""
        self._stop.set()
        if self._watchdog is not None:
            self._watchdog.join(timeout=1.0)
        if self._network is not None:
            self._network.disconnect()
            self._network = None

    def __enter__(self) -> DriveEmulator:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    @staticmethod
    def _set(node: Any, index: int, subindex: int, value: int) -> None:
        od = node.object_dictionary[index]
        od = od[subindex] if subindex or not hasattr(od, "encode_raw") else od
        node.data_store.setdefault(index, {})[subindex] = od.encode_raw(value)

    # ----------------------------------------------------------------- clock and physics
    def now(self) -> float:
        """The drive's clock [s] since :meth:`start`."""
        return self._clock() - self._t_start

    def _advance(self, t: float) -> None:
        """Step the plant to drive time ``t`` (whole plant steps), once the brake is open."""
        if self._physics_start is None:
            return
        h = self.plant_dt
        target = math.floor((t - self._physics_start) / h + 1e-9)
        logic, tau, plant = self.logic, self._tau, self.plant
        while self._steps < target:
            ts = self._physics_start + self._steps * h
            if self._armed:
                logic.watchdog(ts)
            logic.torque(ts, tau)
            plant.step(tau)
            self._steps += 1

    def _sample(self) -> None:
        """Latch every axis's actual values from the plant (at a SYNC)."""
        m = self.plant.measure()
        applied = self.plant.last_applied() if self._physics_start is not None \
            else np.zeros(self.n)
        for axis in range(self.n):
            u = self.units[axis]
            v = self._values[axis]
            v[(0x6041, 0)] = self.logic.statusword(axis)
            v[(0x6064, 0)] = _int32(m.theta_motor[axis] * u.motor_increments)
            v[(0x606C, 0)] = _int32(m.dtheta_motor[axis] * u.motor_increments)
            v[(0x6077, 0)] = u.torque_to_permille(float(applied[axis]))
            v[(0x60E4, 1)] = _int32(m.theta_link[axis] * u.link_increments)
            v[(0x60E5, 1)] = _int32(m.dtheta_link[axis] * u.link_increments)
            v[(0x2000, 0)] = _int32(m.spring_torque[axis] * 1e6)
            v[(0x6061, 0)] = MODE_CST

    # ----------------------------------------------------------------- bus handlers
    def _on_sync(self, can_id: int, data: bytes, timestamp: float) -> None:
        if self._muted:
            return
        with self._lock:
            t = self.now()
            self.syncs += 1
            if self._physics_start is None and self.logic.operating:
                self._physics_start = t
            if self.logic.operating and not self._armed:
                self._armed = True
                self.logic.arm_watchdog(t)
            self._advance(t)
            self.logic.sync(t)
            if self._armed:
                self.logic.watchdog(t)
            self.logic.torque(t)
            self._sample()
            if self._drop_measurements > 0:
                self._drop_measurements -= 1
                return
            if self._drop_targets > 0:
                self._drop_targets -= 1
            frames = []
            for axis in range(self.n):
                if self._nodes[axis].nmt.state != "OPERATIONAL":
                    continue
                values = self._values[axis]
                for codec in self._tpdo[axis]:
                    frames.append((codec.cob_id,
                                   codec.pack(*(values[o] for o in codec.objects))))
        for cob_id, payload in frames:
            self._network.send_message(cob_id, payload)

    def _on_rpdo(self, can_id: int, data: bytes, timestamp: float) -> None:
        if self._muted or self._drop_targets > 0:
            return
        axis = self._rpdo_axis[can_id]
        codec = self._rpdo[axis]
        if len(data) < codec.fmt.size:
            return
        values = dict(zip(codec.objects, codec.unpack(data), strict=True))
        with self._lock:
            t = self.now()
            self._advance(t)
            if (0x6040, 0) in values:
                self.logic.controlword(axis, values[(0x6040, 0)], t)
            if (0x6071, 0) in values:
                torque = self.units[axis].permille_to_torque(values[(0x6071, 0)])
                self.logic.set_target(axis, torque, t, actuate=self._on_receipt[axis])

    def _reader(self, axis: int) -> Callable[..., Any]:
        def read(index: int, subindex: int, od: Any) -> Any:
            if index == 0x6041:
                with self._lock:
                    self.logic.torque(self.now())
                    return self.logic.statusword(axis)
            key = (index, subindex)
            if key in self._values[axis] and index != 0x6041:
                return self._values[axis][key]
            return None
        return read

    def _writer(self, axis: int) -> Callable[..., None]:
        def write(index: int, subindex: int, od: Any, data: bytes) -> None:
            value = od.decode_raw(data)
            if index == 0x6040:
                with self._lock:
                    t = self.now()
                    self._advance(t)
                    self.logic.controlword(axis, int(value), t)
            elif index == 0x1006:
                with self._lock:
                    self.logic.period = int(value) * 1e-6 if value else math.inf
            elif index == 0x6060 and value != MODE_CST:
                canopen_sdo = require_extra("canopen.sdo")
                raise canopen_sdo.SdoAbortedError(0x06090030)  # value range exceeded
            elif index == 0x6071:
                with self._lock:
                    t = self.now()
                    torque = self.units[axis].permille_to_torque(int(value))
                    self.logic.set_target(axis, torque, t, actuate=self._on_receipt[axis])
        return write

    # ----------------------------------------------------------------- watchdog
    def _watch(self) -> None:
        """The firmware's own thread: steps the physics to the wall clock a few times per
        period (so a SYNC finds it nearly done) and runs the drive watchdog."""
        while not self._stop.is_set():
            period = self.logic.period
            wait = max(self.plant_dt, 0.25 * period) if math.isfinite(period) else 0.005
            if self._stop.wait(min(wait, 0.005)):
                return
            with self._lock:
                t = self.now()
                self._advance(t)
                if self._armed:
                    self.logic.watchdog(t)
                self.logic.torque(t)

    # ----------------------------------------------------------------- faults
    def drop_targets(self, syncs: int) -> None:
        """Lose every RPDO until ``syncs`` more SYNCs have passed (a bus fault)."""
        with self._lock:
            self._drop_targets = int(syncs)

    def drop_measurements(self, syncs: int) -> None:
        """Send no TPDOs on the next ``syncs`` SYNCs."""
        with self._lock:
            self._drop_measurements = int(syncs)

    def mute(self) -> None:
        """Stop answering on the bus (SYNC, RPDO, SDO); the firmware and its watchdog go on."""
        with self._lock:
            self._muted = True
            for node in self._nodes:
                self._network.unsubscribe(node.sdo.rx_cobid)

    # ----------------------------------------------------------------- inspection
    @property
    def states(self) -> list[State]:
        with self._lock:
            self.logic.torque(self.now())
            return list(self.logic.states)

    def safe_time(self) -> float | None:
        """Drive time [s] at which every axis had its power stage off, or None."""
        with self._lock:
            self.logic.torque(self.now())
            return self.logic.safe_since()

    def wall_time(self, t: float) -> float:
        """The loop clock's time of drive time ``t``."""
        return self._t_start + t


def _int32(value: float) -> int:
    return int(max(-2147483648, min(2147483647, round(value))))
