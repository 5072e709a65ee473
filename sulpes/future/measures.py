"""What the future-work study measures on a run: z₁ on the true state, the constraint ratios,
the hand's error, guard events, and per-lap shares and efforts (docs/future-work.md).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from sulpes.controllers import Funnel, Lens
from sulpes.studies.metrics import true_motor_error
from sulpes.studies.scenarios import Scenario

__all__ = ["constraint_ratios", "guard_total", "hand_error", "holds", "lap_metrics", "lap_windows",
           "patient_effort", "patient_record", "robot_share", "spring_rate_max", "true_motor_error"]


def guard_total(result: Any) -> int:
    """The controller's guard activations over the run (all joints and kinds)."""
    g = result.diagnostics.get("guard_events")
    if g is None:
        return 0
    last = np.asarray(g, dtype=float)[-1]
    return int(np.nansum(last)) if np.all(np.isfinite(last)) else -1


def constraint_ratios(result: Any, scenario: Scenario) -> tuple[np.ndarray, np.ndarray]:
    """Max funnel and velocity ratios per joint (SPEC (12), (~50)) on the true z_1."""
    n = result.theta_link.shape[1]
    z1 = true_motor_error(result)
    funnel = Funnel(scenario.uppac.funnel, n).ratio(result.t, z1)
    lens = Lens(scenario.uppac.lens, n).ratio(z1, result.dtheta_motor)
    with np.errstate(invalid="ignore"):
        return np.nanmax(np.where(np.isnan(funnel), np.inf, funnel), axis=0), \
            np.nanmax(np.where(np.isnan(lens), np.inf, lens), axis=0)


def hand_error(result: Any, scenario: Scenario, phase: np.ndarray | None = None) -> np.ndarray:
    """In-plane distance of the hand from its (possibly warped) desired point [m], (N,)."""
    desired = result.p_desired if phase is None else scenario.task.position(phase)
    return np.asarray(np.linalg.norm((desired - result.p_endpoint) @ scenario.task.plane.T,
                                     axis=1))


def spring_rate_max(result: Any) -> float:
    """max |dτ_s/dt| of the true spring torque [N·m/s] (invariant I3)."""
    rate = np.abs(np.diff(result.spring_torque, axis=0)) / np.diff(result.t)[:, None]
    return float(np.nanmax(rate)) if rate.size else 0.0


def holds(result: Any, scenario: Scenario) -> tuple[bool, dict[str, Any]]:
    """Whether a run held UPPAC's constraints: finite, no guard, both ratios < 1, no
    saturation."""
    fr, vr = constraint_ratios(result, scenario)
    finite = bool(np.all(np.isfinite(result.motor_torque_cmd)))
    saturated = int(np.sum(np.isfinite(result.motor_torque_cmd)
                           & (result.motor_torque_cmd != result.motor_torque)))
    guards = guard_total(result)
    ok = finite and guards == 0 and bool(np.all(fr < 1)) and bool(np.all(vr < 1)) and \
        saturated == 0
    return ok, {"max_funnel_ratio": fr, "max_velocity_ratio": vr, "guard_events": guards,
                "saturated_samples": saturated, "finite": finite}


def lap_windows(phase: np.ndarray, cycle: float, first: int = 1) -> list[tuple[int, np.ndarray]]:
    """Whole laps of the task's own phase: for every lap k ≥ ``first`` that the run completes,
    the mask of the samples with phase in [k T_0, (k + 1) T_0).  ``phase`` is the time for an
    unwarped run, s(t) under a time warp.  Lap 0 is the trainer's calibration lap."""
    phase = np.asarray(phase, dtype=float)
    if phase.size < 2:
        return []
    end = phase[-1] + (phase[-1] - phase[-2])  # the last sample stands for one period
    count = math.floor(end / cycle + 1e-9)
    return [(k, (phase >= k * cycle) & (phase < (k + 1) * cycle)) for k in range(first, count)]


