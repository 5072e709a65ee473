"""The machine's timing floor: the loop's own wait with no work at all.

:func:`wait_until` is the one wait of the hardware loop (sleep, then an active wait on the
clock for the last ``spin`` seconds); :func:`empty_loop` runs it with nothing in the cycle,
with the loop's own missed-deadline rules, and :func:`timing_figures` states the figures of
either (misses, the longest run of misses, latency and jitter percentiles) the same way.
:class:`~sulpes.hw.runtime.RealTimeLoop` measures this floor just before every run, so that a
run's misses are read against what the machine gave an empty loop at that moment.

``python -m sulpes.hw.floor --rate 1000 --duration 10 [--realtime 50] [--compiled]`` prints the
floor alone; ``--compiled`` runs :func:`compiled_empty_loop`, the same loop with no Python in
its cycles, which tells the host's misses from the interpreter's.
A backend cannot do better than this; on a shared machine it is set by the other processes and
by the hypervisor, not by sulpes.  A benchmark that prints figures, not a test.
"""

from __future__ import annotations

import argparse
import ctypes
import ctypes.util
import json
import math
import os
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

__all__ = ["FloorRun", "compiled_empty_loop", "empty_loop", "floor", "miss_runs", "percentiles",
           "set_timer_slack", "timing_figures", "wait_until"]

_PR_SET_TIMERSLACK = 29
_PR_GET_TIMERSLACK = 30


def wait_until(deadline: float, spin: float, clock: Callable[[], float] = time.perf_counter
               ) -> float:
    """Sleep until ``spin`` seconds before ``deadline``, then wait actively on ``clock`` until
    it passes; returns the clock at wake-up.  The OS sleep overshoots by its timer slack and
    the scheduler's wake-up latency: the active wait absorbs up to ``spin`` of that."""
    ahead = deadline - clock() - spin
    if ahead > 0:
        time.sleep(ahead)
    now = clock()
    while now < deadline:
        now = clock()
    return now


def set_timer_slack(nanoseconds: int) -> int | None:
    """Set this thread's timer slack (``prctl(PR_SET_TIMERSLACK)``; Linux' default is 50 µs,
    by which every sleep may overshoot); returns the previous value, or None where the call is
    not available (not Linux) or refused.  0 restores the thread's default."""
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
        before = int(libc.prctl(_PR_GET_TIMERSLACK, 0, 0, 0, 0))
        if before < 0 or libc.prctl(_PR_SET_TIMERSLACK, int(nanoseconds), 0, 0, 0) != 0:
            return None
        return before
    except (OSError, AttributeError):
        return None


@dataclass
class FloorRun:
    """An empty loop's record, one entry per cycle, with the loop's rules: a wake-up a whole
    period late skips the cycle (a miss; its jitter and latency are NaN, as in the loop)."""

    rate_hz: float
    spin: float
    miss_limit: int
    jitter: np.ndarray
    """Wake-up minus deadline [s]."""
    latency: np.ndarray
    """Wake-up to the end of the (empty) cycle [s]."""
    missed: np.ndarray
    """Whether the cycle missed its deadline, bool."""


def empty_loop(rate_hz: float, duration: float, *, spin: float = 250e-6, miss_limit: int = 3,
               clock: Callable[[], float] = time.perf_counter, start_delay: float = 5e-3
               ) -> FloorRun:
    """The loop's wait and its missed-deadline rules with nothing in the cycle: no drive, no
    controller, no watchdog.  The caller sets the scheduler, the timer slack and the collector
    as the run will have them."""
    period = 1.0 / rate_hz
    cycles = max(round(duration * rate_hz), 1)
    jitter = np.full(cycles, np.nan)
    latency = np.full(cycles, np.nan)
    missed = np.zeros(cycles, dtype=bool)
    t0 = clock() + start_delay
    for k in range(cycles):
        deadline = t0 + k * period
        wake = wait_until(deadline, spin, clock)
        if wake - deadline >= period:
            missed[k] = True
            continue
        done = clock()
        jitter[k] = wake - deadline
        latency[k] = done - wake
        if done > deadline + period:
            missed[k] = True
    return FloorRun(rate_hz, spin, miss_limit, jitter, latency, missed)


