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
``supervisor_command`` (:mod:`sulpes.safety.stop`) while the supervisor assists.  Their memory
rows and event codes are in :mod:`sulpes.safety.layout`.
"""

from __future__ import annotations

import math

from sulpes.jit import njit
from sulpes.safety.layout import (
    _CMD_OVER,
    _G_COMMAND_CYCLES,
    _G_COMMAND_FACTOR,
    _G_TORQUE_LIMIT,
    _G_TRACKING_BOUND,
    _G_TRACKING_CYCLES,
    _G_WINDUP_CYCLES,
    _G_WINDUP_GROWTH,
    _K_COMMAND,
    _K_TRACKING,
    _K_WINDUP,
    _T_COMMAND,
    _T_TRACKING,
    _T_WINDUP,
    _TRACK_OVER,
    _WIND_COUNT,
    _WIND_START,
    _stop,
)

__all__: list[str] = []


@njit
def _monitor_controller(g, mem, sc, rep, ev, torque, assist, has_assist, spring):  # type: ignore[no-untyped-def]
    """The monitors on the controller's own output, before any shaping: its command beyond
    ``command_factor`` × the limit, and the felt spring torque away from its τ_r."""
    n = torque.shape[0]
    for j in range(n):
        limit = g[_G_TORQUE_LIMIT, j]
        ratio = abs(torque[j]) / limit
        if ratio > g[_G_COMMAND_FACTOR, 0]:
            mem[_CMD_OVER, j] += 1.0
        else:
            mem[_CMD_OVER, j] = 0.0
        if mem[_CMD_OVER, j] >= g[_G_COMMAND_CYCLES, 0]:
            _stop(sc, rep, ev, _K_COMMAND, j, _T_COMMAND, 0, ratio)
            mem[_CMD_OVER, j] = 0.0
    if not has_assist:
        return
    for j in range(n):
        error = abs(spring[j] - assist[j])
        if not math.isfinite(assist[j]):
            mem[_TRACK_OVER, j] = 0.0
            continue
        if error > g[_G_TRACKING_BOUND, j]:
            mem[_TRACK_OVER, j] += 1.0
        else:
            mem[_TRACK_OVER, j] = 0.0
        if mem[_TRACK_OVER, j] >= g[_G_TRACKING_CYCLES, 0]:
            _stop(sc, rep, ev, _K_TRACKING, j, _T_TRACKING, 0, error)
            mem[_TRACK_OVER, j] = 0.0



@njit
def _windup(g, mem, sc, rep, ev, j, torque, o, limit):  # type: ignore[no-untyped-def]
    """Wind-up on joint ``j``: the controller's command ``torque[j]`` that the supervisor clips
    to ``o`` (its limit ``limit``) and that keeps growing."""
    if abs(torque[j] - o) > 1e-9 * limit:
        if mem[_WIND_COUNT, j] == 0.0:
            mem[_WIND_START, j] = abs(torque[j])
        mem[_WIND_COUNT, j] += 1.0
        grown = abs(torque[j]) - mem[_WIND_START, j]
        if mem[_WIND_COUNT, j] >= g[_G_WINDUP_CYCLES, 0] and \
                grown >= g[_G_WINDUP_GROWTH, 0] * limit:
            _stop(sc, rep, ev, _K_WINDUP, j, _T_WINDUP, 0, grown)
            mem[_WIND_COUNT, j] = 0.0
    else:
        mem[_WIND_COUNT, j] = 0.0
