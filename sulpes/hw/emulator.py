"""A CiA 402 SEA drive emulator on a CAN bus: the plant behind the real protocol.

:class:`DriveEmulator` holds one ``canopen`` :class:`~canopen.LocalNode` per joint, each with
the shipped EDS (:mod:`sulpes.hw.eds`), and runs the SEA plant of a
:class:`~sulpes.sim.setup.PlantSetup` behind them (:func:`sulpes.sim.setup.plant_setup`: the
start of ``run_scenario`` and of :class:`~sulpes.hw.sim.SimDrive`).  It answers on
python-can's ``virtual`` bus (in this process) or on Linux ``socketcan`` (``vcan0``) where
that exists.

What it does, as a drive would (CiA 301 / CiA 402):

* NMT: each node sends its boot-up frame (0x700 + ID, data 0x00) when the emulator starts and
  after every NMT reset node / reset communication, and is then PRE-OPERATIONAL.  Reset
  communication restores the communication objects (0x1000-0x1FFF) to their defaults, reset
  node every object.  SDO is answered in PRE-OPERATIONAL and OPERATIONAL only, RPDOs act and
  TPDOs are sent in OPERATIONAL only; in STOPPED only NMT is heard.  Entering STOPPED and the
  NMT resets, while an axis is energised, trigger its abort connection option code (0x6007:
  1 fault, 2 disable voltage, 3 quick stop).  The producer heartbeat (0x1017) works.
* SDO access to every object of the EDS.  A written object takes effect, or the write is
  refused with CiA 301's abort code: 0x06010002 read only (PDO mapping, COB-IDs, motor data),
  0x06090030 a value the drive does not offer (0x6060 other than 10, 0x605A 3/4/7/8, 0x6007 0,
  a transmission type it cannot do, a SYNC COB-ID other than 0x80), 0x06090031/0x06090032
  above/below the object's limits (0x6072 above the drive's own torque limit, 0x2001 outside
  1-255, 0x6087 = 0), 0x08000022 a change the present state forbids (0x1006 while operating,
  0x6087/0x605A/0x605E during a stop).  The controlword (0x6040) drives the CiA 402 state
  machine of :class:`~sulpes.hw.cia402.DriveLogic`, which acts on it at once;
* on each SYNC (0x80): the physics is stepped to the SYNC's arrival in whole plant steps (to
  the step boundary at or before it; the SYNCs are kept mid-step, locked to the master's grid),
  the target torques received since the last SYNC become active from that boundary
  (synchronous RPDO, CiA 301), and each TPDO is sent, on every n-th SYNC for transmission type
  n, with the values sampled there: the command computed from SYNC k's sample acts from SYNC
  k+1, one period after it, and 0x6077 at SYNC k is the torque that acted from SYNC k-1;
* the drive watchdog: a thread that looks every quarter period; when an axis that is in the
  cyclic exchange has had no target for 0x2001 × 0x1006 (3 periods) the abort connection
  option code 0x6007 acts (1, the default: a fault, the torque ramps to zero at the torque slope
  0x6087 and the power stage switches off).  That thread also steps the physics while SYNCs
  are missing, so the ramp happens in time;
* a fault sets the error register (0x1001) and the error code (0x603F, 0x8250 for the
  watchdog) and sends an EMCY frame (0x80 + ID); the fault reset clears them and sends the
  EMCY "error reset";
* the holding brake opens at the first SYNC with every axis in OPERATION_ENABLED (the plant does
  not move before the cyclic exchange starts).

Faults to inject (tests): :meth:`DriveEmulator.drop_targets` (RPDOs lost on the bus),
:meth:`DriveEmulator.drop_measurements` (TPDOs lost), :meth:`DriveEmulator.mute` (the drive
stops answering entirely; its firmware goes on).

In the loop's process (``interface="virtual"``) the emulator shares the interpreter with the
loop: a controller that hangs while holding the GIL stops the emulator's threads too, and the
two take the GIL from each other every cycle.  :class:`~sulpes.hw.emulator_process.EmulatorProcess`
runs it in a process of its own on the loopback udp bus (``interface="udp"``).  The NMT, SDO
and object semantics live in :mod:`sulpes.hw.emulator_node`.
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from sulpes.hw.cia402 import (
    CW_ENABLE_OPERATION,
    MODE_CST,
    DriveLogic,
    DriveParams,
    State,
)
from sulpes.hw.drive import require_extra
from sulpes.hw.eds import EDS_PATH, PdoCodec, Units, codec_for
from sulpes.hw.emulator_node import (
    ABORT_DEVICE_STATE,
    ABORT_READ_ONLY,
    ABORT_VALUE_RANGE,
    ABORT_VALUE_TOO_HIGH,
    ABORT_VALUE_TOO_LOW,
    INITIALISING,
    OPERATIONAL,
    PRE_OPERATIONAL,
    STOPPED,
    SYNC_COB_ID,
    NodeServices,
)
from sulpes.hw.sim import require_setup, sim_plant
from sulpes.model.robot import Robot
from sulpes.sim.setup import PlantSetup
from sulpes.tasks import JointTrajectory

_NOTIFIER_CYCLE = 0.05
"""Longest wait of the bus reader thread [s] (canopen's default, 1 s, delays every close)."""

__all__ = ["DriveEmulator", "SYNC_COB_ID", "INITIALISING", "STOPPED", "OPERATIONAL",
           "PRE_OPERATIONAL", "ABORT_READ_ONLY", "ABORT_VALUE_RANGE", "ABORT_VALUE_TOO_HIGH",
           "ABORT_VALUE_TOO_LOW", "ABORT_DEVICE_STATE"]


class DriveEmulator(NodeServices):
    """``n`` emulated CiA 402 SEA drives (node IDs ``node_ids``) sharing one plant.

    Args:
        robot, setup, trajectory: The plant, as for :class:`~sulpes.hw.sim.SimDrive`:
            ``setup`` is the patient, noise, seed and start state
            (:func:`sulpes.sim.setup.plant_setup` of a scenario), ``trajectory`` the
            reference on the plant grid (the patient's θ_d).
        channel: Bus channel (``virtual``: any name shared with the master; ``socketcan``:
            e.g. ``vcan0``).
        interface: python-can interface.
        node_ids: One node ID per joint; default 1 … n.
        plant_dt: Plant step h [s]; default the trajectory's grid step.
        params: Firmware limits; default the robot's torque limits.
        eds: The EDS the nodes hold.
        clock: The drive's clock [s]; tests replace it.

    Raises:
        ConfigError: ``setup`` is not a :class:`~sulpes.sim.setup.PlantSetup`, or the
            trajectory is not on a grid of step ``plant_dt``.
    """

    def __init__(self, robot: Robot, setup: PlantSetup, trajectory: JointTrajectory, *,
                 channel: str = "sulpes", interface: str = "virtual",
                 node_ids: Sequence[int] | None = None, plant_dt: float | None = None,
                 params: DriveParams | None = None, eds: str | Path = EDS_PATH,
                 clock: Callable[[], float] = time.perf_counter) -> None:
        require_setup(setup, "DriveEmulator")
        self.robot = robot
        self.n = robot.nq
        self.setup = setup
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
        self._tpdo_type: list[list[int]] = []
        self._tpdo_count: list[list[int]] = []
        self._reported = [0] * self.n
        self._max_permille = [u.max_torque_permille for u in self.units]
        self._t_start = math.nan
        self._physics_start: float | None = None
        self._early: float | None = None
        """How much earlier on the SYNC grid the last SYNC was than the phase [s], waiting for
        the next SYNC to agree (:meth:`_follow_sync`)."""
        self._sync_phase: float | None = None
        """The earliest SYNC time on the master's grid (0x1006) seen since the physics
        started [s] (:meth:`_follow_sync`)."""
        self._steps = 0
        self._tau = np.zeros(self.n)
        self._values: list[dict[tuple[int, int], int]] = [{} for _ in range(self.n)]
        self._drop_targets = 0
        self._drop_measurements = 0
        self._muted = False
        self._stop = threading.Event()
        self._watchdog: threading.Thread | None = None
        self.syncs = 0
        """SYNCs received."""
        self.port: int | None = None
        """The udp bus hub's port (``interface="udp"``, channel ``hub:127.0.0.1:0``)."""
        self.plant = sim_plant(robot, setup, trajectory, self.plant_dt)

    # ----------------------------------------------------------------- life cycle
    def start(self) -> DriveEmulator:
        """Connect to the bus, create the nodes (each sends its boot-up frame and is
        PRE-OPERATIONAL), start the watchdog thread."""
        canopen = require_extra("canopen")
        warm = sim_plant(self.robot, self.setup, self.trajectory, self.plant_dt)
        for _ in range(3):  # compile what compiles before any SYNC has to wait for it
            warm.step(np.zeros(self.n))
            warm.measure()
        from sulpes.hw.udpbus import open_bus

        self._t_start = self._clock()
        bus = open_bus(self.interface, self.channel)
        self.port = getattr(bus, "port", None)
        network = canopen.Network(bus)
        network.NOTIFIER_CYCLE = _NOTIFIER_CYCLE  # so that disconnect() does not wait 1 s
        network.connect()
        self._network = network
        for axis, node_id in enumerate(self.node_ids):
            od = canopen.import_od(str(self.eds), node_id)
            node = canopen.LocalNode(node_id, od)
            network.add_node(node)
            # NMT and SDO go through this emulator, which knows the node's NMT state.
            network.unsubscribe(0, node.nmt.on_command)
            network.unsubscribe(node.sdo.rx_cobid, node.sdo.on_request)
            network.subscribe(node.sdo.rx_cobid, self._sdo_server(axis, node.sdo))
            self._factory(node, axis)
            node.add_read_callback(self._reader(axis))
            node.add_write_callback(self._writer(axis))
            node.tpdo.read(from_od=True)
            node.rpdo.read(from_od=True)
            tpdos = [node.tpdo[i] for i in sorted(node.tpdo.map)
                     if node.tpdo[i].enabled and node.tpdo[i].map]
            self._tpdo.append([codec_for(pdo) for pdo in tpdos])
            self._tpdo_type.append([int(pdo.trans_type) for pdo in tpdos])
            self._tpdo_count.append([0] * len(tpdos))
            rpdo = codec_for(node.rpdo[1])
            self._on_receipt.append(node.rpdo[1].trans_type >= 254)
            self._rpdo.append(rpdo)
            self._rpdo_axis[rpdo.cob_id] = axis
            network.unsubscribe(rpdo.cob_id)
            network.subscribe(rpdo.cob_id, self._on_rpdo)
            self._nodes.append(node)
        network.subscribe(0, self._on_nmt)
        network.subscribe(SYNC_COB_ID, self._on_sync)
        self._sample()
        for axis in range(self.n):
            self._boot(axis)
        self._watchdog = threading.Thread(target=self._watch, name="sulpes-drive-watchdog",
                                          daemon=True)
        self._watchdog.start()
        return self

    def stop(self) -> None:
        """Stop the watchdog thread and leave the bus."""
        self._stop.set()
        if self._watchdog is not None:
            self._watchdog.join(timeout=1.0)
        for node in self._nodes:
            node.nmt.stop_heartbeat()
        if self._network is not None:
            self._network.disconnect()
            self._network = None

    def __enter__(self) -> DriveEmulator:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()
    # ----------------------------------------------------------------- clock and physics
    def now(self) -> float:
        """The drive's clock [s] since :meth:`start`."""
        return self._clock() - self._t_start

    def _advance(self, t: float) -> None:
        """Step the plant to drive time ``t`` in whole plant steps (the steps that have ended
        by ``t``), once the brake is open.

        Never further: a SYNC's targets act from the plant-step boundary at or before it, the
        one its sample is taken at (:meth:`_sample`).  A step run ahead of its time holds the
        old torque over that boundary: the targets then acted a step h after the sample (at
        500 Hz and h = 0.5 ms on two of three cycles: 2.5 ms instead of 2 ms)."""
        if self._physics_start is None:
            return
        h = self.plant_dt
        target = math.floor((t - self._physics_start) / h + 1e-9)
        logic, tau, plant = self.logic, self._tau, self.plant
        while self._steps < target:
            ts = self._physics_start + self._steps * h
            logic.watchdog(ts)
            logic.torque(ts, tau)
            plant.step(tau)
            self._steps += 1

    def _follow_sync(self, t: float) -> None:
        """Keep the SYNCs mid-step as a drive locks its cycle to the SYNC: the master sends
        each on its grid or late, never early, so a SYNC earlier on the grid (of 0x1006) than
        the first was shows that the first came late; the plant-step boundaries move earlier by
        as much (modulo h; at most one step is run at once to catch up).  Without this a first
        SYNC 1.3 ms late left the others at 0.9 of their step, and their jitter moved the
        targets' boundary by a step on one cycle of three (1.5 or 2.5 ms instead of 2 ms).

        Two SYNCs in a row must agree (within h/2; the smaller shift is taken): one SYNC more
        than half a period late also reads as early on the grid, and the on-time SYNC after it
        does not (a single late SYNC moved the step grid for good)."""
        period = self.logic.period
        if self._physics_start is None or self._sync_phase is None \
                or not math.isfinite(period) or period <= 0:
            return
        early = self._sync_phase + round((t - self._sync_phase) / period) * period - t
        if early <= 0:
            self._early = None
            return
        seen, self._early = self._early, early
        if seen is None or abs(early - seen) > 0.5 * self.plant_dt:
            return
        shift = min(early, seen)
        self._early = None
        self._sync_phase -= shift
        self._physics_start -= shift % self.plant_dt

    def _sample(self) -> None:
        """Latch every axis's actual values from the plant as it stands: at a SYNC, the state
        at the plant-step boundary at or before the SYNC (:meth:`_advance`), from which the
        targets the SYNC makes active act; 0x6077 is the torque of the step before it."""
        m = self.plant.measure()
        applied = self.plant.last_applied() if self._physics_start is not None \
            else np.zeros(self.n)
        # Python floats: round() of a numpy scalar costs ~2 µs, of a float ~0.1 µs.
        theta_m, dtheta_m = m.theta_motor.tolist(), m.dtheta_motor.tolist()
        theta_l, dtheta_l = m.theta_link.tolist(), m.dtheta_link.tolist()
        spring, torque = m.spring_torque.tolist(), np.asarray(applied, dtype=float).tolist()
        for axis in range(self.n):
            u = self.units[axis]
            v = self._values[axis]
            v[(0x6041, 0)] = self.logic.statusword(axis)
            v[(0x6064, 0)] = _int32(theta_m[axis] * u.motor_increments)
            v[(0x606C, 0)] = _int32(dtheta_m[axis] * u.motor_increments)
            v[(0x6077, 0)] = u.torque_to_permille(torque[axis])
            v[(0x60E4, 1)] = _int32(theta_l[axis] * u.link_increments)
            v[(0x60E5, 1)] = _int32(dtheta_l[axis] * u.link_increments)
            v[(0x2000, 0)] = _int32(spring[axis] * 1e6)
            v[(0x6061, 0)] = MODE_CST

    # ----------------------------------------------------------------- bus handlers
    def _on_sync(self, can_id: int, data: bytes, timestamp: float) -> None:
        if self._muted:
            return
        with self._lock:
            t = self.now()
            self.syncs += 1
            if self._physics_start is None and self.logic.operating:
                # SYNCs then fall mid-step: their jitter does not move them across steps.
                self._physics_start = t - 0.5 * self.plant_dt
                self._sync_phase = t
                self._early = None
            else:
                self._follow_sync(t)
            self._advance(t)
            operational = [a for a in range(self.n) if self._nmt(a) == OPERATIONAL]
            self.logic.sync(t, operational)
            self.logic.watchdog(t)
            self.logic.torque(t)
            self._sample()
            if self._drop_measurements > 0:
                self._drop_measurements -= 1
                self._report()
                return
            if self._drop_targets > 0:
                self._drop_targets -= 1
            frames = []
            for axis in operational:
                values, counts = self._values[axis], self._tpdo_count[axis]
                for i, codec in enumerate(self._tpdo[axis]):
                    counts[i] += 1
                    if counts[i] < self._tpdo_type[axis][i]:
                        continue
                    counts[i] = 0
                    frames.append((codec.cob_id,
                                   codec.pack(*(values[o] for o in codec.objects))))
            self._send(frames)
            self._report()

    def _send(self, frames: list[tuple[int, bytes]]) -> None:
        """Send a SYNC's TPDOs: back to back in one write where the bus takes a burst (the
        udp bus), else one by one."""
        burst = getattr(self._network.bus, "send_burst", None)
        if burst is not None:
            burst(frames)
            return
        for cob_id, payload in frames:
            self._network.send_message(cob_id, payload)

    def _on_rpdo(self, can_id: int, data: bytes, timestamp: float) -> None:
        if self._muted or self._drop_targets > 0:
            return
        axis = self._rpdo_axis[can_id]
        codec = self._rpdo[axis]
        if len(data) < codec.fmt.size or self._nmt(axis) != OPERATIONAL:
            return
        values = dict(zip(codec.objects, codec.unpack(data), strict=True))
        cw = values.get((0x6040, 0))
        logic = self.logic
        with self._lock:
            t = self.now()
            # The cyclic case: a synchronous target under an unchanged "enable operation"
            # changes nothing before the next SYNC, so the physics need not catch up first.
            steady = (not self._on_receipt[axis] and cw == CW_ENABLE_OPERATION
                      and logic._last_cw[axis] == cw
                      and logic.states[axis] == State.OPERATION_ENABLED)
            if not steady:
                self._advance(t)
                if cw is not None:
                    logic.controlword(axis, cw, t)
            if (0x6071, 0) in values:
                torque = self.units[axis].permille_to_torque(values[(0x6071, 0)])
                logic.set_target(axis, torque, t, actuate=self._on_receipt[axis])
            if not steady:
                self._report()
    # ----------------------------------------------------------------- watchdog
    def _watch(self) -> None:
        """The firmware's own thread: steps the physics just after each plant step ends (so
        that a SYNC finds it done up to the boundary before it) and runs the drive watchdog a
        few times per period."""
        while not self._stop.is_set():
            period = self.logic.period
            wait = max(self.plant_dt, 0.25 * period) if math.isfinite(period) else 0.005
            if self._physics_start is not None:
                ends = self._physics_start + (self._steps + 1) * self.plant_dt
                wait = min(wait, max(ends - self.now() + 20e-6, 50e-6))
            if self._stop.wait(min(wait, 0.005)):
                return
            with self._lock:
                t = self.now()
                self._advance(t)
                self.logic.watchdog(t)
                self.logic.torque(t)
                self._report()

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
        """Stop answering on the bus (NMT, SYNC, RPDO, SDO, heartbeat, EMCY); the firmware and
        its watchdog go on."""
        with self._lock:
            self._muted = True
            for node in self._nodes:
                self._network.unsubscribe(node.sdo.rx_cobid)
                node.nmt.stop_heartbeat()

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