def compiled_empty_loop(rate_hz: float, duration: float, *, miss_limit: int = 3,
                        start_delay: float = 5e-3) -> FloorRun:
    """The empty loop compiled, with no Python at all in its cycles: one numba kernel, run
    with the GIL released, that sleeps to each absolute deadline with ``clock_nanosleep``
    (``CLOCK_MONOTONIC``, ``TIMER_ABSTIME``) and reads the clock on waking.  The same
    deadlines and miss rule as :func:`empty_loop` (no active wait: the kernel's sleep is the
    wait).  What it misses is the host's: the kernel, the hypervisor and the other processes,
    not the interpreter.  Linux only (``libc``'s ``clock_nanosleep``); compiled
    (a kernel that calls ``ctypes`` cannot use numba's disk cache) once per process, about a second.

    Raises:
        HardwareError: The C library or its clock functions are not available here.
    """
    kernel = _compiled_kernel()
    period_ns = max(round(1e9 / rate_hz), 1)
    cycles = max(round(duration * rate_hz), 1)
    late = np.zeros(cycles, dtype=np.int64)
    kernel(period_ns, 4, round(1e6), np.zeros(4, dtype=np.int64))  # warmed on 4 short cycles
    kernel(period_ns, cycles, round(start_delay * 1e9), late)
    period = period_ns * 1e-9
    jitter = late * 1e-9
    missed = jitter >= period
    jitter = np.where(missed, np.nan, jitter)
    latency = np.where(missed, np.nan, 0.0)
    return FloorRun(rate_hz, 0.0, miss_limit, jitter, latency, missed)


_KERNEL: list[Any] = []


def _compiled_kernel() -> Any:
    """The compiled empty loop's kernel (built once per process)."""
    if _KERNEL:
        return _KERNEL[0]
    from numba import njit as numba_njit

    from sulpes.errors import HardwareError

    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
        sleep, gettime = libc.clock_nanosleep, libc.clock_gettime
    except (OSError, AttributeError) as err:
        raise HardwareError(f"the compiled floor needs libc's clock_nanosleep and "
                            f"clock_gettime (Linux): {err}") from err
    sleep.argtypes = [ctypes.c_int, ctypes.c_int, ctypes.c_void_p, ctypes.c_void_p]
    sleep.restype = ctypes.c_int
    gettime.argtypes = [ctypes.c_int, ctypes.c_void_p]
    gettime.restype = ctypes.c_int
    monotonic = int(getattr(time, "CLOCK_MONOTONIC", 1))
    absolute = 1  # TIMER_ABSTIME

    def loop(period_ns, cycles, start_ns, late):  # type: ignore[no-untyped-def]
        spec = np.zeros(2, np.int64)   # struct timespec: tv_sec, tv_nsec (64-bit Linux)
        now = np.zeros(2, np.int64)
        gettime(monotonic, now.ctypes.data)
        deadline = now[0] * 1_000_000_000 + now[1] + start_ns
        for k in range(cycles):
            spec[0] = deadline // 1_000_000_000
            spec[1] = deadline % 1_000_000_000
            while sleep(monotonic, absolute, spec.ctypes.data, 0) == 4:  # EINTR: a signal
                pass
            gettime(monotonic, now.ctypes.data)
            late[k] = now[0] * 1_000_000_000 + now[1] - deadline
            deadline += period_ns
        return 0

    _KERNEL.append(numba_njit(nogil=True, cache=False)(loop))
    return _KERNEL[0]


def percentiles(values: np.ndarray) -> dict[str, float | None]:
    """p50, p99 and max of the finite entries of ``values`` (None where there are none)."""
    finite = values[np.isfinite(values)]
    if finite.size == 0:
        return {"p50": None, "p99": None, "max": None}
    return {"p50": float(np.percentile(finite, 50)), "p99": float(np.percentile(finite, 99)),
            "max": float(np.max(finite))}


