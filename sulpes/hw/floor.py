"""The machine's timing floor: the loop's sleep-then-spin with no work at all.

``python -m sulpes.hw.floor --rate 1000 --duration 10 [--realtime 50]`` prints how late an
empty loop wakes (p50, p99, max) and how many wake-ups are a whole period late.  A backend
cannot do better than this; on a shared machine it is set by the other processes and by the
hypervisor, not by sulpes.  A benchmark that prints figures, not a test.
"""

from __future__ import annotations

import argparse
import json
import os
import time
from collections.abc import Sequence

import numpy as np

__all__ = ["floor"]


def floor(rate_hz: float, duration: float, *, spin: float = 150e-6, realtime: int = 0
          ) -> dict[str, object]:
    """Wake-up lateness of an empty loop with absolute deadlines [µs]."""
    period = 1.0 / rate_hz
    cycles = max(round(duration * rate_hz), 1)
    late = np.empty(cycles)
    scheduler = "normal"
    if realtime:
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(realtime))
            scheduler = f"SCHED_FIFO {realtime}"
        except (OSError, AttributeError) as err:
            scheduler = f"normal (SCHED_FIFO refused: {err})"
    t0 = time.perf_counter() + 0.01
    for k in range(cycles):
        deadline = t0 + k * period
        ahead = deadline - time.perf_counter() - spin
        if ahead > 0:
            time.sleep(ahead)
        while time.perf_counter() < deadline:
            pass
        late[k] = time.perf_counter() - deadline
    us = late * 1e6
    return {"rate_hz": rate_hz, "cycles": cycles, "scheduler": scheduler,
            "late_us": {"p50": float(np.percentile(us, 50)), "p99": float(np.percentile(us, 99)),
                        "max": float(us.max())},
            "whole_period_late": int(np.sum(late >= period)),
            "load_average": [round(x, 2) for x in os.getloadavg()]}


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m sulpes.hw.floor", description=__doc__)
    parser.add_argument("--rate", type=float, default=1000.0)
    parser.add_argument("--duration", type=float, default=10.0)
    parser.add_argument("--realtime", type=int, default=0)
    args = parser.parse_args(argv)
    print(json.dumps(floor(args.rate, args.duration, realtime=args.realtime), indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
