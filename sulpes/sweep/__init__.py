"""Parameter sweeps: a grid or a random search over any run-config key, on a pool or on Ray.

A sweep file (TOML) names a base run config and the keys to vary::

    [sweep]
    base = "double_pendulum.toml"   # a run config, relative to this file (default: case 1)
    mode = "grid"                   # or "random", with `samples` and `seed`
    duration = 2.0                  # overrides run.duration in every run (optional)

    [sweep.parameters]
    "uppac.c1" = [50.0, 100.0, 200.0]            # grid: a list of values
    "patient.activity" = [0.1, 0.5]
    "run.seed" = [0, 1]
    "mismatch.mass_scale" = [0.5, 1.0, 1.5]      # plant-only model mismatch
    # random: "uppac.c2" = {low = 200.0, high = 1000.0, log = true}

Keys are dotted paths into the run config (``[uppac.funnel] lower_rate`` is
``"uppac.funnel.lower_rate"``), plus ``mismatch.mass_scale``, ``mismatch.stiffness_scale``
and ``mismatch.motor_inertia_scale``, which perturb the plant's robot only (the controllers
keep the nominal numbers).  Each run returns a summary, not its log; a run that fails is
recorded with its error and the sweep goes on.  Rows are appended to ``sweep.csv`` as runs
finish, so an interrupted sweep resumes where it stopped (``resume=True``).

The sweep file and its points are :mod:`sulpes.sweep.spec`; running points (alone, or
batched when they share a robot) is :mod:`sulpes.sweep.points`; ``sweep.csv``'s rows are
:mod:`sulpes.sweep.table`; this module runs the whole sweep.
"""

from __future__ import annotations

import csv
import json
import os
from collections.abc import Callable, Mapping, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import replace
from pathlib import Path
from typing import Any

from sulpes.errors import ConfigError, ResultFileError
from sulpes.pools import ignore_sigint, stop
from sulpes.sweep.points import SUMMARY_COLUMNS, run_one, run_points
from sulpes.sweep.spec import SweepSpec, expand, load_sweep
from sulpes.sweep.table import _csv_cells, _csv_line, _read_rows, _typed_row

__all__ = ["SweepSpec", "load_sweep", "expand", "run_one", "run_points", "run_sweep",
           "SUMMARY_COLUMNS"]


SOURCE_FILE = "sweep.source.json"
"""Records which sweep file a folder's ``sweep.csv`` was started from (its SHA-256)."""



def _source_record(spec: SweepSpec, count: int) -> dict[str, Any]:
    return {"format": "sulpes-sweep-1", "sweep_file": str(spec.source),
            "sha256": spec.sha256, "duration": spec.duration, "runs": count}