def miss_runs(missed: np.ndarray) -> np.ndarray:
    """Lengths of the runs of consecutive misses."""
    if not missed.any():
        return np.zeros(0, dtype=int)
    edges = np.diff(np.concatenate([[0], missed.astype(np.int8), [0]]))
    return np.nonzero(edges == -1)[0] - np.nonzero(edges == 1)[0]


def timing_figures(jitter: np.ndarray, latency: np.ndarray, missed: np.ndarray,
                   miss_limit: int) -> dict[str, Any]:
    """Cycles, misses (and per 10⁴), the longest run of misses in a row, how many runs reached
    ``miss_limit`` (each one a protective stop of the loop), and the latency and jitter
    percentiles [µs] of a record (a run's cycles, or an empty loop's)."""
    count = len(missed)
    runs = miss_runs(np.asarray(missed, dtype=bool))
    misses = int(np.sum(missed))
    return {"cycles": count, "missed": misses,
            "missed_per_10k": 1e4 * misses / count if count else None,
            "longest_miss_run": int(runs.max()) if runs.size else 0,
            "miss_runs_at_limit": int(np.sum(runs >= miss_limit)),
            "latency_us": percentiles(np.asarray(latency) * 1e6),
            "jitter_us": percentiles(np.asarray(jitter) * 1e6)}


def enter_realtime(priority: int) -> tuple[str, Callable[[], None]]:
    """Switch this thread to SCHED_FIFO ``priority``; returns a label and the undo."""
    if priority == 0 or not hasattr(os, "sched_setscheduler"):
        return "normal", lambda: None
    try:
        before = os.sched_getscheduler(0), os.sched_getparam(0)
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except OSError as err:
        return f"normal (SCHED_FIFO refused: {err.strerror})", lambda: None

    def undo() -> None:
        os.sched_setscheduler(0, before[0], before[1])

    return f"SCHED_FIFO {priority}", undo


def floor(rate_hz: float, duration: float, *, spin: float = 250e-6, realtime: int = 0,
          miss_limit: int = 3, compiled: bool = False) -> dict[str, Any]:
    """The figures of an empty loop (:func:`timing_figures`), under ``realtime`` (SCHED_FIFO
    priority, 0: the normal scheduler), with the loop's timer slack; ``compiled``: the
    compiled empty loop (:func:`compiled_empty_loop`), the host's own floor."""
    if not (math.isfinite(rate_hz) and rate_hz > 0 and math.isfinite(duration) and duration > 0):
        from sulpes.errors import ConfigError

        raise ConfigError("floor", (rate_hz, duration), "rate and duration must be > 0")
    scheduler, restore = enter_realtime(realtime)
    slack = set_timer_slack(1)
    try:
        run = (compiled_empty_loop(rate_hz, duration, miss_limit=miss_limit) if compiled
               else empty_loop(rate_hz, duration, spin=spin, miss_limit=miss_limit))
    finally:
        if slack is not None:
            set_timer_slack(slack)
        restore()
    return {"rate_hz": rate_hz, "scheduler": scheduler,
            "loop": "compiled (no Python in the cycle)" if compiled else "python",
            **timing_figures(run.jitter, run.latency, run.missed, miss_limit),
            "load_average": [round(x, 2) for x in os.getloadavg()]}


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m sulpes.hw.floor", description=__doc__)
    parser.add_argument("--rate", type=float, default=1000.0)
    parser.add_argument("--duration", type=float, default=10.0)
    parser.add_argument("--realtime", type=int, default=0)
    parser.add_argument("--spin", type=float, default=250e-6, help="active wait [s]")
    parser.add_argument("--compiled", action="store_true",
                        help="the loop compiled, no Python in its cycles: the host's floor")
    args = parser.parse_args(argv)
    print(json.dumps(floor(args.rate, args.duration, spin=args.spin, realtime=args.realtime,
                           compiled=args.compiled), indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
