"""The files of a ``sulpes hw run`` folder and what is read back from them: the run as a
:class:`~sulpes.SimulationResult` (:func:`loop_result`), ``metrics.json`` (:func:`run_metrics`),
``timing.json`` and ``timing.png`` (:func:`write_timing`), and how a run ended, from its
``timing.json`` document (:func:`run_held`, :func:`summary_lines`).  :mod:`sulpes.hw.run` runs
the loop and writes the folder with these.

On hardware there is no ground truth: the log's "true" signals are the drive's measurements.
"""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from sulpes.controllers.base import Controller
from sulpes.errors import ConfigError
from sulpes.hw.runtime import LoopRun, loop_held
from sulpes.model.robot import Robot
from sulpes.studies.scenarios import Scenario

__all__ = ["loop_result", "no_histogram", "run_held", "run_metrics", "summary_lines",
           "write_timing"]


def run_held(timing: dict[str, Any]) -> bool:
    """Whether a run held, from its ``timing.json`` document: status ``completed``, every
    planned cycle ran, no protective stop (the supervisor's or the loop's), no drive fault, no
    error, and the assist never held at zero.  An older document without those keys: False.

    This is what an exit code should follow: 0 when it held, 1 otherwise.
    """
    return loop_held(timing)


def summary_lines(timing: dict[str, Any]) -> list[str]:
    """What ``sulpes hw run`` prints about a run, from its ``timing.json`` document: how it
    ended and why, the cycles and the timing, the time without assist, and the controller's
    constraint state where it reports one."""
    def us(value: float | None) -> str:
        return "–" if value is None else f"{value:.0f}"

    controller = timing.get("controller") or {}
    lat = timing["latency_us"]
    lines = [f"{timing.get('backend', 'hw')} at {timing['rate_hz']:g} Hz, "
             f"{controller.get('name', 'controller')}: {timing['status']}: {timing['reason']}",
             f"{timing['cycles']} of {timing['cycles_planned']} cycles, {timing['missed']} "
             f"missed; latency p50/p99/max {us(lat['p50'])}/{us(lat['p99'])}/{us(lat['max'])} "
             f"µs"]
    floor = timing.get("floor")
    if floor:
        jit, versus = floor["jitter_us"], timing.get("versus_floor") or {}
        lines.append(f"floor (an empty loop just before, {floor['duration_s']:g} s): "
                     f"{floor['missed']} of {floor['cycles']} missed, longest run "
                     f"{floor['longest_miss_run']}; jitter p99/max {us(jit['p99'])}/"
                     f"{us(jit['max'])} µs"
                     + (f"; the run missed {versus['extra_missed_per_10k']:+.3g} per 10⁴ "
                        f"against it" if versus else ""))
    planned = timing["cycles_planned"] / timing["rate_hz"]
    if timing["assist_held_s"]:
        lines.append(f"no assist for {timing['assist_held_s']:.3g} s of the planned "
                     f"{planned:g} s (held at zero, or the drive off)")
    funnel = controller.get("funnel")
    if funnel:
        peaks = [r for r in funnel["ratio_max"] if r is not None]
        exit_s = funnel["first_exit_s"]
        lines.append(f"funnel ratio max {max(peaks) if peaks else float('nan'):.3g}, on the "
                     "controller's own z₁ (≥ 1: outside"
                     + (f"; first outside at {exit_s:.3f} s)" if exit_s is not None else
                        "; never outside)"))
    if controller.get("ran") and not controller.get("last_command_finite", True):
        lines.append("the controller's last command was not finite")
    return lines


def no_histogram(timing: dict[str, Any]) -> dict[str, Any]:
    """The timing summary without its histogram (for metadata and ``metrics.json``)."""
    return {k: v for k, v in timing.items() if k != "histogram"}


def run_metrics(result: Any, scenario: Scenario, controller: Controller,
                timing: dict[str, Any]) -> dict[str, Any]:
    """``metrics.json``: the paper's metrics over the cycles that ran (None where they cannot
    be computed, with the reason) and the timing summary."""
    from sulpes.studies.metrics import compute_metrics

    doc: dict[str, Any] = {"case": scenario.case, "duration_s": scenario.duration,
                           "timing": no_histogram(timing)}
    try:
        doc["controllers"] = {controller.name: compute_metrics(result, scenario)}
    except (ConfigError, ValueError, IndexError, TypeError) as err:
        doc["controllers"] = {controller.name: None}
        doc["metrics_error"] = str(err)
    return json.loads(json.dumps(doc, default=_json_default), parse_constant=lambda _: None)


def _json_default(value: Any) -> Any:
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return None
    raise TypeError(type(value).__name__)


