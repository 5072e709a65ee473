"""Safety as tested properties: supervisor, fault injector, invariants and the campaign."""

from sulpes.safety.faults import FAULT_KINDS, SENSOR_CHANNELS, Fault, FaultInjector, perturbed_robot
from sulpes.safety.invariants import InvariantReport, check_invariants
from sulpes.safety.operator import Operator
from sulpes.safety.supervisor import (
    NORMAL,
    STOPPED,
    STOPPING,
    Rejoin,
    SafetyEvent,
    Supervisor,
    SupervisorParams,
)

__all__ = [
    "FAULT_KINDS",
    "SENSOR_CHANNELS",
    "Fault",
    "FaultInjector",
    "perturbed_robot",
    "InvariantReport",
    "check_invariants",
    "Operator",
    "NORMAL",
    "STOPPING",
    "STOPPED",
    "Rejoin",
    "SafetyEvent",
    "Supervisor",
    "SupervisorParams",
]
