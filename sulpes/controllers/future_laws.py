"""The future-work laws (issue 12) as numba kernels over plain arrays (STYLE.md §15).

Each law is written once, here, as a function of per-joint arrays; gains and state travel in
namedtuples of arrays, so a kernel mutates its state in place and allocates nothing.  The thin
:class:`~sulpes.controllers.trainer.Trainer` calls them from ``step()``.  ``NUMBA_DISABLE_JIT=1``
runs the very same functions as Python (:func:`sulpes.jit.njit` compiles them).

Laws (docs/future-work.md derives and cites each):

* :func:`position_filter` — the steady-state Kalman filter of an encoder angle that uses the
  measured velocity as its process input (Higgins 1975's complementary form of the Kalman
  filter; Kalman 1960).  Its transfer from the true angle is exactly one, so it removes angle
  noise without lag::

      x⁻_k = x_{k−1} + h (v_{k−1} + v_k)/2 ,    x_k = x⁻_k + L (y_k − x⁻_k),    L = 1 − e^{−ω_f h}

* :func:`assist_update` — the patient's ability estimated from the assistive torque and the
  tracking error, and an assist-as-needed impedance K_a σ, B_a σ that follows it (error-based
  assistance as in Emken et al. 2005 and Wolbrecht et al. 2008), with bounds and rate limits::

      ē ← LPF_Te(|θ_d − θ_l|);  lap means (the current lap) ⟨|e|⟩, ⟨|τ_r|⟩;  τ̄_ref = the first lap's
      (or τ̄_ref given: the torque the task needs, from the model)
      â* = sat_[0,1]((1 − Σ⟨|τ_r|⟩/Στ̄_ref)/s_full) · sat_[0,1](2 − max_i ⟨|e_i|⟩/e*_i)
      |dâ/dt| ≤ ȧ_max
      e*_i = e*_min,i + â (e*_max,i − e*_min,i)
      d(ln σ_i)/dt = sat_ρ( γ_e (ē_i/e*_i − 1) ),   σ_i ∈ [σ_min, σ_max]

* :func:`warp_step` — the training-speed time warp: phase s(t) with θ_d(s) tabulated once::

      T(â) = T_max − â (T_max − T_min),  r* = min(T_0/T(â), r_cap(s))
      s̈ = sat_a((r* − ṡ)/τ_s),  θ̇_d = θ_d′(s) ṡ,  θ̈_d = θ_d″(s) ṡ² + θ_d′(s) s̈

* :func:`delay_predictor` — a Smith/Artstein-type predictor of the motor and link states over a
  measurement delay of d control periods, with the ultra-local model ÿ = F + αu on the motor
  side (F from the delay-aligned time-delay estimate) and a constant-acceleration model on the
  link side.
"""

from __future__ import annotations

import math
from collections import namedtuple

import numpy as np

from sulpes.controllers.ulm import tde_input, tde_law
from sulpes.jit import njit

__all__ = [
    "FilterGains", "FilterState", "position_filter",
    "AssistGains", "AssistState", "assist_update",
    "WarpGains", "WarpState", "warp_step", "table_sample",
    "PredictorGains", "PredictorState", "delay_predictor",
]


# ----------------------------------------------------------------------------------------------
# 1. Noise: lag-free angle filter (steady-state Kalman filter with the velocity as input)

FilterGains = namedtuple("FilterGains", ["gain"])
"""``gain``: L per channel, shape (c,), in (0, 1]."""
FilterState = namedtuple("FilterState", ["started", "angle", "velocity"])
"""``started`` (1,) 0/1; ``angle`` x̂ (c,) [rad]; ``velocity`` the previous measured v (c,)."""


