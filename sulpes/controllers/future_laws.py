"""The future-work laws (issue 12) as numba kernels over plain arrays (STYLE.md §15).

Each law is written once, here, as a function of per-joint arrays.  Its gains and its state
travel as two 2-D arrays laid out as the paper's laws' are (:class:`~sulpes.controllers.layout.
Layout`, STYLE §20): one row per named quantity, declared once here (``ASSIST_GAINS``,
``ASSIST_STATE``, ...), one column per joint (per channel for the angle filter); a scalar is
broadcast along its row and read from column 0.  A kernel indexes them by name
(``p[AG.error_time, 0]``, ``s[AS.log_scale, i]``), mutates its state in place and allocates
nothing; a history of variable length (the assist's lap window, the predictor's commands) and
the phase table travel as arrays of their own.  The thin
:class:`~sulpes.controllers.trainer.Trainer` packs them through the layouts and calls the
kernels from ``step()``.  ``NUMBA_DISABLE_JIT=1``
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
  side (F from the delay-aligned time-delay estimate) and the link's own ultra-local model
  θ̈_l = F_l + β τ_s on the link side, driven by the predicted spring torque.
"""

from __future__ import annotations

import math

from sulpes.controllers.layout import Layout, StaleKernelError
from sulpes.controllers.ulm import tde_input, tde_law
from sulpes.jit import njit

__all__ = [
    "FILTER_GAINS", "FILTER_STATE", "position_filter",
    "ASSIST_GAINS", "ASSIST_SUMS", "ASSIST_STATE", "assist_update",
    "WARP_GAINS", "WARP_STATE", "warp_step", "table_sample",
    "PREDICTOR_GAINS", "PREDICTOR_STATE", "PREDICTED", "delay_predictor", "push_command",
]


@njit(counted=False)
def _check_rows(gains, state, rows):  # type: ignore[no-untyped-def]
    # StaleKernelError unless ``gains`` and ``state`` have the row counts ``rows`` (the layouts
    # the kernel was compiled with): two integer compares per call.
    if gains.shape[0] != rows[0] or state.shape[0] != rows[1]:
        raise StaleKernelError("kernel arguments", "rows", "have other row counts than the "
                               "gain and state layouts the kernel was compiled with",
                               "Pass the arrays packed by the layouts of "
                               "sulpes.controllers.future_laws (as the Trainer does).")


# ----------------------------------------------------------------------------------------------
# 1. Noise: lag-free angle filter (steady-state Kalman filter with the velocity as input)

FILTER_GAINS = Layout("angle filter gains", "gain")
"""``gain``: L per channel, in (0, 1]."""
FILTER_STATE = Layout("angle filter state", "started", "angle", "velocity")
"""``started`` 0/1; ``angle`` x̂ [rad]; ``velocity`` the previous measured v [rad/s]; per
channel."""
FG, FS = FILTER_GAINS.index, FILTER_STATE.index
_FILTER_ROWS = (FILTER_GAINS.size, FILTER_STATE.size)


@njit(counted=False)
def position_filter(p, s, meas_angle, meas_velocity, dt, out):  # type: ignore[no-untyped-def]
    """One sample of the filter for every channel (column): writes x̂_k into ``out`` and the
    state ``s`` (rows :data:`FILTER_STATE`); ``p``: gains (rows :data:`FILTER_GAINS`)."""
    _check_rows(p, s, _FILTER_ROWS)
    for i in range(meas_angle.shape[0]):
        if s[FS.started, i] == 0.0:
            x = meas_angle[i]
        else:
            x = s[FS.angle, i] + 0.5 * dt * (s[FS.velocity, i] + meas_velocity[i])
            x = x + p[FG.gain, i] * (meas_angle[i] - x)
        s[FS.angle, i] = x
        s[FS.velocity, i] = meas_velocity[i]
        s[FS.started, i] = 1.0
        out[i] = x


# ----------------------------------------------------------------------------------------------
# 2. Ability-adaptive assistance (impedance scale σ)

