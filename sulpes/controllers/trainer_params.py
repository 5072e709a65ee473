"""The trainer's settings: its presets, each optional stage's parameters, and the phase table.

:class:`~sulpes.controllers.trainer.Trainer` (sulpes/controllers/trainer.py) takes a
:class:`TrainerParams`; every class here is also importable from
:mod:`sulpes.controllers.trainer` and :mod:`sulpes.controllers`.  They are plain frozen
dataclasses, checked when built: a bad value raises :class:`~sulpes.errors.ConfigError` with what
is wrong.  A stage's :meth:`gains` packs its kernel's gain rows through the kernel's layout
(:mod:`sulpes.controllers.future_laws`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from sulpes.controllers.future_laws import (
    ASSIST_GAINS,
    PREDICTOR_GAINS,
    WARP_GAINS,
)
from sulpes.controllers.layout import per_joint
from sulpes.controllers.uppac import UppacParams
from sulpes.errors import ConfigError

__all__ = [
    "AngleFilterParams",
    "AssistParams",
    "SpeedParams",
    "PhaseTable",
    "PredictorParams",
    "LimitParams",
    "TrainerParams",
    "TRAINER_PRESETS",
]

TRAINER_PRESETS = ("uppac_kf", "uppac_aan", "uppac_speed", "uppac_hw")
"""The named configurations of the trainer (:func:`~sulpes.controllers.trainer.build_trainer`:
a :class:`~sulpes.controllers.trainer_compiled.CompiledTrainer` for ``uppac_kf`` and ``uppac_hw``, a
:class:`~sulpes.controllers.trainer.Trainer` for the presets with Python stages)."""


@dataclass(frozen=True)
class AngleFilterParams:
    """Lag-free angle filters on θ_l and θ_m (steady-state Kalman, velocity as input)."""

    bandwidth: float = 5.0
    """ω_f [rad/s]: the filter's correction rate, L = 1 − e^{−ω_f h}.  The white-noise optimum
    is ω_f = σ_v/σ_θ (1 rad/s for case 2's sensors); a few rad/s keeps a velocity bias from
    integrating into an angle offset (offset = bias/ω_f)."""
    motor: bool = True
    """Filter θ_m as well as θ_l."""

    def __post_init__(self) -> None:
        if not (math.isfinite(self.bandwidth) and self.bandwidth > 0):
            raise ConfigError("angle_filter.bandwidth", self.bandwidth, "must be > 0 rad/s")


@dataclass(frozen=True)
class AssistParams:
    """Ability estimate and ability-adaptive impedance (bounds, targets, rates)."""

    error_max: Any = (0.025, 0.02)
    """e*_max per joint [rad]: the tracking error allowed to a fully able patient (the
    clinical band converted to joints; :func:`sulpes.future.error_allowance` derives it)."""
    error_min: Any = (0.006, 0.005)
    """e*_min per joint [rad]: the error allowed to the least able patient."""
    gain_error: float = 2.0
    """γ_e [1/s]: how fast ln σ moves per unit of relative error ē/e* − 1."""
    error_time: float = 1.0
    """T_e [s]: averaging of |θ_d − θ_l|."""
    lap_time: float = 5.0
    """T_lap [s]: one nominal lap of the task.  The ability uses lap means (so the load's
    variation along the path cancels), and the first lap calibrates τ̄_ref, the assistance the
    patient needs at the start (â = 0 meanwhile)."""
    share_full: float = 0.5
    """s_full: the share of the torque a fully able patient is taken to supply (â = 1)."""
    scale_min: float = 0.01
    """σ_min: the softest impedance, K_a σ_min."""
    scale_max: float = 1.0
    """σ_max: the stiffest impedance (1 is the paper's K_a, B_a)."""
    scale_initial: float = 1.0
    """σ(0)."""
    rate_max: float = 1.0
    """ρ [1/s]: the largest |d ln σ/dt|."""
    ability_rate: float = 0.2
    """ȧ_max [1/s]: the largest |dâ/dt|."""
    reference_torque: Any = None
    """τ̄_ref per joint [N·m]: the mean |τ_r| a patient who does nothing needs (the lap mean of
    the torque the task needs, computed from the model outside the controller:
    :func:`sulpes.future.setup.task_torque`).  ``None`` measures it over the calibration lap,
    which under-reads it for a patient who already helps then."""

    def __post_init__(self) -> None:
        for key in ("gain_error", "error_time", "lap_time", "share_full", "rate_max",
                    "ability_rate"):
            value = getattr(self, key)
            if not (math.isfinite(value) and value >= 0):
                raise ConfigError(f"assist.{key}", value, "must be finite and >= 0")
        for key in ("error_time", "lap_time", "share_full"):
            if getattr(self, key) <= 0:
                raise ConfigError(f"assist.{key}", getattr(self, key), "must be > 0")
        if not 0 < self.scale_min <= self.scale_initial <= self.scale_max:
            raise ConfigError("assist.scale_min/scale_initial/scale_max",
                              (self.scale_min, self.scale_initial, self.scale_max),
                              "need 0 < scale_min <= scale_initial <= scale_max")

    def gains(self, n: int) -> np.ndarray:
        """The rows of :data:`~sulpes.controllers.future_laws.ASSIST_GAINS` for ``n`` joints.

        Raises:
            ConfigError: ``error_min`` or ``error_max`` is not one positive number per joint,
                or ``error_min`` exceeds ``error_max``.
        """
        e_max = per_joint("assist.error_max", self.error_max, n, positive=True)
        e_min = per_joint("assist.error_min", self.error_min, n, positive=True)
        if np.any(e_min > e_max):
            raise ConfigError("assist.error_min", self.error_min, "must not exceed error_max")
        return ASSIST_GAINS.pack({
            "error_min": e_min, "error_max": e_max, "gain_error": self.gain_error,
            "error_time": self.error_time, "calibration_time": self.lap_time,
            "share_full": self.share_full, "log_min": math.log(self.scale_min),
            "log_max": math.log(self.scale_max), "rate_max": self.rate_max,
            "ability_rate": self.ability_rate,
            "fixed_reference": 0.0 if self.reference_torque is None else 1.0}, n)


@dataclass(frozen=True)
class PhaseTable:
    """θ_d(s) and its s-derivatives on a uniform phase grid s = k·step (s in nominal seconds).

    Build it with the task's IK over the grid (:func:`sulpes.future.phase_table`); the
    controller only reads the arrays.
    """

    step: float
    """Δs [s]."""
    theta: np.ndarray
    """θ_d(s) [rad], shape (N, n)."""
    dtheta: np.ndarray
    """θ_d′(s) [rad/s of nominal time], shape (N, n)."""
    ddtheta: np.ndarray
    """θ_d″(s) [rad/s²], shape (N, n)."""
    rate_cap: np.ndarray
    """Largest phase rate ṡ allowed from s on (the velocity constraint, looked ahead), (N,)."""

    def __post_init__(self) -> None:
        shape = np.shape(self.theta)
        if len(shape) != 2 or shape[0] < 2 or np.shape(self.dtheta) != shape or \
                np.shape(self.ddtheta) != shape or np.shape(self.rate_cap) != (shape[0],):
            raise ConfigError("phase_table", shape,
                              "theta, dtheta, ddtheta need shape (N >= 2, n), rate_cap (N,)")
        if not (math.isfinite(self.step) and self.step > 0):
            raise ConfigError("phase_table.step", self.step, "must be > 0 s")


@dataclass(frozen=True)
class SpeedParams:
    """Adaptive training speed: the task period follows the estimated ability."""

    period_min: float = 3.0
    """T_min [s], for a fully able patient."""
    period_max: float = 8.0
    """T_max [s], for the least able."""
    nominal_period: float = 5.0
    """T_0 [s]: the period the phase table was solved for (the task's)."""
    time_constant: float = 1.0
    """τ_s [s]: how fast ṡ follows its target."""
    accel_max: float = 0.2
    """s̈_max [1/s]."""
    initial_rate: float = 1.0
    """ṡ(0): 1 starts at the nominal speed, as the droop-equilibrium start assumes."""

    def __post_init__(self) -> None:
        if not 0 < self.period_min <= self.period_max:
            raise ConfigError("speed.period_min/period_max", (self.period_min, self.period_max),
                              "need 0 < period_min <= period_max")
        for key in ("nominal_period", "time_constant", "accel_max", "initial_rate"):
            value = getattr(self, key)
            if not (math.isfinite(value) and value > 0):
                raise ConfigError(f"speed.{key}", value, "must be finite and > 0")

    def gains(self, table: PhaseTable, n: int) -> np.ndarray:
        """The rows of :data:`~sulpes.controllers.future_laws.WARP_GAINS` for ``n`` joints
        over the phase table ``table``."""
        return WARP_GAINS.pack({
            "period_min": self.period_min, "period_max": self.period_max,
            "nominal_period": self.nominal_period, "time_constant": self.time_constant,
            "accel_max": self.accel_max, "step": table.step}, n)


@dataclass(frozen=True)
class PredictorParams:
    """Delay compensation: predict the states over a delay of ``delay`` seconds."""

    delay: float = 1e-3
    """The delay to compensate [s] (a whole number of control periods) where a sample does not
    say when it was taken.  A sample that does (:attr:`sulpes.signals.Measurement.sample_time`,
    the loop's ``sample_time`` I/O row) is predicted over its own age plus
    :attr:`feedback_delay`, up to :attr:`max_steps`: a delay that sets in, grows or goes is
    followed as it happens."""
    max_steps: int = 64
    """Largest d the command history holds."""
    link_gain: Any = 0.0
    """β per joint [1/(kg·m²)]: the input gain of the link's ultra-local model
    θ̈_l = F_l + β τ_s over the delay, a nominal inverse link inertia (as α is the motor's);
    0 extrapolates a constant link acceleration.  An underestimate is safe (β/2 holds on the
    shipped arm at 2 ms / 2 ms), an overestimate is not (2β diverges)."""

    feedback_delay: float = 0.0
    """How much of ``delay`` lies in the actuation [s], which says where the drive's
    applied-torque report sits in the command history: 0 where the delay is the sensors' and the
    report is the setpoint of the period just gone, u_{k−1} (``simulate``'s
    ``measurement_delay``); ``delay`` where the drive samples its report with its sensors and
    the command acts that much later (CANopen with SYNC actuation, where the command of SYNC k
    acts from SYNC k+1 and the report at SYNC k is the torque that acted from SYNC k−1: the
    command u_{k−2}).  A whole number of control periods, at most ``delay``."""

    def __post_init__(self) -> None:
        if not (math.isfinite(self.delay) and self.delay >= 0):
            raise ConfigError("predictor.delay", self.delay, "must be finite and >= 0 s")
        if not (math.isfinite(self.feedback_delay)
                and 0 <= self.feedback_delay <= self.delay * (1 + 1e-9)):
            raise ConfigError("predictor.feedback_delay", self.feedback_delay,
                              f"must be between 0 and the delay ({self.delay:g} s)",
                              "Give 0 for a delay of the sensors, the delay for one of the "
                              "actuation.")
        beta = np.atleast_1d(np.asarray(self.link_gain, dtype=float))
        if beta.ndim != 1 or not np.all(np.isfinite(beta) & (beta >= 0)):
            raise ConfigError("predictor.link_gain", self.link_gain,
                              "must be finite and >= 0 per joint [1/(kg·m²)]",
                              "Give 1/M_jj, the diagonal of the link inertia, or 0.")

    def check_period(self, period: float) -> None:
        """Refuse a control period ``period`` [s] that :attr:`delay` or :attr:`feedback_delay`
        is not a whole multiple of, or that makes the delay longer than :attr:`max_steps`
        (the compiled stage refuses it too, at its first sample, without the numbers).

        Raises:
            ConfigError: It does.
        """
        for key, value in (("delay", self.delay), ("feedback_delay", self.feedback_delay)):
            steps = round(value / period)
            if abs(steps * period - value) > 1e-9 or (key == "delay" and steps > self.max_steps):
                raise ConfigError(f"predictor.{key}", value,
                                  f"must be a whole number (<= {self.max_steps}) of control "
                                  f"periods ({period:g} s)",
                                  "Give a delay of k control periods, or run at a period "
                                  "that divides it.")

    def gains(self, uppac: UppacParams, n: int) -> np.ndarray:
        """The rows of :data:`~sulpes.controllers.future_laws.PREDICTOR_GAINS` for ``n`` joints:
        α from the inner UPPAC's ``uppac``, β (:attr:`link_gain`), K_s and B_s from its outer
        loop; ``delay_steps`` 0 and ``sample_steps`` 1 (the trainer sets both at every sample,
        for its period and the sample's age).

        Raises:
            ConfigError: A gain is not one finite number per joint (α, K_s, B_s > 0).
        """
        outer = uppac.outer
        return PREDICTOR_GAINS.pack({
            "alpha": per_joint("uppac.alpha", uppac.alpha, n, positive=True),
            "delay_steps": 0.0,
            "sample_steps": 1.0,
            "link_gain": per_joint("predictor.link_gain", self.link_gain, n, nonnegative=True),
            "spring_stiffness": per_joint("uppac.outer.spring_stiffness",
                                          outer.spring_stiffness, n, positive=True),
            "spring_damping": per_joint("uppac.outer.spring_damping", outer.spring_damping, n,
                                        positive=True)}, n)


@dataclass(frozen=True)
class LimitParams:
    """Limits the trainer keeps inside its own law, so that what it asks for is what the
    drive can do, and how it starts (``uppac_hw``)."""

    torque_limit: Any = math.inf
    """τ_max per joint [N·m]: the command saturates at ±τ_max inside the law (the drive's
    limit, from the URDF), so invariant I2 holds on the command itself.  UPPAC's TDE (10)
    takes the drive's report of the applied torque (``drive_feedback``), and its NN adaptation
    holds while the report differs from its own command (``anti_windup``)."""
    start_time: float = 0.0
    """T_0 [s]: the run's start at the admittance's own balance.  On the first sample
    the impedance (6) is offset by δ_0 = (K_sΔθ(0) − τ_r(0))/K_a, so that it asks for the
    torque the admittance's nominal spring model K_s reads in the measured deflection
    (Δθ̇(0) = 0: no jump of the motor reference where the real spring differs from K_s); δ_0
    fades out over T_0 as w(s) = 1 − 10s³ + 15s⁴ − 6s⁵.  0 switches it off."""

    def __post_init__(self) -> None:
        value = np.asarray(self.torque_limit, dtype=float)
        if value.ndim > 1 or not np.all(value > 0) or np.any(np.isnan(value)):
            raise ConfigError("limits.torque_limit", self.torque_limit,
                              "must be > 0 N·m per joint (inf for none)")
        if not (math.isfinite(self.start_time) and self.start_time >= 0):
            raise ConfigError("limits.start_time", self.start_time, "must be >= 0 s")


@dataclass(frozen=True)
class TrainerParams:
    """A :class:`~sulpes.controllers.trainer.Trainer`: UPPAC's gains and the optional stages."""

    uppac: UppacParams = field(default_factory=UppacParams)
    """The inner UPPAC (SPEC §10 defaults)."""
    angle_filter: AngleFilterParams | None = None
    assist: AssistParams | None = None
    speed: SpeedParams | None = None
    predictor: PredictorParams | None = None
    limits: LimitParams | None = None
    name: str = "trainer"
    history: tuple[str, ...] = ()
    """Diagnostics the trainer also keeps itself, every sample, in
    :attr:`~sulpes.controllers.trainer.Trainer.history` (for loops that do not log a plain
    controller's diagnostics)."""