def loop_result(robot: Robot, scenario: Scenario, controller: Controller, run: LoopRun, *,
                wall_time: float, extra: dict[str, Any] | None = None) -> Any:
    """The run as a :class:`~sulpes.SimulationResult` over the cycles where the controller
    ran: the drive's measurements stand in for the true state; the timing of every cycle is in
    ``diagnostics`` (``latency_us``, ``jitter_us``, ``missed``, ``drive_command``), and so is
    the controller's deflection at each measurement's instant (``deflection_at_sample``:
    :func:`_deflection_at_samples`, for the metrics)."""
    from sulpes import SimulationResult
    from sulpes.controllers.base import jsonable

    rows = np.nonzero(run.ran)[0]
    m = run.measurement
    n = robot.nq
    t = run.deadline[rows]
    nan = np.full((len(rows), n), np.nan)
    limit = robot.torque_limit
    p_endpoint = np.array([robot.end_effector_position(q) for q in m["theta_link"][rows]]) \
        if len(rows) else np.zeros((0, 3))
    diagnostics = {k: v[rows] for k, v in run.diagnostics.items()}
    if diagnostics.get("guard_events") is not None and diagnostics["guard_events"].ndim == 2:
        # Per-joint guard counts summed, as the simulator's loop logs them.
        diagnostics["guard_events"] = diagnostics["guard_events"].sum(axis=1)
    sample_deflection = _deflection_at_samples(diagnostics, m["theta_link"][rows], t,
                                               m["sample_time"][rows, 0], run.params.period)
    if sample_deflection is not None:
        diagnostics["deflection_at_sample"] = sample_deflection
    diagnostics["drive_command"] = run.drive_command[rows]
    diagnostics["latency_us"] = run.latency[rows] * 1e6
    diagnostics["jitter_us"] = run.jitter[rows] * 1e6
    diagnostics["missed"] = run.missed[rows].astype(float)
    metadata = {
        "controller": {"name": controller.name, "parameters": controller.parameters()},
        "robot": {"path": str(robot.path), "name": robot.name,
                  "joint_names": list(robot.joint_names),
                  "end_effector": {"frame": robot.end_effector_frame,
                                   "offset": robot.end_effector_offset.tolist()}},
        "scenario": {"case": scenario.case, "description": scenario.description},
        "task": jsonable(dataclasses.asdict(scenario.task)),
        "duration_s": scenario.duration,
        "control_period_s": run.params.period,
        "wall_time_s": wall_time,
        "status": run.status,
        "reason": run.reason,
        "loop_status": run.loop_status,
        "stop": run.stop,
        "assist_held_s": run.assist_held_s,
        **(extra or {}),
    }
    return SimulationResult(
        t=t, theta_link=m["theta_link"][rows], dtheta_link=m["dtheta_link"][rows],
        theta_motor=m["theta_motor"][rows], dtheta_motor=m["dtheta_motor"][rows],
        meas_theta_link=m["theta_link"][rows], meas_dtheta_link=m["dtheta_link"][rows],
        meas_theta_motor=m["theta_motor"][rows], meas_dtheta_motor=m["dtheta_motor"][rows],
        meas_spring_torque=m["spring_torque"][rows], spring_torque=m["spring_torque"][rows],
        theta_d=run.reference["theta"][rows], dtheta_d=run.reference["dtheta"][rows],
        ddtheta_d=run.reference["ddtheta"][rows], motor_torque_cmd=run.command[rows],
        motor_torque=np.clip(run.drive_command[rows], -limit, limit),
        assist_torque_ref=nan.copy(), patient_torque=nan.copy(),
        p_desired=scenario.task.position(t), p_endpoint=p_endpoint,
        diagnostics=diagnostics, metadata=json.loads(json.dumps(metadata,
                                                                default=_json_default)))


def _deflection_at_samples(diagnostics: dict[str, np.ndarray], theta_link: np.ndarray,
                           t: np.ndarray, sample_t: np.ndarray,
                           period: float) -> np.ndarray | None:
    """The controller's admittance deflection Δθ of (8) at the instant each measurement was
    taken, shape (N, n), or ``None`` where the controller logs no motor reference.

    The metrics' z₁ on the measured state, θ_m − (θ_l + Δθ), needs the Δθ that the controller
    had for the measurement's own instant (``sample_t``: the sample time the controller was
    given, a planted delay's included; the cycle's time ``t`` where it is NaN).  A cycle's Δθ
    is for the instant of the state the controller ran on: its sample's, or, for a trainer
    that predicts over the I/O delay, that instant plus the horizon (its ``state_time``).  A
    measurement takes its own cycle's Δθ where that cycle's instant lies within half a period
    of its own (always, without a prediction: stale and repeated samples included), else that
    of the cycle whose instant is nearest its own (the earlier of two as near, to 1 % of a
    period).
    """
    from sulpes.studies.metrics import logged_deflection

    deflection = logged_deflection(diagnostics, theta_link)
    if deflection is None:
        return None
    if not len(t) or "state_time" not in diagnostics:
        return deflection.copy()
    taken = np.where(np.isfinite(sample_t), sample_t, t)
    instants = np.asarray(diagnostics["state_time"], dtype=float).reshape(len(t), -1)[:, 0]
    instants = np.where(np.isfinite(instants), instants, taken)
    cycle = np.arange(len(t))
    elsewhere = ~(np.abs(instants - taken) <= 0.5 * period)
    ordered = np.maximum.accumulate(instants)
    wanted = taken[elsewhere]
    before = np.searchsorted(ordered, wanted, side="right") - 1  # the last not after it
    after = before + 1
    last = len(t) - 1
    gap_before = np.where(before >= 0, wanted - ordered[np.clip(before, 0, last)], np.inf)
    gap_after = np.where(after <= last, ordered[np.clip(after, 0, last)] - wanted, np.inf)
    cycle[elsewhere] = np.where(gap_after < gap_before - 0.01 * period, after, before)
    return deflection[np.clip(cycle, 0, last)]


