"""The sensor checks, compiled: ``supervisor_check``, the kernel of ``Supervisor.check``.

Each control period it

* checks every sample for plausibility: a non-finite or implausibly large value, or a jump
  that the last good sample and its velocity cannot explain, is rejected and the last good
  value (extrapolated with its velocity) is held.  A run of rejected samples that agree with
  each other is a real step (a bias) and is accepted after ``reacquire_samples``; more than
  ``max_hold_samples`` rejections in a row trigger a protective stop;
* monitors the link range, the link speed and the spring-torque rate (the paper's safety
  goal, invariant I3), each against its limit, and stops on a violation (a joint that an
  operator's reset finds outside its range is let back in, and stops only if it moves further
  out);
* finds a frozen encoder: one that repeats the same value bit for bit for ``freeze_time``
  while the motor is driven (protective stop).

The rows of its arrays, the channels and the event codes are declared in
:mod:`sulpes.safety.layout`; it indexes them by name.
"""

from __future__ import annotations

import math

from sulpes.jit import njit
from sulpes.safety.layout import (
    CHANNEL_ROWS,
    KINDS,
    LIMITS,
    MEMORY,
    NORMAL,
    SCALARS,
    SPRING_SLOTS,
    TEMPLATES,
    _clip,
    _emit,
    _in_a_row,
    _stop,
)

__all__ = ["supervisor_check"]

L, M, S = LIMITS.index, MEMORY.index, SCALARS.index
C, K, T = CHANNEL_ROWS.index, KINDS.index, TEMPLATES.index


@njit(counted=False)
def _check_position(g, mem, sc, rep, ev, ch, value, velocity, dt, out):  # type: ignore[no-untyped-def]
    # ``ch``: a position channel, whose row in CHANNEL_ROWS is its row in POSITION_ROWS too.
    n = value.shape[0]
    has_last = S.has_last.start + ch
    last_row, held_row, bad_row = M.last.start + ch, M.held.start + ch, M.bad.start + ch
    if sc[has_last] == 0.0:
        sc[has_last] = 1.0
        finite = True
        for j in range(n):
            if not math.isfinite(value[j]):
                finite = False
        if not finite:
            _stop(sc, rep, ev, K.dropout, -1, T.no_first, ch, 0.0)
            for j in range(n):
                mem[last_row, j] = 0.0
                mem[held_row, j] = 0.0
                out[j] = 0.0
            return
        for j in range(n):
            mem[last_row, j] = value[j]
            mem[held_row, j] = value[j]
            out[j] = value[j]
        return
    threshold = g[L.spike_threshold, 0]
    for j in range(n):
        v = velocity[j]
        if not math.isfinite(v):
            v = 0.0
        bound = 10.0 * g[L.speed, j]
        prediction = mem[held_row, j] + _clip(v, -bound, bound) * dt
        x = value[j]
        finite = math.isfinite(x) and abs(x) < 1e3
        plausible = finite and abs(x - prediction) <= threshold
        o = x if plausible else prediction
        if plausible:
            mem[bad_row, j] = 0.0
        else:
            mem[bad_row, j] += 1.0
            bad = mem[bad_row, j]
            last = mem[last_row, j]
            # A small step that the following samples confirm is a real change of the signal
            # (a bias); a large one (a stuck-at-zero encoder) never is.
            consistent = (finite and math.isfinite(last) and abs(x - last) <= threshold
                          and abs(x - prediction) <= 4.0 * threshold)
            kind = K.dropout if not finite else K.spike
            if consistent and bad >= g[L.reacquire_samples, 0]:
                o = x  # a step the sensor really made (bias): accept it
                mem[bad_row, j] = 0.0
                _emit(sc, ev, K.reacquire, j, T.reacquire, ch, 0.0)
            else:
                if bad == 1.0:
                    _emit(sc, ev, kind, j, T.rejected_held, ch, x)
                if bad > g[L.max_hold_samples, 0]:
                    _stop(sc, rep, ev, kind, j, T.run, ch, bad)
        if finite:
            mem[last_row, j] = x
        mem[held_row, j] = o
        out[j] = o


