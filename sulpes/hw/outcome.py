"""How a real-time loop run ended, in figures and words: the timing summary of
``timing.json`` (:func:`timing_summary`), whether it held (:func:`loop_held`), the
controller's state at the end (:func:`controller_state`), and the one decision of the
run's status after the loop (:func:`decide`, the policy of :mod:`sulpes.hw.runtime`).

Re-exported by :mod:`sulpes.hw.runtime`.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from sulpes.hw.floor import percentiles, timing_figures
from sulpes.hw.loop_types import _STOP_KIND, _STOPPED_BY, LoopRun
from sulpes.safety.supervisor import NORMAL, STOPPED

__all__ = ["timing_summary", "loop_held", "controller_state", "decide"]

def timing_summary(run: LoopRun, bins: int = 40) -> dict[str, Any]:
    """The ``timing.json`` document: rate, cycles, misses, latency and jitter percentiles
    [µs] and their histograms (bin edges in µs, counts)."""
    count = run.cycles_run
    latency_us = run.latency[:count] * 1e6
    jitter_us = run.jitter[:count] * 1e6

    def histogram(values: np.ndarray) -> dict[str, list[float]]:
        finite = values[np.isfinite(values)]
        if finite.size == 0:
            return {"edges_us": [], "counts": []}
        counts, edges = np.histogram(finite, bins=bins)
        return {"edges_us": [float(e) for e in edges], "counts": [int(c) for c in counts]}

    p = run.params
    figures = timing_figures(run.jitter[:count], run.latency[:count], run.missed[:count],
                             p.miss_limit)
    floor: dict[str, Any] | None = None
    versus: dict[str, Any] | None = None
    if run.floor is not None:
        fl = run.floor
        floor = {"duration_s": len(fl.missed) / fl.rate_hz,
                 **timing_figures(fl.jitter, fl.latency, fl.missed, fl.miss_limit),
                 "histogram": {"latency": histogram(fl.latency * 1e6),
                               "jitter": histogram(fl.jitter * 1e6)}}
        if count and floor["cycles"]:
            extra = figures["missed_per_10k"] - floor["missed_per_10k"]
            versus = {"extra_missed_per_10k": extra,
                      "within_1_per_10k": bool(extra <= 1.0),
                      "extra_latency_p99_us": _difference(figures["latency_us"]["p99"],
                                                          floor["latency_us"]["p99"])}
    summary = {
        "rate_hz": p.rate_hz,
        "period_us": p.period * 1e6,
        "cycles": count,
        "cycles_planned": p.cycles,
        "missed": run.missed_count,
        "missed_per_10k": figures["missed_per_10k"],
        "longest_miss_run": figures["longest_miss_run"],
        "miss_runs_at_limit": figures["miss_runs_at_limit"],
        "controller_ran": int(np.sum(run.ran[:count])),
        "latency_us": figures["latency_us"],
        "jitter_us": figures["jitter_us"],
        "busy_us": percentiles(run.busy[:count] * 1e6),
        "watchdog_wakes": run.watchdog_wakes,
        "histogram": {"latency": histogram(latency_us), "jitter": histogram(jitter_us)},
        "floor": floor,
        "versus_floor": versus,
        "status": run.status,
        "reason": run.reason,
        "stop": run.stop,
        "loop_end": {"status": run.loop_status, "reason": run.loop_reason,
                     "t_s": _finite_or_none(run.stop_time)},
        "assist_held_s": run.assist_held_s,
        "supervisor": _supervisor_summary(run),
        "controller": controller_state(run),
        "scheduler": run.scheduler,
        "spin_us": p.spin * 1e6,
        "python_threads": run.threads,
    }
    summary["held"] = loop_held(summary)
    return summary


def _difference(a: float | None, b: float | None) -> float | None:
    return None if a is None or b is None else a - b


def loop_held(timing: dict[str, Any]) -> bool:
    """Whether a run (its ``timing.json`` document) held: it completed every planned cycle
    with no protective stop, no drive fault and no error, and the assist was never held at
    zero.  A document that lacks any of the keys this needs did not prove it: False."""
    try:
        return bool(timing["status"] == "completed"
                    and timing["loop_end"]["status"] == "completed"
                    and timing["stop"] is None
                    and timing["cycles"] == timing["cycles_planned"]
                    and timing["assist_held_s"] == 0)
    except (KeyError, TypeError):
        return False


def _finite_or_none(value: float) -> float | None:
    return float(value) if math.isfinite(value) else None


def _supervisor_summary(run: LoopRun) -> dict[str, Any] | None:
    if run.supervisor_state is None:
        return None
    ran = run.supervisor_state[:run.cycles_run]
    ran = ran[ran >= 0]
    names = ("normal", "stopping", "stopped")
    kinds = [e["kind"] for e in run.supervisor_events]
    return {"state_at_end": names[int(ran[-1])] if ran.size else None,
            "stops": kinds.count("stop"), "resets": kinds.count("reset"),
            "events": len(kinds)}


def controller_state(run: LoopRun) -> dict[str, Any]:
    """The controller at the end of the run: whether it ran, its last command, and what it
    reports of its constraints (the funnel ratio from ``z1``, ``mu_zl``, ``mu_zu``; its
    cumulative ``guard_events``), over the cycles where it ran."""
    rows = np.nonzero(run.ran[:run.cycles_run])[0]
    state: dict[str, Any] = {"name": run.controller_name, "ran": bool(rows.size),
                             "cycles_ran": int(rows.size)}
    if not rows.size:
        state.update(last_command=None, last_command_finite=None, nonfinite_commands=0)
        return state
    commands = run.command[rows]
    last = commands[-1]
    finite = np.all(np.isfinite(commands), axis=1)
    state.update(last_command=[_finite_or_none(float(v)) for v in last],
                 last_command_finite=bool(finite[-1]),
                 nonfinite_commands=int(np.sum(~finite)))
    d = run.diagnostics
    if all(key in d for key in ("z1", "mu_zl", "mu_zu")) \
            and d["z1"].ndim == 2 and d["z1"].shape == d["mu_zl"].shape == d["mu_zu"].shape:
        z1, lower, upper = d["z1"][rows], d["mu_zl"][rows], d["mu_zu"][rows]
        with np.errstate(divide="ignore", invalid="ignore"):
            ratio = np.where(z1 >= 0, z1 / upper, -z1 / lower)
        outside = np.nonzero(np.any(ratio >= 1, axis=1))[0]

        def joints(values: np.ndarray) -> list[float | None]:
            return [_finite_or_none(float(v)) for v in values]

        peak = np.max(np.where(np.isnan(ratio), -np.inf, ratio), axis=0)
        state["funnel"] = {
            "ratio_last": joints(ratio[-1]), "ratio_max": joints(peak),
            "first_exit_s": float(run.deadline[rows[outside[0]]]) if outside.size else None}
    if "guard_events" in d:
        last_guards = np.asarray(d["guard_events"][rows[-1]], dtype=float)
        state["guard_events"] = int(np.nansum(last_guards))
    return state


def _joint_label(joint: int | None, names: tuple[str, ...] | None) -> str:
    if joint is None:
        return ""
    if names is not None and 0 <= joint < len(names):
        return f"joint {joint + 1} ({names[joint]})"
    return f"joint {joint + 1}"


def _supervisor_stop(run: LoopRun, names: tuple[str, ...] | None) -> dict[str, Any] | None:
    """The supervisor's first protective stop, from its events and its state per cycle."""
    if run.supervisor_state is None:
        return None
    events = run.supervisor_events
    first = next((i for i, e in enumerate(events) if e["kind"] == "stop"), None)
    if first is None:
        return None
    cause = events[first - 1] if first > 0 and events[first - 1]["kind"] != "stop" \
        else events[first]
    states = run.supervisor_state[:run.cycles_run]
    stopped = np.nonzero((states != NORMAL) & (states >= 0))[0]
    t_stop = float(run.deadline[stopped[0]]) if stopped.size else float(events[first]["t"])
    zero = np.nonzero(states == STOPPED)[0]
    reset = next((float(e["t"]) for e in events[first:] if e["kind"] == "reset"), None)
    joint = cause["joint"]
    label = _joint_label(joint, names)
    where = f" on {label}" if label else ""
    return {"by": "supervisor", "kind": cause["kind"], "t_s": t_stop,
            "reason": f"{cause['kind']}{where}: {cause['reason']}",
            "joint": joint, "joint_name": names[joint] if names is not None and joint is not
            None and 0 <= joint < len(names) else None,
            "assist_zero_s": float(run.deadline[zero[0]]) if zero.size else None,
            "reset_s": reset}


