"""The real-time loop's work outside its cycles' timing: the warm-up before the clock starts
(:func:`warm_up`) and the record of each cycle's measurement (:func:`record_sample`).
:mod:`sulpes.hw.runtime` runs the loop with them."""

from __future__ import annotations

import contextlib
import copy
from typing import Any

import numpy as np

from sulpes.controllers.base import Controller, guarded_io
from sulpes.safety.cycle import Cycle
from sulpes.signals import (
    APPLIED,
    DDTHETA_D,
    DTHETA_D,
    DTHETA_L,
    DTHETA_M,
    IO_ROWS,
    SAMPLE_TIME,
    TAU_S,
    THETA_D,
    THETA_L,
    THETA_M,
    Measurement,
)
from sulpes.tasks import JointTrajectory

__all__ = ["record_sample", "warm_up"]


def warm_up(controller: Controller, traj: JointTrajectory, period: float, n: int,
             supervisor: Any) -> dict[str, Any]:
    """A few cycles on a made-up sample before the clock starts: a compiled controller compiles
    on its first call, which must not be a cycle.  They run the same pipeline
    (:class:`~sulpes.safety.cycle.Cycle`) on a scratch I/O array, with throwaway copies of the
    controller and the supervisor, so that the run's controller starts as ``simulate``'s does
    (a :class:`~sulpes.safety.Rejoin` that had run would take the run's first reset for a
    restart).  A controller that cannot be copied is warmed up itself, then reset.  Returns a
    plain controller's last diagnostics (their names and shapes)."""
    with contextlib.suppress(Exception):  # not copyable: warm the run's own, reset after
        controller = copy.deepcopy(controller)
    controller.reset()
    theta = np.asarray(traj.theta[0], dtype=float)
    zero = np.zeros(n)
    sample = Measurement(t=0.0, theta_motor=theta.copy(), dtheta_motor=zero.copy(),
                         theta_link=theta.copy(), dtheta_link=zero.copy(),
                         spring_torque=zero.copy(), applied_torque=zero.copy())
    spare = type(supervisor)(supervisor.params, supervisor.n) if supervisor is not None \
        else None
    _, io = guarded_io(IO_ROWS + len(controller.diagnostic_names), n)
    io[THETA_D], io[DTHETA_D], io[DDTHETA_D] = theta, traj.dtheta[0], traj.ddtheta[0]
    scratch = Cycle(controller, supervisor=spare)
    diagnostics: dict[str, Any] = {}
    for _ in range(3):
        _, _, found, _ = scratch(0.0, period, io, sample, zero)
        diagnostics = dict(found or {})
    return diagnostics


def record_sample(k: int, t: float, io: np.ndarray, meas: dict[str, np.ndarray],
            meas_t: np.ndarray) -> None:
    """Record cycle ``k``'s measurement as the controller was given it (the I/O array's
    measurement rows, after planted sensor faults and the supervisor's check), as ``simulate``
    logs it."""
    meas_t[k] = t
    meas["theta_link"][k] = io[THETA_L]
    meas["dtheta_link"][k] = io[DTHETA_L]
    meas["theta_motor"][k] = io[THETA_M]
    meas["dtheta_motor"][k] = io[DTHETA_M]
    meas["spring_torque"][k] = io[TAU_S]
    meas["applied_torque"][k] = io[APPLIED]
    meas["sample_time"][k] = io[SAMPLE_TIME]  # its instant (a planted delay makes it older)
