"""The command and the protective stop, compiled: ``supervisor_command``, the kernel of
``Supervisor.command``.

Each control period it shapes the controller's command into the drive's:

* a missed controller cycle makes the drive-side watchdog ramp the torque towards zero at
  ``stop_ramp_rate``, and ``watchdog_stop_cycles`` missed cycles in a row stop (``watchdog``);
  a non-finite command is rejected and the last safe one is held;
* while assisting it runs the monitors on the controller (:mod:`sulpes.safety.monitors`),
  saturates the torque at the drive's limit and limits its rate of change;
* it runs the protective stop's state machine, NORMAL → STOPPING → STOPPED (and then
  ``standstill``).  The stop begins from the spring torque the patient feels and holds the
  motor where the stop began (a stiff, damped position loop on the motor encoder,
  ``hold_stiffness`` and ``hold_damping``, with the spring torque at the stop as its
  feedforward), so that the spring carries the arm where it was; a spring wound further than
  ``tracking_bound`` from the torque that carried the arm (its low-pass over ``carry_time``
  while assisting) first relaxes towards it at ``stop_ramp_rate``, the motor free; a motor
  encoder that is rejected or frozen holds the felt torque with damping only until it is
  back.  The stop is ``stopped`` when the motor is at standstill and ``standstill`` when the
  link is too;
* after a reset (or at the start, with ``ramp_in_at_start``) it starts from the torque the
  drive held and monitors the ramp-in: the spring torque the patient feels stays within
  ``ramp_in_rate`` × the time since the reset of the one at the reset, + ``ramp_in_tolerance``
  (``ramp_in``).

The memory rows and event codes it uses are in :mod:`sulpes.safety.layout`.
"""

from __future__ import annotations

import math

from sulpes.jit import njit
from sulpes.safety.layout import (
    _ALIVE,
    _BAD,
    _CARRY,
    _CENTER,
    _ENVELOPE,
    _EVENTS,
    _G_CARRY_TIME,
    _G_HOLD_DAMPING,
    _G_HOLD_STIFFNESS,
    _G_RAMP_IN_TOLERANCE,
    _G_RAMP_RATE,
    _G_RATE,
    _G_REACQUIRE_SAMPLES,
    _G_STANDSTILL_SPEED,
    _G_STOP_RATE,
    _G_TORQUE_LIMIT,
    _G_TRACKING_BOUND,
    _G_WATCHDOG_STOP_CYCLES,
    _HAS_CENTER,
    _HAS_ENVELOPE,
    _HAS_HELD_CMD,
    _HAS_LAST_CMD,
    _HELD_CMD,
    _HOLD_FF,
    _HOLD_POS,
    _HOLD_TRUST,
    _K_FROZEN,
    _K_MISSED,
    _K_NONFINITE,
    _K_RAMP_IN,
    _K_STANDSTILL,
    _K_STOPPED,
    _K_WATCHDOG,
    _LAST_CMD,
    _MISSED,
    _RELAX,
    _STANDSTILL,
    _STATE,
    _STOP_STARTED,
    _T_MISSED,
    _T_NONFINITE,
    _T_RAMP_IN,
    _T_STANDSTILL,
    _T_STOPPED,
    _T_WATCHDOG,
    _TM,
    _UNCHANGED,
    NORMAL,
    STOPPED,
    STOPPING,
    _clip,
    _emit,
    _stop,
)
from sulpes.safety.monitors import _monitor_controller, _windup

__all__ = ["supervisor_command"]


