"""The first run after an install compiles on two cores: a second process compiles the kernels
that every run shares while this one compiles its controller.

On a cold numba cache a run of case 1 spends ~8 s compiling, one kernel after another: the
controller's law (UPPAC's ~3.5 s) when it is built, then, once the reference is solved, the
end-point kinematics (the compiled dynamics' check) and the compiled run, which first compiles
the loop's stages it calls (sense, actuate, the RK4 integration with the forward dynamics:
~3 s), and, after the run, the metrics' funnel and lens tables.  Those stages and tables are
the same for every controller and robot, so :func:`start` compiles them into numba's cache in
another interpreter (``python -m sulpes.commands.prewarm``: :func:`main`, in the order the run
needs them, with the types the run calls them with) while this process compiles the law; the
run then loads them from the cache.  For ``sulpes reproduce`` (three controllers, each a law
and a compiled run) it then compiles the paper's controllers in the other order from the
command's, so that the two processes meet in the middle.  The ``sulpes`` command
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
from typing import Any

__all__ = ["start", "stop"]

_running: subprocess.Popen[bytes] | None = None
"""The helper this process started (it starts no second one, running or not)."""


def start(command: str = "run") -> subprocess.Popen[bytes] | None:
    """Start the helper for ``command`` (``run`` or ``reproduce``: :func:`main`) where it
    helps (a cold cache, two cores or more, ``SULPES_PREWARM`` not ``0``, none started by this
    process before); returns it, or ``None``."""
    global _running
    from sulpes.jit_marker import compile_notice

    if os.environ.get("SULPES_PREWARM", "1") == "0" or (os.cpu_count() or 1) < 2:
        return None
    if _running is not None:
        return None
    if compile_notice() is None:
        return None
    try:
        _running = subprocess.Popen([sys.executable, "-m", "sulpes.commands.prewarm", command],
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


def main(argv: list[str] | None = None) -> int:
    """Compile into numba's cache what every run shares: its stages, with the types a run
    calls them with (:func:`sulpes.sim.runner.compile_stages`, in the order a run needs them),
    and the metrics' funnel and lens tables.  For ``reproduce`` (``argv``'s first word) then
    also the paper's controllers, each law and its compiled run, in the other order from the
    command's (it builds them in :data:`~sulpes.studies.scenarios.PAPER_CONTROLLERS`' order):
    each is compiled by whichever process comes to it first and loaded by the other."""
    import numpy as np

    from sulpes.controllers import Funnel, FunnelParams, Lens, LensParams
    from sulpes.sim.runner import compile_run, compile_stages

    command = (sys.argv[1:] if argv is None else argv)[:1]
    compile_stages()
    # the metrics' funnel and lens tables, through the calls the metrics make
    Funnel(FunnelParams(), 2).at(np.zeros(2))
    Lens(LensParams(), 2).true_bound(np.zeros((2, 2)))
    if command == ["reproduce"]:
        from sulpes.model.resources import shipped_urdf
        from sulpes.model.robot import load_robot
        from sulpes.studies.scenarios import PAPER_CONTROLLERS, case1, make_controller

        arm = load_robot(shipped_urdf())
        for name in PAPER_CONTROLLERS[::-1]:
            controller: Any = make_controller(case1(), name, arm.nq)  # compiles its law
            compile_run(controller.kernel, controller.kernel_args)
    return 0


if __name__ == "__main__":
    sys.exit(main())
