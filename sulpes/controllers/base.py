"""The controller interface.

A controller turns a :class:`~sulpes.signals.Measurement` and a :class:`~sulpes.signals.Reference`
into a :class:`~sulpes.signals.Command`, once per control period.  It never sees the plant, the
robot model or Pinocchio: that is what lets the same object drive a simulation, a wrong URDF or
real hardware.  ``tests/test_architecture.py`` enforces it.
"""

from __future__ import annotations

import dataclasses
from abc import ABC, abstractmethod
from typing import Any

import numpy as np

from sulpes.errors import ConfigError
from sulpes.signals import Command, Measurement, Reference

__all__ = ["Controller", "jsonable", "per_joint"]


class Controller(ABC):
    """Base class: ``reset()`` then ``step(measurement, reference, dt)`` once per period."""

    name: str = "controller"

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