ASSIST_GAINS = Layout("assist gains", "error_min", "error_max", "gain_error", "error_time",
                      "calibration_time", "share_full", "log_min", "log_max", "rate_max",
                      "ability_rate", "fixed_reference")
"""Per joint: e*_min, e*_max [rad].  Scalars (broadcast): γ_e [1/s], T_e [s], T_cal [s] (one
lap), the torque share s_full of a fully able patient, ln σ_min, ln σ_max, ρ [1/s], the largest
|dâ/dt| [1/s], and 1 where τ̄_ref is given (the state's ``reference`` holds it and the
calibration lap only fills the lap window) or 0 where the calibration lap measures it."""
ASSIST_SUMS = Layout("assist sums", "error", "torque")
"""The two running sums (and lap means): of |e| [rad] and of |τ_r| [N·m]."""
ASSIST_STATE = Layout("assist state", "time", "started", "ring", "held", "error", "reference",
                      "log_scale", "target", ("sums", ASSIST_SUMS), ("lap", ASSIST_SUMS),
                      "ability")
"""Scalars (broadcast): the time since start [s], the started flag, the ring index and the
samples held of the lap window, the ability â.  Per joint: ē [rad] (first-order, T_e), τ̄_ref
[N·m] (the calibration lap's mean |τ_r|, or the given one), ln σ, e* [rad]; the running sums
now and the lap means ⟨|e|⟩, ⟨|τ_r|⟩ (blocks of :data:`ASSIST_SUMS` rows).  The lap window,
an array of its own of shape (W, ASSIST_SUMS.size, n), holds the running sums after each of
the last W samples."""
AG, AS, SU = ASSIST_GAINS.index, ASSIST_STATE.index, ASSIST_SUMS.index
_ASSIST_ROWS = (ASSIST_GAINS.size, ASSIST_STATE.size)


@njit
def assist_update(p, s, window, abs_error, abs_torque, lap_samples, progress, dt):  # type: ignore[no-untyped-def]
    """One control period of the ability estimate and the impedance scale: gains ``p`` (rows
    :data:`ASSIST_GAINS`), state ``s`` (rows :data:`ASSIST_STATE`) and its lap ``window``.

    Lap means (a moving window over the current lap, ``lap_samples`` samples, at most W) of
    |e| and |τ_r| give the ability â: the assistive torque against the calibration lap's
    (while ``progress``, the task's own time — the phase under a time warp — is below T_cal),
    gated by the tracking error.  â sets the error allowance e*(â); ln σ moves so that the
    first-order mean ē holds e*, within bounds and rate limits.
    """
    _check_rows(p, s, _ASSIST_ROWS)
    n = abs_error.shape[0]
    capacity = window.shape[0]
    started = s[AS.started, 0] != 0.0
    be = 1.0 - math.exp(-dt / p[AG.error_time, 0])
    t = s[AS.time, 0]
    k = int(s[AS.ring, 0])
    held = int(s[AS.held, 0])
    sums, lap = s[AS.sums], s[AS.lap]
    for i in range(n):
        sums[SU.error, i] += abs_error[i]
        sums[SU.torque, i] += abs_torque[i]
        error = s[AS.error, i]
        s[AS.error, i] = abs_error[i] if not started else error + be * (abs_error[i] - error)
    for r in range(sums.shape[0]):
        for i in range(n):
            window[k, r, i] = sums[r, i]
    if held < capacity:
        held += 1
    length = min(max(int(lap_samples), 1), held)
    whole = length == held and held < capacity  # everything since the start
    if not whole:
        length = min(length, capacity - 1)
    for r in range(sums.shape[0]):
        for i in range(n):
            if whole:
                lap[r, i] = sums[r, i] / held
            else:
                lap[r, i] = (sums[r, i] - window[(k - length) % capacity, r, i]) / length
    k = (k + 1) % capacity
    calibrating = progress < p[AG.calibration_time, 0]
    total = 0.0
    total_ref = 0.0
    worst = 0.0
    for i in range(n):
        if calibrating and p[AG.fixed_reference, 0] == 0.0:
            s[AS.reference, i] = lap[SU.torque, i]
        total += lap[SU.torque, i]
        total_ref += s[AS.reference, i]
        ratio = lap[SU.error, i] / s[AS.target, i]
        if ratio > worst:
            worst = ratio
    if calibrating or total_ref <= 0.0:
        wanted = 0.0
    else:
        independence = 1.0 - total / total_ref
        wanted = min(max(independence / p[AG.share_full, 0], 0.0), 1.0)
        wanted = wanted * min(max(2.0 - worst, 0.0), 1.0)
    step = p[AG.ability_rate, 0] * dt
    before = s[AS.ability, 0]
    a = before + min(max(wanted - before, -step), step)
    ability = min(max(a, 0.0), 1.0)
    rate_max, log_min, log_max = p[AG.rate_max, 0], p[AG.log_min, 0], p[AG.log_max, 0]
    for i in range(n):
        s[AS.target, i] = p[AG.error_min, i] + ability * (p[AG.error_max, i]
                                                          - p[AG.error_min, i])
        rate = p[AG.gain_error, 0] * (s[AS.error, i] / s[AS.target, i] - 1.0)
        rate = min(max(rate, -rate_max), rate_max)
        value = s[AS.log_scale, i] + dt * rate
        s[AS.log_scale, i] = min(max(value, log_min), log_max)
    for i in range(s.shape[1]):
        s[AS.ability, i] = ability
        s[AS.time, i] = t + dt
        s[AS.started, i] = 1.0
        s[AS.ring, i] = k
        s[AS.held, i] = held


