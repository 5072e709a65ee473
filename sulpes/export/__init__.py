"""A run's log in the formats other tools open: CSV, Parquet and MCAP.

``sulpes export RUN --format csv|parquet|mcap --out FILE`` calls :func:`export_run`.

- **csv** and **parquet**: the tidy table of :meth:`SimulationResult.to_table` (one row per
  logged sample, one named column per signal component, units in the names).  CSV numbers are
  written as Python's ``repr`` (the shortest text that reads back to the same float64); Parquet
  keeps float64 and records each column's unit in its field metadata and the run's metadata as
  JSON in the file's schema metadata (``sulpes.metadata``).
- **mcap**: JSON messages with JSON schemas, for Foxglove and PlotJuggler.  Channels:
  ``/sulpes/signals`` (``sulpes.Signals``, one message per logged sample, the table's columns
  as fields), ``/sulpes/task`` (``foxglove.SceneUpdate``, once: the desired hand path P_d and
  the hand's path P_p as lines), ``/tf`` (``foxglove.FrameTransforms``: the pose in ``world``
  of every link of the robot and of the task point, by Pinocchio forward kinematics of the
  true link angles) and ``/sulpes/arm`` (``foxglove.SceneUpdate``: the arm drawn as lines
  between its joints and spheres at them).  ``/tf`` and ``/sulpes/arm`` are decimated to at
  most 100 Hz.  Message times are the simulated times (a run starts at 0 s, i.e. 1970-01-01
  in a tool that shows dates).  JSON has no NaN or infinity: such values are written as
  ``null``.

The robot for ``/tf`` is reloaded from the run's metadata (its URDF path and sidecar), so
exporting to MCAP needs the robot's files where the run found them.

Every export is written under a temporary name next to the target and renamed into place, so
an interrupted export leaves no partial file under the target's name; an existing file is
replaced only with ``force``.

The MCAP writer (its channels and Foxglove's schemas) is :mod:`sulpes.export.foxglove`; the
columns' units, which Parquet and MCAP both record, are :mod:`sulpes.export.units`.
"""

from __future__ import annotations

import contextlib
import csv
import importlib
import json
import os
import threading
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

from sulpes.errors import ConfigError, MissingExtraError, ResultFileError
from sulpes.export.foxglove import MAX_POSE_RATE_HZ, _write_mcap
from sulpes.export.foxglove import link_poses as link_poses
from sulpes.export.foxglove import quaternions_xyzw as quaternions_xyzw
from sulpes.export.units import _units
from sulpes.outputs import overwrite_refused, refuse_overwrite
from sulpes.sim.result import SimulationResult

__all__ = ["FORMATS", "MAX_POSE_RATE_HZ", "export_run", "load_run"]

FORMATS = ("csv", "parquet", "mcap")
"""The formats :func:`export_run` writes."""

_SUFFIXES = {".csv": "csv", ".parquet": "parquet", ".pq": "parquet", ".mcap": "mcap"}
_NEEDS = {"parquet": "pyarrow", "mcap": "mcap"}


def export_run(run: str | Path, fmt: str, out: str | Path, *, force: bool = False) -> Path:
    """Write the log of ``run`` as ``fmt`` to the file ``out`` and return its path.

    Args:
        run: A run folder (holding ``result.npz``, as ``sulpes run`` writes it) or a ``.npz``
            file written by :meth:`SimulationResult.save`.
        fmt: One of :data:`FORMATS`.
        out: The file to write (its name is used as given).
        force: Replace ``out`` if it exists.

    Raises:
        ConfigError: ``fmt`` is not one of :data:`FORMATS`, or ``out``'s suffix names another
            format.
        ResultFileError: ``out`` exists and ``force`` is False, ``out`` is a folder, or
            ``run`` is missing or not a sulpes result.
        MissingExtraError: The format's library (pyarrow, mcap) is not installed.
        UrdfError: (mcap only) the run's robot cannot be reloaded from its metadata.
    """
    if fmt not in FORMATS:
        raise ConfigError("format", fmt, "is not an export format",
                          f"Use one of: {', '.join(FORMATS)}.")
    out = Path(out)
    named = _SUFFIXES.get(out.suffix.lower())
    if named is not None and named != fmt:
        raise ConfigError("out", str(out), f"has the suffix of a {named} file but the format "
                          f"is {fmt}", f"Name it *.{fmt} or pass --format {named}.")
    if out.is_dir():
        raise ResultFileError(f"{out} is a folder; --out names the file to write, e.g. "
                              f"{out / ('run.' + fmt)}.")
    refuse_overwrite(out, force=force)
    library = _require(fmt)
    result = load_run(run)
    with _atomic_target(out, force=force) as partial:
        if fmt == "csv":
            _write_csv(result, partial)
        elif fmt == "parquet":
            _write_parquet(library, result, partial)
        else:
            _write_mcap(result, partial)
    return out


