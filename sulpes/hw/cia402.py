"""The drive side of CiA 402: the power-state machine, the torque output, the watchdog.

One :class:`DriveLogic` is the firmware of a drive with ``n`` axes: it holds each axis's
CiA 402 state, the latched and the active target torque, and computes the torque the motor
actually produces at any time ``t``.  The simulated drive (:mod:`sulpes.hw.sim`) and the CANopen
drive emulator (:mod:`sulpes.hw.emulator`) both run it, so they stop the same way.

States, controlword commands and statusword patterns are CiA 402's (IEC 61800-7-201)::

    SWITCH_ON_DISABLED --shutdown--> READY_TO_SWITCH_ON --switch on--> SWITCHED_ON
        --enable operation--> OPERATION_ENABLED --quick stop--> QUICK_STOP_ACTIVE
        --(torque ramped to 0)--> SWITCH_ON_DISABLED
    any energised state --fault--> FAULT_REACTION_ACTIVE --(ramped to 0)--> FAULT
        --fault reset (bit 7 rising)--> SWITCH_ON_DISABLED

Only OPERATION_ENABLED produces the commanded torque.  QUICK_STOP_ACTIVE and
FAULT_REACTION_ACTIVE ramp the torque from its value at the stop to zero at the torque slope
(object 0x6087), as the quick stop option code (0x605A) and the fault reaction option code
(0x605E) say; every other state has the power stage off (zero torque).

Per axis, the objects a CANopen master may write take effect here:

* 0x605A quick stop option code: 0 power stage off at once, 1/2 ramp at the torque slope then
  SWITCH_ON_DISABLED, 5/6 ramp and stay in QUICK_STOP_ACTIVE (enable operation resumes,
  transition 16); 3, 4, 7, 8 (current/voltage limit) are not offered (:data:`QUICK_STOP_OPTIONS`);
* 0x605E fault reaction option code: 0 power stage off at once, 1/2 ramp, then FAULT;
* 0x6007 abort connection option code: what a lost connection does (the drive watchdog, NMT
  STOPPED, NMT reset): 1 fault, 2 disable voltage, 3 quick stop (0, "no action", is not offered:
  a lost master always stops the motor);
* 0x6087 torque slope, 0x6072 max torque, 0x2001 watchdog periods, 0x1006 cycle period.

The drive watchdog of an axis starts counting at the first SYNC after it entered
OPERATION_ENABLED (:meth:`DriveLogic.sync`, or :meth:`DriveLogic.arm_watchdog`); when an armed
axis has had no target for its ``watchdog_periods`` × period, the abort connection action of
0x6007 acts on every axis of the drive, with error code 0x8250 (RPDO timeout).  In FAULT, the
error register (0x1001) and the error code (0x603F) say why; a fault reset clears them.
"""

from __future__ import annotations

import math
import threading
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from sulpes.controllers.base import per_joint
from sulpes.errors import ConfigError
from sulpes.hw.cia402_states import (
    _ENERGISED,
    _RAMPING,
    ABORT_CONNECTION_OPTIONS,
    CW_DISABLE_VOLTAGE,
    CW_ENABLE_OPERATION,
    CW_FAULT_RESET,
    CW_QUICK_STOP,
    CW_SHUTDOWN,
    CW_SWITCH_ON,
    ERROR_COMMUNICATION,
    ERROR_REGISTER_COMMUNICATION,
    ERROR_RPDO_TIMEOUT,
    FAULT_REACTION_OPTIONS,
    MODE_CST,
    QUICK_STOP_OPTIONS,
    STATUSWORD,
    State,
    state_from_statusword,
)

__all__ = [
    "State",
    "STATUSWORD",
    "CW_SHUTDOWN",
    "CW_SWITCH_ON",
    "CW_ENABLE_OPERATION",
    "CW_DISABLE_VOLTAGE",
    "CW_QUICK_STOP",
    "CW_FAULT_RESET",
    "MODE_CST",
    "QUICK_STOP_OPTIONS",
    "FAULT_REACTION_OPTIONS",
    "ABORT_CONNECTION_OPTIONS",
    "ERROR_RPDO_TIMEOUT",
    "ERROR_COMMUNICATION",
    "ERROR_REGISTER_COMMUNICATION",
    "DriveParams",
    "DriveEvent",
    "DriveLogic",
    "state_from_statusword",
]