# ----------------------------------------------------------------------------------------------
# 3. Training speed: time warp over a tabulated θ_d(s)

WARP_GAINS = Layout("warp gains", "period_min", "period_max", "nominal_period", "time_constant",
                    "accel_max", "step")
"""Scalars (broadcast): T_min, T_max, T_0, τ_s [s], s̈_max [1/s], the phase table's grid step
Δs [s].  The table (θ_d (N, n) [rad], θ_d′ (N, n) [rad/s], θ_d″ (N, n) [rad/s²] on s = k Δs,
and r_cap (N,), the largest ṡ the velocity constraint allows ahead of s) travels as arrays of
its own."""
WARP_STATE = Layout("warp state", "phase", "rate", "accel", "started")
"""Scalars (broadcast): the phase s [s], ṡ, s̈ [1/s], the started flag."""
WG, WS = WARP_GAINS.index, WARP_STATE.index
_WARP_ROWS = (WARP_GAINS.size, WARP_STATE.size)


@njit
def table_sample(step, theta, dtheta, ddtheta, s, out_theta, out_dtheta, out_ddtheta):  # type: ignore[no-untyped-def]
    # θ_d(s), θ_d′(s), θ_d″(s) by cubic Hermite interpolation (θ from θ, θ′; θ′ from θ′, θ″)
    # and linear θ″; s is clamped to the table.  ``step``: Δs in its first entry.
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
def warp_step(p, s, theta, dtheta, ddtheta, rate_cap, ability, dt, out_theta, out_dtheta,  # type: ignore[no-untyped-def]
              out_ddtheta):
    """θ_d, θ̇_d, θ̈_d at the current phase, then advance the phase by ``dt``: gains ``p``
    (rows :data:`WARP_GAINS`), state ``s`` (rows :data:`WARP_STATE`), the phase table
    ``theta``, ``dtheta``, ``ddtheta``, ``rate_cap``.  Returns the period T(â) asked for by the
    ability [s]."""
    _check_rows(p, s, _WARP_ROWS)
    phase, sdot = s[WS.phase, 0], s[WS.rate, 0]
    period = p[WG.period_max, 0] - ability * (p[WG.period_max, 0] - p[WG.period_min, 0])
    target = p[WG.nominal_period, 0] / period
    last = rate_cap.shape[0] - 1
    j = int(phase / p[WG.step, 0])
    if j > last:
        j = last
    if j < 0:
        j = 0
    if rate_cap[j] < target:
        target = rate_cap[j]
    accel_max = p[WG.accel_max, 0]
    sddot = (target - sdot) / p[WG.time_constant, 0]
    sddot = min(max(sddot, -accel_max), accel_max)
    table_sample(p[WG.step], theta, dtheta, ddtheta, phase, out_theta, out_dtheta, out_ddtheta)
    for i in range(out_theta.shape[0]):
        d1 = out_dtheta[i]
        out_ddtheta[i] = out_ddtheta[i] * sdot * sdot + d1 * sddot
        out_dtheta[i] = d1 * sdot
    for i in range(s.shape[1]):
        s[WS.phase, i] = phase + dt * sdot + 0.5 * dt * dt * sddot
        s[WS.rate, i] = sdot + dt * sddot
        s[WS.accel, i] = sddot
        s[WS.started, i] = 1.0
    return period


