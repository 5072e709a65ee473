"""CiA 402's vocabulary, as the standard writes it: the power states and their statusword
patterns, the controlword commands, the mode of cyclic synchronous torque, the option codes
(0x605A, 0x605E, 0x6007) and the error codes this drive reports.

The drive's firmware (:class:`~sulpes.hw.cia402.DriveLogic`) and the master both use it; it is
re-exported by :mod:`sulpes.hw.cia402`.
"""

from __future__ import annotations

import enum

from sulpes.errors import ConfigError

__all__ = ["State", "STATUSWORD", "CW_SHUTDOWN", "CW_SWITCH_ON", "CW_ENABLE_OPERATION",
           "CW_DISABLE_VOLTAGE", "CW_QUICK_STOP", "CW_FAULT_RESET", "MODE_CST",
           "QUICK_STOP_OPTIONS", "FAULT_REACTION_OPTIONS", "ABORT_CONNECTION_OPTIONS",
           "ERROR_RPDO_TIMEOUT", "ERROR_COMMUNICATION", "ERROR_REGISTER_COMMUNICATION",
           "state_from_statusword"]

MODE_CST = 10
"""Modes of operation (0x6060) value of cyclic synchronous torque mode."""

CW_SHUTDOWN = 0x0006
CW_SWITCH_ON = 0x0007
CW_ENABLE_OPERATION = 0x000F
CW_DISABLE_VOLTAGE = 0x0000
CW_QUICK_STOP = 0x0002
CW_FAULT_RESET = 0x0080

QUICK_STOP_OPTIONS = (0, 1, 2, 5, 6)
"""Quick stop option codes (0x605A) this firmware offers (torque modes: both ramps are the
torque slope 0x6087)."""
FAULT_REACTION_OPTIONS = (0, 1, 2)
"""Fault reaction option codes (0x605E) offered."""
ABORT_CONNECTION_OPTIONS = (1, 2, 3)
"""Abort connection option codes (0x6007) offered: fault, disable voltage, quick stop."""

ERROR_RPDO_TIMEOUT = 0x8250
"""Error code (0x603F, EMCY) of the drive watchdog: no RPDO in time (CiA 301)."""
ERROR_COMMUNICATION = 0x8100
"""Error code of a fault raised by an NMT event through 0x6007 = 1 (communication)."""
ERROR_REGISTER_COMMUNICATION = 0x11
"""Error register (0x1001) of a communication fault: bit 0 generic, bit 4 communication."""


class State(enum.IntEnum):
    """CiA 402 power states."""

    NOT_READY_TO_SWITCH_ON = 0
    SWITCH_ON_DISABLED = 1
    READY_TO_SWITCH_ON = 2
    SWITCHED_ON = 3
    OPERATION_ENABLED = 4
    QUICK_STOP_ACTIVE = 5
    FAULT_REACTION_ACTIVE = 6
    FAULT = 7


STATUSWORD = {
    State.NOT_READY_TO_SWITCH_ON: 0x0000,
    State.SWITCH_ON_DISABLED: 0x0040,
    State.READY_TO_SWITCH_ON: 0x0021,
    State.SWITCHED_ON: 0x0023,
    State.OPERATION_ENABLED: 0x0027,
    State.QUICK_STOP_ACTIVE: 0x0007,
    State.FAULT_REACTION_ACTIVE: 0x000F,
    State.FAULT: 0x0008,
}
"""Statusword (0x6041) bits 0-6 of each state (CiA 402 table "state coding")."""

_MASKS = ((0x4F, State.NOT_READY_TO_SWITCH_ON), (0x4F, State.SWITCH_ON_DISABLED),
          (0x6F, State.READY_TO_SWITCH_ON), (0x6F, State.SWITCHED_ON),
          (0x6F, State.OPERATION_ENABLED), (0x6F, State.QUICK_STOP_ACTIVE),
          (0x4F, State.FAULT_REACTION_ACTIVE), (0x4F, State.FAULT))

_ENERGISED = (State.SWITCHED_ON, State.OPERATION_ENABLED, State.QUICK_STOP_ACTIVE,
              State.READY_TO_SWITCH_ON)
_RAMPING = (State.QUICK_STOP_ACTIVE, State.FAULT_REACTION_ACTIVE)


def state_from_statusword(statusword: int) -> State:
    """The CiA 402 state a statusword reports.

    Raises:
        ConfigError: The bits match no state.
    """
    for mask, state in _MASKS:
        if statusword & mask == STATUSWORD[state]:
            return state
    raise ConfigError("statusword", hex(statusword), "matches no CiA 402 state")
