"""``sweep.csv``'s rows: their cells, their types, and reading them back to resume
(a torn or malformed row is dropped and the file rewritten without it).
"""

from __future__ import annotations

import csv
import json
import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from sulpes.errors import ResultFileError

__all__: list[str] = []

_INT_COLUMNS = ("run", "guard_events")
_FLOAT_COLUMNS = ("wall_time_s", "sum_motor_error_mae", "max_funnel_ratio",
                  "max_velocity_ratio", "sum_endpoint_error_mae", "sum_input_std")
_LIST_COLUMNS = ("motor_error_mae", "endpoint_error_mae")


def _csv_cells(row: Mapping[str, Any]) -> dict[str, str]:
    """A row as the strings ``sweep.csv`` holds (None → empty)."""
    def cell(v: Any) -> str:
        if v is None:
            return ""
        if isinstance(v, str):
            return v.replace("\r", " ").replace("\n", " ")  # one physical line per row
        return repr(v) if isinstance(v, float) else str(v)

    return {k: cell(v) for k, v in row.items()}


def _typed_row(cells: Mapping[str, str], point: Mapping[str, Any]) -> dict[str, Any]:
    """One row with consistent types, the same for a fresh run and a resumed one: ``run`` and
    ``guard_events`` int, the summary figures float, the per-joint figures lists, the
    parameters as the sweep file gives them; ``None`` where a value is missing (a failed run)
    or not finite."""
    out: dict[str, Any] = {"run": int(cells["run"]), **dict(point)}
    out["status"] = cells.get("status", "")
    out["error"] = cells.get("error", "")
    for key in _FLOAT_COLUMNS:
        text = cells.get(key, "")
        value = float(text) if text else None
        out[key] = value if value is not None and math.isfinite(value) else None
    text = cells.get("guard_events", "")
    out["guard_events"] = int(float(text)) if text else None
    for key in _LIST_COLUMNS:
        text = cells.get(key, "")
        out[key] = [v if v is None or math.isfinite(v) else None for v in json.loads(text)] \
            if text else None
    return out


def _read_rows(path: Path, columns: Sequence[str], count: int) -> tuple[dict[int, dict[str, str]],
                                                                        int]:
    """The complete rows of ``sweep.csv`` by run index, and how many torn or malformed rows
    were dropped.  The file is rewritten (atomically) without them, so that appending goes on
    from a clean line."""
    from sulpes.atomic import atomic_write_text

    data = path.read_bytes()
    text = data.decode("utf-8", errors="replace")
    lines = text.split("\n")
    torn = 0
    if lines and lines[-1] != "":
        torn = 1  # the last line was cut short by an interruption
    reader = csv.reader(lines[:-1])
    try:
        header = next(reader)
    except StopIteration:
        header = []
    if header != list(columns):
        raise ResultFileError(f"{path}: its columns {header} are not this sweep's "
                              f"{list(columns)}; pass --force to start afresh.")
    rows: dict[int, dict[str, str]] = {}
    for cells in reader:
        ok = len(cells) == len(columns)
        if ok:
            row = dict(zip(columns, cells, strict=True))
            try:
                index = int(row["run"])
                _typed_row(row, {})
            except (ValueError, TypeError):
                ok = False
            else:
                ok = 0 <= index < count and row["status"] in ("ok", "error")
        if not ok:
            torn += 1
            continue
        rows[index] = row
    if torn:
        body = [_csv_line({c: c for c in columns}, columns)] + \
            [_csv_line(rows[i], columns) for i in sorted(rows)]
        atomic_write_text(path, "\n".join(body) + "\n")
    return rows, torn


def _csv_line(row: Mapping[str, str], columns: Sequence[str]) -> str:
    import io

    buffer = io.StringIO()
    csv.writer(buffer, lineterminator="").writerow([row.get(c, "") for c in columns])
    return buffer.getvalue()
