"""The controller interface.

A controller turns a :class:`~sulpes.signals.Measurement` and a :class:`~sulpes.signals.Reference`
into a :class:`~sulpes.signals.Command`, once per control period.  It never sees the plant, the
robot model or Pinocchio: that is what lets the same object drive a simulation, a wrong URDF or
real hardware.  ``tests/test_architecture.py`` enforces it.
"""

from __future__ import annotations

import dataclasses
import math
from abc import ABC, abstractmethod
from typing import Any

import numpy as np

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
    MOTOR_TORQUE,
    TAU_S,
    THETA_D,
    THETA_L,
    THETA_M,
    Command,
    Measurement,
    Reference,
)

__all__ = ["Controller", "KernelController", "jsonable", "per_joint"]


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
        applied = io[APPLIED]
        measurement = Measurement(
            t=t, theta_motor=io[THETA_M].copy(), dtheta_motor=io[DTHETA_M].copy(),
            theta_link=io[THETA_L].copy(), dtheta_link=io[DTHETA_L].copy(),
            spring_torque=io[TAU_S].copy(),
            applied_torque=None if np.isnan(applied).all() else applied.copy())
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


def per_joint(key: str, value: Any, n: int | None = None, *, positive: bool = False,
              nonnegative: bool = False) -> np.ndarray:
    """A per-joint gain as a float array, checked.

    Args:
        key: Name used in the error message.
        value: Scalar or sequence.
        n: Required length, if known (a scalar is then broadcast).
        positive: Require every entry > 0.
        nonnegative: Require every entry >= 0.

    Raises:
        ConfigError: Wrong shape, non-finite or out-of-range entries.
    """
    try:
        arr = np.array(value, dtype=float)
    except (TypeError, ValueError):
        raise ConfigError(key, value, "must be a number or a list of numbers") from None
    if arr.ndim == 0 and n is not None:
        arr = np.full(n, float(arr))
    if arr.ndim > 1 or (n is not None and arr.shape != (n,)):
        raise ConfigError(key, value, f"needs one entry per joint ({n})")
    if not np.all(np.isfinite(arr)):
        raise ConfigError(key, value, "must be finite")
    if positive and np.any(arr <= 0):
        raise ConfigError(key, value, "must be > 0")
    if nonnegative and np.any(arr < 0):
        raise ConfigError(key, value, "must be >= 0")
    return np.atleast_1d(arr)


@njit
def _fill_io(io, theta_l, dtheta_l, theta_m, dtheta_m, tau_s, theta_d, dtheta_d, ddtheta_d,  # type: ignore[no-untyped-def]
             applied):
    for i in range(io.shape[1]):
        io[0, i], io[1, i], io[2, i], io[3, i] = theta_l[i], dtheta_l[i], theta_m[i], dtheta_m[i]
        io[4, i], io[5, i], io[6, i], io[7, i] = tau_s[i], theta_d[i], dtheta_d[i], ddtheta_d[i]
        io[8, i] = applied[i]


class KernelController(Controller):
    """A controller whose law is a compiled kernel (STYLE §15).

    A subclass validates its parameters, packs its gains and state into the arrays of
    :attr:`kernel_args` and names its kernel in :attr:`kernel`, with the signature
    ``kernel(*kernel_args, io, t, dt)``.  The simulation loop calls that kernel directly
    through :meth:`compute`; :meth:`step` is the same call behind the
    :class:`~sulpes.signals.Measurement` / :class:`~sulpes.signals.Command` interface.

    Args:
        n: Number of joints.
        diagnostics: Return the internal signals with each :meth:`step` command (the metrics
            need them; a hardware loop need not pay for copying them).
    """

    kernel: Any
    kernel_args: tuple[np.ndarray, ...]
    joint_axes: tuple[int | None, ...]
    """For each of :attr:`kernel_args`, its joint axis, or ``None`` for an argument the joints
    share; :func:`sulpes.loop.stack_kernel_args` joins the runs of a batch along these."""

    def __init__(self, n: int, *, diagnostics: bool = True) -> None:
        self.n = n
        self.diagnostics = diagnostics
        self._io = np.zeros((IO_ROWS + len(self.diagnostic_names), n))
        self._no_feedback = np.full(n, math.nan)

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
        self.kernel(*self.kernel_args, io, measurement.t, dt)
        if not self.diagnostics:
            return Command(io[MOTOR_TORQUE].copy(), io[ASSIST_TORQUE].copy())
        rows = io[IO_ROWS:].copy()
        return Command(io[MOTOR_TORQUE].copy(), io[ASSIST_TORQUE].copy(),
                       dict(zip(self.diagnostic_names, rows, strict=True)))
