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

**The disk cache is never stale.**  numba checks a cached function against its own file only,
but a compiled function carries the code of every function it calls: a tick compiled into
``ticks.py`` holds the controller's law, and the plant's RK4 stage holds the patient law.  For
the functions of this package the cache is therefore stamped with one digest of every module
of the package that compiles anything (:func:`kernel_sources_digest`): a change to any of them
compiles them all again, once.
"""

from __future__ import annotations

import contextlib
import functools
import hashlib
import os
from collections.abc import Callable
from pathlib import Path
from typing import Any, TypeVar, cast

import numpy as np
from numba import njit as _numba_njit
from numba.core import caching as _caching

__all__ = ["compile_notice", "kernel_sources_digest", "mark_compiled", "njit", "pack_rows"]

_PACKAGE = Path(__file__).resolve().parent


@functools.lru_cache(maxsize=1)
def kernel_sources_digest() -> str:
    """SHA-256 over the modules of this package that compile with numba (their paths and
    contents): the stamp of every cached compiled function of the package."""
    digest = hashlib.sha256()
    for path in sorted(_PACKAGE.rglob("*.py")):
        data = path.read_bytes()
        if b"njit" in data:
            digest.update(path.relative_to(_PACKAGE).as_posix().encode())
            digest.update(data)
    return digest.hexdigest()


def _in_package(py_file: str) -> bool:
    try:
        Path(py_file).resolve().relative_to(_PACKAGE)
    except (ValueError, OSError):
        return False
    return True


class _PackageStamp:
    """A numba cache locator whose source stamp is :func:`kernel_sources_digest`, for the
    functions of this package only (any other function goes to numba's own locators)."""

    def get_source_stamp(self) -> Any:
        return ("sulpes", kernel_sources_digest())

    @classmethod
    def from_function(cls, py_func: Any, py_file: str) -> Any:
        if not _in_package(py_file):
            return None
        return super().from_function(py_func, py_file)  # type: ignore[misc]


def _marker() -> Path | None:
    """The file that says this install's kernels are compiled: beside numba's cache of this
    package (``NUMBA_CACHE_DIR``, else the package's ``__pycache__`` where it is writable, else
    the user's cache folder), named by :func:`kernel_sources_digest`."""
    from numba.core import config

    name = f"sulpes-kernels-{kernel_sources_digest()[:16]}.compiled"
    candidates = []
    if config.CACHE_DIR:
        candidates.append(Path(config.CACHE_DIR))
    candidates.append(_PACKAGE / "__pycache__")
    candidates.append(Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache")) / "sulpes")
    for folder in candidates:
        try:
            folder.mkdir(parents=True, exist_ok=True)
        except OSError:
            continue
        if os.access(folder, os.W_OK):
            return folder / name
    return None


def compile_notice() -> str | None:
    """The one line a run prints before it compiles this install's kernels for the first
    time (once: :func:`mark_compiled` records that it happened), or ``None``."""
    marker = _marker()
    if marker is None or marker.exists():
        return None
    return ("sulpes: compiling the controllers and the plant for this install (once; later "
            "runs load them from numba's cache)...")


def mark_compiled() -> None:
    """Record that this install's kernels are compiled (see :func:`compile_notice`)."""
    marker = _marker()
    if marker is not None:
        with contextlib.suppress(OSError):  # a read-only cache: the notice shows again
            marker.touch()


def _install_locators() -> None:
    classes = _caching.CacheImpl._locator_classes
    if any(issubclass(c, _PackageStamp) for c in classes):
        return
    ours: list[Any] = []
    for base in classes:
        if base.__name__ in ("UserProvidedCacheLocator", "InTreeCacheLocator",
                             "UserWideCacheLocator"):
            ours.append(type(f"Sulpes{base.__name__}", (_PackageStamp, base), {}))
        ours.append(base)
    classes[:] = ours


_install_locators()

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