def _decide(run: LoopRun, names: tuple[str, ...] | None) -> None:
    """Set the run's status, reason, first stop and the time without assist."""
    p = run.params
    period, cycles = p.period, p.cycles
    loop_status, loop_reason = run.loop_status, run.loop_reason
    stop = _supervisor_stop(run, names)
    ended_at = _finite_or_none(run.stop_time)
    if loop_status == "completed":
        status, reason = "completed", f"all {cycles} cycles"
        run.loop_reason = loop_reason = loop_reason or reason
    else:
        status, reason = loop_status, loop_reason
    if stop is not None:
        at = f" at {ended_at:.3f} s" if ended_at is not None else ""
        then = "" if loop_status == "completed" else (
            f"; then{at} the loop ended with {loop_status}: {loop_reason}")
        held = (f"; assist at zero from {stop['assist_zero_s']:.3f} s"
                if stop["assist_zero_s"] is not None else "")
        if stop["reset_s"] is not None:
            held += f"; reset at {stop['reset_s']:.3f} s"
        summary = f"{stop['reason']} (supervisor, at {stop['t_s']:.3f} s){held}{then}"
        if loop_status == "error":
            reason = f"{loop_reason}; before it, a protective stop: {summary}"
        else:
            status, reason = "protective_stop", summary
    elif loop_status != "completed":
        stop = {"by": _STOPPED_BY[loop_status], "kind": _STOP_KIND[loop_status],
                "t_s": ended_at, "reason": loop_reason}
    # Time with assist: the cycles before the loop's end in which no supervisor stop held.
    end = run.cycles_run
    if loop_status != "completed" and end > 0 and not run.ran[end - 1]:
        end -= 1  # the cycle that saw the stop did not run
    if run.supervisor_state is None:
        assisted = end
    else:
        states = run.supervisor_state[:end].astype(int)
        known = np.where(states >= 0, np.arange(end), -1)
        np.maximum.accumulate(known, out=known)  # the state a skipped cycle inherits
        filled = np.where(known >= 0, states[np.maximum(known, 0)], NORMAL)
        assisted = int(np.sum(filled == NORMAL))
    run.status, run.reason, run.stop = status, reason, stop
    run.assist_held_s = float(max(cycles - assisted, 0) * period)


decide = _decide
"""The status decision, for :class:`~sulpes.hw.runtime.RealTimeLoop`."""
