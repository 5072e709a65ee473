"""Outputs written atomically: a file or a folder appears whole, or not at all.

Every file is first written in a hidden temporary folder (or file) next to its target, then
renamed into place (:func:`staging_folder`, :func:`atomic_write_text`), so an interrupted
command leaves either the old outputs or the new ones, never a half-written file that reads as a
result.  Left-overs of a killed process are hidden (``.<name>.partial-*``).  The renames that
commit an output hold back Ctrl-C (:func:`uninterrupted`).

This module imports nothing of sulpes, so every floor can write its outputs with it
(tests/test_architecture.py).
"""

from __future__ import annotations

import contextlib
import os
import shutil
import signal
import threading
from collections.abc import Iterator, Sequence
from pathlib import Path

__all__ = ["atomic_write_bytes", "atomic_write_text", "staging_folder", "uninterrupted"]


@contextlib.contextmanager
def uninterrupted() -> Iterator[None]:
    """Hold back SIGINT (Ctrl-C) for the few renames that commit an output (main thread, POSIX;
    elsewhere a no-op).  A Ctrl-C pressed meanwhile is delivered when the block ends."""
    if not hasattr(signal, "pthread_sigmask") or threading.current_thread() is not \
            threading.main_thread():
        yield
        return
    old = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, old)


def _temporary_name(target: Path, kind: str) -> Path:
    return target.with_name(f".{target.name}.{kind}-{os.getpid()}-{threading.get_ident()}")


def atomic_write_bytes(path: str | Path, data: bytes) -> Path:
    """Write ``data`` to a temporary file next to ``path``, flush it to disk, rename it into
    place; on any error (a Ctrl-C included) the temporary file is removed and ``path`` is
    untouched."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = _temporary_name(path, "partial")
    try:
        with tmp.open("wb") as handle:
            handle.write(data)
            handle.flush()
            os.fsync(handle.fileno())
        with uninterrupted():
            os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    return path


def atomic_write_text(path: str | Path, text: str) -> Path:
    """:func:`atomic_write_bytes` for UTF-8 text."""
    return atomic_write_bytes(path, text.encode("utf-8"))


@contextlib.contextmanager
def staging_folder(target: str | Path, *, order: Sequence[str] = ()) -> Iterator[Path]:
    """A hidden temporary folder next to ``target`` to write outputs into.

    When the block ends normally, its files are renamed into ``target``: the whole folder at
    once if ``target`` does not exist yet, else file by file (each rename atomic; ``order``
    first, in that order, the rest before them), with Ctrl-C held back meanwhile.  When the
    block raises (a Ctrl-C included), the temporary folder is removed and ``target`` is left
    as it was.
    """
    target = Path(target)
    target.parent.mkdir(parents=True, exist_ok=True)
    stage = _temporary_name(target, "partial")
    if stage.exists():  # left by an earlier process with our pid
        shutil.rmtree(stage)
    stage.mkdir()  # (not mkdtemp: the folder gets the user's usual permissions)
    try:
        yield stage
        with uninterrupted():
            if not target.exists():
                os.rename(stage, target)
                return
            names = sorted(p.name for p in stage.iterdir())
            first = [n for n in names if n not in order]
            for name in [*first, *[n for n in order if n in names]]:
                destination = target / name
                if destination.is_dir() and not destination.is_symlink():
                    shutil.rmtree(destination)
                os.replace(stage / name, destination)
    finally:
        if stage.exists():
            shutil.rmtree(stage, ignore_errors=True)
