"""The figures of a reproduced case (the paper's Figs. 3–8 for case 1, 9–13 for case 2), each
controller in its one colour and line style (:data:`CONTROLLER_STYLES`).
"""

from __future__ import annotations

import multiprocessing
import sys
from collections.abc import Mapping, Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from sulpes.sim.result import SimulationResult
from sulpes.studies.claims import DISPLAY_NAMES, _sci
from sulpes.studies.figure_data import STARTUP_S, FigureData, Views, decimate, figure_data
from sulpes.studies.scenarios import Scenario

__all__ = ["CONTROLLER_STYLES", "FIGURE_COST", "STARTUP_S", "FigureData", "LineStyle",
           "draw_figure", "drawing_order", "figure_data", "figure_kinds", "figure_names",
           "style_of", "write_figures"]


@dataclass(frozen=True)
class LineStyle:
    """How one controller is drawn in every figure."""

    label: str
    color: str
    linestyle: str
    linewidth: float
    words: str
    """The colour and dash in words, for the report's text."""

    def kwargs(self) -> dict[str, Any]:
        """Keyword arguments for ``Axes.plot``."""
        return {"color": self.color, "linestyle": self.linestyle, "linewidth": self.linewidth,
                "label": self.label}

    def describe(self) -> str:
        return f"({self.words})"


CONTROLLER_STYLES = {
    "uppac": LineStyle("UPPAC", "#d62728", "-", 1.3, "red, solid"),
    "nnsmc": LineStyle("NN-SMC", "#1f77b4", "--", 1.2, "blue, dashed"),
    "blftc": LineStyle("BLFTC", "#2ca02c", ":", 1.8, "green, dotted"),
    "pd": LineStyle("PD", "#9467bd", "-.", 1.2, "purple, dash-dot"),
}
"""The one colour and line style of each controller, used by every figure (references and
constraints are black)."""

_OTHER = ("#8c564b", "#e377c2", "#7f7f7f", "#bcbd22", "#17becf")

_REFERENCE = {"color": "black", "linestyle": (0, (5, 3)), "linewidth": 0.9}


def style_of(name: str, order: int = 0) -> LineStyle:
    """The style of controller ``name`` (:data:`CONTROLLER_STYLES`; others get a grey-toned
    colour by their position ``order``)."""
    if name in CONTROLLER_STYLES:
        return CONTROLLER_STYLES[name]
    return LineStyle(DISPLAY_NAMES.get(name, name), _OTHER[order % len(_OTHER)], "-", 1.1,
                     "solid")


def _plot(ax: Any, x: np.ndarray, y: np.ndarray, name: str, order: int = 0) -> None:
    (line,) = ax.plot(x, y, **style_of(name, order).kwargs())
    line.set_gid(f"controller:{name}")


class _Figure:
    """A grid of panels: one column per joint (or signal), one row per view."""

    def __init__(self, rows: int, cols: int, title: str, width: float = 5.0,
                 height: float = 2.1) -> None:
        import matplotlib.pyplot as plt

        # Fixed margins in inches instead of matplotlib's constrained layout, which costs
        # half of a figure's drawing time: every panel has the same furniture (a one-line
        # title, tick labels, a y label), so one set of gaps fits them all.
        size = (width * cols, height * rows + 0.8)
        self.fig, self.axes = plt.subplots(rows, cols, squeeze=False, figsize=size)
        left, right, top, bottom, gap_w, gap_h = 0.95, 0.2, 0.6, 0.8, 1.0, 0.6
        panel_w = (size[0] - left - right - (cols - 1) * gap_w) / cols
        panel_h = (size[1] - top - bottom - (rows - 1) * gap_h) / rows
        self.fig.subplots_adjust(left=left / size[0], right=1 - right / size[0],
                                 top=1 - top / size[1], bottom=bottom / size[1],
                                 wspace=gap_w / panel_w, hspace=gap_h / panel_h)
        self.fig.suptitle(title, y=1 - 0.15 / size[1], va="top")

    def finish(self, path: Path, names: Sequence[str], references: Sequence[tuple[str, Any]] = ()
               ) -> None:
        import matplotlib.pyplot as plt
        from matplotlib.lines import Line2D

        handles = [Line2D([], [], **style_of(n, i).kwargs()) for i, n in enumerate(names)]
        handles += [Line2D([], [], label=label, **kw) for label, kw in references]
        self.fig.legend(handles=handles, loc="lower center", bbox_to_anchor=(0.5, 0.0),
                        ncols=len(handles), fontsize=9, frameon=False)
        for ax in self.axes.flat:
            if ax.axison:
                ax.grid(alpha=0.3)
                ax.tick_params(labelsize=8)
        self.fig.savefig(path, dpi=100)
        plt.close(self.fig)