# ----------------------------------------------------------------------------------------------
# 4. Hardware timing: predictor over a measurement delay of d control periods

PREDICTOR_GAINS = Layout("predictor gains", "alpha", "delay_steps", "link_gain",
                         "spring_stiffness", "spring_damping", "sample_steps")
"""Per joint: ``alpha`` α [1/(kg·m²)] of the motor's ultra-local model, ``link_gain`` β
[1/(kg·m²)] of the link's (0: a constant link acceleration over the delay), the spring's
``spring_stiffness`` K_s [N·m/rad] and ``spring_damping`` B_s [N·m·s/rad]; ``delay_steps`` d ≥ 0
and ``sample_steps``, the periods between this sample and the one before it (1 in a steady
loop, 0 when the same sample is delivered again, as a delay sets in; floats holding ints,
broadcast)."""
PREDICTOR_STATE = Layout("predictor state", "started", "prev_motor_velocity",
                         "prev_link_velocity", "prev_prediction", "prev_spring_torque",
                         "motor_model", "link_model")
"""``started``: the number of samples seen (broadcast); per joint, the previous delayed θ̇_m
and θ̇_l [rad/s], the previous predicted θ̇_m [rad/s], the previous delayed spring torque
K_s(θ_m − θ_l) + B_s(θ̇_m − θ̇_l) [N·m], and the last estimates F, F_l [rad/s²] (held while
the same sample comes again).  The command history, an array of its own of shape
(d_max + 1, n), holds u_{k−1}, u_{k−2}, … (row 0 newest; :func:`push_command`)."""
PREDICTED = Layout("predictor output", "theta_motor", "dtheta_motor", "theta_link",
                   "dtheta_link", "applied_torque")
"""The rows :func:`delay_predictor` writes: the predicted motor and link states and the TDE
input u' that goes with them."""
PG, PS, PO = PREDICTOR_GAINS.index, PREDICTOR_STATE.index, PREDICTED.index
_PREDICTOR_ROWS = (PREDICTOR_GAINS.size, PREDICTOR_STATE.size)


