"""Process pools that a Ctrl-C stops at once: the studies' workers (``sulpes faults``,
``sulpes sweep``) ignore SIGINT, and the parent that catches it stops them."""

from __future__ import annotations

import signal
import time
from concurrent.futures import ProcessPoolExecutor

__all__ = ["ignore_sigint", "stop"]


def ignore_sigint() -> None:
    """A pool's initializer: Ctrl-C is the parent's to handle."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)


def stop(pool: ProcessPoolExecutor) -> None:
    """Stop ``pool`` now: cancel what has not started and terminate the workers (a pool shut
    down without waiting forgets its workers, which would then run their jobs to the end and
    keep the process from exiting)."""
    workers = list((getattr(pool, "_processes", None) or {}).values())
    pool.shutdown(wait=False, cancel_futures=True)
    # Let the pool's manager thread cancel the jobs that have not started before the workers
    # go: a manager that finds its workers gone first marks every job it still holds as
    # failed, and one that a caller's Ctrl-C already cancelled cannot be (CPython 3.11 then
    # prints a traceback from that thread).  It does so within milliseconds of the wake-up.
    deadline = time.monotonic() + 0.5
    while getattr(pool, "_cancel_pending_futures", False) and time.monotonic() < deadline:
        time.sleep(0.002)
    for process in workers:
        process.terminate()
