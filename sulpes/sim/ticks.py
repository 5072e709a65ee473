"""The compiled parts of one sample of the simulation loop (:mod:`sulpes.sim.loop`).

``sense`` finishes the last RK4 step and reads the sensors into the controller's I/O array;
``actuate`` saturates the command, logs the sample and prepares the first RK4 stage.  A *tick*
is ``sense``, a controller's kernel and ``actuate`` in one compiled call: the loop makes one
crossing from Python per sample for them instead of three.  The ticks call the same kernels the
controllers' ``step()`` calls; nothing of a law is written here.

One factory, :func:`make_tick`, builds the tick of any kernel, the paper's and a user's alike:
a closure over the kernel, compiled in each process on its first call (a few tens of
milliseconds: ``sense``, ``actuate`` and the kernel itself come from numba's disk cache), so a
tick never outlives the kernel it was built around.  The rows the ticks read and write are
named by layouts (:data:`LOG`, and the I/O rows of :mod:`sulpes.signals`).
"""

from __future__ import annotations

import inspect
import math
from typing import Any

from numba import njit as _numba_njit

from sulpes.controllers.layout import Layout
from sulpes.errors import ConfigError
from sulpes.jit import njit
from sulpes.model.patient import patient_law
from sulpes.model.plant_kernel import (
    C_BP,
    C_BS,
    C_KP,
    C_KS,
    C_LIMIT,
    STAGE,
    TAU_M,
    X_QL,
    X_QM,
    X_VL,
    X_VM,
    rk4_stage,
    spring_torque,
)
from sulpes.signals import (
    APPLIED,
    ASSIST_TORQUE,
    DDTHETA_D,
    DTHETA_D,
    DTHETA_L,
    DTHETA_M,
    IO_ROWS,
    MOTOR_TORQUE,
    SAMPLE_TIME,
    TAU_S,
    THETA_D,
    THETA_L,
    THETA_M,
)

__all__ = ["LOG", "LOG_SIGNALS", "MEASURED", "actuate", "make_tick", "sense", "tick_for"]


LOG_SIGNALS = ("theta_link", "dtheta_link", "theta_motor", "dtheta_motor", "meas_theta_link",
               "meas_dtheta_link", "meas_theta_motor", "meas_dtheta_motor",
               "meas_spring_torque", "theta_d", "dtheta_d", "ddtheta_d", "motor_torque_cmd",
               "motor_torque", "assist_torque_ref", "patient_torque", "drive_command")
"""Rows of the loop's log array (what :func:`sense` and :func:`actuate` write), then one row
per controller diagnostic."""
LOG = Layout("log", *LOG_SIGNALS)
_L, _LOG_ROWS = LOG.index, LOG.size
_PATIENT = Layout("patient grid", "theta_d", "dtheta_d", "tremor", "activity", "ddtheta_d")
"""The rows of :func:`sulpes.sim.loop.patient_grid` (see
:data:`sulpes.model.plant.PATIENT_ROWS`)."""
_P = _PATIENT.index
_NOISE = Layout("noise", "theta_link", "theta_motor", "dtheta_link", "dtheta_motor")
"""The rows of a sample's sensor noise, in the order :class:`sulpes.sim.loop.NoiseSource` draws."""
_N = _NOISE.index
MEASURED = TAU_S + 1
"""The I/O rows the sensors fill (θ_l, θ̇_l, θ_m, θ̇_m, τ_s), which the delay ring keeps."""

@njit(counted=False)
def sense(i, j, w, pat, noise, b, ring, lag, io, log, k, h, accel, t, period):  # type: ignore[no-untyped-def]
    """Finish the last RK4 step (if ``i`` > 0), log the true state at log row ``k`` (if
    ``k`` ≥ 0) and read the sensors into ``io``.

    ``noise[b]`` holds the (4, m) draws of this sample (θ_l, θ_m, θ̇_l, θ̇_m); ``ring`` keeps
    the last ``ring.shape[0]`` measurements (rows: the first :data:`MEASURED` I/O rows), and
    the one delivered is ``lag`` samples old (the first one while fewer exist); its time, ``t``
    [s] less its age in periods of ``period``, goes into the ``sample_time`` row.  The
    reference is sample ``j`` of the plant grid.
    """
    if i > 0:
        rk4_stage(STAGE[4], h, w, accel, pat, j)
    m = w.shape[1]
    c = pat.shape[2]
    slot = i % ring.shape[0]
    for col in range(m):
        ql, vl, qm, vm = w[X_QL, col], w[X_VL, col], w[X_QM, col], w[X_VM, col]
        if k >= 0:
            log[_L.theta_link, k, col], log[_L.dtheta_link, k, col] = ql, vl
            log[_L.theta_motor, k, col], log[_L.dtheta_motor, k, col] = qm, vm
        mql = ql + noise[b, _N.theta_link, col]
        mqm = qm + noise[b, _N.theta_motor, col]
        mvl = vl + noise[b, _N.dtheta_link, col]
        mvm = vm + noise[b, _N.dtheta_motor, col]
        ring[slot, THETA_L, col], ring[slot, DTHETA_L, col] = mql, mvl
        ring[slot, THETA_M, col], ring[slot, DTHETA_M, col] = mqm, mvm
        ring[slot, TAU_S, col] = spring_torque(w[C_KS, col], w[C_BS, col], mqm, mql, mvm, mvl)
    seen = max(i - lag, 0) % ring.shape[0]
    taken = t - min(i, lag) * period
    for col in range(m):
        for r in range(MEASURED):
            io[r, col] = ring[seen, r, col]
        io[SAMPLE_TIME, col] = taken
        pc = col % c
        io[THETA_D, col] = pat[_P.theta_d, 2 * j, pc]
        io[DTHETA_D, col] = pat[_P.dtheta_d, 2 * j, pc]
        io[DDTHETA_D, col] = pat[_P.ddtheta_d, 2 * j, pc]
        io[APPLIED, col] = w[TAU_M, col]


