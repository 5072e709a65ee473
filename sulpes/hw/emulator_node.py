"""The CiA 301 node services of the drive emulator: NMT (boot-up, the NMT states, the resets
and what they do to an energised axis), the SDO server's gate, EMCY, and the object
dictionary: what a written object does, or the abort code that refuses it.

:class:`NodeServices` is a base of :class:`~sulpes.hw.emulator.DriveEmulator`, which holds the
nodes, the firmware (:class:`~sulpes.hw.cia402.DriveLogic`) and the plant; its attributes are
declared here for the type checker.  The constants are re-exported by
:mod:`sulpes.hw.emulator`.
"""

from __future__ import annotations

import math
import threading
from collections.abc import Callable
from typing import Any

from sulpes.hw.cia402 import (
    ABORT_CONNECTION_OPTIONS,
    FAULT_REACTION_OPTIONS,
    MODE_CST,
    QUICK_STOP_OPTIONS,
    DriveLogic,
    DriveParams,
    State,
)
from sulpes.hw.drive import require_extra
from sulpes.hw.eds import PdoCodec, Units

__all__ = ["NodeServices", "SYNC_COB_ID", "INITIALISING", "STOPPED", "OPERATIONAL",
           "PRE_OPERATIONAL", "ABORT_READ_ONLY", "ABORT_VALUE_RANGE", "ABORT_VALUE_TOO_HIGH",
           "ABORT_VALUE_TOO_LOW", "ABORT_DEVICE_STATE"]

SYNC_COB_ID = 0x80

INITIALISING, STOPPED, OPERATIONAL, PRE_OPERATIONAL = 0, 4, 5, 127
"""NMT states as the heartbeat codes them (CiA 301)."""
_NMT_NAMES = {INITIALISING: "INITIALISING", STOPPED: "STOPPED", OPERATIONAL: "OPERATIONAL",
              PRE_OPERATIONAL: "PRE-OPERATIONAL"}

ABORT_READ_ONLY = 0x06010002
ABORT_VALUE_RANGE = 0x06090030
ABORT_VALUE_TOO_HIGH = 0x06090031
ABORT_VALUE_TOO_LOW = 0x06090032
ABORT_DEVICE_STATE = 0x08000022
_TPDO_COMM = (0x1800, 0x1801, 0x1802, 0x1803)

