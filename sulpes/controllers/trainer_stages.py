"""The trainer's stages around UPPAC that need no Python: the delay predictor's bookkeeping, the
angle filters' timing and the start at the admittance's balance, as numba kernels (STYLE §15),
and the whole hardware trainer (predictor → angle filters → balance → UPPAC → torque limit) as
one kernel, :func:`trainer_step`.

:class:`~sulpes.controllers.trainer.Trainer` (the presets with an ability-adaptive impedance or a
time warp, whose stages keep Python) calls :func:`predict_stage`, :func:`filter_stage` and
:func:`balance_stage` from its ``step``;
:class:`~sulpes.controllers.trainer_compiled.CompiledTrainer` (``uppac_kf``, ``uppac_hw``) runs
:func:`trainer_step`, which calls the same three and the paper's
:func:`~sulpes.controllers.uppac.uppac_step`, so a run's whole cycle can be one compiled call (the
simulator's compiled loop, the hardware loop's short cycle).  Each stage is written
once, here; the laws they call (:func:`~sulpes.controllers.future_laws.delay_predictor`,
:func:`~sulpes.controllers.future_laws.position_filter`) are
:mod:`sulpes.controllers.future_laws`'.

The stages keep their timing in :data:`TRAINER_STATE` and read their settings from
:data:`TRAINER_GAINS`, one column per joint (a run's scalars broadcast along their rows).
"""

from __future__ import annotations

import math

from sulpes.controllers.future_laws import (
    FILTER_GAINS,
    PREDICTED,
    PREDICTOR_GAINS,
    delay_predictor,
    position_filter,
    push_command,
)
from sulpes.controllers.layout import Layout, StaleKernelError
from sulpes.controllers.uppac import DIAGNOSTICS as UPPAC_DIAGNOSTICS
from sulpes.controllers.uppac import IO as UPPAC_IO
from sulpes.controllers.uppac import uppac_step
from sulpes.errors import ConfigError
from sulpes.jit import njit
from sulpes.signals import (
    APPLIED,
    ASSIST_TORQUE,
    DTHETA_D,
    DTHETA_L,
    DTHETA_M,
    IO_ROWS,
    MOTOR_TORQUE,
    SAMPLE_TIME,
    THETA_D,
    THETA_L,
    THETA_M,
)

__all__ = ["FILTER_WORK", "TRAINER_GAINS", "TRAINER_STATE", "PeriodError", "balance_stage",
           "filter_gain", "filter_stage", "predict_stage", "sample_instant", "state_time",
           "trainer_diagnostics", "trainer_step"]

TRAINER_GAINS = Layout("trainer gains", "predictor", "delay", "feedback_delay", "max_steps",
                       "filter", "bandwidth", "filter_motor", "start_time", "limit",
                       "torque_limit", "stiffness", "damping", "spring_stiffness")
"""The stages' settings, per joint (a run's scalars broadcast): 1/0 whether the predictor, the
angle filters and the torque limit are on; the predictor's delay and its actuation part [s]
and its longest horizon d_max; the filters' bandwidth ω_f [rad/s] and 1/0 whether θ_m is
filtered too; the balance's T_0 [s] (0: off); τ_max [N·m]; the inner UPPAC's K_a, B_a and
nominal K_s (the balance's offset)."""
TRAINER_STATE = Layout("trainer state", "period", "taken", "filter_time", "filter_dt",
                       "has_run", "balancing", "start", "offset")
"""The stages' timing, per joint (a run's scalars broadcast): the control period (the first
sample's ``dt``; NaN before it; kept across resets), when the predictor's last sample was taken
[s] (NaN: none since the reset), the filters' last sample time and the ``dt`` their gains are
for (NaN: none), 1 once the trainer has stepped (kept across resets: a later reset is a restart,
which :class:`~sulpes.safety.Rejoin` handles), 1 while the start's balance offset fades, its
start t_0 [s] and δ_0 [rad]."""
FILTER_WORK = Layout("filter work", "angle", "rate", "estimate")
"""The rows of :func:`filter_stage`'s work array, one column per channel (every joint's θ_l,
then θ_m): the measured angle and rate it filters, and the estimate θ̂ it writes."""
TG, TS = TRAINER_GAINS.index, TRAINER_STATE.index
_G, _P, _R = PREDICTOR_GAINS.index, PREDICTED.index, UPPAC_IO.index
_FG, _FW = FILTER_GAINS.index, FILTER_WORK.index
_UPPAC_ROWS = UPPAC_IO.size
_UPPAC_DIAGNOSTICS = len(UPPAC_DIAGNOSTICS)