@njit(counted=False)
def actuate(k, j, w, io, drive, pat, log, h, accel):  # type: ignore[no-untyped-def]
    """Saturate ``drive`` into the plant, log the sample at row ``k`` (if ≥ 0) and prepare the
    first RK4 stage.  Returns False (and changes nothing) if ``drive`` is not finite."""
    m = w.shape[1]
    for col in range(m):
        if not math.isfinite(drive[col]):
            return False
    c = pat.shape[2]
    for col in range(m):
        w[TAU_M, col] = min(max(drive[col], -w[C_LIMIT, col]), w[C_LIMIT, col])
        if k >= 0:
            for r in range(MEASURED):
                log[_L.meas_theta_link + r, k, col] = io[r, col]
            log[_L.theta_d, k, col] = io[THETA_D, col]
            log[_L.dtheta_d, k, col] = io[DTHETA_D, col]
            log[_L.ddtheta_d, k, col] = io[DDTHETA_D, col]
            log[_L.motor_torque_cmd, k, col] = io[MOTOR_TORQUE, col]
            log[_L.motor_torque, k, col] = w[TAU_M, col]
            log[_L.assist_torque_ref, k, col] = io[ASSIST_TORQUE, col]
            pc = col % c
            log[_L.patient_torque, k, col] = patient_law(
                pat[_P.activity, 2 * j, pc], w[C_KP, col], w[C_BP, col], pat[_P.theta_d, 2 * j, pc],
                pat[_P.dtheta_d, 2 * j, pc], w[X_QL, col], w[X_VL, col], pat[_P.tremor, 2 * j, pc])
            log[_L.drive_command, k, col] = drive[col]
            for r in range(IO_ROWS, io.shape[0]):
                log[_LOG_ROWS + r - IO_ROWS, k, col] = io[r, col]
    rk4_stage(STAGE[0], h, w, accel, pat, 2 * j)
    return True


_TICKS: dict[Any, Any] = {}


def make_tick(kernel: Any, arity: int) -> Any:
    """A new compiled tick around ``kernel`` (a closure; compiled in this process on its first
    call, not cached on disk): ``sense``, ``kernel(*kernel_args, io, t, period)``, ``actuate``.

    Raises:
        ConfigError: ``kernel`` does not take ``arity`` arguments before ``(io, t, dt)``.
    """
    python = getattr(kernel, "py_func", kernel)
    try:
        count = len(inspect.signature(python).parameters)
    except (TypeError, ValueError):
        count = None
    if count is not None and count != arity + 3:
        raise ConfigError("controller.kernel", getattr(python, "__name__", kernel),
                          f"takes {count} arguments, but its controller passes {arity} "
                          "kernel_args and the loop adds (io, t, dt)",
                          "Make kernel_args match the kernel's signature "
                          "kernel(*kernel_args, io, t, dt).")

    def tick(i, j, b, k, w, pat, noise, ring, lag, io, log, h, accel, t, period, *kernel_args):  # type: ignore[no-untyped-def]
        sense(i, j, w, pat, noise, b, ring, lag, io, log, k, h, accel, t, period)
        kernel(*kernel_args, io, t, period)
        return actuate(k, j, w, io, io[MOTOR_TORQUE], pat, log, h, accel)

    return _numba_njit(tick)


def tick_for(kernel: Any, arity: int) -> Any:
    """``sense``, the controller's kernel and ``actuate`` as one compiled call.

    The loop's steps 1, 3 and 4 without optional stages are ``sense(...)``,
    ``kernel(*kernel_args, io, t, period)`` and ``actuate(...)``; calling them from Python costs
    three argument conversions per sample, which on a 2-DOF arm is as much as the law itself.
    This builds that call once per kernel and process (:func:`make_tick`) and keeps it, so the
    loop runs the controller's own kernel with one crossing.  Returns the function
    ``tick(i, j, b, k, w, pat, noise, ring, lag, io, log, h, accel, t, period, *kernel_args)
    -> bool`` (False: the command was not finite and nothing was applied); compiled code may
    call it too, with ``*kernel_args`` a tuple.
    """
    key = (kernel, arity)
    if key not in _TICKS:
        _TICKS[key] = make_tick(kernel, arity)
    return _TICKS[key]