def write_timing(folder: Path, run: LoopRun, timing: dict[str, Any]) -> None:
    """``timing.json`` and ``timing.png`` (latency and jitter histograms and time series)."""
    (folder / "timing.json").write_text(json.dumps(timing, indent=2, allow_nan=False) + "\n")
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    count = run.cycles_run
    t = run.deadline[:count]
    latency = run.latency[:count] * 1e6
    jitter = run.jitter[:count] * 1e6
    period_us = run.params.period * 1e6
    floor = run.floor
    fig, axes = plt.subplots(2, 2, figsize=(11, 6.5))
    for col, (name, values) in enumerate((("read→write latency", latency),
                                          ("wake-up jitter", jitter))):
        finite = values[np.isfinite(values)]
        empty = np.zeros(0)
        if floor is not None:
            empty = (floor.latency if col == 0 else floor.jitter) * 1e6
            empty = empty[np.isfinite(empty)]
        both = np.concatenate([finite, empty])
        edges = np.histogram_bin_edges(both, bins=60) if both.size else 60
        ax = axes[0, col]
        if finite.size:
            ax.hist(finite, bins=edges, log=True, color="C0" if col == 0 else "C1",
                    label=f"run ({len(finite)} cycles)")
        if empty.size:
            ax.hist(empty, bins=edges, log=True, histtype="step", color="0.3",
                    label=f"floor: empty loop ({len(empty)} cycles)")
        ax.axvline(period_us, color="k", ls="--", lw=0.8, label="period")
        ax.set_xlabel(f"{name} [µs]")
        ax.set_ylabel("cycles")
        ax.legend(loc="upper right")
        ax = axes[1, col]
        if floor is not None:
            # The floor's cycles before t = 0, on the same axis.
            empty = (floor.latency if col == 0 else floor.jitter) * 1e6
            t_floor = (np.arange(len(empty)) - len(empty)) / floor.rate_hz
            ax.plot(t_floor, empty, ".", ms=1.5, color="0.5")
            if np.any(floor.missed):
                ax.plot(t_floor[floor.missed], np.full(int(np.sum(floor.missed)), period_us),
                        "x", color="0.3", ms=4, label=f"floor missed ({int(np.sum(floor.missed))})")
            ax.axvline(0.0, color="0.5", lw=0.6)
        ax.plot(t, values, ".", ms=1.5, color="C0" if col == 0 else "C1")
        missed = run.missed[:count]
        if np.any(missed):
            ax.plot(t[missed], np.full(int(np.sum(missed)), period_us), "rx", ms=4,
                    label=f"missed ({int(np.sum(missed))})")
        if ax.get_legend_handles_labels()[0]:
            ax.legend(loc="upper right")
        ax.set_xlabel("t [s] (the floor before 0)" if floor is not None else "t [s]")
        ax.set_ylabel(f"{name} [µs]")
    lat, jit = timing["latency_us"], timing["jitter_us"]

    def fmt(v: float | None) -> str:
        return "–" if v is None else f"{v:.0f}"

    floor_doc = timing.get("floor")
    floor_line = "" if not floor_doc else (
        f"\nfloor (empty loop just before): {floor_doc['missed']} of {floor_doc['cycles']} "
        f"missed; jitter p99/max {fmt(floor_doc['jitter_us']['p99'])}/"
        f"{fmt(floor_doc['jitter_us']['max'])} µs")
    fig.suptitle(f"{timing.get('backend', '')} at {run.params.rate_hz:g} Hz, {run.status}: "
                 f"{count} of {run.params.cycles} cycles, "
                 f"{timing['missed']} missed; latency p50/p99/max {fmt(lat['p50'])}/"
                 f"{fmt(lat['p99'])}/{fmt(lat['max'])} µs; jitter p99 {fmt(jit['p99'])} µs "
                 f"({run.scheduler}, load {timing.get('load_average')}){floor_line}",
                 fontsize=9)
    fig.tight_layout()
    fig.savefig(folder / "timing.png", dpi=110)
    plt.close(fig)
