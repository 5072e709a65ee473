"""The compiled empty loop (``sulpes.hw.floor.compiled_empty_loop``): the host's own timing
floor, with no Python in its cycles."""

from __future__ import annotations

import sys
import threading
import time

import numpy as np
import pytest

pytestmark = pytest.mark.skipif(not sys.platform.startswith("linux"),
                                reason="clock_nanosleep through libc: Linux")


def test_it_sleeps_to_absolute_deadlines_and_never_wakes_early() -> None:
    from sulpes.hw.floor import compiled_empty_loop

    compiled_empty_loop(1000.0, 0.005)  # compile outside the timed call
    start = time.perf_counter()
    run = compiled_empty_loop(100.0, 0.3)
    took = time.perf_counter() - start
    assert len(run.missed) == 30 and took >= 0.29
    finite = run.jitter[np.isfinite(run.jitter)]
    assert finite.size and np.all(finite >= 0.0)  # an absolute sleep ends at its deadline


def test_a_period_the_host_cannot_keep_is_counted_as_misses() -> None:
    """At 1 µs, every sleep that the kernel's timer slack ends late is a miss."""
    from sulpes.hw.floor import compiled_empty_loop, timing_figures

    run = compiled_empty_loop(1e6, 2e-3)
    figures = timing_figures(run.jitter, run.latency, run.missed, 3)
    assert figures["cycles"] == 2000 and figures["missed"] >= 10
    assert figures["longest_miss_run"] >= 1


def test_its_cycles_run_without_the_interpreter() -> None:
    """The kernel releases the GIL: Python keeps running beside it."""
    from sulpes.hw.floor import compiled_empty_loop

    compiled_empty_loop(1000.0, 0.005)
    worker = threading.Thread(target=compiled_empty_loop, args=(100.0, 0.4))
    count = 0
    worker.start()
    time.sleep(0.02)
    while worker.is_alive() and count < 10_000_000:
        count += 1
    worker.join()
    assert count > 10_000
