"""The compiler every law goes through: numba's ``njit``, cached on disk.

Each control law, the patient law and the plant's RK4 stage exist once, as a function over plain
arrays compiled by :func:`njit` (STYLE §15).  The controller classes and the simulation loop call
the same functions.  With ``NUMBA_DISABLE_JIT=1`` in the environment numba leaves every function
as plain Python, so a debugger steps through exactly the code that runs compiled
(``tests/test_kernels.py`` checks that both give the same numbers).

Gains and state cross the Python–numba boundary as a few 2-D arrays (one row per named field,
one column per joint), because numba's call cost grows with every argument it has to type.
Inside the compiled code each law reads them through a ``namedtuple`` view built by a small
``*_view`` function, so the law itself reads ``g.k_a[i]`` rather than ``p[0, i]``.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from typing import Any, TypeVar, cast

import numpy as np
from numba import njit as _numba_njit

__all__ = ["njit", "pack_rows"]

F = TypeVar("F", bound=Callable[..., Any])


def njit(function: F) -> F:
    """Compile ``function`` with numba (nopython), cached on disk next to its module when it
    has one (a function typed at a prompt or in ``python -c`` compiles without a cache)."""
    cached = os.path.isfile(function.__code__.co_filename)
    return cast(F, _numba_njit(cache=cached)(function))


def pack_rows(fields: tuple[str, ...], values: dict[str, Any], m: int) -> np.ndarray:
    """One row per field of ``fields``, each broadcast to ``m`` columns, as a float array.

    The order of ``fields`` is the order that the matching ``*_view`` function reads; building
    both from the same ``namedtuple._fields`` keeps them in step.
    """
    rows = np.empty((len(fields), m))
    for k, name in enumerate(fields):
        rows[k] = np.broadcast_to(np.asarray(values[name], dtype=float), (m,))
    return rows
