"""The compiled run: many control samples of the loop in one compiled call.

With the plant's forward dynamics compiled (:mod:`sulpes.model.dynamics`), nothing of a sample needs
Python: :func:`integrate` advances the plant over a control period (every RK4 stage of SPEC
eqs. (1)–(3), with the patient (5) and the end stops, and the compiled ABA), and the function
:func:`run_for` builds for a tick (:func:`sulpes.sim.ticks.tick_for`: sensing, the controller's
kernel, saturation and logging) runs a block of samples, tick then :func:`integrate`, in one
call.  :func:`sulpes.sim.loop.advance` calls it once per block of sensor noise (and per progress
report), so a 20 s run at 0.1 ms makes about a hundred crossings from Python instead of
a million.

The arithmetic is the loop's own: the same :func:`~sulpes.model.plant.rk4_stage`, the same tick, in
the same order; only ``pin.aba`` is replaced by :func:`~sulpes.model.native.forward_rows`, which
agrees with it to :data:`~sulpes.model.dynamics.AGREEMENT` (checked when the robot's dynamics are
built).  A run of a kernel compiled with ``sulpes.jit.njit(counted=False)`` (the paper's laws,
the trainer) is compiled without numba's reference counting, as its stages are
(:func:`counted`).
"""

from __future__ import annotations

import sys
import types
from collections.abc import Sequence
from typing import Any

from numba import njit as _numba_njit
from numba import typeof
from numba import types as nb

from sulpes.jit import module_stamp, njit
from sulpes.model.featherstone import frame_positions
from sulpes.model.native import forward_rows
from sulpes.model.plant_kernel import STAGE, TAU_LINK, XS_ROW, rk4_stage
from sulpes.signals import MOTOR_TORQUE
from sulpes.sim.ticks import actuate, sense

__all__ = ["RUN_SIGNATURE", "STAGE_SIGNATURES", "aba_columns", "compile_run", "compile_stages",
           "counted", "integrate", "kernel_copy", "run_for"]