@dataclass(frozen=True)
class DriveParams:
    """What the drive firmware needs to know; per axis where it matters."""

    torque_limit: tuple[float, ...]
    """|τ_m| limit of each axis (0x6072) [N·m]; from the robot's URDF."""
    torque_slope: float = 500.0
    """Quick-stop and fault-reaction ramp (0x6087) [N·m/s]: a torque of τ reaches zero in
    |τ|/slope seconds [ASSUMED: 40 ms from 20 N·m]."""
    watchdog_periods: int = 3
    """Missing targets, in communication periods, that raise the watchdog fault (0x2001)."""

    def __post_init__(self) -> None:
        per_joint("drive.torque_limit", self.torque_limit, positive=True)
        if not (math.isfinite(self.torque_slope) and self.torque_slope > 0):
            raise ConfigError("drive.torque_slope", self.torque_slope, "must be finite and > 0")
        if isinstance(self.watchdog_periods, bool) or not isinstance(self.watchdog_periods,
                                                                     int) \
                or not 1 <= self.watchdog_periods <= 255:
            raise ConfigError("drive.watchdog_periods", self.watchdog_periods,
                              "must be a whole number in 1 … 255 (object 0x2001)")

    def worst_stop_time(self) -> float:
        """Longest ramp from the torque limit to zero [s]."""
        return float(max(self.torque_limit)) / self.torque_slope


@dataclass(frozen=True)
class DriveEvent:
    """One state change of one axis."""

    t: float
    """Drive time [s]."""
    axis: int
    before: str
    after: str
    reason: str

    def as_dict(self) -> dict[str, object]:
        return {"t": self.t, "axis": self.axis, "before": self.before, "after": self.after,
                "reason": self.reason}