@njit
def position_filter(gain, started, angle, velocity, meas_angle, meas_velocity, dt, out):  # type: ignore[no-untyped-def]
    # One sample of the filter for every channel; writes x̂_k into out and the state.
    c = meas_angle.shape[0]
    for i in range(c):
        if started[0] == 0.0:
            x = meas_angle[i]
        else:
            x = angle[i] + 0.5 * dt * (velocity[i] + meas_velocity[i])
            x = x + gain[i] * (meas_angle[i] - x)
        angle[i] = x
        velocity[i] = meas_velocity[i]
        out[i] = x
    started[0] = 1.0


# ----------------------------------------------------------------------------------------------
# 2. Ability-adaptive assistance (impedance scale σ)

AssistGains = namedtuple("AssistGains", [
    "error_min", "error_max", "gain_error", "error_time", "calibration_time", "share_full",
    "log_min", "log_max", "rate_max", "ability_rate", "fixed_reference"])
"""Per joint (n,): e*_min, e*_max [rad].  Scalars as (1,) arrays: γ_e [1/s], T_e [s], T_cal [s]
(one lap), the torque share s_full of a fully able patient, ln σ_min, ln σ_max, ρ [1/s], the
largest |dâ/dt| [1/s], and 1 where τ̄_ref is given (the state's ``reference`` holds it and
the calibration lap only fills the lap window) or 0 where the calibration lap measures it."""
AssistState = namedtuple("AssistState", [
    "clock", "error", "window", "sums", "lap", "reference", "log_scale", "ability", "target"])
"""``clock`` (4,): time since start [s], started flag, ring index, samples held; per joint
(n,): ē [rad] (first-order, T_e), τ̄_ref [N·m] (the calibration lap's mean |τ_r|), ln σ,
e* [rad]; ``window`` (W, 2n): the running sums of |e| and |τ_r| after each of the last W
samples; ``sums`` (2n,) the running sums now; ``lap`` (2n,) the lap means ⟨|e|⟩, ⟨|τ_r|⟩;
``ability`` (1,) â."""


@njit
def assist_update(error_min, error_max, gain_error, error_time, calibration_time, share_full,  # type: ignore[no-untyped-def]
                  log_min, log_max, rate_max, ability_rate, fixed_reference, clock, error,
                  window, sums, lap,
                  reference, log_scale, ability, target, abs_error, abs_torque, lap_samples,
                  progress, dt):
    # One control period.  Lap means (a moving window over the current lap, ``lap_samples``
    # samples, at most W) of |e| and |τ_r| give the ability â: the assistive torque against
    # the calibration lap's (while ``progress``, the task's own time — the phase under a time
    # warp — is below T_cal), gated by the tracking error.  â sets the error allowance e*(â);
    # ln σ moves so that the first-order mean ē holds e*, within bounds and rate limits.
    n = abs_error.shape[0]
    capacity = window.shape[0]
    started = clock[1] != 0.0
    be = 1.0 - math.exp(-dt / error_time[0])
    t = clock[0]
    k = int(clock[2])
    held = int(clock[3])
    for i in range(n):
        sums[i] += abs_error[i]
        sums[n + i] += abs_torque[i]
        error[i] = abs_error[i] if not started else error[i] + be * (abs_error[i] - error[i])
    for c in range(2 * n):
        window[k, c] = sums[c]
    if held < capacity:
        held += 1
    length = min(max(int(lap_samples), 1), held)
    for c in range(2 * n):
        if length == held and held < capacity:
            lap[c] = sums[c] / held  # everything since the start
        else:
            length = min(length, capacity - 1)
            lap[c] = (sums[c] - window[(k - length) % capacity, c]) / length
    k = (k + 1) % capacity
    calibrating = progress < calibration_time[0]
    total = 0.0
    total_ref = 0.0
    worst = 0.0
    for i in range(n):
        if calibrating and fixed_reference[0] == 0.0:
            reference[i] = lap[n + i]
        total += lap[n + i]
        total_ref += reference[i]
        ratio = lap[i] / target[i]
        if ratio > worst:
            worst = ratio
    if calibrating or total_ref <= 0.0:
        wanted = 0.0
    else:
        independence = 1.0 - total / total_ref
        wanted = min(max(independence / share_full[0], 0.0), 1.0)
        wanted = wanted * min(max(2.0 - worst, 0.0), 1.0)
    step = ability_rate[0] * dt
    a = ability[0] + min(max(wanted - ability[0], -step), step)
    ability[0] = min(max(a, 0.0), 1.0)
    for i in range(n):
        target[i] = error_min[i] + ability[0] * (error_max[i] - error_min[i])
        rate = gain_error[0] * (error[i] / target[i] - 1.0)
        rate = min(max(rate, -rate_max[0]), rate_max[0])
        value = log_scale[i] + dt * rate
        log_scale[i] = min(max(value, log_min[0]), log_max[0])
    clock[0] = t + dt
    clock[1] = 1.0
    clock[2] = k
    clock[3] = held


