"""Row layouts, declared once (STYLE §20).

A compiled law reads its gains, its state and its I/O from 2-D float arrays: one row per named
quantity, one column per joint (:mod:`sulpes.jit`).  A :class:`Layout` names those rows once, and
everything else derives from it: the number of rows, the packer (:meth:`Layout.pack`,
:meth:`Layout.pack_params`), and the row constants the kernels index with
(:attr:`Layout.index`, a namedtuple of ints and slices that numba folds as globals)::

    OUTER_GAINS = Layout.of(AdmittanceParams)           # one row per gain field, in field order
    MEMORY = Layout("uppac memory", ("outer", OUTER_MEMORY), "t0", ("guards", GUARDS))
    G, M = GAINS.index, MEMORY.index

    @njit
    def law(p, s, io, t, dt):
        ... p[G.c2, i] * z2 ...      # a row by name, never a counted offset
        outer_law(p[G.outer], s[M.outer], i, ...)       # a block: the sub-layout's own rows

Gains come from a Params dataclass: a field whose metadata is :func:`gain` (its unit, its
range check, whether it is given per joint) is one row, and a field whose metadata names a
sub-layout (``metadata={"layout": OUTER_GAINS}``) is that layout's block of rows::

    c2: Any = field(default=500.0, metadata=gain(unit="1/s", check="positive"))

Adding a gain is then one field: its row, the packer, the view and the sizes follow, and a
kernel reads it as ``p[G.name, i]``.
"""

from __future__ import annotations

import dataclasses
from collections import namedtuple
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np

from sulpes.errors import ConfigError
from sulpes.jit import njit

__all__ = ["Gain", "Layout", "StaleKernelError", "check_rows", "gain", "per_joint",
           "per_joint_keys"]

Check = Literal["", "positive", "nonnegative"]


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


@dataclass(frozen=True)
class Gain:
    """What a Params field declares about its row (the field's ``metadata["gain"]``)."""

    unit: str = ""
    """Its unit, for messages and documentation ("" for a flag or a dimensionless number)."""
    check: Check = ""
    """``"positive"`` (every entry > 0), ``"nonnegative"`` (>= 0) or no range check."""
    per_joint: bool = True
    """Given per joint (a scalar broadcasts); False for one number all joints share."""


def gain(*, unit: str = "", check: Check = "", per_joint: bool = True) -> dict[str, Gain]:
    """The metadata of a Params dataclass field that is one row of its controller's gains
    (see :class:`Gain`): ``c1: Any = field(default=100.0, metadata=gain(unit="1/s"))``.

    A ``bool`` value packs as a flag (0.0/1.0).
    """
    return {"gain": Gain(unit=unit, check=check, per_joint=per_joint)}


@dataclass(frozen=True)
class _Entry:
    name: str
    start: int
    size: int
    layout: Layout | None
    gain: Gain | None