@njit(counted=False)
def delay_predictor(p, s, commands, theta_m, dtheta_m, theta_l, dtheta_l, dt, out, h):  # type: ignore[no-untyped-def]
    """Predict the states at the present instant from measurements d·dt old (``dt`` the
    control period): gains ``p`` (rows :data:`PREDICTOR_GAINS`), state ``s`` (rows
    :data:`PREDICTOR_STATE`), the command history ``commands``; writes the rows of ``out``
    (:data:`PREDICTED`), the TDE input for a controller whose step is ``h`` (the time since
    the last sample it ran on: ``dt``, or more after skipped cycles or a late sample)."""
    # Motor: ÿ = F + αu with F from the delay-aligned TDE (10), F = Δẏ/h − α u_{k−1−d}
    # (tde_law on the delayed velocities and the command that acted between them); the commands
    # u_{k−d} … u_{k−1} that acted since the measurement are integrated exactly (ZOH).
    # Link: the link's own ultra-local model θ̈_l = F_l + β τ_s, driven by the spring torque
    # τ_s = K_s(θ_m − θ_l) + B_s(θ̇_m − θ̇_l) of the predicted motor and link states, F_l from
    # the delay-aligned TDE F_l = Δθ̇_l/h − β τ̄_s (τ̄_s the mean of the two delayed samples'),
    # held over the delay; each period is integrated with the acceleration linear between its
    # ends (the end's τ_s from an Euler guess of the link).  β = 0 is a constant acceleration
    # Δθ̇_l/h over the delay.  (Extrapolating the link acceleration of 1.5 periods ago missed
    # the spring-driven change of the acceleration: the K_a mode, ~340 rad/s on the elbow, turns
    # 0.7 rad per 2 ms period.)
    # The applied_torque row is the input u' with (v̂_k − v̂_{k−1})/h − α u' = F (tde_input,
    # the inverse of (10)): handed to a TDE that differentiates the predicted velocity, it
    # makes that TDE's estimate the delay-aligned F (differencing the prediction alone would
    # extrapolate F by d samples, unstable for d ≥ 2).
    # The first d samples are younger than d periods (the loop holds its first sample), so the
    # horizon is min(d, samples seen).
    _check_rows(p, s, _PREDICTOR_ROWS)
    seen = s[PS.started, 0]
    d = min(int(p[PG.delay_steps, 0]), int(seen))
    between = p[PG.sample_steps, 0]
    for i in range(theta_m.shape[0]):
        alpha = p[PG.alpha, i]
        beta = p[PG.link_gain, i]
        k_s = p[PG.spring_stiffness, i]
        b_s = p[PG.spring_damping, i]
        spring = k_s * (theta_m[i] - theta_l[i]) + b_s * (dtheta_m[i] - dtheta_l[i])
        if seen == 0.0 or d == 0:
            f_l = 0.0
            f = 0.0
        elif between == 0.0:  # the same sample again: nothing new to difference
            f_l = s[PS.link_model, i]
            f = s[PS.motor_model, i]
        else:  # over the periods between the two samples (one in a steady loop)
            span = between * dt
            f_l = (dtheta_l[i] - s[PS.prev_link_velocity, i]) / span \
                - beta * 0.5 * (spring + s[PS.prev_spring_torque, i])
            f = tde_law(dtheta_m[i], s[PS.prev_motor_velocity, i], alpha, commands[d, i], span)
        s[PS.motor_model, i] = f
        s[PS.link_model, i] = f_l
        y = theta_m[i]
        v = dtheta_m[i]
        yl = theta_l[i]
        vl = dtheta_l[i]
        for j in range(d - 1, -1, -1):
            a = f + alpha * commands[j, i]
            y_next = y + dt * v + 0.5 * dt * dt * a
            v_next = v + dt * a
            a_l = f_l + beta * (k_s * (y - yl) + b_s * (v - vl))
            yl_guess = yl + dt * vl + 0.5 * dt * dt * a_l
            vl_guess = vl + dt * a_l
            a_l_end = f_l + beta * (k_s * (y_next - yl_guess) + b_s * (v_next - vl_guess))
            yl = yl + dt * vl + dt * dt * (a_l / 3.0 + a_l_end / 6.0)
            vl = vl + 0.5 * dt * (a_l + a_l_end)
            y = y_next
            v = v_next
        out[PO.theta_motor, i] = y
        out[PO.dtheta_motor, i] = v
        out[PO.theta_link, i] = yl
        out[PO.dtheta_link, i] = vl
        previous = v if seen == 0.0 else s[PS.prev_prediction, i]
        out[PO.applied_torque, i] = tde_input(v, previous, alpha, f, h)
        s[PS.prev_motor_velocity, i] = dtheta_m[i]
        s[PS.prev_link_velocity, i] = dtheta_l[i]
        s[PS.prev_prediction, i] = v
        s[PS.prev_spring_torque, i] = spring
    for i in range(s.shape[1]):
        s[PS.started, i] = seen + 1.0


@njit(counted=False)
def push_command(commands, u):  # type: ignore[no-untyped-def]
    """Shift the command history by one period and store u_k as the newest (row 0)."""
    for row in range(commands.shape[0] - 1, 0, -1):
        for i in range(commands.shape[1]):
            commands[row, i] = commands[row - 1, i]
    for i in range(commands.shape[1]):
        commands[0, i] = u[i]
