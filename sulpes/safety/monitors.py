"""The monitors on the controller itself, compiled: each a protective stop of its own kind
with a stated time to react, judged on what the controller asks and reports, never on a model.

* ``command_limit``: the controller's own command beyond ``command_factor`` × the drive's
  limit for ``command_cycles`` cycles in a row;
* ``tracking``: the spring torque the patient feels away from the controller's own assist
  reference τ_r by more than ``tracking_bound`` for ``tracking_cycles`` cycles in a row (a
  controller that has lost its funnel; both are measured or reported);
* ``windup``: a command that keeps growing while the supervisor clips it, by
  ``windup_growth`` × the limit within ``windup_cycles`` clipped cycles.

The first two run on the controller's command before any shaping (:func:`_monitor_controller`),
the third per joint on the shaped one (:func:`_windup`); both are called by
``supervisor_command`` (:mod:`sulpes.safety.stop`) while the supervisor assists.  The rows of
their arrays and their event codes are declared in :mod:`sulpes.safety.layout`.
"""

from __future__ import annotations

import math

from sulpes.jit import njit
from sulpes.safety.layout import KINDS, LIMITS, MEMORY, TEMPLATES, _in_a_row, _stop

__all__: list[str] = []

L, M, K, T = LIMITS.index, MEMORY.index, KINDS.index, TEMPLATES.index


@njit(counted=False)
def _monitor_controller(g, mem, sc, rep, ev, torque, assist, has_assist, spring):  # type: ignore[no-untyped-def]
    """The monitors on the controller's own output, before any shaping: its command beyond
    ``command_factor`` × the limit, and the felt spring torque away from its τ_r."""
    n = torque.shape[0]
    for j in range(n):
        limit = g[L.torque_limit, j]
        ratio = abs(torque[j]) / limit
        if _in_a_row(mem, M.cmd_over, j, ratio > g[L.command_factor, 0],
                     g[L.command_cycles, 0]):
            _stop(sc, rep, ev, K.command_limit, j, T.command, 0, ratio)
    if not has_assist:
        return
    for j in range(n):
        error = abs(spring[j] - assist[j])
        if not math.isfinite(assist[j]):
            mem[M.track_over, j] = 0.0
            continue
        if _in_a_row(mem, M.track_over, j, error > g[L.tracking_bound, j],
                     g[L.tracking_cycles, 0]):
            _stop(sc, rep, ev, K.tracking, j, T.tracking, 0, error)



@njit(counted=False)
def _windup(g, mem, sc, rep, ev, j, torque, o, limit):  # type: ignore[no-untyped-def]
    """Wind-up on joint ``j``: the controller's command ``torque[j]`` that the supervisor clips
    to ``o`` (its limit ``limit``) and that keeps growing."""
    if abs(torque[j] - o) > 1e-9 * limit:
        if mem[M.wind_count, j] == 0.0:
            mem[M.wind_start, j] = abs(torque[j])
        mem[M.wind_count, j] += 1.0
        grown = abs(torque[j]) - mem[M.wind_start, j]
        if mem[M.wind_count, j] >= g[L.windup_cycles, 0] and \
                grown >= g[L.windup_growth, 0] * limit:
            _stop(sc, rep, ev, K.windup, j, T.windup, 0, grown)
            mem[M.wind_count, j] = 0.0
    else:
        mem[M.wind_count, j] = 0.0