@njit(counted=False)
def _check_velocity(g, mem, sc, rep, ev, ch, value, out):  # type: ignore[no-untyped-def]
    n = value.shape[0]
    has_last = S.has_last.start + ch
    last_row, bad_row = M.last.start + ch, M.bad.start + ch
    if sc[has_last] == 0.0:
        sc[has_last] = 1.0
        for j in range(n):
            x = value[j]
            o = x if (math.isfinite(x) and abs(x) < 1e3) else 0.0
            mem[last_row, j] = o
            out[j] = o
        return
    for j in range(n):
        x = value[j]
        last = mem[last_row, j]
        finite = math.isfinite(x) and abs(x) < 1e3
        plausible = finite and abs(x - last) <= g[L.velocity_jump, 0]
        o = x if plausible else last
        if plausible:
            mem[bad_row, j] = 0.0
        else:
            mem[bad_row, j] += 1.0
            bad = mem[bad_row, j]
            kind = K.dropout if not finite else K.spike
            if bad == 1.0:
                _emit(sc, ev, kind, j, T.rejected, ch, x)
            if bad > g[L.max_hold_samples, 0]:
                _stop(sc, rep, ev, kind, j, T.run, ch, bad)
        mem[last_row, j] = o
        out[j] = o


@njit(counted=False)
def _check_spring(g, mem, sc, rep, ev, value, out):  # type: ignore[no-untyped-def]
    ch = C.spring_torque
    has_last = S.has_last.start + ch
    last_row, bad_row = M.last.start + ch, M.bad.start + ch
    known = sc[has_last] != 0.0
    sc[S.spring_unknown] = 0.0
    for j in range(value.shape[0]):
        x = value[j]
        o = x
        if not math.isfinite(x) or abs(x) > 1e6:
            mem[bad_row, j] += 1.0
            bad = mem[bad_row, j]
            _emit(sc, ev, K.dropout, j, T.rejected, ch, x)
            if bad > g[L.max_hold_samples, 0]:
                _stop(sc, rep, ev, K.dropout, j, T.run, ch, bad)
            o = mem[last_row, j] if known else 0.0
            sc[S.spring_unknown] = 1.0  # held or a placeholder: the spring-rate window skips it
        else:
            mem[bad_row, j] = 0.0
        mem[last_row, j] = o
        out[j] = o
    sc[has_last] = 1.0


@njit(counted=False)
def _monitor(g, mem, sc, rep, ev, theta_l, dtheta_l, spring, dt):  # type: ignore[no-untyped-def]
    n = theta_l.shape[0]
    margin = g[L.range_margin, 0]
    still = g[L.standstill_speed, 0]
    # Outside the range a joint stops, except one that a reset found outside (the arm fell,
    # unassisted, during the stop): the ramping-in assist may lift it back in, and it stops
    # only if it moves further out (faster than standstill).
    first = sc[S.state] == NORMAL and sc[S.has_outside] == 0.0
    known = sc[S.has_outside] != 0.0
    sc[S.has_outside] = 1.0
    for j in range(n):
        below = theta_l[j] < g[L.lower, j] - margin
        above = theta_l[j] > g[L.upper, j] + margin
        outside = below or above
        leaving = (below and dtheta_l[j] < -still) or (above and dtheta_l[j] > still)
        if first:
            returning = outside
        elif known:
            returning = mem[M.outside, j] != 0.0
        else:
            returning = False
        mem[M.outside, j] = 1.0 if (returning and outside) else 0.0  # back in once: normal
        if outside and (leaving or not returning):
            _stop(sc, rep, ev, K.range, j, T.range, 0, theta_l[j])
    for j in range(n):
        if abs(dtheta_l[j]) > g[L.speed, j]:
            _stop(sc, rep, ev, K.overspeed, j, T.speed, 0, dtheta_l[j])
    # The spring-torque rate over the window of the last ``rate_violation_samples`` intervals:
    # its change across the window over the window's length, beyond the limit in two windows
    # in a row.  A difference of consecutive samples differentiates the sensor noise instead
    # (at 10 kHz, 10x the paper's noise alone reads 858 N·m/s sample to sample and 304 over 3
    # samples, for a true rate of 20); a one-sample outlier is at an end of two windows that
    # are never in a row.
    if sc[S.spring_unknown] != 0.0:  # held or a placeholder: its time goes to the next sample
        sc[S.spring_gap] += dt
        return
    window = int(g[L.rate_violation_samples, 0])
    head = int(sc[S.spring_head])
    values, intervals = M.spring_window.start, S.spring_dt.start
    for j in range(n):
        mem[values + head, j] = spring[j]
    sc[intervals + head] = dt + sc[S.spring_gap]
    sc[S.spring_gap] = 0.0
    if sc[S.spring_count] >= window:
        span = 0.0
        for i in range(window):
            span += sc[intervals + (head - i) % SPRING_SLOTS]
        oldest = values + (head - window) % SPRING_SLOTS
        for j in range(n):
            rate = abs(spring[j] - mem[oldest, j]) / span
            if _in_a_row(mem, M.rate_viol, j, rate > g[L.spring_rate, j], 2):
                _stop(sc, rep, ev, K.spring_rate, j, T.rate, 0, rate)
    else:
        sc[S.spring_count] += 1.0
    sc[S.spring_head] = (head + 1) % SPRING_SLOTS


