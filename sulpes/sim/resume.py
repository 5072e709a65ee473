"""A run that starts at t_0 > 0, or continues another: its end state and the seam to the loop.

:class:`Resume` is where a run ended, as :func:`~sulpes.sim.loop.simulate` records it in its
result's metadata (``"resume"``, beside ``"final_state"``): the time after its last sample, the
true plant state, the torque the drive applied over its last period, the sensor-noise stream's
position and seed.  ``simulate(..., resume=Resume.of(result))`` continues that run with the
same controller, supervisor and fault injector (as that run left them: the controller is not
reset), so that consecutive chunks reproduce one long run (``tests/test_resume.py``: bit for
bit with the same reference).

The loop (:func:`~sulpes.sim.loop_advance.advance`) runs the samples at
t = (first + i) · period (:class:`~sulpes.sim.loop_setup.Timing`), the same numbers a run
started at 0 computes there, and starts a continued run's drive at its last torque
(:attr:`~sulpes.sim.loop_setup.Run.applied`), its controller not reset.
"""

from __future__ import annotations

import dataclasses
import json
from typing import Any

import numpy as np

from sulpes.errors import ConfigError
from sulpes.model.plant import PlantState
from sulpes.sim.loop_setup import Timing

__all__ = ["Resume", "end_record"]


@dataclasses.dataclass(frozen=True)
class Resume:
    """Where a run ended: what a run that continues it starts from."""

    t: float
    """The time after the last sample [s]: the next run's t_0."""
    state: PlantState
    """The true plant state at ``t``."""
    applied_torque: np.ndarray
    """What the drive applied over the last period [N·m] (the next sample's applied-torque
    report)."""
    seed: int
    """Seed of the run's sensor noise."""
    noise_state: dict[str, Any] | None = None
    """The noise generator's state after the last sample; None: the run had no noise."""

    @classmethod
    def of(cls, result: Any) -> Resume:
        """The end of ``result`` (a :class:`~sulpes.sim.result.SimulationResult` of
        :func:`~sulpes.sim.loop.simulate`).

        Raises:
            ConfigError: The result holds no end state (not made by ``simulate``).
        """
        meta = getattr(result, "metadata", None) or {}
        end, final = meta.get("resume"), meta.get("final_state")
        if end is None or final is None:
            raise ConfigError("resume", type(result).__name__, "the result holds no end state "
                              "(metadata 'resume' and 'final_state')",
                              "Continue a result of sulpes.simulate or run_scenario.")
        noise = end.get("noise_state")
        return cls(t=float(end["t"]),
                   state=PlantState(**{k: np.asarray(v, dtype=float) for k, v in final.items()}),
                   applied_torque=np.asarray(end["applied_torque"], dtype=float),
                   seed=int(end["seed"]),
                   noise_state=None if noise is None else json.loads(noise))


def end_record(timing: Timing, applied_torque: np.ndarray | None, seed: int,
               noise_state: dict[str, Any] | None) -> dict[str, Any]:
    """The ``"resume"`` entry of a result's metadata (JSON; the noise state as a JSON string,
    its 128-bit integers exact)."""
    return {"t": timing.end,
            "applied_torque": None if applied_torque is None else
            np.asarray(applied_torque, dtype=float).tolist(),
            "seed": int(seed),
            "noise_state": None if noise_state is None else json.dumps(noise_state)}