def run_sweep(spec: SweepSpec, out: str | Path, *, backend: str = "pool",
              workers: int | None = None, resume: bool = False, force: bool = False,
              progress: Callable[[int, int], None] | None = None) -> list[dict[str, Any]]:
    """Run every point of ``spec``; write ``sweep.csv``, ``sweep.json`` and ``sweep.png``.

    ``sweep.csv`` grows a row per finished run (so an interrupted sweep can resume); the
    folder's ``sweep.source.json`` records the SHA-256 of the sweep file it was started from;
    ``sweep.json`` and ``sweep.png`` are written at the end, each to a temporary file renamed
    into place, so they exist only for a finished sweep.

    Args:
        spec: The sweep.
        out: Output folder.
        backend: ``"pool"`` (local processes, one per core by default) or ``"ray"``.
        workers: Pool size (``pool`` only).
        resume: Skip the runs ``sweep.csv`` already holds; a torn or malformed row (an
            interrupted write) is dropped and its run done again.
        force: Start afresh over an existing ``sweep.csv``.

    Raises:
        ResultFileError: ``sweep.csv`` exists and neither ``resume`` nor ``force`` is set; or
            ``resume`` is set and the folder was started from a different sweep file (or
            duration), or holds no record of its sweep file.
        ConfigError: Unknown backend, or Ray is not installed.
    """
    from sulpes.atomic import atomic_write_bytes, atomic_write_text

    if backend not in ("pool", "ray"):
        raise ConfigError("backend", backend, "must be 'pool' or 'ray'")
    folder = Path(out)
    table = folder / "sweep.csv"
    source = folder / SOURCE_FILE
    points = expand(spec)
    columns = [*SUMMARY_COLUMNS[:2], *spec.parameters, *SUMMARY_COLUMNS[2:]]
    record_now = _source_record(spec, len(points))
    done: dict[int, dict[str, str]] = {}
    if table.exists():
        if force:
            table.unlink()
        elif resume:
            try:
                recorded = json.loads(source.read_text())
            except (OSError, ValueError) as err:
                raise ResultFileError(f"{source} is missing or unreadable, so {table} cannot "
                                      "be matched to a sweep file; pass --force to start "
                                      "afresh.") from err
            recorded = recorded if isinstance(recorded, dict) else {}
            if recorded.get("sha256") != spec.sha256 or \
                    recorded.get("duration") != spec.duration:
                raise ResultFileError(
                    f"{table} was started from {recorded.get('sweep_file', '?')} (sha256 "
                    f"{str(recorded.get('sha256', '?'))[:12]}…, duration "
                    f"{recorded.get('duration', '?')}), not from {spec.source} (sha256 "
                    f"{spec.sha256[:12]}…, duration {spec.duration}); resume it with that "
                    "file, or pass --force or another --out.")
            done, _ = _read_rows(table, columns, len(points))
        else:
            raise ResultFileError(f"{table} exists; pass --resume to continue it or --force "
                                  "to start afresh.")
    folder.mkdir(parents=True, exist_ok=True)
    for stale in (folder / "sweep.json", folder / "sweep.png"):
        stale.unlink(missing_ok=True)  # they would describe another, finished state
    if not table.exists():
        atomic_write_text(source, json.dumps(record_now, indent=2) + "\n")
        atomic_write_text(table, _csv_line({c: c for c in columns}, columns) + "\n")
    todo = [(i, p) for i, p in enumerate(points) if i not in done]
    with table.open("a", newline="") as handle:
        writer = csv.DictWriter(handle, fieldnames=columns, extrasaction="ignore",
                                lineterminator="\n")
        base_dir = str(spec.base_dir)

        def record(index: int, summary: dict[str, Any]) -> None:
            cells = _csv_cells({"run": index, **points[index], **summary})
            writer.writerow(cells)
            handle.flush()
            done[index] = cells
            if progress is not None:
                progress(len(done), len(points))

        if backend == "pool":
            count = workers or os.cpu_count() or 1
            pool = ProcessPoolExecutor(max_workers=count, initializer=ignore_sigint)
            try:
                # Each worker takes a share of the points and advances those it can as
                # lockstep batches (sulpes.sim.batch); the rest run one by one.
                shares = [todo[w::count] for w in range(count) if todo[w::count]]
                futures = {pool.submit(run_points, spec.base, base_dir, [p for _, p in share],
                                       spec.duration): share for share in shares}
                for future in as_completed(futures):
                    for (index, _), summary in zip(futures[future], future.result(),
                                                   strict=True):
                        record(index, summary)
            except BaseException:
                # A Ctrl-C: stop at once, the finished rows are kept for --resume.
                stop(pool)
                raise
            pool.shutdown()
        else:
            try:
                import ray
            except ImportError as err:
                raise ConfigError("backend", "ray", "Ray is not installed",
                                  "pip install 'sulpes[ray]'") from err
            started_here = not ray.is_initialized()
            if started_here:
                ray.init(num_cpus=workers or os.cpu_count() or 1, include_dashboard=False,
                         log_to_driver=False)
            try:
                remote = ray.remote(run_one)
                pending = {remote.remote(spec.base, base_dir, p, spec.duration): i
                           for i, p in todo}
                while pending:
                    ready, _ = ray.wait(list(pending), num_returns=1)
                    for ref in ready:
                        record(pending.pop(ref), ray.get(ref))
            finally:
                if started_here:
                    ray.shutdown()
    rows = [_typed_row(done[i], points[i]) for i in sorted(done)]
    document = {"format": "sulpes-sweep-1", "sweep_file": str(spec.source),
                "sha256": spec.sha256, "parameters": spec.parameters, "mode": spec.mode,
                "rows": rows}
    atomic_write_bytes(folder / "sweep.png", _plot_png(rows, list(spec.parameters)))
    atomic_write_text(folder / "sweep.json", json.dumps(document, indent=2,
                                                        allow_nan=False) + "\n")
    return rows


def _plot_png(rows: Sequence[Mapping[str, Any]], keys: Sequence[str]) -> bytes:
    """The sweep figure as PNG bytes."""
    import io

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ok = [r for r in rows if r.get("status") == "ok"]
    fig, axes = plt.subplots(1, len(keys), figsize=(4.2 * len(keys), 3.4), squeeze=False)
    for ax, key in zip(axes[0], keys, strict=True):
        pairs = [(r[key], r["sum_motor_error_mae"]) for r in ok
                 if isinstance(r[key], (int, float)) and r["sum_motor_error_mae"] is not None]
        x = [float(a) for a, _ in pairs]
        y = [float(b) for _, b in pairs]
        ax.scatter(x, y, s=18)
        ax.set_xlabel(key)
        ax.set_ylabel("Σ MAE z₁ [rad]")
        ax.set_yscale("log")
        ax.grid(alpha=0.3)
    failed = len(rows) - len(ok)
    fig.suptitle(f"{len(ok)} runs" + (f", {failed} failed" if failed else ""))
    fig.tight_layout()
    buffer = io.BytesIO()
    fig.savefig(buffer, format="png", dpi=100)
    plt.close(fig)
    return buffer.getvalue()


def with_duration(spec: SweepSpec, duration: float | None) -> SweepSpec:
    """The same sweep with every run's duration set."""
    return spec if duration is None else replace(spec, duration=duration)
