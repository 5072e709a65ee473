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

The rows of its arrays and its event codes are declared in :mod:`sulpes.safety.layout`.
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
    STOPPED,
    STOPPING,
    TEMPLATES,
    _clip,
    _emit,
    _stop,
)
from sulpes.safety.monitors import _monitor_controller, _windup

__all__ = ["supervisor_command"]

L, M, S = LIMITS.index, MEMORY.index, SCALARS.index
C, K, T = CHANNEL_ROWS.index, KINDS.index, TEMPLATES.index
_BAD_MOTOR = M.bad.start + C.theta_motor
"""The row of the motor encoder's rejected samples in a row."""
_UNCHANGED_MOTOR = M.unchanged.start + C.theta_motor
"""The row of the time since which the motor encoder repeats (a position channel's row in
CHANNEL_ROWS is its row in POSITION_ROWS)."""


@njit(counted=False)
def supervisor_command(g, mem, sc, rep, ev, torque, has_torque, assist, has_assist, spring,  # type: ignore[no-untyped-def]
                       theta_m, dtheta_m, dtheta_l, t, dt, out):
    """One command shaping (``Supervisor.command``): ``torque`` (ignored unless
    ``has_torque``), the controller's assist reference ``assist`` (ignored unless
    ``has_assist``), the checked spring torque, motor position and speed and link speed in,
    the drive command written to ``out``; returns the number of events written to ``ev``."""
    sc[S.events] = 0.0
    n = out.shape[0]
    if sc[S.has_last_cmd] == 0.0:
        # The drive already holds a torque: after a reset the one it held (the holding torque
        # after a stop), at the start the spring's.  Start from it, never with a step.
        for j in range(n):
            if sc[S.has_held_cmd] != 0.0:
                mem[M.last_cmd, j] = mem[M.held_cmd, j]
            else:
                x = spring[j] if math.isfinite(spring[j]) else 0.0
                mem[M.last_cmd, j] = _clip(x, -g[L.torque_limit, j], g[L.torque_limit, j])
            if sc[S.has_envelope] != 0.0:
                # The ramp-in is judged on the torque the patient feels: the spring's now.
                mem[M.center, j] = spring[j] if math.isfinite(spring[j]) else mem[M.last_cmd, j]
            mem[M.carry, j] = spring[j] if math.isfinite(spring[j]) else 0.0
        sc[S.has_last_cmd] = 1.0
        sc[S.has_held_cmd] = 0.0
        if sc[S.has_envelope] != 0.0:
            sc[S.has_center] = 1.0
    finite = True
    if not has_torque:
        sc[S.missed] += 1.0
        _emit(sc, ev, K.missed_cycle, -1, T.missed, 0, sc[S.missed])
        if sc[S.missed] >= g[L.watchdog_stop_cycles, 0]:
            _stop(sc, rep, ev, K.watchdog, -1, T.watchdog, 0, sc[S.missed])
    else:
        sc[S.missed] = 0.0
        for j in range(n):
            if not math.isfinite(torque[j]):
                finite = False
        if not finite:
            _emit(sc, ev, K.nonfinite_command, -1, T.nonfinite, 0, 0.0)
        elif sc[S.state] == NORMAL:
            _monitor_controller(g, mem, sc, rep, ev, torque, assist, has_assist, spring)
    if sc[S.state] == NORMAL:
        # The torque that carried the arm: the felt spring torque, low-passed over
        # carry_time while assisting (model-free: what the spring held recently).
        for j in range(n):
            if math.isfinite(spring[j]):
                mem[M.carry, j] += (spring[j] - mem[M.carry, j]) * min(dt / g[L.carry_time, 0],
                                                                     1.0)
    begin_hold = sc[S.state] == STOPPING and sc[S.stop_started] == 0.0
    if begin_hold:
        # The stop begins from the torque the patient feels (the spring's), not from what the
        # controller last asked for, and holds the motor where it is now.
        sc[S.stop_started] = 1.0
        for j in range(n):
            x = spring[j] if math.isfinite(spring[j]) else 0.0
            mem[M.hold_ff, j] = _clip(x, -g[L.torque_limit, j], g[L.torque_limit, j])
            mem[M.hold_pos, j] = theta_m[j]
            mem[M.hold_trust, j] = 1.0
            # A spring wound beyond what carried the arm (against a patient who locks the
            # joint, say) is not held wound: the drive first ramps its torque towards the
            # carrying torque at stop_ramp_rate (the motor free to unwind the spring, as a
            # torque-mode stop does), and then holds the motor where it came to.
            far = abs(mem[M.hold_ff, j] - mem[M.carry, j]) > g[L.tracking_bound, j]
            mem[M.relax, j] = 1.0 if far else 0.0
    if sc[S.state] != NORMAL:
        for j in range(n):
            # A motor encoder that is rejected, or that was found frozen and has not changed
            # in this sample, cannot anchor the hold: the drive then holds the felt torque
            # with damping only, until the encoder has changed and been accepted for
            # ``reacquire_samples`` samples in a row; the hold then anchors where the motor
            # is, from the torque it sends (no step).
            alive = mem[_BAD_MOTOR, j] == 0.0 and mem[_UNCHANGED_MOTOR, j] == t
            mem[M.alive, j] = mem[M.alive, j] + 1.0 if alive else 0.0
            if mem[_BAD_MOTOR, j] != 0.0 or (rep[K.frozen, j + 1] != 0.0 and not alive) or \
                    not math.isfinite(mem[M.hold_pos, j]):
                mem[M.hold_trust, j] = 0.0
            if mem[M.relax, j] != 0.0 and not begin_hold:
                step = g[L.stop_rate, j] * dt
                gap = mem[M.carry, j] - mem[M.hold_ff, j]
                mem[M.hold_ff, j] += _clip(gap, -step, step)
                if abs(gap) <= step:
                    mem[M.relax, j] = 0.0   # relaxed: anchor the hold where the motor is
                    mem[M.hold_pos, j] = theta_m[j]
                continue
            if mem[M.hold_trust, j] == 0.0 and mem[M.alive, j] >= g[L.reacquire_samples, 0] \
                    and math.isfinite(theta_m[j]) and not begin_hold:
                mem[M.hold_trust, j] = 1.0
                mem[M.hold_pos, j] = theta_m[j]
                damping = g[L.hold_damping, j] * dtheta_m[j] if math.isfinite(dtheta_m[j]) \
                    else 0.0
                mem[M.hold_ff, j] = mem[M.last_cmd, j] + damping
    holding = sc[S.state] != NORMAL
    assisting = not holding and has_torque
    ramping = sc[S.has_envelope] != 0.0 and sc[S.has_center] != 0.0
    envelope_done = True
    for j in range(n):
        last = mem[M.last_cmd, j]
        limit = g[L.torque_limit, j]
        if holding:
            # The drive's motor position hold (feedforward, stiffness on the motor encoder,
            # damping on the motor speed).
            target = mem[M.hold_ff, j]
            if mem[M.hold_trust, j] != 0.0 and mem[M.relax, j] == 0.0 and \
                    math.isfinite(theta_m[j]):
                target += g[L.hold_stiffness, j] * (mem[M.hold_pos, j] - theta_m[j])
            if math.isfinite(dtheta_m[j]) and mem[M.relax, j] == 0.0:
                target -= g[L.hold_damping, j] * dtheta_m[j]
            if begin_hold:
                last = mem[M.hold_ff, j]
            step = g[L.rate, j] * dt
        elif not has_torque:
            target = 0.0  # the drive-side watchdog ramps down
            step = g[L.stop_rate, j] * dt
        else:
            target = torque[j] if math.isfinite(torque[j]) else last
            step = g[L.rate, j] * dt
        o = last + _clip(target - last, -step, step)
        if ramping:
            # Ramp-in: the spring torque the patient feels leaves the one at the (re)start by
            # no more than ramp_in_rate, |τ_s − τ_s(t₀)| ≤ ramp_in_rate·(t − t₀ + dt), a
            # monitored limit.  The motor torque itself is not held to it: it also
            # accelerates the motor's own inertia, which the patient never feels.
            envelope = mem[M.envelope, j] + g[L.ramp_rate, j] * dt
            mem[M.envelope, j] = envelope
            if assisting and math.isfinite(spring[j]):
                away = abs(spring[j] - mem[M.center, j])
                if away > envelope + g[L.ramp_in_tolerance, 0]:
                    _stop(sc, rep, ev, K.ramp_in, j, T.ramp_in, 0, away)
            if not envelope >= 2.0 * limit:
                envelope_done = False
        o = _clip(o, -limit, limit)
        if assisting and finite:
            # Wind-up: a command that the supervisor clips and that keeps growing.
            _windup(g, mem, sc, rep, ev, j, torque, o, limit)
        mem[M.last_cmd, j] = o
        out[j] = o
    if ramping and envelope_done:
        sc[S.has_envelope] = 0.0
    if sc[S.state] == STOPPING and not begin_hold:
        still = True
        for j in range(n):
            if not abs(dtheta_m[j]) < g[L.standstill_speed, 0]:
                still = False
        if still:
            sc[S.state] = STOPPED
            _emit(sc, ev, K.stopped, -1, T.stopped, 0, 0.0)
    if sc[S.state] == STOPPED and sc[S.standstill] == 0.0:
        standstill = True
        for j in range(n):
            if not abs(dtheta_l[j]) < g[L.standstill_speed, 0]:
                standstill = False
        if standstill:
            sc[S.standstill] = 1.0
            _emit(sc, ev, K.standstill, -1, T.standstill, 0, 0.0)
    return int(sc[S.events])