class PeriodError(ConfigError):
    """The predictor's delay (or its actuation part) is not a whole number of control periods,
    or is longer than its history holds (raised from the compiled stage, where the period is
    first known); :class:`~sulpes.controllers.trainer_params.PredictorParams` says what to
    give."""


def trainer_diagnostics(limit: bool) -> tuple[str, ...]:
    """The diagnostic rows of :func:`trainer_step`, in order: UPPAC's, then ``motor_torque_law``
    (the law's command before the torque limit, where there is one), ``deflection``,
    ``theta_link_used`` (the link angle the inner law saw) and ``state_time``
    (:func:`state_time`)."""
    return UPPAC_DIAGNOSTICS + (("motor_torque_law",) if limit else ()) + (
        "deflection", "theta_link_used", "state_time")


@njit(counted=False)
def sample_instant(t, sample_time):  # type: ignore[no-untyped-def]
    """When a sample read at time ``t`` was taken: ``sample_time``, or ``t`` where that is NaN
    or ``t`` (a sample that does not say, as :meth:`sulpes.signals.Measurement.of_io` reads
    it)."""
    return sample_time if math.isfinite(sample_time) and sample_time != t else t


@njit(counted=False)
def state_time(tg, ts, pg, t, sample_time):  # type: ignore[no-untyped-def]
    """The instant [s] of the state the inner law ran on at time ``t``: the sample's own
    (``sample_time``; ``t`` where it is NaN or ``t``, a sample that does not say), and with the
    predictor, that instant plus its horizon (:func:`predict_stage`'s d periods).  UPPAC's
    θ_r, and so the deflection Δθ = θ_r − θ_l, are for that instant: the metrics of a hardware
    run compare each measurement with the Δθ of its own instant
    (:mod:`sulpes.hw.run_files`)."""
    if tg[TG.predictor, 0] != 0.0:
        return ts[TS.taken, 0] + pg[_G.delay_steps, 0] * ts[TS.period, 0]
    return sample_instant(t, sample_time)


@njit(counted=False)
def _whole(value, period):  # type: ignore[no-untyped-def]
    steps = round(value / period)
    return steps, abs(steps * period - value) <= 1e-9


@njit(counted=False)
def predict_stage(tg, ts, pg, ps, commands, theta_m, dtheta_m, theta_l, dtheta_l, applied,  # type: ignore[no-untyped-def]
                  t, sample_time, dt, out):
    """The delay predictor at time ``t`` [s] on a sample taken at ``sample_time`` (NaN or
    ``t``: a sample that does not say when, as :meth:`sulpes.signals.Measurement.of_io` reads
    it), for a controller step ``dt`` [s]: the horizon d (the configured delay, or the sample's
    own age plus the actuation's part), the periods since the last sample (the drive held the
    last command through any that were missed), the drive's applied-torque report ``applied``
    (NaN where it gives none) placed in the command history, then
    :func:`~sulpes.controllers.future_laws.delay_predictor` over the control period, its TDE
    input for the step ``dt``.  Writes the rows of ``out``
    (:data:`~sulpes.controllers.future_laws.PREDICTED`) and returns d.

    Raises:
        PeriodError: The delay is not a whole number of periods, or exceeds d_max.
    """
    period = ts[TS.period, 0]
    max_steps = int(tg[TG.max_steps, 0])
    steps, whole = _whole(tg[TG.delay, 0], period)
    if steps > max_steps or not whole:
        raise PeriodError("predictor.delay", "the control period's multiple",
                          "must be a whole number (at most max_steps) of control periods",
                          "Give a delay of k control periods, or run at a period that "
                          "divides it.")
    lag, whole = _whole(tg[TG.feedback_delay, 0], period)
    if not whole:
        raise PeriodError("predictor.feedback_delay", "the control period's multiple",
                          "must be a whole number of control periods",
                          "Give a feedback delay of k control periods.")
    taken = sample_instant(t, sample_time)
    if taken != t:
        # The sample says how old it is: predict over its age (a delay that sets in or
        # changes, a delay fault) and the actuation's part of the delay.
        steps = min(max(round((t - taken) / period), 0) + lag, max_steps)
    last = ts[TS.taken, 0]
    between = 1 if last != last else max(round((taken - last) / period), 0)
    for i in range(ts.shape[1]):
        ts[TS.taken, i] = taken
    for _ in range(min(between - 1, max_steps)):
        # Periods without a call (a skipped cycle, a missed one): the drive held the last
        # command through them, so the history gets it once per period.
        push_command(commands, commands[0])  # the shift leaves row 0 as it was: no copy
    for i in range(pg.shape[1]):
        pg[_G.delay_steps, i] = steps
        pg[_G.sample_steps, i] = between
    for i in range(applied.shape[0]):
        # The drive's report of the torque that acted over the period before it was taken,
        # after the drive's clip: the history holds what acted, not what was asked.  With the
        # delay in the sensors that is u_{k-1} (row 0); with the delay in the actuation the
        # report is sampled with the sensors, u_{k-1-lag} (row lag).
        if math.isfinite(applied[i]):
            commands[lag, i] = applied[i]
    delay_predictor(pg, ps, commands, theta_m, dtheta_m, theta_l, dtheta_l, period, out, dt)
    return steps