def _time_views(fig: _Figure, row: int, col: int, times: FigureData,
                series: dict[str, Views], ylabel: str, joint: str,
                whole_run: bool = False) -> None:
    """Row ``row``: the start-up transient with every controller; the rows below: one
    controller each, after the start-up (or over ``whole_run``), on its own scale."""
    ax = fig.axes[row, col]
    for i, (name, views) in enumerate(series.items()):
        _plot(ax, times.t_early, views.early, name, i)
    ax.set_title(f"{joint}: start-up, 0–{STARTUP_S:g} s", fontsize=9)
    ax.set_ylabel(ylabel, fontsize=9)
    tl = times.t_whole if whole_run else times.t_late
    for i, (name, views) in enumerate(series.items()):
        ax = fig.axes[row + 1 + i, col]
        _plot(ax, tl, views.late, name, i)
        window = "whole run" if whole_run else f"t > {STARTUP_S:g} s"
        ax.set_title(f"{joint}: {style_of(name, i).label}, {window} (own scale; "
                     f"max |·| {_sci(views.peak)})", fontsize=9)
        ax.set_ylabel(ylabel, fontsize=9)
    fig.axes[row + len(series), col].set_xlabel("t [s]")


def figure_kinds(case: int) -> list[str]:
    """What the figures of case ``case`` show, in the paper's order."""
    return ["motor_tracking", "phase_portrait", "assistive_torque", "endpoint",
            "adaptive_weights"] + (["control_input"] if case == 1 else [])


def figure_names(case: int) -> list[str]:
    """The file names :func:`write_figures` gives the figures of case ``case``."""
    first = 3 if case == 1 else 9
    return [f"fig{first + i:02d}_{kind}.png" for i, kind in enumerate(figure_kinds(case))]


def write_figures(out: Path, case: int, results: Mapping[str, SimulationResult | FigureData],
                  scenario: Scenario, workers: int = 1) -> list[str]:
    """PNG figures matching the paper's Figs. 3–8 (case 1) or 9–13 (case 2); returns names.

    ``results``: each controller's run, its log or what the figures draw of it
    (:func:`~sulpes.studies.figure_data.figure_data`; the files are the same).  Each controller
    keeps its :data:`CONTROLLER_STYLES` entry in every figure.  Signals whose curves coincide
    get one panel per controller on its own scale, and the first :data:`STARTUP_S` seconds get
    panels of their own.  ``workers`` > 1 draws the figures in that many forked processes
    (Linux); the files do not depend on it.
    """
    draw = _drawer(out, case, results, scenario)
    count = min(workers, len(figure_kinds(case)))
    offsets = drawing_order(case)
    if count < 2 or not sys.platform.startswith("linux"):  # fork is safe on Linux only
        drawn = {offset: draw(offset) for offset in offsets}
    else:
        # Forked workers inherit the runs and ``draw``; only the figure numbers travel.
        _FORKED["draw"] = draw
        try:
            context = multiprocessing.get_context("fork")
            with ProcessPoolExecutor(max_workers=count, mp_context=context) as pool:
                drawn = dict(zip(offsets, pool.map(_draw_forked, offsets), strict=True))
        finally:
            _FORKED.clear()
    return [drawn[offset] for offset in range(len(drawn))]


def draw_figure(out: Path, case: int, results: Mapping[str, SimulationResult | FigureData],
                scenario: Scenario, offset: int) -> str:
    """Draw figure ``offset`` of case ``case`` (:func:`figure_kinds`) into ``out``, as
    :func:`write_figures` draws it (the same file); returns its name.  For a pool that draws
    each figure as a job of its own (:mod:`sulpes.studies.reproduce`'s)."""
    return _drawer(out, case, results, scenario)(offset)


FIGURE_COST = {"control_input": 10, "motor_tracking": 8, "assistive_torque": 8, "endpoint": 7,
               "phase_portrait": 6, "adaptive_weights": 5}
"""The figures' drawing times relative to one another, for drawing the longest first
(measured on both cases: the control input about 1 s, the adaptive weights about 0.5 s)."""


def drawing_order(case: int) -> list[int]:
    """The figures of case ``case`` (offsets into :func:`figure_kinds`), the longest to draw
    first, so that workers drawing them side by side finish together."""
    kinds = figure_kinds(case)
    return sorted(range(len(kinds)), key=lambda offset: -FIGURE_COST[kinds[offset]])


