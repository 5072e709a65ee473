"""The controller interface.

A controller turns a :class:`~sulpes.signals.Measurement` and a :class:`~sulpes.signals.Reference`
into a :class:`~sulpes.signals.Command`, once per control period.  It never sees the plant, the
robot model or Pinocchio: that is what lets the same object drive a simulation, a wrong URDF or
real hardware.  ``tests/test_architecture.py`` enforces it.
"""

from __future__ import annotations

import dataclasses
import math
from abc import ABC, ABCMeta, abstractmethod
from typing import Any

import numpy as np

from sulpes.controllers.layout import Layout, per_joint
from sulpes.errors import ConfigError
from sulpes.jit import njit
from sulpes.signals import (
    APPLIED,
    ASSIST_TORQUE,
    DDTHETA_D,
    DTHETA_D,
    DTHETA_L,
    DTHETA_M,
    IO_ROWS,
    IO_SIGNALS,
    MOTOR_TORQUE,
    SAMPLE_TIME,
    TAU_S,
    THETA_D,
    THETA_L,
    THETA_M,
    Command,
    Measurement,
    Reference,
)

__all__ = ["Controller", "GUARD_ROWS", "GUARD_VALUE", "KernelController", "SCRATCH",
           "UndeclaredRowError", "check_guard_rows", "guarded_io", "io_layout", "jsonable",
           "per_joint"]

SCRATCH = "scratch"
"""The :attr:`KernelController.joint_axes` entry of a kernel argument that is scratch: room the
kernel overwrites before it reads, no state.  A batch gives its kernel a fresh one of the same
shape, and runs whose scratch holds different numbers still share a batch."""


class Controller(ABC):
    """Base class: ``reset()`` then ``step(measurement, reference, dt)`` once per period.

    A controller written in plain Python implements :meth:`reset` and :meth:`step` and runs in
    :func:`~sulpes.simulate` as it is.  A compiled one derives from :class:`KernelController`.
    """

    name: str = "controller"
    diagnostic_names: tuple[str, ...] = ()
    """Names of the diagnostic rows that :meth:`compute` writes after the I/O rows; a plain
    controller returns its diagnostics from :meth:`compute` instead."""

    def compute(self, io: np.ndarray, t: float, dt: float) -> dict[str, Any] | None:
        """One period on the loop's I/O array (rows :data:`~sulpes.signals.IO_SIGNALS`).

        Reads the measurement and reference rows and writes the ``motor_torque`` and
        ``assist_torque_ref`` rows.  This default wraps :meth:`step` (so a plain controller
        needs nothing more) and returns the command's diagnostics; a
        :class:`KernelController` writes its diagnostics as rows and returns ``None``.
        """
        measurement = Measurement.of_io(io, t)
        reference = Reference(t=t, theta=io[THETA_D].copy(), dtheta=io[DTHETA_D].copy(),
                              ddtheta=io[DDTHETA_D].copy())
        command = self.step(measurement, reference, dt)
        io[MOTOR_TORQUE] = command.motor_torque
        io[ASSIST_TORQUE] = (math.nan if command.assist_torque_ref is None
                             else command.assist_torque_ref)
        return command.diagnostics

    @abstractmethod
    def reset(self) -> None:
        """Forget all internal state; the next :meth:`step` is the first of a run."""

    @abstractmethod
    def step(self, measurement: Measurement, reference: Reference, dt: float) -> Command:
        """Compute the motor torque for the coming period of length ``dt`` [s]."""

    def parameters(self) -> dict[str, Any]:
        """The controller's parameters (its ``params`` dataclass), JSON-friendly, for metadata."""
        params = getattr(self, "params", None)
        if dataclasses.is_dataclass(params) and not isinstance(params, type):
            return {k: jsonable(v) for k, v in dataclasses.asdict(params).items()}
        return {}


