"""Whether this install's kernels are compiled yet, answered without importing numba.

The first run after an install (or after a change to a compiled module) compiles for several
seconds; :func:`compile_notice` gives the line it prints first, and the ``sulpes`` command asks
it before the package's heavy imports, so that the second-core helper
(:mod:`sulpes.commands.prewarm`) can start at once.  The answer is a marker file beside
numba's cache of this package, named by :func:`kernel_sources_digest`: numba's ``CACHE_DIR``
where numba is imported, else ``NUMBA_CACHE_DIR`` (what numba would read), else the package's
``__pycache__`` where it is writable, else the user's cache folder.  (A ``cache_dir`` given
only in a ``.numba_config.yaml`` is not seen before numba is imported: the notice then shows,
and the helper starts, on every run; set ``NUMBA_CACHE_DIR`` instead.)
"""

from __future__ import annotations

import contextlib
import functools
import hashlib
import os
import sys
from pathlib import Path

__all__ = ["compile_notice", "kernel_sources_digest", "mark_compiled", "marker"]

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


def _cache_dir() -> str:
    config = sys.modules.get("numba.core.config")
    if config is not None:
        return str(getattr(config, "CACHE_DIR", "") or "")
    return os.environ.get("NUMBA_CACHE_DIR", "")


def marker() -> Path | None:
    """The file that says this install's kernels are compiled, or ``None`` where no folder
    for it is writable."""
    name = f"sulpes-kernels-{kernel_sources_digest()[:16]}.compiled"
    candidates = []
    cache_dir = _cache_dir()
    if cache_dir:
        candidates.append(Path(cache_dir))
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
    path = marker()
    if path is None or path.exists():
        return None
    return ("sulpes: compiling the controllers and the plant for this install (once; later "
            "runs load them from numba's cache)...")


def mark_compiled() -> None:
    """Record that this install's kernels are compiled (see :func:`compile_notice`)."""
    path = marker()
    if path is not None:
        with contextlib.suppress(OSError):  # a read-only cache: the notice shows again
            path.touch()
