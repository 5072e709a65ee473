"""The first run after an install compiles on two cores: a second process compiles the kernels
that every run shares while this one compiles its controller.

On a cold numba cache a run of case 1 spends ~8 s compiling, one kernel after another: the
controller's law (UPPAC's ~2.8 s) when it is built, then the compiled run, which first compiles
the loop's stages it calls (sense, actuate, the RK4 integration with the forward dynamics:
~2.8 s) and, after the run, the end-point kinematics and the metrics' funnel and lens
tables.  Those stages are the same for every
controller and robot, so :func:`start` runs a two-sample PD run of the shipped arm in another
interpreter (``python -m sulpes.commands.prewarm``), which compiles them into numba's cache while
this process compiles the law; the run then loads them from the cache.  The ``sulpes`` command
(:mod:`sulpes.commands.launch`) starts it before it imports the package's heavy parts (numpy,
numba, Pinocchio: about a second), ``sulpes run`` itself where the command did not.

It is an optimisation only: the helper's output goes nowhere, a helper that fails or is late
leaves this process to compile what it needs itself (numba writes each cache file whole), and
:func:`stop` ends a helper that is still running when the command ends.  It starts only where
the cache is cold (:func:`sulpes.jit_marker.compile_notice`), on a machine with two cores or
more, not with ``SULPES_PREWARM=0``, and once per process.
"""

from __future__ import annotations

import contextlib
import os
import subprocess
import sys

__all__ = ["start", "stop"]

_running: subprocess.Popen[bytes] | None = None
"""The helper this process started (it starts no second one, running or not)."""


def start() -> subprocess.Popen[bytes] | None:
    """Start the helper where it helps (a cold cache, two cores or more, ``SULPES_PREWARM``
    not ``0``, none started by this process before); returns it, or ``None``."""
    global _running
    from sulpes.jit_marker import compile_notice

    if os.environ.get("SULPES_PREWARM", "1") == "0" or (os.cpu_count() or 1) < 2:
        return None
    if _running is not None:
        return None
    if compile_notice() is None:
        return None
    try:
        _running = subprocess.Popen([sys.executable, "-m", "sulpes.commands.prewarm"],
                                    stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                                    stderr=subprocess.DEVNULL)
    except OSError:
        return None  # no second interpreter: this process compiles everything, as it would
    return _running


def stop(helper: subprocess.Popen[bytes] | None, timeout: float = 2.0) -> None:
    """End ``helper`` if it still runs (it only fills the cache), and reap it."""
    if helper is None:
        return
    if helper.poll() is None:
        helper.terminate()
        try:
            helper.wait(timeout)
        except subprocess.TimeoutExpired:
            helper.kill()
            with contextlib.suppress(subprocess.TimeoutExpired):
                helper.wait(timeout)


def main() -> int:
    """Two samples of PD on the shipped arm, held at a posture (no inverse kinematics to
    solve first), and their metrics: the loop's stages, the plant's integration, the end-point
    kinematics and the metrics' funnel and lens tables compiled into numba's cache."""
    import numpy as np

    from sulpes.model.resources import shipped_urdf
    from sulpes.model.robot import load_robot
    from sulpes.sim.loop import simulate
    from sulpes.studies.metrics import compute_metrics
    from sulpes.studies.scenarios import case1, make_controller
    from sulpes.tasks import JointTrajectory

    arm = load_robot(shipped_urdf())
    scenario = case1(2e-4)
    times = np.arange(3) * scenario.dt
    posture = np.tile(0.5 * (arm.position_lower + arm.position_upper), (len(times), 1))
    still = np.zeros_like(posture)
    result = simulate(arm, make_controller(scenario, "pd", arm.nq), duration=scenario.duration,
                      plant_dt=scenario.dt,
                      trajectory=JointTrajectory(times, posture, still, still))
    compute_metrics(result, scenario)  # the funnel's and the lens's tables of metrics.json
    return 0


if __name__ == "__main__":
    sys.exit(main())