@njit(counted=False)
def aba_columns(const, work, entry, w, accel, n, buf):  # type: ignore[no-untyped-def]
    """``accel`` ← the link acceleration of every run (``n`` columns each) of the work array
    ``w`` at its stage state (rows θ_l, θ̇_l of the stage and its link torque), by
    :func:`sulpes.model.native.forward_rows` (``entry``: the generated C ABA, or 0).  ``buf`` is
    (4, n) scratch."""
    for r in range(w.shape[1] // n):
        for j in range(n):
            col = r * n + j
            buf[0, j] = w[XS_ROW, col]
            buf[1, j] = w[XS_ROW + 1, col]
            buf[2, j] = w[TAU_LINK, col]
        forward_rows(const, work, entry, buf)
        for j in range(n):
            accel[r * n + j] = buf[3, j]


@njit(counted=False)
def integrate(substeps, j, h, w, pat, accel, const, work, entry, n, buf):  # type: ignore[no-untyped-def]
    """The plant over one control period: ``substeps`` RK4 steps of ``h`` [s] from plant
    step ``j``, the first one prepared by the tick (stage 1 ready in ``w``).

    Leaves the last step's fourth stage in ``accel``, for the next sample's sensing to finish
    (as :func:`sulpes.sim.loop.advance` does with ``pin.aba``)."""
    for sub in range(substeps):
        jj = 2 * (j + sub)
        if sub > 0:
            rk4_stage(STAGE[4], h, w, accel, pat, jj)
            rk4_stage(STAGE[0], h, w, accel, pat, jj)
        aba_columns(const, work, entry, w, accel, n, buf)
        rk4_stage(STAGE[1], h, w, accel, pat, jj + 1)
        aba_columns(const, work, entry, w, accel, n, buf)
        rk4_stage(STAGE[2], h, w, accel, pat, jj + 1)
        aba_columns(const, work, entry, w, accel, n, buf)
        rk4_stage(STAGE[3], h, w, accel, pat, jj + 2)
        aba_columns(const, work, entry, w, accel, n, buf)


def _run(i0, i1, first, substeps, period, log_every, noise, w, pat, ring, lag, io, log, h, accel,  # type: ignore[no-untyped-def]
         const, work, entry, n, buf, kernel_args):
    """The body of every compiled run (:func:`run_for`): per sample, the loop's tick (sense,
    the controller's kernel, actuate; :mod:`sulpes.sim.ticks`) and the plant's control period.
    ``_KERNEL`` is the controller's kernel, a global of each copy of this function."""
    for i in range(i0, i1):
        j = i * substeps
        k = i // log_every if i % log_every == 0 else -1
        t = (first + i) * period
        sense(i, j, w, pat, noise, i % noise.shape[0], ring, lag, io, log, k, h, accel, t,
              period)
        _KERNEL(*kernel_args, io, t, period)  # type: ignore[name-defined]  # noqa: F821
        if not actuate(k, j, w, io, io[MOTOR_TORQUE], pat, log, h, accel):
            return i
        integrate(substeps, j, h, w, pat, accel, const, work, entry, n, buf)
    return i1


_RUNS: dict[Any, Any] = {}


def run_for(kernel: Any) -> Any:
    """The compiled run of a controller's ``kernel`` (``kernel(*kernel_args, io, t, dt)``):
    ``run(i0, i1, first, substeps, period, log_every, noise, w, pat, ring, lag, io, log, h,
    accel, const, work, entry, n, buf, kernel_args) -> int`` advances samples ``i0`` … ``i1`` − 1
    (at times (``first`` + i) · period) and
    returns ``i1``, or the sample whose command was refused (not finite: nothing was applied,
    and the loop raises).  ``noise`` holds the noise block of these samples (sample ``i`` reads
    row ``i % len(noise)``).

    Each run is a copy of one function body whose global ``_KERNEL`` is the kernel.  A kernel
    defined at the top of a module of this package (the paper's controllers, the future work's
    laws) gets a run cached on disk like every kernel, named by the stamp of the kernel's
    module, so that a changed law is never loaded stale; any other (a user's compiled
    controller) gets one compiled once per process.
    """
    if kernel not in _RUNS:
        _RUNS[kernel] = kernel_copy(_run, kernel, "_run")
    return _RUNS[kernel]


def counted(kernel: Any) -> bool:
    """Whether a compiled run of ``kernel`` needs numba's reference counting: True unless the
    kernel itself was compiled without it (``sulpes.jit.njit(counted=False)``, as the paper's
    laws are), which promises that it allocates nothing.  A run compiled without it compiles
    what it calls without it too, so a kernel that allocates must keep it."""
    options = getattr(kernel, "targetoptions", None) or {}
    return bool(options.get("_nrt", True))


def kernel_copy(body: Any, kernel: Any, prefix: str) -> Any:
    """A compiled copy of ``body`` (a function that calls the global ``_KERNEL``) whose
    ``_KERNEL`` is ``kernel``: the compiled runs of :func:`run_for` and
    :func:`sulpes.sim.staged.staged_run_for`.

    A kernel defined at the top of a module of this package gets a copy cached on disk like
    every kernel, named ``prefix`` and the stamp of the kernel's module
    (:func:`sulpes.jit.module_stamp`; the copy carries the kernel's code), so that a changed
    law is never loaded stale; any other (a user's compiled controller) gets one compiled once
    per process.  The copy is compiled without numba's reference counting where the kernel
    is (:func:`counted`; see :func:`sulpes.jit.njit`), so ``body``'s other callees must
    allocate nothing.
    """
    func = getattr(kernel, "py_func", kernel)
    module = sys.modules.get(getattr(func, "__module__", None) or "", None)
    cached = (module is not None and getattr(module, func.__name__, None) is kernel
              and func.__module__.split(".")[0] == __name__.split(".")[0]
              and "<locals>" not in func.__qualname__)
    name = (f"{prefix}_of_{func.__module__.replace('.', '_')}_{func.__name__}_"
            f"{module_stamp(func.__code__.co_filename)[:12]}") if cached else prefix
    options: dict[str, Any] = {"cache": cached}
    if not counted(kernel):
        options["_nrt"] = False
        name += "_uncounted"
    copy = types.FunctionType(body.__code__, {**body.__globals__, "_KERNEL": kernel}, name)
    copy.__qualname__ = name
    copy.__doc__ = body.__doc__
    return _numba_njit(**options)(copy)


_I, _F = nb.int64, nb.float64
_A1, _A2, _A3 = nb.float64[::1], nb.float64[:, ::1], nb.float64[:, :, ::1]
STAGE_SIGNATURES: tuple[tuple[Any, tuple[Any, ...]], ...] = (
    (frame_positions, (_A2, _A2, _A2, _I, _A1, _A2)),
    (sense, (_I, _I, _A2, _A3, _A3, _I, _A3, _I, _A2, _A3, _I, _F, _A1, _F, _F)),
    (actuate, (_I, _I, _A2, _A2, _A1, _A3, _A3, _F, _A1)),
    (integrate, (_I, _I, _F, _A2, _A3, _A1, _A2, _A2, _I, _I, _A2)),
)
"""What every compiled run (:func:`run_for`) shares with every other, each with the argument
types it is called with, in the order a run needs them once its controller is built: the
end-point kinematics (:func:`sulpes.model.featherstone.frame_positions`, which the dynamics'
check and the log read), then the stages the compiled run calls.  A test runs a real run
after :func:`compile_stages` and checks that the run needed no other
(tests/test_compile_notice.py)."""


def compile_stages() -> None:
    """Compile (or load from numba's cache) :data:`STAGE_SIGNATURES`, in their order, with
    what the stages call (the RK4 stage, the patient, the end stops, the forward dynamics'
    call).

    The second-core helper of the first run after an install calls it
    (:mod:`sulpes.commands.prewarm`) while the run compiles its controller's law; the run
    then loads them from numba's cache."""
    for function, signature in STAGE_SIGNATURES:
        function.compile(signature)


RUN_SIGNATURE = (_I, _I, _I, _I, _F, _I, _A3, _A2, _A3, _A3, _I, _A2, _A3, _F, _A1, _A2, _A2,
                 _I, _I, _A2)
"""The argument types of a compiled run (:func:`run_for`) before its ``kernel_args``, as the
simulation loop passes them."""


def compile_run(kernel: Any, kernel_args: Sequence[Any]) -> None:
    """Compile (or load from numba's cache) the compiled run of ``kernel`` for arguments of
    the types of ``kernel_args`` (a controller's), as the simulation loop calls it."""
    run_for(kernel).compile((*RUN_SIGNATURE, typeof(tuple(kernel_args))))