@njit(counted=False)
def filter_gain(bandwidth, dt):  # type: ignore[no-untyped-def]
    """L = 1 − e^{−ω_f h} of the angle filter at the period ``dt``."""
    return 1.0 - math.exp(-bandwidth * dt)


@njit(counted=False)
def filter_stage(tg, ts, fg, fs, theta_l, dtheta_l, theta_m, dtheta_m, t, dt, work):  # type: ignore[no-untyped-def]
    """The angle filters of θ_l and θ_m (channels: every joint's θ_l, then θ_m) at time ``t``
    [s] for a period ``dt``, over the time that really passed where cycles were missed; the
    gains ``fg`` follow the period.  Writes θ̂_l, θ̂_m into the ``estimate`` row of ``work``
    (rows :data:`FILTER_WORK`, 2n columns; its other rows are overwritten: no allocation)."""
    n = theta_l.shape[0]
    last = ts[TS.filter_time, 0]
    for i in range(ts.shape[1]):
        ts[TS.filter_time, i] = t
    if last == last and abs(t - last - dt) > 0.5 * dt and t > last:
        dt = t - last  # missed cycles: predict over the time that really passed
    if dt != ts[TS.filter_dt, 0]:
        gain = filter_gain(tg[TG.bandwidth, 0], dt)
        for i in range(n):
            fg[_FG.gain, i] = gain
            fg[_FG.gain, n + i] = gain if tg[TG.filter_motor, 0] != 0.0 else 1.0
        for i in range(ts.shape[1]):
            ts[TS.filter_dt, i] = dt
    for i in range(n):
        work[_FW.angle, i], work[_FW.angle, n + i] = theta_l[i], theta_m[i]
        work[_FW.rate, i], work[_FW.rate, n + i] = dtheta_l[i], dtheta_m[i]
    position_filter(fg, fs, work[_FW.angle], work[_FW.rate], dt, work[_FW.estimate])


@njit(counted=False)
def balance_stage(tg, ts, theta_l, dtheta_l, theta_m, t, ref_theta, ref_dtheta):  # type: ignore[no-untyped-def]
    """The start at the admittance's balance: on the trainer's first sample ever, the
    impedance (6) is offset by δ_0 = (K_sΔθ(0) − τ_r(0))/K_a (zero where it is not finite), which
    fades over T_0 as w(s) = 1 − 10s³ + 15s⁴ − 6s⁵; adds w δ_0 and ẇ δ_0 to the reference
    ``ref_theta``, ``ref_dtheta`` in place."""
    if ts[TS.has_run, 0] == 0.0:
        for i in range(theta_l.shape[0]):
            tau_0 = tg[TG.stiffness, i] * (ref_theta[i] - theta_l[i]) \
                + tg[TG.damping, i] * (ref_dtheta[i] - dtheta_l[i])
            offset = (tg[TG.spring_stiffness, i] * (theta_m[i] - theta_l[i]) - tau_0) \
                / tg[TG.stiffness, i]
            ts[TS.offset, i] = offset if math.isfinite(offset) else 0.0
            ts[TS.start, i] = t
            ts[TS.balancing, i] = 1.0
    if ts[TS.balancing, 0] == 0.0:
        return
    start_time = tg[TG.start_time, 0]
    s = max(t - ts[TS.start, 0], 0.0) / start_time
    if s >= 1.0:
        for i in range(ts.shape[1]):
            ts[TS.balancing, i] = 0.0
        return
    w = 1.0 - s ** 3.0 * (10.0 - 15.0 * s + 6.0 * s * s)
    dw = -30.0 * s * s * (1.0 - s) ** 2.0 / start_time
    for i in range(ref_theta.shape[0]):
        ref_theta[i] = ref_theta[i] + w * ts[TS.offset, i]
        ref_dtheta[i] = ref_dtheta[i] + dw * ts[TS.offset, i]