class NodeServices:
    """NMT, SDO gate, EMCY and object semantics of the emulated nodes (one per axis)."""

    n: int
    node_ids: tuple[int, ...]
    params: DriveParams
    logic: DriveLogic
    units: list[Units]
    _lock: threading.RLock
    _network: Any
    _nodes: list[Any]
    _tpdo: list[list[PdoCodec]]
    _on_receipt: list[bool]
    _tpdo_type: list[list[int]]
    _tpdo_count: list[list[int]]
    _reported: list[int]
    _max_permille: list[int]
    _values: list[dict[tuple[int, int], int]]
    _muted: bool
    now: Callable[[], float]
    _advance: Callable[..., None]

    @staticmethod
    def _set(node: Any, index: int, subindex: int, value: int) -> None:
        od = node.object_dictionary[index]
        od = od[subindex] if subindex or not hasattr(od, "encode_raw") else od
        node.data_store.setdefault(index, {})[subindex] = od.encode_raw(value)

    @staticmethod
    def _get(node: Any, index: int, subindex: int = 0) -> Any:
        od = node.object_dictionary[index]
        od = od[subindex] if subindex or not hasattr(od, "decode_raw") else od
        return od.decode_raw(node.get_data(index, subindex))

    def _factory(self, node: Any, axis: int) -> None:
        """This drive's own values of the application objects (its factory settings)."""
        units = self.units[axis]
        self._set(node, 0x6076, 0, round(units.rated_torque * 1000))
        self._set(node, 0x6072, 0, units.max_torque_permille)
        self._set(node, 0x6087, 0, round(self.params.torque_slope / units.rated_torque * 1000))
        self._set(node, 0x2001, 0, self.params.watchdog_periods)

    # ----------------------------------------------------------------- NMT
    def _nmt(self, axis: int) -> int:
        return int(self._nodes[axis].nmt._state)

    def _set_nmt(self, axis: int, state: int) -> None:
        nmt = self._nodes[axis].nmt
        nmt._state = state
        nmt.update_heartbeat()

    def nmt_state(self, axis: int) -> str:
        """The NMT state of the node of ``axis`` (``PRE-OPERATIONAL``, ``OPERATIONAL``, …)."""
        return _NMT_NAMES.get(self._nmt(axis), str(self._nmt(axis)))

    def _boot(self, axis: int) -> None:
        """Initialisation done: send the boot-up frame, enter PRE-OPERATIONAL, start the
        heartbeat that 0x1017 asks for."""
        node = self._nodes[axis]
        node.nmt._state = INITIALISING
        self._network.send_message(0x700 + node.id, b"\x00")
        node.nmt._state = PRE_OPERATIONAL
        node.nmt.start_heartbeat(int(self._get(node, 0x1017)))

    def _reset_communication(self, axis: int) -> None:
        node = self._nodes[axis]
        for index in [i for i in node.data_store if 0x1000 <= i <= 0x1FFF]:
            del node.data_store[index]
        self.logic.periods[axis] = math.inf
        rpdo_type = int(self._get(node, 0x1400, 2))
        self._on_receipt[axis] = rpdo_type >= 254
        self._tpdo_type[axis] = [int(self._get(node, _TPDO_COMM[i], 2))
                                 for i in range(len(self._tpdo[axis]))]
        self._tpdo_count[axis] = [0] * len(self._tpdo[axis])

    def _reset_application(self, axis: int, t: float) -> None:
        node = self._nodes[axis]
        for index in [i for i in node.data_store if i >= 0x2000]:
            del node.data_store[index]
        self._factory(node, axis)
        self.logic.reset_axis(axis, t)

    def _on_nmt(self, can_id: int, data: bytes, timestamp: float) -> None:
        if self._muted or len(data) < 2:
            return
        command, target = data[0], data[1]
        with self._lock:
            t = self.now()
            self._advance(t)
            for axis, node_id in enumerate(self.node_ids):
                if target not in (0, node_id):
                    continue
                state = self._nmt(axis)
                if command == 0x01:
                    self._set_nmt(axis, OPERATIONAL)
                elif command == 0x02:
                    if state != STOPPED:
                        self.logic.abort_connection(t, "NMT stopped", (axis,))
                    self._set_nmt(axis, STOPPED)
                elif command == 0x80:
                    self._set_nmt(axis, PRE_OPERATIONAL)
                elif command in (0x81, 0x82):
                    reset = "NMT reset node" if command == 0x81 else "NMT reset communication"
                    self.logic.abort_connection(t, reset, (axis,))
                    self._set_nmt(axis, INITIALISING)
                    if command == 0x81:
                        self._reset_application(axis, t)
                    self._reset_communication(axis)
                    self._boot(axis)
            self.logic.torque(t)
            self._report()

    def _sdo_server(self, axis: int, server: Any) -> Callable[[int, bytes, float], None]:
        """SDO requests reach the node's server in PRE-OPERATIONAL and OPERATIONAL only."""

        def on_request(can_id: int, data: bytes, timestamp: float) -> None:
            if not self._muted and self._nmt(axis) in (PRE_OPERATIONAL, OPERATIONAL):
                server.on_request(can_id, data, timestamp)
        return on_request

    def _report(self) -> None:
        """Send an EMCY for every axis whose error code changed (not in STOPPED)."""
        if self._muted:
            return
        for axis in range(self.n):
            code = self.logic.error_code[axis]
            if code != self._reported[axis] and \
                    self._nmt(axis) in (PRE_OPERATIONAL, OPERATIONAL):
                self._reported[axis] = code
                self._nodes[axis].emcy.send(code, self.logic.error_register[axis])

    def _reader(self, axis: int) -> Callable[..., Any]:
        def read(index: int, subindex: int, od: Any) -> Any:
            if index == 0x6041:
                with self._lock:
                    self.logic.torque(self.now())
                    return self.logic.statusword(axis)
            if index == 0x1001:
                with self._lock:
                    self.logic.torque(self.now())
                    return self.logic.error_register[axis]
            if index == 0x603F:
                with self._lock:
                    self.logic.torque(self.now())
                    return self.logic.error_code[axis]
            return self._values[axis].get((index, subindex))
        return read

    def _writer(self, axis: int) -> Callable[..., None]:
        aborted = require_extra("canopen.sdo").SdoAbortedError

        def write(index: int, subindex: int, od: Any, data: bytes) -> None:
            value = od.decode_raw(data)
            if isinstance(value, int):
                if od.min is not None and value < od.min:
                    raise aborted(ABORT_VALUE_TOO_LOW)
                if od.max is not None and value > od.max:
                    raise aborted(ABORT_VALUE_TOO_HIGH)
            with self._lock:
                t = self.now()
                self._advance(t)
                code = self._apply(axis, index, subindex, value, t)
                self._report()
            if code:
                raise aborted(code)
        return write

    def _apply(self, axis: int, index: int, subindex: int, value: Any, t: float) -> int:
        """Make a written value take effect; returns the SDO abort code if the drive refuses
        it (0: accepted)."""
        logic, units = self.logic, self.units[axis]
        state = logic.states[axis]
        if index == 0x6040:
            logic.controlword(axis, int(value), t)
        elif index == 0x6071:
            # An SDO write is not a synchronous PDO: the target acts at once.
            logic.set_target(axis, units.permille_to_torque(int(value)), t, actuate=True)
        elif index == 0x1006:
            if state == State.OPERATION_ENABLED:
                return ABORT_DEVICE_STATE  # the watchdog's time base, mid-run
            logic.periods[axis] = int(value) * 1e-6 if value else math.inf
        elif index == 0x1005:
            if int(value) != SYNC_COB_ID:
                return ABORT_VALUE_RANGE
        elif index == 0x1400 and subindex == 2:
            if 0 <= value <= 240 or value in (254, 255):
                self._on_receipt[axis] = value >= 254
            else:
                return ABORT_VALUE_RANGE
        elif index in _TPDO_COMM and subindex == 2:
            if not 1 <= value <= 240:
                return ABORT_VALUE_RANGE  # this drive sends its TPDOs on SYNC only
            number = _TPDO_COMM.index(index)
            self._tpdo_type[axis][number] = int(value)
            self._tpdo_count[axis][number] = 0
        elif index == 0x6060:
            if value != MODE_CST:
                return ABORT_VALUE_RANGE
        elif index == 0x605A:
            if value not in QUICK_STOP_OPTIONS:
                return ABORT_VALUE_RANGE
            if state == State.QUICK_STOP_ACTIVE:
                return ABORT_DEVICE_STATE
            logic.quick_stop_option[axis] = int(value)
        elif index == 0x605E:
            if value not in FAULT_REACTION_OPTIONS:
                return ABORT_VALUE_RANGE
            if state == State.FAULT_REACTION_ACTIVE:
                return ABORT_DEVICE_STATE
            logic.fault_reaction_option[axis] = int(value)
        elif index == 0x6007:
            if value not in ABORT_CONNECTION_OPTIONS:
                return ABORT_VALUE_RANGE
            logic.abort_option[axis] = int(value)
        elif index == 0x6087:
            if logic.ramping(axis, t):
                return ABORT_DEVICE_STATE
            logic.slope[axis] = int(value) * units.rated_torque / 1000.0
        elif index == 0x6072:
            if value > self._max_permille[axis]:
                return ABORT_VALUE_TOO_HIGH  # beyond what this drive's motor may give
            logic.limit[axis] = int(value) * units.rated_torque / 1000.0
        elif index == 0x2001:
            logic.watchdog_periods[axis] = int(value)
        return 0