def _drawer(out: Path, case: int, results: Mapping[str, SimulationResult | FigureData],
            scenario: Scenario) -> Any:
    """The function ``draw(offset) -> file name`` of the figures of ``results``."""
    import matplotlib

    matplotlib.use("Agg")

    from sulpes.controllers import Lens

    first = 3 if case == 1 else 9
    kinds = figure_kinds(case)
    names = list(results)
    data = {k: figure_data(r, scenario) for k, r in results.items()}
    lead = "uppac" if "uppac" in results else names[0]
    main = data[lead]
    n = main.n
    joints = [("shoulder", "elbow")[j] if n == 2 else f"joint {j + 1}" for j in range(n)]
    lens = Lens(scenario.uppac.lens, n)
    rows_per = 1 + len(names)

    def draw(offset: int) -> str:
        kind = kinds[offset]
        number = first + offset
        title = f"Case {case}, Fig. {number}: {kind.replace('_', ' ')}"
        filename = f"fig{number:02d}_{kind}.png"
        refs: list[tuple[str, Any]] = []
        t = main.t_whole
        if kind == "motor_tracking":
            fig = _Figure(1 + rows_per, n, title)
            for j in range(n):
                ax = fig.axes[0, j]
                ax.plot(t, main.whole["theta_r"][:, j], **_REFERENCE)
                _plot(ax, t, main.whole["theta_motor"][:, j], lead, names.index(lead))
                ax.set_title(f"motor {j + 1} ({joints[j]}): θ_m of {style_of(lead).label} "
                             "and θ_r", fontsize=9)
                ax.set_ylabel("angle [rad]", fontsize=9)
                ratios = {k: d.views["funnel_ratio"][j] for k, d in data.items()}
                _time_views(fig, 1, j, main, ratios, "z₁ / funnel (edge ±1)", joints[j],
                            whole_run=True)
            refs = [("θ_r (reference)", _REFERENCE)]
        elif kind == "phase_portrait":
            fig = _Figure(rows_per, n, title)
            for j in range(n):
                z = np.linspace(-lens.width[j], lens.width[j], 400)
                bound = lens.true_bound(np.repeat(z[:, None], n, axis=1))[:, j]
                ax = fig.axes[0, j]
                ax.plot(z, bound, **_REFERENCE)
                ax.plot(z, -bound, **_REFERENCE)
                for i, (k, d) in enumerate(data.items()):
                    _plot(ax, d.whole["z1"][:, j], d.whole["dtheta_motor"][:, j], k, i)
                ax.set_title(f"{joints[j]}: the whole constraint", fontsize=9)
                ax.set_ylabel("θ̇_m [rad/s]", fontsize=9)
                for i, (k, d) in enumerate(data.items()):
                    ax = fig.axes[1 + i, j]
                    zk = d.whole["z1"][:, j]
                    wide = 1.15 * float(np.max(np.abs(zk))) or lens.width[j]
                    zz = np.linspace(-wide, wide, 200)
                    bz = lens.true_bound(np.repeat(zz[:, None], n, axis=1))[:, j]
                    ax.plot(zz, bz, **_REFERENCE)
                    ax.plot(zz, -bz, **_REFERENCE)
                    _plot(ax, zk, d.whole["dtheta_motor"][:, j], k, i)
                    ax.set_xlim(-wide, wide)
                    top = _sci(float(d.top_velocity_ratio[j]))
                    ax.set_title(f"{joints[j]}: {style_of(k, i).label}, zoom on its own z₁ "
                                 f"(max |θ̇_m| / bound {top})", fontsize=9)
                    ax.set_ylabel("θ̇_m [rad/s]", fontsize=9)
                fig.axes[-1, j].set_xlabel("z₁ [rad]")
            refs = [("complex constraint ±μ_x(z₁)", _REFERENCE)]
        elif kind == "assistive_torque":
            fig = _Figure(1 + rows_per, n, title)
            for j in range(n):
                ax = fig.axes[0, j]
                ax.plot(t, main.whole["assist_torque_ref"][:, j], **_REFERENCE)
                _plot(ax, t, main.whole["spring_torque"][:, j], lead, names.index(lead))
                ax.set_title(f"{joints[j]}: τ_s of {style_of(lead).label} and τ_r", fontsize=9)
                ax.set_ylabel("torque [N·m]", fontsize=9)
                errors = {k: d.views["torque_error"][j] for k, d in data.items()}
                _time_views(fig, 1, j, main, errors, "τ_r − τ_s [N·m]", joints[j])
            refs = [("τ_r (reference)", _REFERENCE)]
        elif kind == "endpoint":
            fig = _Figure(1 + rows_per, 2, title)
            plane = scenario.task.plane
            ax = fig.axes[0, 0]
            p_d = main.whole["p_desired"] @ plane.T
            ax.plot(p_d[:, 0], p_d[:, 1], **_REFERENCE)
            for i, (k, d) in enumerate(data.items()):
                p = d.whole["p_endpoint"] @ plane.T
                _plot(ax, p[:, 0], p[:, 1], k, i)
            ax.set_aspect("equal", adjustable="datalim")
            ax.set_title("path in the task plane: the three coincide (errors ~1e-3 m)",
                         fontsize=9)
            ax.set_xlabel("x [m]")
            ax.set_ylabel("y [m]")
            ax = fig.axes[0, 1]
            for i, (k, d) in enumerate(data.items()):
                _plot(ax, t, d.whole["endpoint_distance"], k, i)
            ax.set_title("|P_d − P_p|, every controller", fontsize=9)
            ax.set_ylabel("distance [m]", fontsize=9)
            ax.set_xlabel("t [s]")
            for a, axis in enumerate("xy"):
                ax = fig.axes[1, a]
                for i, (k, d) in enumerate(data.items()):
                    _plot(ax, t, d.whole["endpoint_error"][:, a], k, i)
                ax.set_title(f"end-point error {axis}, every controller", fontsize=9)
                ax.set_ylabel(f"error {axis} [m]", fontsize=9)
                base = main.endpoint_error[:, a]
                sl = decimate(len(base))
                for i, (k, d) in enumerate(data.items()):
                    ax = fig.axes[2 + i, a]
                    if k == lead:
                        _plot(ax, t, base[sl], k, i)
                        ax.set_title(f"{style_of(k, i).label}: error {axis} alone", fontsize=9)
                        ax.set_ylabel(f"error {axis} [m]", fontsize=9)
                        continue
                    diff = d.endpoint_error[:, a] - base
                    _plot(ax, t, diff[sl], k, i)
                    ax.axhline(0.0, **_REFERENCE)
                    peak = _sci(float(np.max(np.abs(diff))))
                    ax.set_title(f"{style_of(k, i).label} − {style_of(lead).label}, error "
                                 f"{axis} (own scale; max |·| {peak} m)", fontsize=9)
                    ax.set_ylabel("difference [m]", fontsize=9)
                fig.axes[-1, a].set_xlabel("t [s]")
            refs = [("P_d (desired)", _REFERENCE)]
        elif kind == "adaptive_weights":
            weights = data["uppac"].views if "uppac" in data else {}
            fig = _Figure(4, n, title + " (UPPAC only)")
            if "zeta1_sum" in weights:
                uppac = data["uppac"]
                for j in range(n):
                    for row, key, symbol in ((0, "zeta1_sum", "Σ ζ̂₁"), (2, "zeta2_sum", "Σ ζ̂₂")):
                        views = weights[key][j]
                        ax = fig.axes[row, j]
                        _plot(ax, uppac.t_early, views.early, "uppac")
                        ax.set_title(f"{joints[j]}: {symbol}, start-up 0–{STARTUP_S:g} s",
                                     fontsize=9)
                        ax.set_ylabel(symbol, fontsize=9)
                        ax = fig.axes[row + 1, j]
                        _plot(ax, uppac.t_late, views.late, "uppac")
                        ax.set_title(f"{joints[j]}: {symbol}, t > {STARTUP_S:g} s", fontsize=9)
                        ax.set_ylabel(symbol, fontsize=9)
                    fig.axes[-1, j].set_xlabel("t [s]")
            names_here = ["uppac"] if "uppac" in results else []
            fig.finish(out / filename, names_here)
            return filename
        else:  # control_input
            fig = _Figure(rows_per, 2 * n, title, width=4.4)
            for j in range(n):
                inputs = {k: d.views["u"][j] for k, d in data.items()}
                rates = {k: d.views["u_rate"][j] for k, d in data.items()}
                _time_views(fig, 0, 2 * j, main, inputs, f"u {joints[j]} [N·m]", joints[j])
                _time_views(fig, 0, 2 * j + 1, main, rates, f"u̇ {joints[j]} [N·m/s]",
                            joints[j])
        fig.finish(out / filename, names, refs)
        return filename

    return draw


_FORKED: dict[str, Any] = {}
"""What the forked workers of :func:`write_figures` inherit (set just before the fork)."""


def _draw_forked(offset: int) -> str:
    return str(_FORKED["draw"](offset))