# ----------------------------------------------------------------------------------------------
# 3. Training speed: time warp over a tabulated θ_d(s)

WarpGains = namedtuple("WarpGains", [
    "period_min", "period_max", "nominal_period", "time_constant", "accel_max", "step",
    "theta", "dtheta", "ddtheta", "rate_cap"])
"""Scalars as (1,) arrays: T_min, T_max, T_0, τ_s [s], s̈_max [1/s], grid step Δs [s]; tables on
s = k Δs: θ_d (N, n) [rad], θ_d′ (N, n) [rad/s], θ_d″ (N, n) [rad/s²], r_cap (N,) (the largest
ṡ the velocity constraint allows ahead of s)."""
WarpState = namedtuple("WarpState", ["phase"])
"""``phase`` (4,): s [s], ṡ, s̈ [1/s], started flag."""


@njit
def table_sample(step, theta, dtheta, ddtheta, s, out_theta, out_dtheta, out_ddtheta):  # type: ignore[no-untyped-def]
    # θ_d(s), θ_d′(s), θ_d″(s) by cubic Hermite interpolation (θ from θ, θ′; θ′ from θ′, θ″)
    # and linear θ″; s is clamped to the table.
    last = theta.shape[0] - 1
    x = s / step[0]
    if x < 0.0:
        x = 0.0
    if x > last:
        x = float(last)
    j = math.floor(x)
    if j >= last:
        j = last - 1
    u = x - j
    h = step[0]
    h00 = 2 * u**3 - 3 * u**2 + 1
    h10 = u**3 - 2 * u**2 + u
    h01 = -2 * u**3 + 3 * u**2
    h11 = u**3 - u**2
    n = theta.shape[1]
    for i in range(n):
        out_theta[i] = h00 * theta[j, i] + h10 * h * dtheta[j, i] + h01 * theta[j + 1, i] \
            + h11 * h * dtheta[j + 1, i]
        out_dtheta[i] = h00 * dtheta[j, i] + h10 * h * ddtheta[j, i] \
            + h01 * dtheta[j + 1, i] + h11 * h * ddtheta[j + 1, i]
        out_ddtheta[i] = (1.0 - u) * ddtheta[j, i] + u * ddtheta[j + 1, i]


@njit
def warp_step(period_min, period_max, nominal_period, time_constant, accel_max, step, theta,  # type: ignore[no-untyped-def]
              dtheta, ddtheta, rate_cap, phase, ability, dt, out_theta, out_dtheta,
              out_ddtheta):
    # θ_d, θ̇_d, θ̈_d at the current phase, then advance the phase by dt.  Returns the period
    # T(â) asked for by the ability [s].
    s, sdot = phase[0], phase[1]
    period = period_max[0] - ability * (period_max[0] - period_min[0])
    target = nominal_period[0] / period
    last = rate_cap.shape[0] - 1
    j = int(s / step[0])
    if j > last:
        j = last
    if j < 0:
        j = 0
    if rate_cap[j] < target:
        target = rate_cap[j]
    sddot = (target - sdot) / time_constant[0]
    sddot = min(max(sddot, -accel_max[0]), accel_max[0])
    table_sample(step, theta, dtheta, ddtheta, s, out_theta, out_dtheta, out_ddtheta)
    n = out_theta.shape[0]
    for i in range(n):
        d1 = out_dtheta[i]
        out_ddtheta[i] = out_ddtheta[i] * sdot * sdot + d1 * sddot
        out_dtheta[i] = d1 * sdot
    phase[0] = s + dt * sdot + 0.5 * dt * dt * sddot
    phase[1] = sdot + dt * sddot
    phase[2] = sddot
    phase[3] = 1.0
    return period


