"""A user's files are never overwritten unless they ask: one check, one message.

``sulpes run``, ``sulpes export`` and ``sulpes robot sidecar`` (and their functions
:func:`sulpes.studies.runs.execute`, :func:`sulpes.export.export_run` and
:func:`sulpes.robot_tools.write_sidecar`) refuse to replace an existing output unless ``force``
(``--force``) is given; the refusal says which file is in the way and how to go on.
"""

from __future__ import annotations

from collections.abc import Iterable
from pathlib import Path

from sulpes.errors import ResultFileError

__all__ = ["overwrite_refused", "refuse_overwrite"]


def overwrite_refused(path: str | Path, *, instead: str = "another --out",
                      how: str = "--force") -> ResultFileError:
    """The error that refuses to overwrite ``path``.

    Args:
        path: The existing file.
        instead: What to choose instead, e.g. ``"another --out"`` or ``"another file"``.
        how: How to overwrite it anyway, e.g. ``"--force"`` or ``"--force (force=True)"``.
    """
    return ResultFileError(f"{path} exists; choose {instead} or pass {how} to overwrite it.")


def refuse_overwrite(paths: str | Path | Iterable[str | Path], *, force: bool,
                     instead: str = "another --out", how: str = "--force") -> None:
    """Raise :func:`overwrite_refused` for the first of ``paths`` that exists, unless ``force``.

    Args:
        paths: The file, or the files, about to be written.
        force: Overwrite them: the check passes.
        instead: As :func:`overwrite_refused`.
        how: As :func:`overwrite_refused`.

    Raises:
        ResultFileError: One of ``paths`` exists and ``force`` is False.
    """
    if force:
        return
    for path in [paths] if isinstance(paths, str | Path) else paths:
        if Path(path).exists():
            raise overwrite_refused(path, instead=instead, how=how)