def load_run(run: str | Path) -> SimulationResult:
    """The result of a run folder (its ``result.npz``) or of a ``.npz`` file.

    Raises:
        ResultFileError: The folder or file is missing, the folder holds no ``result.npz``, or
            the file is not a sulpes result.
    """
    path = Path(run)
    if path.is_dir():
        file = path / "result.npz"
        if not file.is_file():
            others = sorted(p.name for p in path.glob("*.npz"))
            hint = (f" It holds {', '.join(others)}: pass one of them as RUN." if others
                    else " Is it a folder written by `sulpes run`?")
            raise ResultFileError(f"{path}: no result.npz in this folder.{hint}")
        path = file
    elif not path.exists():
        raise ResultFileError(f"{path}: no such run folder or .npz file. Pass a folder written "
                              "by `sulpes run` (it holds result.npz) or a result .npz file.")
    return SimulationResult.load(path)


# --------------------------------------------------------------------------- helpers


def _require(fmt: str) -> Any:
    """The library that writes ``fmt`` (None for csv), or a MissingExtraError."""
    module = _NEEDS.get(fmt)
    if module is None:
        return None
    try:
        library = importlib.import_module(module)
        if fmt == "mcap":
            importlib.import_module("mcap.writer")
        else:
            importlib.import_module("pyarrow.parquet")
    except ImportError as err:
        raise MissingExtraError(
            f"exporting {fmt} needs the Python package {module!r}, which is not installed: "
            "pip install 'sulpes[export]' (pyarrow and mcap).") from err
    return library


@contextlib.contextmanager
def _atomic_target(path: Path, *, force: bool) -> Iterator[Path]:
    """A temporary file next to ``path`` to write into; renamed onto ``path`` (flushed to
    disk first) when the block ends normally, removed when it raises (Ctrl-C included).
    Without ``force`` the rename never replaces a file that appeared meanwhile."""
    from sulpes.atomic import uninterrupted

    path.parent.mkdir(parents=True, exist_ok=True)
    partial = path.with_name(f".{path.name}.partial-{os.getpid()}-{threading.get_ident()}")
    try:
        yield partial
        with open(partial, "rb+") as handle:
            os.fsync(handle.fileno())
        with uninterrupted():
            if force:
                os.replace(partial, path)
            else:
                try:
                    os.link(partial, path)  # fails if path exists: never clobbers
                except FileExistsError as err:
                    raise overwrite_refused(path) from err
                except OSError:  # a file system without hard links
                    if path.exists():
                        raise overwrite_refused(path) from None
                    os.replace(partial, path)
    finally:
        partial.unlink(missing_ok=True)


def _write_csv(result: SimulationResult, path: Path) -> None:
    table = result.to_table()
    columns = [np.asarray(c) for c in table.values()]
    with open(path, "w", newline="", encoding="utf-8") as handle:
        writer = csv.writer(handle, lineterminator="\n")
        writer.writerow(table)
        # float.__repr__ is the shortest text that reads back to the same float64; tolist()
        # gives Python floats (and ints for integer columns), whose str() is their repr.
        writer.writerows(zip(*(c.tolist() for c in columns), strict=True))


def _write_parquet(pa: Any, result: SimulationResult, path: Path) -> None:
    import pyarrow.parquet as pq

    table = result.to_table()
    units = _units(table)
    fields, arrays = [], []
    for name, column in table.items():
        array = pa.array(np.ascontiguousarray(column))
        meta = {"unit": units[name]} if units[name] else None
        fields.append(pa.field(name, array.type, metadata=meta))
        arrays.append(array)
    schema = pa.schema(fields, metadata={
        "sulpes.metadata": json.dumps(result.metadata, sort_keys=True, default=str),
        "sulpes.units": json.dumps(units)})
    pq.write_table(pa.Table.from_arrays(arrays, schema=schema), str(path), compression="zstd")