# ----------------------------------------------------------------------------------------------
# 4. Hardware timing: predictor over a measurement delay of d control periods

PredictorGains = namedtuple("PredictorGains", ["alpha", "delay_steps"])
"""``alpha`` α per joint (n,) [1/(kg·m²)]; ``delay_steps`` (1,) d ≥ 0 (float holding an int)."""
PredictorState = namedtuple("PredictorState", ["started", "commands", "prev_motor_velocity",
                                               "prev_link_velocity", "prev_prediction"])
"""``started`` (1,): the number of samples seen; ``commands`` (d_max + 1, n): the last commands
u_{k−1}, u_{k−2}, … (row 0 newest); the previous delayed θ̇_m and θ̇_l and the previous
predicted θ̇_m (n,)."""


@njit
def delay_predictor(alpha, delay_steps, started, commands, prev_motor_velocity,  # type: ignore[no-untyped-def]
                    prev_link_velocity, prev_prediction, theta_m, dtheta_m, theta_l, dtheta_l,
                    dt, out_theta_m, out_dtheta_m, out_theta_l, out_dtheta_l, out_applied):
    # Predict the states at the present instant from measurements d·dt old.
    # Motor: ÿ = F + αu with F from the delay-aligned TDE (10), F = Δẏ/h − α u_{k−1−d}
    # (tde_law on the delayed velocities and the command that acted between them); the commands
    # u_{k−d} … u_{k−1} that acted since the measurement are integrated exactly (ZOH).
    # Link: constant acceleration over the delay, acceleration by backward difference.
    # out_applied is the input u' with (v̂_k − v̂_{k−1})/h − α u' = F (tde_input, the inverse
    # of (10)): handed to a TDE that differentiates the predicted velocity, it makes that TDE's
    # estimate the delay-aligned F (differencing the prediction alone would extrapolate F by d
    # samples, unstable for d ≥ 2).
    # The first d samples are younger than d periods (the loop holds its first sample), so the
    # horizon is min(d, samples seen).
    d = min(int(delay_steps[0]), int(started[0]))
    n = theta_m.shape[0]
    for i in range(n):
        if started[0] == 0.0 or d == 0:
            acc_l = 0.0
            f = 0.0
        else:
            acc_l = (dtheta_l[i] - prev_link_velocity[i]) / dt
            f = tde_law(dtheta_m[i], prev_motor_velocity[i], alpha[i], commands[d, i], dt)
        y = theta_m[i]
        v = dtheta_m[i]
        for j in range(d - 1, -1, -1):
            a = f + alpha[i] * commands[j, i]
            y = y + dt * v + 0.5 * dt * dt * a
            v = v + dt * a
        big = d * dt
        out_theta_m[i] = y
        out_dtheta_m[i] = v
        out_theta_l[i] = theta_l[i] + big * dtheta_l[i] + 0.5 * big * big * acc_l
        out_dtheta_l[i] = dtheta_l[i] + big * acc_l
        previous = v if started[0] == 0.0 else prev_prediction[i]
        out_applied[i] = tde_input(v, previous, alpha[i], f, dt)
        prev_motor_velocity[i] = dtheta_m[i]
        prev_link_velocity[i] = dtheta_l[i]
        prev_prediction[i] = v
    started[0] += 1.0


def push_command(commands: np.ndarray, u: np.ndarray) -> None:
    """Shift the command history by one period and store u_k as the newest (row 0)."""
    commands[1:] = commands[:-1]
    commands[0] = u
