"""The compiler every law goes through: numba's ``njit``, cached on disk.

Each control law, the patient law and the plant's RK4 stage exist once, as a function over plain
arrays compiled by :func:`njit` (STYLE §15).  The controller classes and the simulation loop call
the same functions.  With ``NUMBA_DISABLE_JIT=1`` in the environment numba leaves every function
as plain Python, so a debugger steps through exactly the code that runs compiled
(``tests/test_kernels.py`` checks that both give the same numbers).

Gains and state cross the Python–numba boundary as a few 2-D arrays (one row per named field,
one column per joint), because numba's call cost grows with every argument it has to type.
Their rows are declared once, as a :class:`~sulpes.controllers.layout.Layout`, and a law reads
them by name through the layout's index (``p[G.c2, i]``), never by a counted offset.

**The disk cache is never stale.**  numba checks a cached function against its own file only,
but a compiled function carries the code of every function it calls (and the constants it
reads): the plant's RK4 stage holds the patient law, a compiled run holds the controller's
law.  For the functions of this package the cache is therefore stamped with a digest of the
function's module and of every module of the package it imports, directly or not
(:func:`module_stamp`): a change to any of them compiles the function again, once.
"""

from __future__ import annotations

import functools
import hashlib
import os
import re
from collections.abc import Callable
from pathlib import Path
from typing import Any, TypeVar, cast

from numba import njit as _numba_njit
from numba.core import caching as _caching

from sulpes.jit_marker import compile_notice, kernel_sources_digest, mark_compiled

__all__ = ["compile_notice", "imported_stamp", "kernel_sources_digest", "mark_compiled",
           "module_closure", "module_stamp", "njit"]

_PACKAGE = Path(__file__).resolve().parent


def _in_package(py_file: str) -> bool:
    try:
        Path(py_file).resolve().relative_to(_PACKAGE)
    except (ValueError, OSError):
        return False
    return True


_FROM_IMPORT = re.compile(rb"^[ \t]*from[ \t]+(sulpes(?:\.\w+)*)[ \t]+import[ \t]+"
                          rb"(\([^)]*\)|[^\n]*)", re.M)
_PLAIN_IMPORT = re.compile(rb"^[ \t]*import[ \t]+(sulpes(?:\.\w+)*)", re.M)


def _module_file(name: str) -> Path | None:
    parts = name.split(".")[1:]
    base = _PACKAGE.joinpath(*parts)
    for candidate in (base.with_suffix(".py"), base / "__init__.py"):
        if candidate.is_file():
            return candidate
    return None


@functools.cache
def _imports_of(path: Path) -> tuple[Path, ...]:
    """The package's modules that ``path`` imports (at its top or inside functions)."""
    text = path.read_bytes()
    found: set[Path] = set()
    for match in _FROM_IMPORT.finditer(text):
        module = match.group(1).decode()
        target = _module_file(module)
        if target is not None:
            found.add(target)
        names = match.group(2).decode().split("#")[0].strip("()\\ \t\n")
        for name in names.replace("\n", ",").split(","):
            word = name.strip().split(" ")[0]
            if word.isidentifier():
                sub = _module_file(f"{module}.{word}")
                if sub is not None:
                    found.add(sub)
    for match in _PLAIN_IMPORT.finditer(text):
        target = _module_file(match.group(1).decode())
        if target is not None:
            found.add(target)
    found.discard(path)
    return tuple(sorted(found))


def module_closure(py_file: str) -> tuple[Path, ...]:
    """``py_file`` and every module of this package it imports, directly or not (sorted)."""
    start = Path(py_file).resolve()
    seen = {start}
    queue = [start]
    while queue:
        for target in _imports_of(queue.pop()):
            if target not in seen:
                seen.add(target)
                queue.append(target)
    return tuple(sorted(seen))


@functools.cache
def module_stamp(py_file: str) -> str:
    """SHA-256 over a module of this package and every module of the package it imports,
    directly or not: the stamp of its cached compiled functions, which carry the code (and the
    constants) of what they call."""
    digest = hashlib.sha256()
    for path in module_closure(py_file):
        digest.update(path.relative_to(_PACKAGE).as_posix().encode())
        digest.update(path.read_bytes())
    return digest.hexdigest()


@functools.cache
def imported_stamp(py_file: str) -> str:
    """SHA-256 over every module of this package that a file outside it imports, directly or
    not ("" when it imports none)."""
    closure = [p for p in module_closure(py_file) if _in_package(str(p))]
    if not closure:
        return ""
    digest = hashlib.sha256()
    for path in closure:
        digest.update(path.relative_to(_PACKAGE).as_posix().encode())
        digest.update(path.read_bytes())
    return digest.hexdigest()


class _PackageStamp:
    """A numba cache locator whose source stamp is :func:`module_stamp` (the module and all it
    imports from the package), for the functions of this package; and, for a function of any
    other file that imports from the package (a user's kernel reading ``IO_ROWS``, say),
    numba's own stamp of that file together with :func:`imported_stamp`, so that a new sulpes
    compiles it again.  Any other function goes to numba's own locators."""

    _py_file: str

    def get_source_stamp(self) -> Any:
        if _in_package(self._py_file):
            return ("sulpes", module_stamp(self._py_file))
        return (super().get_source_stamp(), "sulpes",  # type: ignore[misc]
                imported_stamp(self._py_file))

    @classmethod
    def from_function(cls, py_func: Any, py_file: str) -> Any:
        if not _in_package(py_file) and not imported_stamp(py_file):
            return None
        return super().from_function(py_func, py_file)  # type: ignore[misc]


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


def njit(function: F | None = None, *, counted: bool = True) -> Any:
    """Compile ``function`` with numba (nopython), cached on disk next to its module when it
    has one (a function typed at a prompt or in ``python -c`` compiles without a cache).

    ``@njit(counted=False)`` compiles it without numba's runtime (NRT) for the arrays it
    touches: numba otherwise counts a reference up at the entry of every compiled function
    for each array argument and each view it takes, and down at its exit, each an atomic
    instruction, and LLVM prunes few of those pairs across the branches of a law.  On the
    2-joint arm that came to about a fifth of a compiled run's time.  Such a function must
    not allocate, and must not keep a view beyond its call; the loop's kernels, which write
    into arrays they are given, qualify.  numba refuses to compile one whose own code
    allocates, and compiles a helper it calls for the first time without counting too (so an
    allocating helper is refused there as well); but a helper already compiled with counting
    (called from Python before, or loaded from the disk cache) is used as it is, and an array
    it allocated would never be freed.  So every helper of the package that such a function
    calls with arrays is compiled with ``counted=False`` itself, and a helper of your own
    that an uncounted kernel calls should be too."""
    def compile_(f: F) -> F:
        cached = os.path.isfile(f.__code__.co_filename)
        options: dict[str, Any] = {"cache": cached}
        if not counted:
            options["_nrt"] = False
        return cast(F, _numba_njit(**options)(f))

    return compile_ if function is None else compile_(function)
