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

The memory rows, channels and event codes it uses are in :mod:`sulpes.safety.layout`.
"""

from __future__ import annotations

import math

from sulpes.jit import njit
from sulpes.safety.layout import (
    _BAD,
    _DTL,
    _DTM,
    _EVENTS,
    _G_FREEZE_TIME,
    _G_FREEZE_TORQUE,
    _G_LOWER,
    _G_MAX_HOLD_SAMPLES,
    _G_RANGE_MARGIN,
    _G_RATE_VIOLATION_SAMPLES,
    _G_REACQUIRE_SAMPLES,
    _G_SPEED,
    _G_SPIKE_THRESHOLD,
    _G_SPRING_RATE,
    _G_STANDSTILL_SPEED,
    _G_UPPER,
    _G_VELOCITY_JUMP,
    _HAS_LAST,
    _HAS_LAST_SPRING,
    _HAS_OUTSIDE,
    _HAS_RAW_PREV,
    _HAS_UNCHANGED,
    _HELD,
    _K_DROPOUT,
    _K_FROZEN,
    _K_OVERSPEED,
    _K_RANGE,
    _K_REACQUIRE,
    _K_SPIKE,
    _K_SPRING_RATE,
    _LAST,
    _LAST_SPRING,
    _OUTSIDE,
    _RATE_VIOL,
    _RAW_PREV,
    _STATE,
    _T_FROZEN,
    _T_NO_FIRST,
    _T_RANGE,
    _T_RATE,
    _T_REACQUIRE,
    _T_REJECTED,
    _T_REJECTED_HELD,
    _T_RUN,
    _T_SPEED,
    _TL,
    _TM,
    _TS,
    _UNCHANGED,
    NORMAL,
    _clip,
    _emit,
    _stop,
)

__all__ = ["supervisor_check"]


@njit
def _check_position(g, mem, sc, rep, ev, ch, value, velocity, dt, out):  # type: ignore[no-untyped-def]
    n = value.shape[0]
    if sc[_HAS_LAST + ch] == 0.0:
        sc[_HAS_LAST + ch] = 1.0
        finite = True
        for j in range(n):
            if not math.isfinite(value[j]):
                finite = False
        if not finite:
            _stop(sc, rep, ev, _K_DROPOUT, -1, _T_NO_FIRST, ch, 0.0)
            for j in range(n):
                mem[_LAST + ch, j] = 0.0
                mem[_HELD + ch, j] = 0.0
                out[j] = 0.0
            return
        for j in range(n):
            mem[_LAST + ch, j] = value[j]
            mem[_HELD + ch, j] = value[j]
            out[j] = value[j]
        return
    threshold = g[_G_SPIKE_THRESHOLD, 0]
    for j in range(n):
        v = velocity[j]
        if not math.isfinite(v):
            v = 0.0
        bound = 10.0 * g[_G_SPEED, j]
        prediction = mem[_HELD + ch, j] + _clip(v, -bound, bound) * dt
        x = value[j]
        finite = math.isfinite(x) and abs(x) < 1e3
        plausible = finite and abs(x - prediction) <= threshold
        o = x if plausible else prediction
        if plausible:
            mem[_BAD + ch, j] = 0.0
        else:
            mem[_BAD + ch, j] += 1.0
            bad = mem[_BAD + ch, j]
            last = mem[_LAST + ch, j]
            # A small step that the following samples confirm is a real change of the signal
            # (a bias); a large one (a stuck-at-zero encoder) never is.
            consistent = (finite and math.isfinite(last) and abs(x - last) <= threshold
                          and abs(x - prediction) <= 4.0 * threshold)
            kind = _K_DROPOUT if not finite else _K_SPIKE
            if consistent and bad >= g[_G_REACQUIRE_SAMPLES, 0]:
                o = x  # a step the sensor really made (bias): accept it
                mem[_BAD + ch, j] = 0.0
                _emit(sc, ev, _K_REACQUIRE, j, _T_REACQUIRE, ch, 0.0)
            else:
                if bad == 1.0:
                    _emit(sc, ev, kind, j, _T_REJECTED_HELD, ch, x)
                if bad > g[_G_MAX_HOLD_SAMPLES, 0]:
                    _stop(sc, rep, ev, kind, j, _T_RUN, ch, bad)
        if finite:
            mem[_LAST + ch, j] = x
        mem[_HELD + ch, j] = o
        out[j] = o


@njit
def _check_velocity(g, mem, sc, rep, ev, ch, value, out):  # type: ignore[no-untyped-def]
    n = value.shape[0]
    if sc[_HAS_LAST + ch] == 0.0:
        sc[_HAS_LAST + ch] = 1.0
        for j in range(n):
            x = value[j]
            o = x if (math.isfinite(x) and abs(x) < 1e3) else 0.0
            mem[_LAST + ch, j] = o
            out[j] = o
        return
    for j in range(n):
        x = value[j]
        last = mem[_LAST + ch, j]
        finite = math.isfinite(x) and abs(x) < 1e3
        plausible = finite and abs(x - last) <= g[_G_VELOCITY_JUMP, 0]
        o = x if plausible else last
        if plausible:
            mem[_BAD + ch, j] = 0.0
        else:
            mem[_BAD + ch, j] += 1.0
            bad = mem[_BAD + ch, j]
            kind = _K_DROPOUT if not finite else _K_SPIKE
            if bad == 1.0:
                _emit(sc, ev, kind, j, _T_REJECTED, ch, x)
            if bad > g[_G_MAX_HOLD_SAMPLES, 0]:
                _stop(sc, rep, ev, kind, j, _T_RUN, ch, bad)
        mem[_LAST + ch, j] = o
        out[j] = o


@njit
def _check_spring(g, mem, sc, rep, ev, value, out):  # type: ignore[no-untyped-def]
    has_last = sc[_HAS_LAST + _TS] != 0.0
    for j in range(value.shape[0]):
        x = value[j]
        o = x
        if not math.isfinite(x) or abs(x) > 1e6:
            mem[_BAD + _TS, j] += 1.0
            bad = mem[_BAD + _TS, j]
            _emit(sc, ev, _K_DROPOUT, j, _T_REJECTED, _TS, x)
            if bad > g[_G_MAX_HOLD_SAMPLES, 0]:
                _stop(sc, rep, ev, _K_DROPOUT, j, _T_RUN, _TS, bad)
            o = mem[_LAST + _TS, j] if has_last else 0.0
        else:
            mem[_BAD + _TS, j] = 0.0
        mem[_LAST + _TS, j] = o
        out[j] = o
    sc[_HAS_LAST + _TS] = 1.0


@njit
def _monitor(g, mem, sc, rep, ev, theta_l, dtheta_l, spring, dt):  # type: ignore[no-untyped-def]
    n = theta_l.shape[0]
    margin = g[_G_RANGE_MARGIN, 0]
    still = g[_G_STANDSTILL_SPEED, 0]
    # Outside the range a joint stops, except one that a reset found outside (the arm fell,
    # unassisted, during the stop): the ramping-in assist may lift it back in, and it stops
    # only if it moves further out (faster than standstill).
    first = sc[_STATE] == NORMAL and sc[_HAS_OUTSIDE] == 0.0
    known = sc[_HAS_OUTSIDE] != 0.0
    sc[_HAS_OUTSIDE] = 1.0
    for j in range(n):
        below = theta_l[j] < g[_G_LOWER, j] - margin
        above = theta_l[j] > g[_G_UPPER, j] + margin
        outside = below or above
        leaving = (below and dtheta_l[j] < -still) or (above and dtheta_l[j] > still)
        if first:
            returning = outside
        elif known:
            returning = mem[_OUTSIDE, j] != 0.0
        else:
            returning = False
        mem[_OUTSIDE, j] = 1.0 if (returning and outside) else 0.0  # back in once: normal
        if outside and (leaving or not returning):
            _stop(sc, rep, ev, _K_RANGE, j, _T_RANGE, 0, theta_l[j])
    for j in range(n):
        if abs(dtheta_l[j]) > g[_G_SPEED, j]:
            _stop(sc, rep, ev, _K_OVERSPEED, j, _T_SPEED, 0, dtheta_l[j])
    if sc[_HAS_LAST_SPRING] != 0.0:
        for j in range(n):
            rate = abs(spring[j] - mem[_LAST_SPRING, j]) / dt
            if rate > g[_G_SPRING_RATE, j]:
                mem[_RATE_VIOL, j] += 1.0
            else:
                mem[_RATE_VIOL, j] = 0.0
            if mem[_RATE_VIOL, j] >= g[_G_RATE_VIOLATION_SAMPLES, 0]:
                _stop(sc, rep, ev, _K_SPRING_RATE, j, _T_RATE, 0, rate)
                mem[_RATE_VIOL, j] = 0.0
    for j in range(n):
        mem[_LAST_SPRING, j] = spring[j]
    sc[_HAS_LAST_SPRING] = 1.0


@njit
def _freeze(g, mem, sc, rep, ev, ch, raw, spring, t):  # type: ignore[no-untyped-def]
    n = raw.shape[0]
    if sc[_HAS_UNCHANGED + ch] == 0.0:
        sc[_HAS_UNCHANGED + ch] = 1.0
        for j in range(n):
            mem[_UNCHANGED + ch, j] = t
    if sc[_HAS_RAW_PREV + ch] != 0.0:
        for j in range(n):
            if not (raw[j] == mem[_RAW_PREV + ch, j] and math.isfinite(raw[j])):
                mem[_UNCHANGED + ch, j] = t
    sc[_HAS_RAW_PREV + ch] = 1.0
    window = g[_G_FREEZE_TIME, 0]
    for j in range(n):
        mem[_RAW_PREV + ch, j] = raw[j]
        since = t - mem[_UNCHANGED + ch, j]
        if since >= window and abs(spring[j]) > g[_G_FREEZE_TORQUE, 0]:
            _stop(sc, rep, ev, _K_FROZEN, j, _T_FROZEN, ch, since)
            mem[_UNCHANGED + ch, j] = t  # report once per window


@njit
def supervisor_check(g, mem, sc, rep, ev, theta_m, theta_l, dtheta_m, dtheta_l, spring, t,  # type: ignore[no-untyped-def]
                     dt, out):
    """One plausibility check and monitor pass (``Supervisor.check``): the raw channels in,
    the checked ones written to the rows of ``out`` (order of :data:`CHANNELS`); returns the
    number of events written to ``ev``."""
    sc[_EVENTS] = 0.0
    _check_position(g, mem, sc, rep, ev, _TM, theta_m, dtheta_m, dt, out[_TM])
    _check_position(g, mem, sc, rep, ev, _TL, theta_l, dtheta_l, dt, out[_TL])
    _check_velocity(g, mem, sc, rep, ev, _DTM, dtheta_m, out[_DTM])
    _check_velocity(g, mem, sc, rep, ev, _DTL, dtheta_l, out[_DTL])
    _check_spring(g, mem, sc, rep, ev, spring, out[_TS])
    _monitor(g, mem, sc, rep, ev, out[_TL], out[_DTL], out[_TS], dt)
    _freeze(g, mem, sc, rep, ev, _TM, theta_m, out[_TS], t)
    _freeze(g, mem, sc, rep, ev, _TL, theta_l, out[_TS], t)
    return int(sc[_EVENTS])

