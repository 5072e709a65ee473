"""Compare finished runs: a metrics table and an overlay plot (``sulpes compare``)."""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from sulpes.errors import ConfigError, ResultFileError
from sulpes.sim.result import SimulationResult
from sulpes.studies.metrics import true_motor_error

__all__ = ["compare_runs", "comparison_table"]


def _load(folder: Path) -> tuple[str, dict[str, Any], SimulationResult]:
    metrics_path, result_path = folder / "metrics.json", folder / "result.npz"
    if not metrics_path.is_file() or not result_path.is_file():
        raise ResultFileError(f"{folder} is not a run folder: it needs metrics.json and "
                              "result.npz (as written by `sulpes run`).")
    document = json.loads(metrics_path.read_text())
    (name, metrics), = document["controllers"].items()
    return name, metrics, SimulationResult.load(result_path)


def _fmt(values: Sequence[float | None]) -> str:
    return ", ".join("n/a" if v is None else f"{v:.3g}" for v in values)


def comparison_table(rows: Sequence[tuple[str, str, dict[str, Any]]]) -> str:
    """A Markdown table of the main metrics, one row per run."""
    lines = ["| run | controller | MAE z₁ [rad] | max funnel ratio | max velocity ratio | "
             "MAE end point [m] | STD u [N·m] | guards |", "|---|---|---|---|---|---|---|---|"]
    for label, controller, m in rows:
        lines.append(f"| {label} | {controller} | {_fmt(m['motor_error_mae'])} | "
                     f"{_fmt(m['max_funnel_ratio'])} | {_fmt(m['max_velocity_ratio'])} | "
                     f"{_fmt(m['endpoint_error_mae'])} | {_fmt(m['input_std'])} | "
                     f"{m['guard_events']} |")
    return "\n".join(lines)


def compare_runs(folders: Sequence[Path], plot: str | Path | None = "compare.png", *,
                 force: bool = False) -> tuple[str, Path | None]:
    """Table and overlay plot (z₁ per joint, as the metrics take it on the true state:
    :func:`~sulpes.studies.metrics.true_motor_error`; end-point error) of two or more runs.

    Raises:
        ConfigError: Fewer than two runs.
        ResultFileError: A folder is not a run, or the plot exists and ``force`` is False.
    """
    if len(folders) < 2:
        raise ConfigError("runs", [str(f) for f in folders], "compare needs two or more runs")
    loaded = [(Path(f), *_load(Path(f))) for f in folders]
    labels = [str(f) for f, *_ in loaded]
    table = comparison_table([(label, name, m) for label, (_, name, m, _) in
                              zip(labels, loaded, strict=True)])
    if plot is None:
        return table, None
    plot = Path(plot)
    if plot.exists() and not force:
        raise ResultFileError(f"{plot} exists; pass --force to overwrite it.")
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    joints = max(r.theta_link.shape[1] for *_, r in loaded)
    fig, axes = plt.subplots(joints + 1, 1, figsize=(10, 2.6 * (joints + 1)), sharex=True)
    for label, (_, name, _, result) in zip(labels, loaded, strict=True):
        step = max(len(result.t) // 5000, 1)
        t = result.t[::step]
        try:  # the metrics' z₁ (the true state; a hardware run's at each sample's instant)
            z1 = true_motor_error(result)
        except ConfigError:  # no motor reference logged (PD): nothing to draw
            z1 = np.full_like(result.theta_motor, np.nan)
        for j in range(result.theta_link.shape[1]):
            axes[j].plot(t, z1[::step, j], lw=0.8, label=f"{label} ({name})")
        axes[-1].plot(t, np.linalg.norm(result.endpoint_error[::step], axis=1), lw=0.8,
                      label=f"{label} ({name})")
    for j in range(joints):
        axes[j].set_ylabel(f"z₁ joint {j + 1} [rad]")
        axes[j].grid(alpha=0.3)
    axes[-1].set_ylabel("|P_d − P_p| [m]")
    axes[-1].set_xlabel("t [s]")
    axes[-1].grid(alpha=0.3)
    axes[0].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(plot, dpi=110)
    plt.close(fig)
    return table, plot
