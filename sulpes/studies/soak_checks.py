"""What the soak (:mod:`sulpes.studies.soak`) measures and checks of each chunk: the process's
resident memory and the joint-reference cache's share of it (I6, measured), whether every
scheduled fault acted from its start by the injector's own record, whether the supervisor's
events agree with its state as the log recorded it, and strict-JSON records.
"""

from __future__ import annotations

import math
import os
import resource
from typing import Any

import numpy as np

from sulpes.safety.faults import Fault, FaultInjector
from sulpes.safety.supervisor import NORMAL

__all__ = ["events_match_the_log", "faults_acted", "ik_cache_mb", "memory_summary",
           "resident_mb", "strict"]


def strict(entry: dict[str, Any]) -> dict[str, Any]:
    """A record for strict JSON: a non-finite number (a fault's ``value = nan``) as its name,
    ``"nan"``, ``"inf"`` or ``"-inf"``."""
    return {k: repr(v) if isinstance(v, float) and not math.isfinite(v) else v
            for k, v in entry.items()}


def resident_mb() -> float:
    """The process's resident memory now [MB] (``/proc``; the peak where it has none)."""
    try:
        with open("/proc/self/statm") as statm:
            pages = int(statm.read().split()[1])
        return pages * os.sysconf("SC_PAGE_SIZE") / 1e6
    except (OSError, ValueError, IndexError):
        return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1e3


def ik_cache_mb() -> float:
    """The arrays the joint-reference cache holds now [MB] (each chunk's reference is solved
    at its own times and kept there, up to the cache's bound), or 0 without such a cache."""
    try:
        from sulpes.tasks import cache
    except ImportError:
        return 0.0
    return float(cache.info().bytes) / 1e6


def memory_summary(resident: list[float], cached: list[float]) -> dict[str, Any]:
    """I6 as measured: the resident memory after each chunk, the joint-reference cache's share
    of it (bounded by that cache's limit), and the largest growth of the rest from the end of
    the second chunk on (the first two include the loop's warm-up)."""
    rest = [r - c for r, c in zip(resident, cached, strict=True)]
    return {"resident_mb_after_chunk": resident, "ik_cache_mb_after_chunk": cached,
            "first_mb": resident[0] if resident else None,
            "last_mb": resident[-1] if resident else None,
            "growth_without_ik_cache_mb": (max(rest[2:]) - rest[1]) if len(rest) > 2
            else None}


def faults_acted(injector: FaultInjector, faults: list[Fault], end: float) -> bool:
    """Every fault of ``faults`` (those of one chunk, ending by ``end``) acted from its start
    sample on, by the injector's own record (:attr:`FaultInjector.acted`)."""
    for index, fault in enumerate(faults):
        if fault.start > end + 1e-9:
            continue
        record = injector.acted.get(index)
        if record is None or abs(record[0] - fault.start) > injector.dt * 0.5 + 1e-9:
            return False
    return True


def events_match_the_log(result: Any, events: list[Any], offset: float, chunk: float,
                          dt: float) -> bool:
    """The supervisor's events agree with its state as the log recorded it at every sample
    of one chunk: the logged state is stopped at each stop's sample and assisting at each
    reset's (unless a stop at the same instant follows it), and every change of the logged
    state has its event (a stop where it begins, a reset where it ends)."""
    state = np.asarray(result.diagnostics["supervisor_state"]) != NORMAL
    inside = [e for e in events if offset - 1e-9 <= e.t < offset + chunk - 1e-9]
    stops = {round((e.t - offset) / dt) for e in inside if e.kind == "stop"}
    resets = {round((e.t - offset) / dt) for e in inside if e.kind == "reset"}
    began = {int(k) for k in np.flatnonzero(state[1:] & ~state[:-1]) + 1}
    ended = {int(k) for k in np.flatnonzero(~state[1:] & state[:-1]) + 1}
    ok = began <= stops and ended <= resets
    ok &= all(k < len(state) and state[k] for k in stops)
    ok &= all(k < len(state) and (not state[k] or k in stops) for k in resets)
    return bool(ok)