@njit(counted=False)
def _freeze(g, mem, sc, rep, ev, ch, raw, spring, t):  # type: ignore[no-untyped-def]
    # ``ch``: a position channel, whose row in CHANNEL_ROWS is its row in POSITION_ROWS too.
    n = raw.shape[0]
    has_unchanged, has_raw_prev = S.has_unchanged.start + ch, S.has_raw_prev.start + ch
    unchanged, raw_prev = M.unchanged.start + ch, M.raw_prev.start + ch
    if sc[has_unchanged] == 0.0:
        sc[has_unchanged] = 1.0
        for j in range(n):
            mem[unchanged, j] = t
    if sc[has_raw_prev] != 0.0:
        for j in range(n):
            if not (raw[j] == mem[raw_prev, j] and math.isfinite(raw[j])):
                mem[unchanged, j] = t
    sc[has_raw_prev] = 1.0
    window = g[L.freeze_time, 0]
    for j in range(n):
        mem[raw_prev, j] = raw[j]
        since = t - mem[unchanged, j]
        if since >= window and abs(spring[j]) > g[L.freeze_torque, 0]:
            _stop(sc, rep, ev, K.frozen, j, T.frozen, ch, since)
            mem[unchanged, j] = t  # report once per window


@njit(counted=False)
def supervisor_check(g, mem, sc, rep, ev, theta_m, theta_l, dtheta_m, dtheta_l, spring, t,  # type: ignore[no-untyped-def]
                     dt, out):
    """One plausibility check and monitor pass (``Supervisor.check``): the raw channels in,
    the checked ones written to the rows of ``out`` (:data:`~sulpes.safety.layout.CHANNEL_ROWS`);
    returns the number of events written to ``ev``."""
    sc[S.events] = 0.0
    _check_position(g, mem, sc, rep, ev, C.theta_motor, theta_m, dtheta_m, dt,
                    out[C.theta_motor])
    _check_position(g, mem, sc, rep, ev, C.theta_link, theta_l, dtheta_l, dt, out[C.theta_link])
    _check_velocity(g, mem, sc, rep, ev, C.dtheta_motor, dtheta_m, out[C.dtheta_motor])
    _check_velocity(g, mem, sc, rep, ev, C.dtheta_link, dtheta_l, out[C.dtheta_link])
    _check_spring(g, mem, sc, rep, ev, spring, out[C.spring_torque])
    _monitor(g, mem, sc, rep, ev, out[C.theta_link], out[C.dtheta_link], out[C.spring_torque],
             dt)
    _freeze(g, mem, sc, rep, ev, C.theta_motor, theta_m, out[C.spring_torque], t)
    _freeze(g, mem, sc, rep, ev, C.theta_link, theta_l, out[C.spring_torque], t)
    return int(sc[S.events])
