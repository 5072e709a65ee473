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
    delay_predictor,
    position_filter,
    push_command,
    table_sample,
    warp_step,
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
    "TRAINER_PRESETS",
]
"""The settings (:class:`TrainerParams` and its stages, :class:`PhaseTable`,
:data:`TRAINER_PRESETS`) live in :mod:`sulpes.controllers.trainer_params` and are re-exported
here."""

AG, AS = ASSIST_GAINS.index, ASSIST_STATE.index
WS, PG, PO = WARP_STATE.index, PREDICTOR_GAINS.index, PREDICTED.index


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
        self._has_run = False
        """Whether the trainer has stepped since it was built (a reset after that is a
        restart, which :class:`~sulpes.safety.Rejoin` handles)."""
        self._period: float | None = None
        """The control period: the ``dt`` of the first sample.  A later ``dt`` may span
        several periods (cycles skipped since the last call, :class:`sulpes.safety.cycle.Cycle`):
        the predictor counts its history in periods, the other stages span the time that
        passed."""
        if params.predictor is not None:
            self._predictor_gains = params.predictor.gains(params.uppac, n)
        self.reset()

    # ------------------------------------------------------------------ state
    def reset(self) -> None:
        n, p = self.n, self.params
        self.inner.reset()
        self._filter_dt = math.nan
        self._filter_t: float | None = None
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
            self._taken: float | None = None
            """When the last sample the predictor saw was taken [s]."""
        self._t_start: float | None = None
        self._start: tuple[float, np.ndarray] | None = None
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
        assert self.params.predictor is not None
        g, st = self._predictor_gains, self._predictor_state
        steps = round(self.params.predictor.delay / dt)
        if steps > self.params.predictor.max_steps or abs(steps * dt - self.params.predictor.delay
                                                          ) > 1e-9:
            raise ConfigError("predictor.delay", self.params.predictor.delay,
                              f"must be a whole number (<= {self.params.predictor.max_steps}) "
                              f"of control periods ({dt:g} s)")
        lag = round(self.params.predictor.feedback_delay / dt)
        if abs(lag * dt - self.params.predictor.feedback_delay) > 1e-9:
            raise ConfigError("predictor.feedback_delay", self.params.predictor.feedback_delay,
                              f"must be a whole number of control periods ({dt:g} s)")
        if m.sample_time is not None:
            # The sample says how old it is: predict over its age (a delay that sets in or
            # changes, a delay fault) and the actuation's part of the delay.
            steps = min(max(round((m.t - m.sample_time) / dt), 0) + lag,
                        self.params.predictor.max_steps)
        between = 1 if self._taken is None else max(round((m.taken - self._taken) / dt), 0)
        self._taken = m.taken
        for _ in range(min(between - 1, self.params.predictor.max_steps)):
            # Periods without a call (a skipped cycle, a missed one): the drive held the last
            # command through them, so the history gets it once per period.
            push_command(self._commands, self._commands[0].copy())
        g[PG.delay_steps] = steps
        g[PG.sample_steps] = between
        n = self.n
        if m.applied_torque is not None:
            # The drive's report of the torque that acted over the period before it was taken,
            # after the drive's clip: the history holds what acted, not what was asked.
            # (Asked-for torques made the TDE's estimate grow without bound under saturation.)
            # With the delay in the sensors that is u_{k-1} (row 0); with the delay in the
            # actuation the report is sampled with the sensors, u_{k-1-lag} (row lag): in row 0
            # it shifted the history by a period and the elbow diverged over CANopen at 500 Hz.
            applied = np.asarray(m.applied_torque, dtype=float)
            known = np.isfinite(applied)
            self._commands[lag, known] = applied[known]
        out = np.empty((PREDICTED.size, n))
        delay_predictor(g, st, self._commands, np.asarray(m.theta_motor, dtype=float),
                        np.asarray(m.dtheta_motor, dtype=float),
                        np.asarray(m.theta_link, dtype=float),
                        np.asarray(m.dtheta_link, dtype=float), dt, out)
        # UPPAC's TDE differentiates the predicted velocity and subtracts the drive's report;
        # the predictor's u' makes that estimate the delay-aligned F (see delay_predictor).
        return dataclasses.replace(m, theta_motor=out[PO.theta_motor],
                                   dtheta_motor=out[PO.dtheta_motor],
                                   theta_link=out[PO.theta_link],
                                   dtheta_link=out[PO.dtheta_link],
                                   applied_torque=out[PO.applied_torque] if steps
                                   else m.applied_torque)

    def _filter(self, m: Measurement, dt: float) -> Measurement:
        af = self.params.angle_filter
        assert af is not None
        n = self.n
        last, self._filter_t = self._filter_t, m.t
        if last is not None and abs(m.t - last - dt) > 0.5 * dt and m.t > last:
            dt = m.t - last  # missed cycles: predict over the time that really passed
        if dt != self._filter_dt:
            self._filter_gains = af.gains(n, dt)
            self._filter_dt = dt
        angles = np.concatenate([m.theta_link, m.theta_motor]).astype(float)
        rates = np.concatenate([m.dtheta_link, m.dtheta_motor]).astype(float)
        out = np.empty(2 * n)
        position_filter(self._filter_gains, self._filter_state, angles, rates, dt, out)
        return dataclasses.replace(m, theta_link=out[:n], theta_motor=out[n:])

    def _balance(self, m: Measurement, ref: Reference) -> Reference:
        """The start at the admittance's balance (:attr:`LimitParams.start_time`).

        On the run's first sample the impedance (6) of the inner UPPAC is offset by
        δ_0 = (K_sΔθ(0) − τ_r(0))/K_a, so that it asks for the torque that the admittance's
        nominal spring model K_s reads in the measured deflection Δθ(0) = θ_m − θ_l: then
        Δθ̇(0) = (τ_r − K_sΔθ)/B_s = 0 (SPEC §5, (7)), and the motor reference does not jump
        where the real spring differs from K_s (a −30 % spring at case 1's start: 1.67 rad/s,
        beyond the lens's 1.5).  δ_0 fades out over T_0 as w(s) = 1 − 10s³ + 15s⁴ − 6s⁵.  A
        restart after a protective stop is left to :class:`~sulpes.safety.Rejoin`, which starts
        τ_r at the felt torque."""
        limits = self.params.limits
        assert limits is not None and limits.start_time > 0
        outer = self.inner.outer
        theta_l = np.asarray(m.theta_link, dtype=float)
        dtheta_l = np.asarray(m.dtheta_link, dtype=float)
        if not self._has_run:
            tau_0 = outer.k_a * (ref.theta - theta_l) + outer.b_a * (ref.dtheta - dtheta_l)
            deflection = np.asarray(m.theta_motor, dtype=float) - theta_l
            offset = (outer.k_s * deflection - tau_0) / outer.k_a
            self._start = (m.t, np.where(np.isfinite(offset), offset, 0.0))
        if self._start is None:
            return ref
        t_0, offset = self._start
        s = max(m.t - t_0, 0.0) / limits.start_time
        if s >= 1.0:
            self._start = None
            return ref
        w = 1.0 - s ** 3 * (10.0 - 15.0 * s + 6.0 * s * s)
        dw = -30.0 * s * s * (1.0 - s) ** 2 / limits.start_time
        return Reference(t=ref.t, theta=ref.theta + w * offset, dtheta=ref.dtheta + dw * offset,
                         ddtheta=ref.ddtheta)

    # ------------------------------------------------------------------ step
    def step(self, measurement: Measurement, reference: Reference, dt: float) -> Command:
        p = self.params
        if self._t_start is None:
            self._t_start = measurement.t
        m = measurement
        if self._period is None:
            self._period = dt
        if p.predictor is not None:
            m = self._predict(m, self._period)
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
        self._has_run = True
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
            if st[AS.started, 0] == 0.0:
                # the lap window, sized for this control period and the slowest lap
                self._assist_window = np.zeros((max(round(longest / dt), 2), ASSIST_SUMS.size,
                                                self.n))
            # one lap: the nominal one, or with the time warp the current one (T_0/ṡ scaled)
            lap_time = p.assist.lap_time if p.speed is None else \
                p.assist.lap_time / max(float(self._warp_state[WS.rate, 0]), 1e-6)
            lap_samples = min(round(lap_time / dt), self._assist_window.shape[0] - 1)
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
        p = self.params
        if p.predictor is not None:
            p = dataclasses.replace(p, predictor=dataclasses.replace(
                p.predictor, feedback_delay=p.predictor.delay))
        return Trainer(p, self.n, phase_table=self.table)

    def parameters(self) -> dict[str, Any]:
        out = super().parameters()
        out["preset"] = self.name
        return out
