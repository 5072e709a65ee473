"""A scripted operator: :class:`Operator` restarts after each protective stop, as a person at
the device would, ``reset_after`` seconds after the stop has come to rest with the arm held
(restart is never automatic in the supervisor itself).

It stands where the supervisor stands in the cycle (:class:`~sulpes.safety.cycle.Cycle`) and
passes every call on to it; its one rule is :meth:`Operator.noticed`, which the Python cycle
applies after each command and the compiled run (:mod:`sulpes.sim.staged`) after each sample
whose supervisor wrote events (a stop comes to rest only with an event, ``stopped``).  The
soak (:mod:`sulpes.studies.soak`) runs one across all of its chunks.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from sulpes.errors import ConfigError
from sulpes.safety.layout import STOPPED
from sulpes.safety.params import SupervisorParams
from sulpes.safety.supervisor import Supervisor

__all__ = ["Operator"]


class Operator:
    """The supervisor with a scripted operator, who resets the supervisor and the controller
    ``reset_after`` [s] after each stop has come to rest (the motor held at standstill).

    Args:
        supervisor: The supervisor it operates.
        controller: The controller it restarts with the supervisor (the cycle's: a
            :class:`~sulpes.safety.rejoin.Rejoin` for a bumpless restart).
        reset_after: Seconds from a stop's rest to the reset, > 0.
    """

    def __init__(self, supervisor: Supervisor, controller: Any, reset_after: float) -> None:
        if isinstance(reset_after, bool) or not (isinstance(reset_after, (int, float))
                                                 and math.isfinite(reset_after)
                                                 and reset_after > 0):
            raise ConfigError("reset_after", reset_after, "must be a finite number > 0 [s]")
        self.supervisor = supervisor
        self.controller = controller
        self.reset_after = float(reset_after)
        self.due: float | None = None
        """When the next reset is due [s], or None."""
        self.resets: list[float] = []
        """The times of the resets it made [s]."""

    @property
    def state(self) -> int:
        return self.supervisor.state

    @property
    def events(self) -> list[Any]:
        return self.supervisor.events

    @property
    def params(self) -> SupervisorParams:
        return self.supervisor.params

    @property
    def stopped(self) -> bool:
        return self.supervisor.stopped

    def reset(self, t: float) -> None:
        self.supervisor.reset(t)

    def restart(self, t: float) -> None:
        """The operator's reset at ``t`` [s]: the supervisor, then the controller."""
        self.due = None
        self.resets.append(t)
        self.supervisor.reset(t)
        self.controller.reset()

    def noticed(self, t: float) -> None:
        """After the command of the sample at ``t`` [s]: a stop that has come to rest makes a
        reset due ``reset_after`` later."""
        if self.supervisor.state == STOPPED and self.due is None:
            self.due = t + self.reset_after

    def restart_due(self, t: float) -> bool:
        """Restart if a reset is due at ``t`` [s] (the cycle asks before its check, and then
        starts the controller's ``dt`` afresh, as for a scheduled reset); whether it did."""
        if self.due is not None and t >= self.due - 1e-12:
            self.restart(t)
            return True
        return False

    def check(self, m: Any, dt: float) -> Any:
        self.restart_due(m.t)  # a loop that calls check itself, without a Cycle
        return self.supervisor.check(m, dt)

    def command(self, t: float, dt: float, torque: np.ndarray | None, m: Any,
                assist: np.ndarray | None = None) -> np.ndarray:
        out = self.supervisor.command(t, dt, torque, m, assist)
        self.noticed(t)
        return out
