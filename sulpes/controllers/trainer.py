"""The trainer: the paper's UPPAC with the paper's future work around it (issue 12).

One thin :class:`~sulpes.controllers.Controller` composes the laws of
:mod:`sulpes.controllers.future_laws` with the paper's own :class:`~sulpes.controllers.Uppac`
(which it calls, unchanged).  Each stage is optional; the named presets switch them on:

=================  =========================================================================
name               stages
=================  =========================================================================
``uppac_kf``       angle filters (noise) → UPPAC
``uppac_aan``      angle filters → ability-adaptive impedance → UPPAC
``uppac_speed``    angle filters → ability-adaptive impedance → time-warped reference → UPPAC
``uppac_hw``       delay predictor → angle filters → UPPAC, gains for a 0.5–1 kHz loop
=================  =========================================================================

Per sample::

    m  ← predictor(m)                         (delay of d control periods, optional)
    m  ← m with θ̂_l, θ̂_m from the angle filters (velocities untouched)
    r  ← θ_d(s), θ_d′ṡ, θ_d″ṡ² + θ_d′s̈        (time warp, optional; the incoming r is ignored)
    r' ← θ̂_l + σ (θ_d − θ̂_l), θ̇_l + σ(θ̇_d − θ̇_l)   ⇒ τ_r = σ [K_a(θ_d−θ_l) + B_a(θ̇_d−θ̇_l)]
    u  ← UPPAC(m, r')                          (SPEC §14, unchanged)
    σ, â ← assist_update(|θ_d − θ̂_l|, |τ_r|)  (for the next sample)

The predictor, the angle filters and the start at the admittance's balance are compiled stages
(:mod:`sulpes.controllers.trainer_stages`).  A preset without an assist or a speed stage
(``uppac_kf``, ``uppac_hw``) needs no Python at all and is built as a
:class:`CompiledTrainer`: the same stages and the same UPPAC as one kernel, which the
simulator's compiled loop and the hardware loop call as they call UPPAC
(:func:`build_trainer` chooses; both give the same numbers to the last bit).

Scaling the reference's error by σ is exactly an impedance K_a σ, B_a σ in (6); the admittance
(7)–(8) and the inner loop see an ordinary τ_r, so the invariant τ_s − τ_r = K_s z_1 + B_s ż_1 of
SPEC §5 still holds.  Because σ is rate-limited, τ̇_r gains only σ̇·τ_r/σ ≤ ρ|τ_r|, which keeps
the spring-torque rate (invariant I3) bounded.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import numpy as np

from sulpes.controllers.base import Controller, per_joint
from sulpes.controllers.future_laws import (
    ASSIST_GAINS,
    ASSIST_STATE,
    ASSIST_SUMS,
    FILTER_GAINS,
    FILTER_STATE,
    PREDICTED,
    PREDICTOR_GAINS,
    PREDICTOR_STATE,
    WARP_STATE,
    assist_update,
    push_command,
    table_sample,
    warp_step,
)
from sulpes.controllers.trainer_compiled import (
    CompiledTrainer,
    reset_stages,
    stage_gains,
    stage_state,
    with_actuation_delay,
)
from sulpes.controllers.trainer_params import (
    TRAINER_PRESETS,
    AngleFilterParams,
    AssistParams,
    LimitParams,
    PhaseTable,
    PredictorParams,
    SpeedParams,
    TrainerParams,
)
from sulpes.controllers.trainer_stages import (
    FILTER_WORK,
    TRAINER_STATE,
    balance_stage,
    filter_stage,
    predict_stage,
    state_time,
)
from sulpes.controllers.uppac import Uppac
from sulpes.errors import ConfigError
from sulpes.signals import Command, Measurement, Reference

__all__ = [
    "AngleFilterParams",
    "AssistParams",
    "SpeedParams",
    "PhaseTable",
    "PredictorParams",
    "LimitParams",
    "TrainerParams",
    "Trainer",
    "CompiledTrainer",
    "TRAINER_PRESETS",
    "build_trainer",
]
"""The settings (:class:`TrainerParams` and its stages, :class:`PhaseTable`,
:data:`TRAINER_PRESETS`) live in :mod:`sulpes.controllers.trainer_params` and are re-exported
here."""

AG, AS = ASSIST_GAINS.index, ASSIST_STATE.index
WS, PO = WARP_STATE.index, PREDICTED.index
TS = TRAINER_STATE.index


class Trainer(Controller):
    """UPPAC with the future-work stages around it; see the module docstring."""

    def __init__(self, params: TrainerParams, n: int, *,
                 phase_table: PhaseTable | None = None) -> None:
        self.params = params
        self.name = params.name
        self.n = n
        self.inner = Uppac(params.uppac, n)
        if params.speed is not None:
            if phase_table is None:
                raise ConfigError("trainer.speed", params.speed,
                                  "an adaptive speed needs a phase table θ_d(s)",
                                  "Build one with sulpes.future.phase_table(robot, task, ...).")
            if phase_table.theta.shape[1] != n:
                raise ConfigError("phase_table.theta", phase_table.theta.shape,
                                  f"needs {n} joints")
            if params.assist is None:
                raise ConfigError("trainer.speed", params.speed,
                                  "the speed follows the ability estimate: enable assist too")
        self.table = phase_table
        if params.assist is not None:
            a = params.assist
            self._assist_gains = a.gains(n)
            self._reference = None if a.reference_torque is None else per_joint(
                "assist.reference_torque", a.reference_torque, n, positive=True)
        if params.speed is not None and phase_table is not None:
            self._warp_gains = params.speed.gains(phase_table, n)
            self._warp_table = (np.ascontiguousarray(phase_table.theta, dtype=float),
                                np.ascontiguousarray(phase_table.dtheta, dtype=float),
                                np.ascontiguousarray(phase_table.ddtheta, dtype=float),
                                np.ascontiguousarray(phase_table.rate_cap, dtype=float))
            """θ_d, θ_d′, θ_d″ and r_cap of the phase table, as :func:`warp_step` reads them."""
        self._torque_limit = None if params.limits is None else np.broadcast_to(
            np.asarray(params.limits.torque_limit, dtype=float), (n,)).copy()
        self._stage_gains = stage_gains(params, self.inner, n)
        self._stages = stage_state(n)
        """The compiled stages' timing (:data:`~sulpes.controllers.trainer_stages.
        TRAINER_STATE`): the control period (the ``dt`` of the first sample; a later ``dt``
        may span several periods, cycles skipped since the last call: the predictor counts its
        history in periods, the other stages span the time that passed), and whether the
        trainer has stepped since it was built (a reset after that is a restart, which
        :class:`~sulpes.safety.Rejoin` handles)."""
        self._predictor_gains = params.predictor.gains(params.uppac, n) \
            if params.predictor is not None else PREDICTOR_GAINS.zeros(n)
        self._no_feedback = np.full(n, math.nan)
        self.reset()

    # ------------------------------------------------------------------ state
    def reset(self) -> None:
        n, p = self.n, self.params
        self.inner.reset()
        reset_stages(self._stages)
        # The angle filters' channels: θ_l of every joint, then θ_m (gains set at the first
        # sample, for its control period).
        self._filter_gains = FILTER_GAINS.zeros(2 * n)
        self._filter_state = FILTER_STATE.zeros(2 * n)
        if p.assist is not None:
            self._assist_state = ASSIST_STATE.pack({
                "time": 0.0, "started": 0.0, "ring": 0.0, "held": 0.0, "error": 0.0,
                "reference": 0.0 if self._reference is None else self._reference,
                "log_scale": math.log(p.assist.scale_initial),
                "target": self._assist_gains[AG.error_min], "sums": 0.0,
                "lap": 0.0, "ability": 0.0}, n)
            self._assist_window = np.zeros((1, ASSIST_SUMS.size, n))
            """The lap window of :func:`assist_update`, sized at the first sample."""
        if p.speed is not None:
            self._warp_state = WARP_STATE.pack({"phase": 0.0, "rate": p.speed.initial_rate,
                                                "accel": 0.0, "started": 0.0}, n)
        if p.predictor is not None:
            self._predictor_state = PREDICTOR_STATE.zeros(n)
            self._commands = np.zeros((p.predictor.max_steps + 1, n))
            """The predictor's command history (row 0 newest)."""
        self._t_start: float | None = None
        self._cue = (0.0, 0.0, p.speed.initial_rate if p.speed is not None else 1.0, 0.0)
        self._history: dict[str, np.ndarray] = {}
        self._history_count = 0

    @property
    def history(self) -> dict[str, np.ndarray]:
        """The kept diagnostics (:attr:`TrainerParams.history`), one row per sample so far."""
        return {k: v[:self._history_count] for k, v in self._history.items()}

    def _keep(self, diagnostics: dict[str, np.ndarray]) -> None:
        k = self._history_count
        for key in self.params.history:
            value = np.asarray(diagnostics[key], dtype=float)
            store = self._history.get(key)
            if store is None or len(store) <= k:
                grown = np.full((max(2 * k, 1024), *value.shape), np.nan)
                if store is not None:
                    grown[:k] = store[:k]
                self._history[key] = store = grown
            store[k] = value
        self._history_count = k + 1

    def cue(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """What the patient is shown at time ``t`` [s] within the current period: θ_d(s(t)) and
        θ̇_d = θ_d′(s) ṡ, with s(t) = s_k + ṡ_k τ + ½ s̈_k τ², τ = t − t_k.

        Raises:
            ConfigError: The trainer has no adaptive speed.
        """
        s, rate, _ = self.cue_phase(t)
        n, tab = self.n, self.table
        assert tab is not None  # cue_phase refused a trainer without a table
        th, dth, ddth = np.empty(n), np.empty(n), np.empty(n)
        table_sample(np.array([tab.step]), tab.theta, tab.dtheta, tab.ddtheta, s, th, dth, ddth)
        return th, dth * rate

    def cue_phase(self, t: float) -> tuple[float, float, float]:
        """The phase of the cue at time ``t`` [s]: s(t), ṡ(t), s̈ (see :meth:`cue`), for a
        patient who needs the cue's acceleration as well as its path.

        Raises:
            ConfigError: The trainer has no adaptive speed.
        """
        if self.table is None:
            raise ConfigError("trainer.speed", None, "only an adaptive-speed trainer has a cue")
        t_k, s_k, rate, accel = self._cue
        tau = t - t_k
        return s_k + rate * tau + 0.5 * accel * tau * tau, rate + accel * tau, accel

    @property
    def guard_events(self) -> int:
        """The inner UPPAC's guard activations since :meth:`reset`."""
        return self.inner.guard_events

    @property
    def assist_scale(self) -> np.ndarray | None:
        """σ per joint, or None without the assist stage."""
        return np.exp(self._assist_state[AS.log_scale]) if self.params.assist is not None \
            else None

    # ------------------------------------------------------------------ stages
    def _predict(self, m: Measurement, dt: float) -> Measurement:
        """The delay predictor (:func:`~sulpes.controllers.trainer_stages.predict_stage`)."""
        n = self.n
        applied = self._no_feedback if m.applied_torque is None else \
            np.ascontiguousarray(m.applied_torque, dtype=float)
        out = np.empty((PREDICTED.size, n))
        steps = predict_stage(self._stage_gains, self._stages, self._predictor_gains,
                              self._predictor_state, self._commands,
                              np.ascontiguousarray(m.theta_motor, dtype=float),
                              np.ascontiguousarray(m.dtheta_motor, dtype=float),
                              np.ascontiguousarray(m.theta_link, dtype=float),
                              np.ascontiguousarray(m.dtheta_link, dtype=float), applied,
                              float(m.t), math.nan if m.sample_time is None
                              else float(m.sample_time), float(dt), out)
        # UPPAC's TDE differentiates the predicted velocity and subtracts the drive's report;
        # the predictor's u' makes that estimate the delay-aligned F (see delay_predictor).
        return dataclasses.replace(m, theta_motor=out[PO.theta_motor],
                                   dtheta_motor=out[PO.dtheta_motor],
                                   theta_link=out[PO.theta_link],
                                   dtheta_link=out[PO.dtheta_link],
                                   applied_torque=out[PO.applied_torque] if steps
                                   else m.applied_torque)

    def _filter(self, m: Measurement, dt: float) -> Measurement:
        """The angle filters (:func:`~sulpes.controllers.trainer_stages.filter_stage`)."""
        n = self.n
        work = FILTER_WORK.zeros(2 * n)
        filter_stage(self._stage_gains, self._stages, self._filter_gains, self._filter_state,
                     np.ascontiguousarray(m.theta_link, dtype=float),
                     np.ascontiguousarray(m.dtheta_link, dtype=float),
                     np.ascontiguousarray(m.theta_motor, dtype=float),
                     np.ascontiguousarray(m.dtheta_motor, dtype=float), float(m.t), float(dt),
                     work)
        out = work[FILTER_WORK.row("estimate")]
        return dataclasses.replace(m, theta_link=out[:n].copy(), theta_motor=out[n:].copy())

    def _balance(self, m: Measurement, ref: Reference) -> Reference:
        """The start at the admittance's balance (:attr:`LimitParams.start_time`,
        :func:`~sulpes.controllers.trainer_stages.balance_stage`).

        On the run's first sample the impedance (6) of the inner UPPAC is offset by
        δ_0 = (K_sΔθ(0) − τ_r(0))/K_a, so that it asks for the torque that the admittance's
        nominal spring model K_s reads in the measured deflection Δθ(0) = θ_m − θ_l: then
        Δθ̇(0) = (τ_r − K_sΔθ)/B_s = 0 (SPEC §5, (7)), and the motor reference does not jump
        where the real spring differs from K_s (a −30 % spring at case 1's start: 1.67 rad/s,
        beyond the lens's 1.5).  δ_0 fades out over T_0 as w(s) = 1 − 10s³ + 15s⁴ − 6s⁵.  A
        restart after a protective stop is left to :class:`~sulpes.safety.Rejoin`, which starts
        τ_r at the felt torque."""
        theta = np.array(ref.theta, dtype=float)
        dtheta = np.array(ref.dtheta, dtype=float)
        balance_stage(self._stage_gains, self._stages,
                      np.ascontiguousarray(m.theta_link, dtype=float),
                      np.ascontiguousarray(m.dtheta_link, dtype=float),
                      np.ascontiguousarray(m.theta_motor, dtype=float), float(m.t), theta,
                      dtheta)
        return Reference(t=ref.t, theta=theta, dtheta=dtheta, ddtheta=ref.ddtheta)

    # ------------------------------------------------------------------ step
    def step(self, measurement: Measurement, reference: Reference, dt: float) -> Command:
        p = self.params
        if self._t_start is None:
            self._t_start = measurement.t
        m = measurement
        if math.isnan(self._stages[TS.period, 0]):
            self._stages[TS.period] = dt
        if p.predictor is not None:
            m = self._predict(m, dt)
        if p.angle_filter is not None:
            m = self._filter(m, dt)
        diag: dict[str, np.ndarray] = {}
        theta_d, dtheta_d, ddtheta_d = reference.theta, reference.dtheta, reference.ddtheta
        if p.speed is not None:
            ws = self._warp_state
            s, sdot = float(ws[WS.phase, 0]), float(ws[WS.rate, 0])
            ability = float(self._assist_state[AS.ability, 0])
            theta_d, dtheta_d, ddtheta_d = np.empty(self.n), np.empty(self.n), np.empty(self.n)
            t_k = measurement.t - self._t_start
            period = warp_step(self._warp_gains, ws, *self._warp_table, ability, dt, theta_d,
                               dtheta_d, ddtheta_d)
            accel = float(ws[WS.accel, 0])
            self._cue = (t_k, s, sdot, accel)
            diag.update(phase=np.array(s), phase_rate=np.array(sdot),
                        phase_accel=np.array(accel), period_target=np.array(period),
                        period=np.array(p.speed.nominal_period / sdot),
                        theta_d_used=theta_d.copy(), dtheta_d_used=dtheta_d.copy(),
                        ddtheta_d_used=ddtheta_d.copy())
        error = theta_d - m.theta_link
        if p.assist is not None:
            sigma = np.exp(self._assist_state[AS.log_scale])
            inner_ref = Reference(t=reference.t, theta=m.theta_link + sigma * error,
                                  dtheta=m.dtheta_link + sigma * (dtheta_d - m.dtheta_link),
                                  ddtheta=ddtheta_d)
        else:
            sigma = np.ones(self.n)
            inner_ref = Reference(t=reference.t, theta=theta_d, dtheta=dtheta_d,
                                  ddtheta=ddtheta_d)
        if p.limits is not None and p.limits.start_time > 0:
            inner_ref = self._balance(m, inner_ref)
        self._stages[TS.has_run] = 1.0
        command = self.inner.step(m, inner_ref, dt)
        motor_torque = np.asarray(command.motor_torque, dtype=float)
        if self._torque_limit is not None:
            # the command limit inside the law: what is asked is what the drive can give
            diag["motor_torque_law"] = motor_torque.copy()
            motor_torque = np.clip(motor_torque, -self._torque_limit, self._torque_limit)
        if p.assist is not None:
            a, st = self._assist_gains, self._assist_state
            tau_r = np.asarray(command.assist_torque_ref, dtype=float)
            longest = p.assist.lap_time if p.speed is None else \
                p.speed.period_max * p.assist.lap_time / p.speed.nominal_period
            # the window holds one entry per sample: counted in control periods, not in this
            # sample's dt (longer after skipped cycles or a late sample)
            period = float(self._stages[TS.period, 0])
            if st[AS.started, 0] == 0.0:
                # the lap window, sized for this control period and the slowest lap
                self._assist_window = np.zeros((max(round(longest / period), 2),
                                                ASSIST_SUMS.size, self.n))
            # one lap: the nominal one, or with the time warp the current one (T_0/ṡ scaled)
            lap_time = p.assist.lap_time if p.speed is None else \
                p.assist.lap_time / max(float(self._warp_state[WS.rate, 0]), 1e-6)
            lap_samples = min(round(lap_time / period), self._assist_window.shape[0] - 1)
            # the calibration lap is one lap of the task: in time, or in phase under the warp
            progress = float(st[AS.time, 0]) if p.speed is None \
                else float(self._warp_state[WS.phase, 0])
            assist_update(a, st, self._assist_window, np.abs(error), np.abs(tau_r),
                          float(lap_samples), progress, dt)
            diag.update(assist_scale=sigma, ability=np.array(float(st[AS.ability, 0])),
                        error_filtered=st[AS.error].copy(), error_target=st[AS.target].copy())
        if p.predictor is not None:
            push_command(self._commands, motor_torque)
        diag["deflection"] = command.diagnostics["theta_r"] - m.theta_link
        diag["theta_link_used"] = np.asarray(m.theta_link, dtype=float).copy()
        diag["state_time"] = np.full(self.n, state_time(
            self._stage_gains, self._stages, self._predictor_gains, float(measurement.t),
            math.nan if measurement.sample_time is None else float(measurement.sample_time)))
        diagnostics = {**command.diagnostics, **diag}
        if p.history:
            self._keep(diagnostics)
        return Command(motor_torque=motor_torque,
                       assist_torque_ref=command.assist_torque_ref, diagnostics=diagnostics)

    def with_actuation_delay(self) -> Trainer:
        """This trainer for an I/O whose delay is the actuation's: the drive samples its
        applied-torque report with its sensors and the command acts :attr:`PredictorParams.delay
        <sulpes.controllers.trainer_params.PredictorParams.delay>` later (a hardware backend's
        ``io_delay``: CANopen with SYNC actuation), so the report is placed that far back in the
        predictor's command history (``feedback_delay`` = ``delay``).  A new, reset trainer;
        without a predictor, one with the same parameters."""
        return Trainer(with_actuation_delay(self.params), self.n, phase_table=self.table)

    def parameters(self) -> dict[str, Any]:
        out = super().parameters()
        out["preset"] = self.name
        return out


def build_trainer(params: TrainerParams, n: int, *,
                  phase_table: PhaseTable | None = None) -> Trainer | CompiledTrainer:
    """The trainer for ``params``: a :class:`CompiledTrainer` where it needs no Python stage
    (no assist, no speed, no history), else a :class:`Trainer`."""
    if params.assist is None and params.speed is None and not params.history:
        return CompiledTrainer(params, n)
    return Trainer(params, n, phase_table=phase_table)
