"""What crosses the line between plant and controller: measurements, references, commands.

A controller sees only these.  They hold plain NumPy arrays of shape ``(n,)``, one entry per
actuated joint, in the robot's joint order.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

__all__ = ["Command", "IO_ROWS", "IO_SIGNALS", "Measurement", "Reference"]

IO_SIGNALS = ("theta_link", "dtheta_link", "theta_motor", "dtheta_motor", "spring_torque",
              "theta_d", "dtheta_d", "ddtheta_d", "applied_torque", "motor_torque",
              "assist_torque_ref", "sample_time")
"""Rows of a controller's I/O array (see :meth:`~sulpes.controllers.Controller.compute`): the
measurement, the reference, the drive's applied-torque report (NaN when it gives none), then
what the controller writes, τ_m and τ_r, then the time [s] at which the measurement was taken
(every column the same; older than the period's time by the sensors' delay, NaN where
unknown).  The controller's diagnostics follow, one row each."""
IO_ROWS = len(IO_SIGNALS)
"""Number of rows before the diagnostics."""
(THETA_L, DTHETA_L, THETA_M, DTHETA_M, TAU_S, THETA_D, DTHETA_D, DDTHETA_D, APPLIED, MOTOR_TORQUE,
 ASSIST_TORQUE, SAMPLE_TIME) = range(IO_ROWS)


@dataclass(frozen=True)
class Measurement:
    """One sample of the drive's sensors (possibly noisy), at time ``t`` [s]."""

    t: float
    theta_motor: np.ndarray
    """Motor encoder, joint side [rad], shape (n,)."""
    dtheta_motor: np.ndarray
    """Motor velocity, joint side [rad/s], shape (n,)."""
    theta_link: np.ndarray
    """Link (joint) encoder [rad], shape (n,)."""
    dtheta_link: np.ndarray
    """Link velocity [rad/s], shape (n,)."""
    spring_torque: np.ndarray
    """SEA torque from the measured deflection, K_s Δθ + B_s Δθ̇ [N·m], shape (n,)."""
    applied_torque: np.ndarray | None = None
    """Drive feedback: the motor torque the drive applied over the previous period, after its
    saturation (zero before the first period) [N·m], shape (n,); ``None`` if the drive does not
    report it."""
    sample_time: float | None = None
    """When the sensors took this sample [s], where it is older than ``t`` (a delay in the
    sensors or on the way); ``None``: at ``t``.  A controller may read the sample's age
    ``t − sample_time`` (the trainer's delay predictor does)."""

    @property
    def taken(self) -> float:
        """When the sample was taken [s]: :attr:`sample_time`, else :attr:`t`."""
        return self.t if self.sample_time is None else self.sample_time

    @classmethod
    def of_io(cls, io: np.ndarray, t: float) -> Measurement:
        """The measurement held in the measurement rows of a controller's I/O array ``io``
        (copies), at time ``t`` [s]: no applied torque where its row is all NaN, and the time
        it was taken from the ``sample_time`` row where that is older than ``t``."""
        applied = io[APPLIED]
        taken = float(io[SAMPLE_TIME, 0]) if io.shape[1] else math.nan
        return cls(t=t, theta_motor=io[THETA_M].copy(), dtheta_motor=io[DTHETA_M].copy(),
                   theta_link=io[THETA_L].copy(), dtheta_link=io[DTHETA_L].copy(),
                   spring_torque=io[TAU_S].copy(),
                   applied_torque=None if np.isnan(applied).all() else applied.copy(),
                   sample_time=taken if math.isfinite(taken) and taken != t else None)


@dataclass(frozen=True)
class Reference:
    """The patient's desired joint trajectory at time ``t`` [s] (SPEC §2, from the task's IK)."""

    t: float
    theta: np.ndarray
    """θ_d [rad], shape (n,)."""
    dtheta: np.ndarray
    """θ̇_d [rad/s], shape (n,)."""
    ddtheta: np.ndarray
    """θ̈_d [rad/s²], shape (n,)."""


@dataclass(frozen=True)
class Command:
    """What a controller returns for one period."""

    motor_torque: np.ndarray
    """τ_m to apply (zero-order hold) until the next sample [N·m], shape (n,)."""
    assist_torque_ref: np.ndarray | None = None
    """τ_r, the assistive-torque reference of the outer loop (SPEC eq. 6) [N·m], if any."""
    diagnostics: dict[str, np.ndarray] = field(default_factory=dict)
    """Named internal signals to log (e.g. ``theta_r``, ``z1``), each shape (n,) or scalar."""