class DriveLogic:
    """CiA 402 firmware of an ``n``-axis drive; thread-safe (its methods take one lock).

    Times ``t`` are the drive's own clock [s]; the caller keeps it monotonic.
    """

    def __init__(self, params: DriveParams, n: int) -> None:
        self.params = params
        self.n = n
        self.limit = per_joint("drive.torque_limit", params.torque_limit, n, positive=True)
        """|τ| limit of each axis [N·m] (0x6072 × 0x6076); a master may lower it."""
        self.slope = np.full(n, float(params.torque_slope))
        """Torque slope of each axis [N·m/s] (0x6087)."""
        self.watchdog_periods = [int(params.watchdog_periods)] * n
        """Drive watchdog periods of each axis (0x2001)."""
        self.quick_stop_option = [2] * n
        """Quick stop option code of each axis (0x605A)."""
        self.fault_reaction_option = [2] * n
        """Fault reaction option code of each axis (0x605E)."""
        self.abort_option = [1] * n
        """Abort connection option code of each axis (0x6007)."""
        self.error_code = [0] * n
        """Error code of each axis (0x603F); 0 when no fault is present."""
        self.error_register = [0] * n
        """Error register of each axis (0x1001)."""
        self.periods = np.full(n, math.inf)
        self.lock = threading.RLock()
        self.states = [State.SWITCH_ON_DISABLED] * n
        self.events: list[DriveEvent] = []
        self._pending = np.zeros(n)
        self._active = np.zeros(n)
        self._last_target = np.full(n, -math.inf)
        self._armed = [False] * n
        self._ramp_from = np.zeros(n)
        self._ramp_start = np.zeros(n)
        self._last_cw = [0] * n
        self.targets_received = 0

    @property
    def period(self) -> float:
        """Communication cycle period (0x1006) [s], the shortest of the axes'; inf (the
        watchdog is off) until it is set.  Setting it sets every axis's."""
        return float(np.min(self.periods))

    @period.setter
    def period(self, value: float) -> None:
        self.periods[:] = float(value)

    # ----------------------------------------------------------------- state machine
    def _go(self, axis: int, state: State, t: float, reason: str) -> None:
        before = self.states[axis]
        if before == state:
            return
        if state in _RAMPING:
            self._ramp_from[axis] = self._output(axis, t)
            self._ramp_start[axis] = t
        if state == State.OPERATION_ENABLED:
            self._active[axis] = 0.0
            self._pending[axis] = 0.0
            self._armed[axis] = False
        self.states[axis] = state
        self.events.append(DriveEvent(t, axis, before.name, state.name, reason))

    def controlword(self, axis: int, cw: int, t: float) -> None:
        """Apply a controlword (0x6040) written to ``axis`` at time ``t``."""
        with self.lock:
            self._ramps(t)
            state = self.states[axis]
            rising_reset = bool(cw & 0x80) and not self._last_cw[axis] & 0x80
            self._last_cw[axis] = cw
            shutdown = cw & 0x87 == 0x06
            switch_on = cw & 0x8F == 0x07
            enable = cw & 0x8F == 0x0F
            disable_voltage = cw & 0x82 == 0x00
            quick_stop = cw & 0x86 == 0x02
            if state == State.FAULT:
                if rising_reset:
                    self._go(axis, State.SWITCH_ON_DISABLED, t, "fault reset (15)")
                    self.error_code[axis] = 0
                    self.error_register[axis] = 0
            elif state == State.SWITCH_ON_DISABLED:
                if shutdown:
                    self._go(axis, State.READY_TO_SWITCH_ON, t, "shutdown (2)")
            elif state == State.READY_TO_SWITCH_ON:
                if switch_on:
                    self._go(axis, State.SWITCHED_ON, t, "switch on (3)")
                elif enable:
                    self._go(axis, State.SWITCHED_ON, t, "switch on (3)")
                    self._go(axis, State.OPERATION_ENABLED, t, "enable operation (4)")
                elif disable_voltage or quick_stop:
                    self._go(axis, State.SWITCH_ON_DISABLED, t, "disable voltage (7)")
            elif state == State.SWITCHED_ON:
                if enable:
                    self._go(axis, State.OPERATION_ENABLED, t, "enable operation (4)")
                elif shutdown:
                    self._go(axis, State.READY_TO_SWITCH_ON, t, "shutdown (6)")
                elif disable_voltage or quick_stop:
                    self._go(axis, State.SWITCH_ON_DISABLED, t, "disable voltage (10)")
            elif state == State.OPERATION_ENABLED:
                if quick_stop:
                    self._go(axis, State.QUICK_STOP_ACTIVE, t, "quick stop (11)")
                elif disable_voltage:
                    self._go(axis, State.SWITCH_ON_DISABLED, t, "disable voltage (9)")
                elif shutdown:
                    self._go(axis, State.READY_TO_SWITCH_ON, t, "shutdown (8)")
                elif switch_on:
                    self._go(axis, State.SWITCHED_ON, t, "disable operation (5)")
            elif state == State.QUICK_STOP_ACTIVE:
                if disable_voltage:
                    self._go(axis, State.SWITCH_ON_DISABLED, t, "disable voltage (12)")
                elif enable and self.quick_stop_option[axis] >= 5:
                    self._go(axis, State.OPERATION_ENABLED, t, "enable operation (16)")

    def quick_stop(self, t: float, reason: str = "quick stop",
                   axes: Sequence[int] | None = None) -> None:
        """Quick stop every axis (of ``axes``) that is operating (as controlword 0x0002
        would)."""
        with self.lock:
            self._ramps(t)
            for axis in self._axes(axes):
                state = self.states[axis]
                if state == State.OPERATION_ENABLED:
                    self._go(axis, State.QUICK_STOP_ACTIVE, t, reason)
                elif state in (State.READY_TO_SWITCH_ON, State.SWITCHED_ON):
                    self._go(axis, State.SWITCH_ON_DISABLED, t, reason)
            self._ramps(t)

    def disable_voltage(self, t: float, reason: str = "disable voltage",
                        axes: Sequence[int] | None = None) -> None:
        """Switch the power stage off at once on every energised axis (of ``axes``)."""
        with self.lock:
            self._ramps(t)
            for axis in self._axes(axes):
                if self.states[axis] in _ENERGISED:
                    self._go(axis, State.SWITCH_ON_DISABLED, t, reason)

    def fault(self, t: float, reason: str, axes: Sequence[int] | None = None,
              code: int = 0x1000, register: int = 0x01) -> None:
        """A fault on every energised axis (of ``axes``): the fault reaction (0x605E), then
        FAULT; the error code (0x603F) and register (0x1001) record ``code``/``register``."""
        with self.lock:
            self._ramps(t)
            for axis in self._axes(axes):
                if self.states[axis] in _ENERGISED:
                    self._go(axis, State.FAULT_REACTION_ACTIVE, t, reason)
                    self.error_code[axis] = int(code)
                    self.error_register[axis] = int(register)
            self._ramps(t)

    def abort_connection(self, t: float, reason: str, axes: Sequence[int] | None = None,
                         code: int = ERROR_COMMUNICATION) -> None:
        """What a lost connection does to each axis (of ``axes``), by its abort connection
        option code (0x6007): 1 fault, 2 disable voltage, 3 quick stop."""
        with self.lock:
            for axis in self._axes(axes):
                option = self.abort_option[axis]
                if option == 2:
                    self.disable_voltage(t, reason, (axis,))
                elif option == 3:
                    self.quick_stop(t, reason, (axis,))
                else:
                    self.fault(t, reason, (axis,), code, ERROR_REGISTER_COMMUNICATION)

    def reset_axis(self, axis: int, t: float) -> None:
        """An NMT reset of the axis's application: its parameters go back to this firmware's
        defaults (the present state and any ramp in progress stay)."""
        with self.lock:
            self._ramps(t)
            if self.states[axis] not in _RAMPING:
                self.slope[axis] = float(self.params.torque_slope)
            self.limit[axis] = float(self.params.torque_limit[axis])
            self.watchdog_periods[axis] = int(self.params.watchdog_periods)
            self.quick_stop_option[axis] = 2
            self.fault_reaction_option[axis] = 2
            self.abort_option[axis] = 1

    def _axes(self, axes: Sequence[int] | None) -> Sequence[int]:
        return range(self.n) if axes is None else axes

    def ramping(self, axis: int, t: float) -> bool:
        """The axis is in QUICK_STOP_ACTIVE or FAULT_REACTION_ACTIVE with torque left."""
        with self.lock:
            self._ramps(t)
            return self.states[axis] in _RAMPING and self._output(axis, t) != 0.0

    # ----------------------------------------------------------------- targets
    def set_target(self, axis: int, torque: float, t: float, *, actuate: bool) -> None:
        """Latch a target torque (0x6071) [N·m]; ``actuate`` applies it at once, else at
        the next :meth:`sync` (a synchronous RPDO, CiA 301)."""
        with self.lock:
            value = float(torque) if math.isfinite(torque) else 0.0
            self._pending[axis] = value
            if actuate:
                self._active[axis] = value
            self._last_target[axis] = t
            self.targets_received += 1

    def sync(self, t: float, axes: Sequence[int] | None = None) -> None:
        """A SYNC on every axis (of ``axes``): latched targets become active, and the watchdog
        of an axis that entered OPERATION_ENABLED since the last SYNC starts counting."""
        with self.lock:
            for axis in self._axes(axes):
                self._active[axis] = self._pending[axis]
                if self.states[axis] == State.OPERATION_ENABLED and not self._armed[axis]:
                    self._armed[axis] = True
                    self._last_target[axis] = t

    def watchdog(self, t: float) -> bool:
        """Act (0x6007) if an armed axis's targets stopped; returns whether it fired now."""
        with self.lock:
            for axis in range(self.n):
                if not (self._armed[axis] and self.states[axis] == State.OPERATION_ENABLED):
                    continue
                periods = self.watchdog_periods[axis]
                waited = t - self._last_target[axis]
                if waited > periods * self.periods[axis]:
                    self.abort_connection(
                        t, f"watchdog: no target for {waited:.4f} s (> {periods} periods)",
                        code=ERROR_RPDO_TIMEOUT)
                    return True
            return False

    def arm_watchdog(self, t: float) -> None:
        """Start the watchdog's count at ``t`` on every axis in OPERATION_ENABLED (on
        entering the cyclic exchange)."""
        with self.lock:
            for axis in range(self.n):
                if self.states[axis] == State.OPERATION_ENABLED:
                    self._armed[axis] = True
                    self._last_target[axis] = t

    @property
    def last_target_time(self) -> float:
        """Drive time from which the watchdog counts [s]: the oldest of the armed axes' last
        targets (−inf: none armed)."""
        with self.lock:
            times = [self._last_target[a] for a in range(self.n) if self._armed[a]]
            return float(min(times)) if times else -math.inf

    # ----------------------------------------------------------------- output
    def _immediate(self, axis: int) -> bool:
        """The stop of this axis switches the power stage off without a ramp (option 0)."""
        if self.states[axis] == State.QUICK_STOP_ACTIVE:
            return self.quick_stop_option[axis] == 0
        return self.fault_reaction_option[axis] == 0

    def _output(self, axis: int, t: float) -> float:
        state = self.states[axis]
        if state == State.OPERATION_ENABLED:
            limit = float(self.limit[axis])
            return min(max(float(self._active[axis]), -limit), limit)
        if state in _RAMPING:
            start = float(self._ramp_from[axis])
            if self._immediate(axis):
                return 0.0
            elapsed = max(t - self._ramp_start[axis], 0.0)
            left = abs(start) - self.slope[axis] * elapsed
            return math.copysign(max(left, 0.0), start)
        return 0.0

    def _ramps(self, t: float) -> None:
        """Finish the ramps that have reached zero by ``t``."""
        for axis, state in enumerate(self.states):
            if state in _RAMPING and self._output(axis, t) == 0.0:
                end = self._ramp_start[axis] if self._immediate(axis) else \
                    self._ramp_start[axis] + abs(self._ramp_from[axis]) / self.slope[axis]
                if state == State.QUICK_STOP_ACTIVE:
                    if self.quick_stop_option[axis] < 5:
                        self._go(axis, State.SWITCH_ON_DISABLED, end, "quick stop done (12)")
                elif self.fault_reaction_option[axis] == 0:
                    self._go(axis, State.FAULT, end, "fault reaction: power stage off (14)")
                else:
                    self._go(axis, State.FAULT, end, "fault reaction done (14)")

    def torque(self, t: float, out: np.ndarray | None = None) -> np.ndarray:
        """The motor torque produced at time ``t`` [N·m], shape (n,); finishes ramps."""
        with self.lock:
            self._ramps(t)
            result = np.empty(self.n) if out is None else out
            for axis in range(self.n):
                result[axis] = self._output(axis, t)
            return result

    def statusword(self, axis: int) -> int:
        with self.lock:
            return STATUSWORD[self.states[axis]]

    @property
    def operating(self) -> bool:
        """Every axis in OPERATION_ENABLED."""
        return all(s == State.OPERATION_ENABLED for s in self.states)

    @property
    def safe(self) -> bool:
        """No axis can produce torque: every power stage is off (no axis energised or
        ramping)."""
        return all(s in (State.SWITCH_ON_DISABLED, State.FAULT, State.NOT_READY_TO_SWITCH_ON)
                   for s in self.states)

    def safe_since(self) -> float | None:
        """Drive time at which the last axis reached a state without torque, or None."""
        with self.lock:
            if not self.safe:
                return None
            times = []
            for axis in range(self.n):
                last = [e.t for e in self.events if e.axis == axis]
                times.append(last[-1] if last else 0.0)
            return max(times)