@njit
def supervisor_command(g, mem, sc, rep, ev, torque, has_torque, assist, has_assist, spring,  # type: ignore[no-untyped-def]
                       theta_m, dtheta_m, dtheta_l, t, dt, out):
    """One command shaping (``Supervisor.command``): ``torque`` (ignored unless
    ``has_torque``), the controller's assist reference ``assist`` (ignored unless
    ``has_assist``), the checked spring torque, motor position and speed and link speed in,
    the drive command written to ``out``; returns the number of events written to ``ev``."""
    sc[_EVENTS] = 0.0
    n = out.shape[0]
    if sc[_HAS_LAST_CMD] == 0.0:
        # The drive already holds a torque: after a reset the one it held (the holding torque
        # after a stop), at the start the spring's.  Start from it, never with a step.
        for j in range(n):
            if sc[_HAS_HELD_CMD] != 0.0:
                mem[_LAST_CMD, j] = mem[_HELD_CMD, j]
            else:
                x = spring[j] if math.isfinite(spring[j]) else 0.0
                mem[_LAST_CMD, j] = _clip(x, -g[_G_TORQUE_LIMIT, j], g[_G_TORQUE_LIMIT, j])
            if sc[_HAS_ENVELOPE] != 0.0:
                # The ramp-in is judged on the torque the patient feels: the spring's now.
                mem[_CENTER, j] = spring[j] if math.isfinite(spring[j]) else mem[_LAST_CMD, j]
            mem[_CARRY, j] = spring[j] if math.isfinite(spring[j]) else 0.0
        sc[_HAS_LAST_CMD] = 1.0
        sc[_HAS_HELD_CMD] = 0.0
        if sc[_HAS_ENVELOPE] != 0.0:
            sc[_HAS_CENTER] = 1.0
    finite = True
    if not has_torque:
        sc[_MISSED] += 1.0
        _emit(sc, ev, _K_MISSED, -1, _T_MISSED, 0, sc[_MISSED])
        if sc[_MISSED] >= g[_G_WATCHDOG_STOP_CYCLES, 0]:
            _stop(sc, rep, ev, _K_WATCHDOG, -1, _T_WATCHDOG, 0, sc[_MISSED])
    else:
        sc[_MISSED] = 0.0
        for j in range(n):
            if not math.isfinite(torque[j]):
                finite = False
        if not finite:
            _emit(sc, ev, _K_NONFINITE, -1, _T_NONFINITE, 0, 0.0)
        elif sc[_STATE] == NORMAL:
            _monitor_controller(g, mem, sc, rep, ev, torque, assist, has_assist, spring)
    if sc[_STATE] == NORMAL:
        # The torque that carried the arm: the felt spring torque, low-passed over
        # carry_time while assisting (model-free: what the spring held recently).
        for j in range(n):
            if math.isfinite(spring[j]):
                mem[_CARRY, j] += (spring[j] - mem[_CARRY, j]) * min(dt / g[_G_CARRY_TIME, 0],
                                                                     1.0)
    begin_hold = sc[_STATE] == STOPPING and sc[_STOP_STARTED] == 0.0
    if begin_hold:
        # The stop begins from the torque the patient feels (the spring's), not from what the
        # controller last asked for, and holds the motor where it is now.
        sc[_STOP_STARTED] = 1.0
        for j in range(n):
            x = spring[j] if math.isfinite(spring[j]) else 0.0
            mem[_HOLD_FF, j] = _clip(x, -g[_G_TORQUE_LIMIT, j], g[_G_TORQUE_LIMIT, j])
            mem[_HOLD_POS, j] = theta_m[j]
            mem[_HOLD_TRUST, j] = 1.0
            # A spring wound beyond what carried the arm (against a patient who locks the
            # joint, say) is not held wound: the drive first ramps its torque towards the
            # carrying torque at stop_ramp_rate (the motor free to unwind the spring, as a
            # torque-mode stop does), and then holds the motor where it came to.
            far = abs(mem[_HOLD_FF, j] - mem[_CARRY, j]) > g[_G_TRACKING_BOUND, j]
            mem[_RELAX, j] = 1.0 if far else 0.0
    if sc[_STATE] != NORMAL:
        for j in range(n):
            # A motor encoder that is rejected, or that was found frozen and has not changed
            # in this sample, cannot anchor the hold: the drive then holds the felt torque
            # with damping only, until the encoder has changed and been accepted for
            # ``reacquire_samples`` samples in a row; the hold then anchors where the motor
            # is, from the torque it sends (no step).
            alive = mem[_BAD + _TM, j] == 0.0 and mem[_UNCHANGED + _TM, j] == t
            mem[_ALIVE, j] = mem[_ALIVE, j] + 1.0 if alive else 0.0
            if mem[_BAD + _TM, j] != 0.0 or (rep[_K_FROZEN, j + 1] != 0.0 and not alive) or \
                    not math.isfinite(mem[_HOLD_POS, j]):
                mem[_HOLD_TRUST, j] = 0.0
            if mem[_RELAX, j] != 0.0 and not begin_hold:
                step = g[_G_STOP_RATE, j] * dt
                gap = mem[_CARRY, j] - mem[_HOLD_FF, j]
                mem[_HOLD_FF, j] += _clip(gap, -step, step)
                if abs(gap) <= step:
                    mem[_RELAX, j] = 0.0   # relaxed: anchor the hold where the motor is
                    mem[_HOLD_POS, j] = theta_m[j]
                continue
            if mem[_HOLD_TRUST, j] == 0.0 and mem[_ALIVE, j] >= g[_G_REACQUIRE_SAMPLES, 0] \
                    and math.isfinite(theta_m[j]) and not begin_hold:
                mem[_HOLD_TRUST, j] = 1.0
                mem[_HOLD_POS, j] = theta_m[j]
                damping = g[_G_HOLD_DAMPING, j] * dtheta_m[j] if math.isfinite(dtheta_m[j]) \
                    else 0.0
                mem[_HOLD_FF, j] = mem[_LAST_CMD, j] + damping
    holding = sc[_STATE] != NORMAL
    assisting = not holding and has_torque
    ramping = sc[_HAS_ENVELOPE] != 0.0 and sc[_HAS_CENTER] != 0.0
    envelope_done = True
    for j in range(n):
        last = mem[_LAST_CMD, j]
        limit = g[_G_TORQUE_LIMIT, j]
        if holding:
            # The drive's motor position hold (feedforward, stiffness on the motor encoder,
            # damping on the motor speed).
            target = mem[_HOLD_FF, j]
            if mem[_HOLD_TRUST, j] != 0.0 and mem[_RELAX, j] == 0.0 and \
                    math.isfinite(theta_m[j]):
                target += g[_G_HOLD_STIFFNESS, j] * (mem[_HOLD_POS, j] - theta_m[j])
            if math.isfinite(dtheta_m[j]) and mem[_RELAX, j] == 0.0:
                target -= g[_G_HOLD_DAMPING, j] * dtheta_m[j]
            if begin_hold:
                last = mem[_HOLD_FF, j]
            step = g[_G_RATE, j] * dt
        elif not has_torque:
            target = 0.0  # the drive-side watchdog ramps down
            step = g[_G_STOP_RATE, j] * dt
        else:
            target = torque[j] if math.isfinite(torque[j]) else last
            step = g[_G_RATE, j] * dt
        o = last + _clip(target - last, -step, step)
        if ramping:
            # Ramp-in: the spring torque the patient feels leaves the one at the (re)start by
            # no more than ramp_in_rate, |τ_s − τ_s(t₀)| ≤ ramp_in_rate·(t − t₀ + dt), a
            # monitored limit.  The motor torque itself is not held to it: it also
            # accelerates the motor's own inertia, which the patient never feels.
            envelope = mem[_ENVELOPE, j] + g[_G_RAMP_RATE, j] * dt
            mem[_ENVELOPE, j] = envelope
            if assisting and math.isfinite(spring[j]):
                away = abs(spring[j] - mem[_CENTER, j])
                if away > envelope + g[_G_RAMP_IN_TOLERANCE, 0]:
                    _stop(sc, rep, ev, _K_RAMP_IN, j, _T_RAMP_IN, 0, away)
            if not envelope >= 2.0 * limit:
                envelope_done = False
        o = _clip(o, -limit, limit)
        if assisting and finite:
            # Wind-up: a command that the supervisor clips and that keeps growing.
            _windup(g, mem, sc, rep, ev, j, torque, o, limit)
        mem[_LAST_CMD, j] = o
        out[j] = o
    if ramping and envelope_done:
        sc[_HAS_ENVELOPE] = 0.0
    if sc[_STATE] == STOPPING and not begin_hold:
        still = True
        for j in range(n):
            if not abs(dtheta_m[j]) < g[_G_STANDSTILL_SPEED, 0]:
                still = False
        if still:
            sc[_STATE] = STOPPED
            _emit(sc, ev, _K_STOPPED, -1, _T_STOPPED, 0, 0.0)
    if sc[_STATE] == STOPPED and sc[_STANDSTILL] == 0.0:
        standstill = True
        for j in range(n):
            if not abs(dtheta_l[j]) < g[_G_STANDSTILL_SPEED, 0]:
                standstill = False
        if standstill:
            sc[_STANDSTILL] = 1.0
            _emit(sc, ev, _K_STANDSTILL, -1, _T_STANDSTILL, 0, 0.0)
    return int(sc[_EVENTS])