@njit(counted=False)
def trainer_step(tg, ts, pg, ps, commands, fg, fs, fw, predicted, inner, p, s, zeta, r1, r2,  # type: ignore[no-untyped-def]
                 scratch, io, t, dt):
    """The hardware trainer for every joint (column) of ``io`` (``fw``: the angle filters'
    work rows, :data:`FILTER_WORK`; nothing is allocated): predictor → angle filters →
    balance → UPPAC (:func:`~sulpes.controllers.uppac.uppac_step` on the scratch I/O ``inner``
    with its gains ``p``, state ``s``, weights ``zeta``, RBF layouts ``r1``, ``r2`` and
    ``scratch``) →
    torque limit.  Writes τ_m, τ_r and :func:`trainer_diagnostics` into ``io``, whose
    measurement rows stay what the loop gave."""
    n = io.shape[1]
    limit = tg[TG.limit, 0] != 0.0
    rows = IO_ROWS + _UPPAC_DIAGNOSTICS + (4 if limit else 3)
    if io.shape[0] != rows or inner.shape[0] != _UPPAC_ROWS or inner.shape[1] != n:
        raise StaleKernelError("trainer_step", "io", "has other rows than the trainer's "
                               "layout", "Pass the I/O array sized by the controller's "
                               "diagnostic_names.")
    for row in range(IO_ROWS):
        for i in range(n):
            inner[row, i] = io[row, i]
    if ts[TS.period, 0] != ts[TS.period, 0]:
        for i in range(n):
            ts[TS.period, i] = dt
    if tg[TG.predictor, 0] != 0.0:
        steps = predict_stage(tg, ts, pg, ps, commands, io[THETA_M], io[DTHETA_M],
                              io[THETA_L], io[DTHETA_L], io[APPLIED], t, io[SAMPLE_TIME, 0],
                              dt, predicted)
        for i in range(n):
            inner[THETA_M, i] = predicted[_P.theta_motor, i]
            inner[DTHETA_M, i] = predicted[_P.dtheta_motor, i]
            inner[THETA_L, i] = predicted[_P.theta_link, i]
            inner[DTHETA_L, i] = predicted[_P.dtheta_link, i]
            if steps:
                inner[APPLIED, i] = predicted[_P.applied_torque, i]
    if tg[TG.filter, 0] != 0.0:
        filter_stage(tg, ts, fg, fs, inner[THETA_L], inner[DTHETA_L], inner[THETA_M],
                     inner[DTHETA_M], t, dt, fw)
        for i in range(n):
            inner[THETA_L, i] = fw[_FW.estimate, i]
            inner[THETA_M, i] = fw[_FW.estimate, n + i]
    if tg[TG.start_time, 0] > 0.0:
        balance_stage(tg, ts, inner[THETA_L], inner[DTHETA_L], inner[THETA_M], t,
                      inner[THETA_D], inner[DTHETA_D])
    for i in range(n):
        ts[TS.has_run, i] = 1.0
    uppac_step(p, s, zeta, r1, r2, scratch, inner, t, dt)
    instant = state_time(tg, ts, pg, t, io[SAMPLE_TIME, 0])
    after = IO_ROWS + _UPPAC_DIAGNOSTICS
    for i in range(n):
        law = inner[MOTOR_TORQUE, i]
        command = law
        if limit:
            top = tg[TG.torque_limit, i]
            # the command limit inside the law: what is asked is what the drive can give
            if command > top:
                command = top
            elif command < -top:
                command = -top
            io[after, i] = law
        io[MOTOR_TORQUE, i] = command
        io[ASSIST_TORQUE, i] = inner[ASSIST_TORQUE, i]
        for row in range(IO_ROWS, after):
            io[row, i] = inner[row, i]
        used = after + (1 if limit else 0)
        io[used, i] = inner[_R.theta_r, i] - inner[THETA_L, i]  # θ_r − θ_l: the deflection
        io[used + 1, i] = inner[THETA_L, i]
        io[used + 2, i] = instant
    if tg[TG.predictor, 0] != 0.0:
        push_command(commands, io[MOTOR_TORQUE])  # the limited command, as sent