class Layout:
    """The named rows of one packed 2-D array.

    Args:
        name: What the rows are, for messages (e.g. ``"uppac gains"``).
        *entries: In row order: a name (one row), ``(name, size)`` (a block of ``size`` rows)
            or ``(name, layout)`` (a block laid out by ``layout``, which the law reads through
            the sub-layout's own row constants).

    Raises:
        ConfigError: A name repeats or a block size is not a positive integer.
    """

    size: int
    """Number of rows."""

    def __init__(self, name: str, *entries: str | tuple[str, int] | tuple[str, Layout]) -> None:
        self.name = name
        self._entries: dict[str, _Entry] = {}
        start = 0
        for entry in entries:
            if isinstance(entry, str):
                item = _Entry(entry, start, 1, None, None)
            else:
                key, what = entry
                if isinstance(what, Layout):
                    item = _Entry(key, start, what.size, what, None)
                elif isinstance(what, int) and what > 0:
                    item = _Entry(key, start, what, None, None)
                else:
                    raise ConfigError(f"{name}.{key}", what, "a block is a Layout or a row "
                                                            "count > 0")
            self._add(item)
            start += item.size
        self.size = start
        self._index: Any = None

    def _add(self, item: _Entry) -> None:
        if item.name in self._entries:
            raise ConfigError(self.name, item.name, "declares this row twice")
        self._entries[item.name] = item

    @classmethod
    def of(cls, params: type, name: str | None = None) -> Layout:
        """The gain layout of the Params dataclass ``params``: one row per field declared with
        :func:`gain` metadata, one block per field whose metadata has a ``"layout"``, in field
        order."""
        entries: list[str | tuple[str, Layout]] = []
        gains: dict[str, Gain] = {}
        for f in dataclasses.fields(params):
            if "layout" in f.metadata:
                entries.append((f.name, f.metadata["layout"]))
            elif "gain" in f.metadata:
                entries.append(f.name)
                gains[f.name] = f.metadata["gain"]
        layout = cls(name or f"{params.__name__} gains", *entries)
        for key, spec in gains.items():
            layout._entries[key] = dataclasses.replace(layout._entries[key], gain=spec)
        return layout

    @property
    def names(self) -> tuple[str, ...]:
        """The entries' names, in row order."""
        return tuple(self._entries)

    def _entry(self, name: str) -> _Entry:
        head, _, rest = name.partition(".")
        try:
            item = self._entries[head]
        except KeyError:
            raise ConfigError(self.name, name, f"has no such row; it has {list(self._entries)}") \
                from None
        if rest:
            if item.layout is None:
                raise ConfigError(self.name, name, f"{head!r} is not a block with named rows")
            inner = item.layout._entry(rest)
            return dataclasses.replace(inner, start=item.start + inner.start)
        return item

    def row(self, name: str) -> int:
        """The row of a one-row entry; ``"outer.k_a"`` reaches into a block."""
        item = self._entry(name)
        if item.size != 1:
            raise ConfigError(self.name, name, f"is a block of {item.size} rows; use span()")
        return item.start

    def span(self, name: str) -> slice:
        """The rows of an entry, as a slice."""
        item = self._entry(name)
        return slice(item.start, item.start + item.size)

    @property
    def index(self) -> Any:
        """The row constants for kernels: a namedtuple with, per entry, its row (an int) or,
        for a block, its rows (a slice).  numba reads a module-level one as a constant."""
        if self._index is None:
            kind = namedtuple(  # type: ignore[misc]
                "".join(p.capitalize() for p in self.name.replace("-", " ").split()) or "Rows",
                self.names)
            self._index = kind(*(e.start if e.size == 1 and e.layout is None
                                 else slice(e.start, e.start + e.size)
                                 for e in self._entries.values()))
        return self._index

    def zeros(self, m: int) -> np.ndarray:
        """A zero array of these rows for ``m`` joints."""
        return np.zeros((self.size, m))

    def pack(self, values: Mapping[str, Any], m: int) -> np.ndarray:
        """The rows filled from ``values`` (one per entry: a scalar or an ``(m,)`` array for a
        row, a ``(size, m)`` array for a block), each broadcast to ``m`` columns.

        Raises:
            ConfigError: An entry has no value, or an unknown name is given.
        """
        unknown = set(values) - set(self._entries)
        if unknown:
            raise ConfigError(self.name, sorted(unknown), f"has no such rows; it has "
                                                          f"{list(self._entries)}")
        rows = np.empty((self.size, m))
        for item in self._entries.values():
            if item.name not in values:
                raise ConfigError(self.name, item.name, "needs a value for this row")
            shape = (m,) if item.size == 1 and item.layout is None else (item.size, m)
            rows[item.start:item.start + item.size] = np.broadcast_to(
                np.asarray(values[item.name], dtype=float), shape)
        return rows

    def pack_params(self, params: Any, m: int, prefix: str = "", **given: Any) -> np.ndarray:
        """The rows of a Params dataclass instance laid out by :meth:`of`, checked.

        Each :func:`gain` field is read from ``params`` and checked as its metadata says (the
        error names ``prefix`` + the field); ``given`` supplies the blocks (their packed rows)
        and any row whose value is derived rather than read (e.g. a mode's code).

        Raises:
            ConfigError: A gain has the wrong length, is not finite or is out of its range.
        """
        values: dict[str, Any] = dict(given)
        for item in self._entries.values():
            if item.name in values or item.gain is None:
                continue
            value = getattr(params, item.name)
            key = f"{prefix}{item.name}"
            spec = item.gain
            if isinstance(value, bool):
                values[item.name] = float(value)
            elif spec.per_joint:
                values[item.name] = per_joint(key, value, m, positive=spec.check == "positive",
                                              nonnegative=spec.check == "nonnegative")
            else:
                values[item.name] = float(per_joint(
                    key, value, None, positive=spec.check == "positive",
                    nonnegative=spec.check == "nonnegative")[0])
        return self.pack(values, m)

    def __repr__(self) -> str:
        return f"Layout({self.name!r}, {self.size} rows: {', '.join(self._entries)})"


def per_joint_keys(params: type, prefix: str) -> tuple[str, ...]:
    """The dotted keys of the per-joint gains of the Params dataclass ``params`` (fields
    declared with :func:`gain` and ``per_joint=True``), e.g. ``("uppac.c1", ...)``."""
    return tuple(f"{prefix}.{f.name}" for f in dataclasses.fields(params)
                 if "gain" in f.metadata and f.metadata["gain"].per_joint)


class StaleKernelError(ConfigError):
    """A kernel met arrays of other row counts than the layouts it was compiled with: arrays
    not packed by its controller, or a compiled kernel older than its layouts (a disk cache
    that missed a change; :mod:`sulpes.jit` stamps the package's caches so that it does not).
    Without this check the kernel would read and write the wrong rows."""


@njit(counted=False)
def check_rows(gains, state, io, rows):  # type: ignore[no-untyped-def]
    """Raise :class:`StaleKernelError` unless ``gains``, ``state`` and ``io`` have the row counts
    ``rows`` (a module constant of the kernel, so the one compiled into it).  A kernel calls it
    first: three integer compares per call."""
    if gains.shape[0] != rows[0] or state.shape[0] != rows[1] or io.shape[0] != rows[2]:
        raise StaleKernelError("kernel arguments", "rows", "have other row counts than the "
                               "gain, state and I/O layouts the kernel was compiled with",
                               "Pass the arrays its controller packs; if they are, delete the "
                               "__pycache__ folders under sulpes/ and run again.")