def jsonable(value: Any) -> Any:
    """``value`` with arrays and tuples turned into lists, recursively."""
    if isinstance(value, dict):
        return {str(k): jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [jsonable(v) for v in value]
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    return value


def io_layout(name: str, diagnostics: tuple[str, ...]) -> Layout:
    """The rows of a kernel's I/O array: :data:`~sulpes.signals.IO_SIGNALS`, then one row per
    name of ``diagnostics`` (a controller's :attr:`~Controller.diagnostic_names`)."""
    return Layout(f"{name} io", *IO_SIGNALS, *diagnostics)


GUARD_ROWS = 4
"""Rows past the declared ones that :class:`KernelController` probes (and that a loop may
allocate) to catch a kernel writing a row it did not declare."""
GUARD_VALUE = -1.2345678910111213e300
"""What the guard rows hold; a kernel never writes exactly this."""


class UndeclaredRowError(ConfigError):
    """A compiled controller's kernel writes an I/O row past the ones it declares (the I/O
    rows and its :attr:`~Controller.diagnostic_names`)."""


def guarded_io(rows: int, m: int) -> tuple[np.ndarray, np.ndarray]:
    """``(buffer, io)``: a zero I/O array ``io`` of ``rows`` rows and ``m`` columns that is the
    start of ``buffer``, whose last :data:`GUARD_ROWS` rows hold :data:`GUARD_VALUE`.

    The ``assist_torque_ref`` row starts NaN: a compiled controller that writes no τ_r reports
    none, as a plain one whose command has ``assist_torque_ref=None`` does (not a τ_r of 0).

    ``io`` is C-contiguous, so a kernel compiled for a plain array takes it as it is; a row
    written past its end lands in the guard rows (:func:`check_guard_rows` finds it) instead of
    in memory that belongs to something else.
    """
    buffer = np.full((rows + GUARD_ROWS, m), GUARD_VALUE)
    io = buffer[:rows]
    io[:] = 0.0
    io[ASSIST_TORQUE] = math.nan
    return buffer, io


def check_guard_rows(buffer: np.ndarray, rows: int, controller: Controller) -> None:
    """Raise :class:`UndeclaredRowError` if ``controller``'s kernel wrote a guard row of
    ``buffer`` (from :func:`guarded_io` with ``rows`` declared rows)."""
    written = np.flatnonzero((buffer[rows:] != GUARD_VALUE).any(axis=1))
    if not written.size:
        return
    row = rows + int(written[0])
    kernel = getattr(controller, "kernel", None)
    raise UndeclaredRowError(
        f"{controller.name}.diagnostic_names", tuple(controller.diagnostic_names),
        f"its kernel {getattr(kernel, '__name__', kernel)!r} writes I/O row {row}, but "
        f"declares {rows} rows ({IO_ROWS} I/O rows and {rows - IO_ROWS} diagnostics, the "
        f"last row {rows - 1})",
        f"Declare every diagnostic the kernel writes in `diagnostic_names`, in row order "
        f"(row {IO_ROWS} is the first), or stop writing row {row}.")


@njit
def _fill_io(io, theta_l, dtheta_l, theta_m, dtheta_m, tau_s, theta_d, dtheta_d, ddtheta_d,  # type: ignore[no-untyped-def]
             applied):
    for i in range(io.shape[1]):
        io[THETA_L, i], io[DTHETA_L, i] = theta_l[i], dtheta_l[i]
        io[THETA_M, i], io[DTHETA_M, i] = theta_m[i], dtheta_m[i]
        io[TAU_S, i], io[THETA_D, i] = tau_s[i], theta_d[i]
        io[DTHETA_D, i], io[DDTHETA_D, i] = dtheta_d[i], ddtheta_d[i]
        io[APPLIED, i] = applied[i]


class _Probed(ABCMeta):
    """Checks a :class:`KernelController` once it is fully built (after the subclass's
    ``__init__`` has packed its :attr:`~KernelController.kernel_args`)."""

    def __call__(cls, *args: Any, **kwargs: Any) -> Any:
        controller = super().__call__(*args, **kwargs)
        controller.check_kernel()
        return controller


class KernelController(Controller, metaclass=_Probed):
    """A controller whose law is a compiled kernel (STYLE §15).

    A subclass validates its parameters, packs its gains and state into the arrays of
    :attr:`kernel_args` and names its kernel in :attr:`kernel`, with the signature
    ``kernel(*kernel_args, io, t, dt)``.  The simulation loop calls that kernel directly
    through :meth:`compute`; :meth:`step` is the same call behind the
    :class:`~sulpes.signals.Measurement` / :class:`~sulpes.signals.Command` interface.

    Its I/O array has the rows of :data:`~sulpes.signals.IO_SIGNALS` and then one row per
    name of :attr:`diagnostic_names`, in that order (:func:`io_layout` gives their constants);
    a kernel must write no other row.  Building a controller checks it (:meth:`check_kernel`).

    Args:
        n: Number of joints.
        diagnostics: Return the internal signals with each :meth:`step` command (the metrics
            need them; a hardware loop need not pay for copying them).

    Raises:
        UndeclaredRowError: The kernel writes a row past its declared ones.
    """

    kernel: Any
    kernel_args: tuple[np.ndarray, ...]
    batchable: bool = True
    """Whether runs of this class may share a batch (:func:`sulpes.sim.batch.batch_key`): its
    kernel treats every column as a joint of its own."""
    joint_axes: tuple[int | str | None, ...]
    """For each of :attr:`kernel_args`, its joint axis, ``None`` for an argument the joints
    share, or :data:`SCRATCH`; :func:`sulpes.sim.loop.stack_kernel_args` joins the runs of a
    batch along these."""

    def __init__(self, n: int, *, diagnostics: bool = True) -> None:
        self.n = n
        self.diagnostics = diagnostics
        self._io_buffer, self._io = guarded_io(self.io_rows, n)  # as check_kernel's
        self._no_feedback = np.full(n, math.nan)

    @property
    def io_rows(self) -> int:
        """Rows of this controller's I/O array: the I/O signals and its diagnostics."""
        return IO_ROWS + len(self.diagnostic_names)

    def check_kernel(self, dt: float = 1e-3) -> None:
        """Run the kernel on copies of its arguments for two samples of a joint set at rest
        near a plausible posture, on an I/O array with :data:`GUARD_ROWS` rows of
        :data:`GUARD_VALUE` past the declared ones; called once when the controller is built.

        Raises:
            UndeclaredRowError: The kernel wrote into a guard row.
        """
        rows = self.io_rows
        buffer, io = guarded_io(rows, self.n)
        args = tuple(np.array(a, copy=True) if isinstance(a, np.ndarray) else a
                     for a in self.kernel_args)
        for k, offset in enumerate((0.0, 1e-4)):
            io[:] = 0.0
            io[THETA_L] = io[THETA_M] = 0.2
            io[THETA_D] = 0.2 + offset
            io[APPLIED] = math.nan
            self.kernel(*args, io, k * dt, dt)
            check_guard_rows(buffer, rows, self)

    def compute(self, io: np.ndarray, t: float, dt: float) -> None:
        self.kernel(*self.kernel_args, io, t, dt)
        return None

    def step(self, measurement: Measurement, reference: Reference, dt: float) -> Command:
        io = self._io
        applied = measurement.applied_torque
        _fill_io(io, measurement.theta_link, measurement.dtheta_link, measurement.theta_motor,
                 measurement.dtheta_motor, measurement.spring_torque, reference.theta,
                 reference.dtheta, reference.ddtheta,
                 self._no_feedback if applied is None else np.asarray(applied, dtype=float))
        io[SAMPLE_TIME] = measurement.taken
        self.kernel(*self.kernel_args, io, measurement.t, dt)
        if not self.diagnostics:
            return Command(io[MOTOR_TORQUE].copy(), io[ASSIST_TORQUE].copy())
        rows = io[IO_ROWS:].copy()
        return Command(io[MOTOR_TORQUE].copy(), io[ASSIST_TORQUE].copy(),
                       dict(zip(self.diagnostic_names, rows, strict=True)))