def patient_record(result: Any, stage: Any) -> dict[str, np.ndarray]:
    """The run's torques on the stage's record grid: the robot's τ_s, the patient's whole τ_p
    ((5) as the plant logs it plus what the stage adds), τ_v, τ_need and the true ability."""
    h = stage.history
    idx = np.minimum(np.searchsorted(result.t, h["t"] - 1e-12), len(result.t) - 1)
    return {"t": h["t"], "index": idx, "robot": result.spring_torque[idx],
            "patient": result.patient_torque[idx] + h["torque"], "voluntary": h["voluntary"],
            "need": h["need"], "ability": h["ability"], "effort": h["effort"],
            "fatigued": h["fatigued"]}


def robot_share(record: dict[str, np.ndarray], mask: np.ndarray) -> float:
    """S = Σ_i Σ_{t∈W} |τ_s,i| / Σ_i Σ_{t∈W} (|τ_s,i| + |τ_p,i|) over the window ``mask``."""
    robot = float(np.sum(np.abs(record["robot"][mask])))
    total = robot + float(np.sum(np.abs(record["patient"][mask])))
    return robot / total if total > 0 else math.nan


def patient_effort(record: dict[str, np.ndarray], mask: np.ndarray) -> float:
    """E = Σ_i Σ_{t∈W} |τ_v,i| / Σ_i Σ_{t∈W} |τ_need,i|: the fraction of the torque the
    intended motion needs that the patient supplies voluntarily over ``mask``."""
    need = float(np.sum(np.abs(record["need"][mask])))
    return float(np.sum(np.abs(record["voluntary"][mask]))) / need if need > 0 else math.nan


def lap_metrics(result: Any, stage: Any, sc: Scenario, *, phase: np.ndarray | None = None,
                first: int = 1) -> dict[str, Any]:
    """Per whole lap (k ≥ ``first``): the robot's share, the patient's effort, the mean true
    ability, the largest hand error, both constraint ratios (largest over joints), the mean
    |τ_r| per joint and the largest fatigued fraction M_F."""
    rec = patient_record(result, stage)
    run_phase = result.t if phase is None else np.asarray(phase, dtype=float)
    rec_phase = np.interp(rec["t"], result.t, run_phase)
    n = result.theta_link.shape[1]
    z1 = true_motor_error(result)
    funnel = Funnel(sc.uppac.funnel, n).ratio(result.t, z1)
    lens = Lens(sc.uppac.lens, n).ratio(z1, result.dtheta_motor)
    herr = hand_error(result, sc, None if phase is None else run_phase)
    out: dict[str, list[Any]] = {k: [] for k in ("lap", "share", "effort", "ability",
                                                 "hand_error_max_m", "funnel_ratio_max",
                                                 "velocity_ratio_max", "assist_mean",
                                                 "fatigued_max", "t_start", "t_end")}
    for k, mask in lap_windows(run_phase, sc.task.cycle, first):
        rmask = (rec_phase >= k * sc.task.cycle) & (rec_phase < (k + 1) * sc.task.cycle)
        if not rmask.any():
            continue
        out["lap"].append(k)
        out["share"].append(robot_share(rec, rmask))
        out["effort"].append(patient_effort(rec, rmask))
        out["ability"].append(float(np.mean(rec["ability"][rmask])))
        out["hand_error_max_m"].append(float(np.max(herr[mask])))
        out["funnel_ratio_max"].append(float(np.nanmax(funnel[mask])))
        out["velocity_ratio_max"].append(float(np.nanmax(lens[mask])))
        out["assist_mean"].append(np.mean(np.abs(result.assist_torque_ref[mask]), axis=0))
        out["fatigued_max"].append(float(np.max(rec["fatigued"][rmask])))
        out["t_start"].append(float(result.t[mask][0]))
        out["t_end"].append(float(result.t[mask][-1]))
    return {k: np.asarray(v) for k, v in out.items()}
