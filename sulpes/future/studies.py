"""The four studies of ``sulpes study future-work``, each against the paper's UPPAC under the
same conditions: noise, assist as needed, adaptive speed, hardware timing.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from typing import Any

import numpy as np

from sulpes.controllers.trainer import AssistParams, PhaseTable, SpeedParams, Trainer
from sulpes.errors import SulpesError
from sulpes.future.measures import (
    constraint_ratios,
    guard_total,
    hand_error,
    holds,
    lap_metrics,
    patient_record,
    robot_share,
    spring_rate_max,
    true_motor_error,
)
from sulpes.future.options import StudyOptions
from sulpes.future.setup import (
    HW_C2,
    HW_IMPEDANCE_DAMPING,
    HW_LOOP_GAIN,
    CueStage,
    acting_share_bound,
    error_allowance,
    link_inertia,
    make_trainer,
    need_tables,
    phase_table,
    run_acting,
    task_torque,
)
from sulpes.future.verdicts import (
    I3_DEFAULT,
    TOL_PERIOD,
    beyond_verdict,
    share_verdict,
    speed_verdict,
)
from sulpes.model.patient import (
    ConstantActivity,
    Fatigue,
    Patient,
    PatientModel,
    PiecewiseLinearActivity,
    Slacking,
    Voluntary,
    intended_torque,
    schedule_on,
)
from sulpes.model.robot import Robot
from sulpes.studies.scenarios import Scenario, case1, case2, plant_times, run_scenario
from sulpes.tasks import solve_joint_trajectory

__all__ = ["SPEED_HISTORY", "SWEEP_ABILITIES", "TARGET_ABILITY", "acting_patient", "assist_for",
           "period_limit", "scaled_case2", "session_patient", "study_assist", "study_noise",
           "study_speed", "study_timing", "sweep_patient"]


def scaled_case2(scale: float) -> Scenario:
    """Case 2 over 25·scale s, with its k_p schedule compressed by the same factor."""
    sc = case2(25.0 * scale)
    activity = sc.patient.activity
    if isinstance(activity, PiecewiseLinearActivity) and scale != 1.0:
        activity = PiecewiseLinearActivity(times=tuple(t * scale for t in activity.times),
                                           values=activity.values)
        sc = dataclasses.replace(sc, patient=dataclasses.replace(sc.patient, activity=activity))
    return sc


# ---------------------------------------------------------------------------------- studies
def study_noise(robot: Robot, sc: Scenario, traj: Any) -> tuple[dict[str, Any], dict[str, Any]]:
    """UPPAC and ``uppac_kf`` on case 2 with the same noise (seed)."""
    base = run_scenario(robot, sc, "uppac", trajectory=traj)
    robust = run_scenario(robot, sc, make_trainer("uppac_kf", sc, robot.nq), trajectory=traj)
    fr, vr = constraint_ratios(robust, sc)
    bfr, bvr = constraint_ratios(base, sc)
    out = {
        "baseline_input_std": np.std(base.motor_torque, axis=0),
        "robust_input_std": np.std(robust.motor_torque, axis=0),
        "robust_motor_error_mae": np.mean(np.abs(true_motor_error(robust)), axis=0),
        "baseline_motor_error_mae": np.mean(np.abs(true_motor_error(base)), axis=0),
        "robust_max_funnel_ratio": fr,
        "robust_max_velocity_ratio": vr,
        "robust_guard_events": guard_total(robust),
    }
    steady = base.t > min(2.0, 0.5 * float(base.t[-1]))
    details = {"baseline_max_funnel_ratio": bfr, "baseline_max_velocity_ratio": bvr,
               "baseline_guard_events": guard_total(base),
               "baseline_input_std_steady": np.std(base.motor_torque[steady], axis=0),
               "robust_input_std_steady": np.std(robust.motor_torque[steady], axis=0),
               "robust_spring_rate_max": spring_rate_max(robust),
               "_runs": {"baseline": base, "robust": robust}}
    return out, details


# ---------------------------------------------------------------------------------- patients
SWEEP_ABILITIES = (0.2, 0.4, 0.6, 0.8, 1.0)
"""The constant abilities of the share sweep; 0.8 is the target's."""
TARGET_ABILITY = 0.8


def acting_patient(base: Patient, ability: Any) -> PatientModel:
    """The study's patient: voluntary effort with slacking and fatigue at their cited defaults
    (docs/patients.md), on top of the paper's (5) ``base``; ``ability`` a number or a
    schedule."""
    return PatientModel(base=base, voluntary=Voluntary(ability), slacking=Slacking(),
                        fatigue=Fatigue())


def sweep_patient(sc: Scenario, ability: float) -> PatientModel:
    """A patient of constant ``ability``: (5) with k_p = ability and case 2's tremor."""
    return acting_patient(dataclasses.replace(sc.patient, activity=ConstantActivity(ability)),
                          ability)


def session_patient(sc: Scenario) -> PatientModel:
    """The therapy session's patient: (5) as in case 2 and the voluntary ability following
    the same recovery-then-fatigue schedule k_p(t) (0.1 → 1.0 → 0.1)."""
    return acting_patient(sc.patient, sc.patient.activity)


def assist_for(robot: Robot, sc: Scenario, traj: Any, need: np.ndarray, model: PatientModel,
               band: float) -> AssistParams:
    """The trainer's assistance settings, each computed from the robot, the task and the
    patient model, not chosen: e*_max from the band, e*_min = e*_max/4, s_full the share a
    fully able patient of the model supplies within the band, τ̄_ref the torque the task needs
    (a lap mean of |τ_need|)."""
    e_max = error_allowance(robot, traj.theta, sc.task.plane, band)
    bound = acting_share_bound(robot, traj.theta, model, e_max)
    cycle = sc.task.cycle
    reference = task_torque(need, traj.t, cycle) if traj.t[-1] >= cycle else \
        np.mean(np.abs(need), axis=0)
    return AssistParams(error_max=tuple(e_max), error_min=tuple(e_max / 4),
                        share_full=max(min(bound, 1.0), 1e-3), lap_time=cycle,
                        reference_torque=tuple(float(x) for x in reference))


def _run_summary(result: Any, stage: Any, sc: Scenario, laps: dict[str, Any],
                 phase: np.ndarray | None = None) -> dict[str, Any]:
    fr, vr = constraint_ratios(result, sc)
    measured = laps["share"]
    return {"share_laps": laps["share"], "effort_laps": laps["effort"],
            "ability_laps": laps["ability"], "laps": laps["lap"],
            "share": _pooled_share(result, stage, sc, laps, phase),
            "effort": float(np.mean(laps["effort"])) if len(measured) else None,
            "max_hand_error_m": float(np.max(hand_error(result, sc, phase))),
            "max_funnel_ratio": fr, "max_velocity_ratio": vr,
            "guard_events": guard_total(result), "spring_rate_max": spring_rate_max(result),
            "fatigued_max": float(np.max(stage.history["fatigued"]))
            if len(stage.history["t"]) else None}


def _pooled_share(result: Any, stage: Any, sc: Scenario, laps: dict[str, Any],
                  phase: np.ndarray | None) -> float | None:
    """The robot's share over all measured laps together (one window of whole laps)."""
    if not len(laps["lap"]):
        return None
    rec = patient_record(result, stage)
    run_phase = result.t if phase is None else np.asarray(phase, dtype=float)
    rp = np.interp(rec["t"], result.t, run_phase)
    lo, hi = int(laps["lap"][0]) * sc.task.cycle, (int(laps["lap"][-1]) + 1) * sc.task.cycle
    return robot_share(rec, (rp >= lo) & (rp < hi))


# ---------------------------------------------------------------------------------- studies
def study_assist(robot: Robot, sc: Scenario, traj: Any, band: float,
                 sweep_duration: float, abilities: tuple[float, ...] = SWEEP_ABILITIES
                 ) -> tuple[dict[str, Any], dict[str, Any]]:
    """Assist as needed on a patient who acts: plain UPPAC (the non-adaptive baseline) and
    ``uppac_aan`` on the same patient and seed, (a) over a therapy session whose ability
    rises and falls, (b) at constant abilities 0.2 … 1.0."""
    need = intended_torque(robot, traj.theta, traj.dtheta, traj.ddtheta)
    session = session_patient(sc)
    assist = assist_for(robot, sc, traj, need, session, band)
    runs: dict[str, Any] = {}
    for label, controller in (("baseline", "uppac"),
                              ("trainer", make_trainer("uppac_aan", sc, robot.nq,
                                                       assist=assist))):
        result, stage = run_acting(robot, sc, controller, traj, session, need=need)
        runs[label] = (result, stage, lap_metrics(result, stage, sc))
    base_res, base_stage, base_laps = runs["baseline"]
    res, stage, laps = runs["trainer"]
    trainer_sum = _run_summary(res, stage, sc, laps)
    baseline_sum = _run_summary(base_res, base_stage, sc, base_laps)
    beyond = beyond_verdict(laps, base_laps)
    # the weak and strong laps of the session: the measured laps of lowest and highest ability
    weak = strong = np.full(robot.nq, math.nan)
    ratio = math.nan
    if len(laps["lap"]):
        ab = laps["ability"]
        weak = np.mean(laps["assist_mean"][np.isclose(ab, ab.min())], axis=0)
        strong = np.mean(laps["assist_mean"][np.isclose(ab, ab.max())], axis=0)
        ratio = float(np.sum(strong) / np.sum(weak))

    sweep: list[dict[str, Any]] = []
    sc_sweep = sc.with_duration(sweep_duration)
    traj_sweep = solve_joint_trajectory(robot, sc_sweep.task, plant_times(sc_sweep))
    need_sweep = intended_torque(robot, traj_sweep.theta, traj_sweep.dtheta, traj_sweep.ddtheta)
    for ability in abilities:
        model = sweep_patient(sc_sweep, ability)
        point: dict[str, Any] = {"ability": ability}
        for label, controller in (("baseline", "uppac"),
                                  ("trainer", make_trainer("uppac_aan", sc_sweep, robot.nq,
                                                           assist=assist))):
            r, st = run_acting(robot, sc_sweep, controller, traj_sweep, model, need=need_sweep)
            point[label] = _run_summary(r, st, sc_sweep, lap_metrics(r, st, sc_sweep))
            if ability == TARGET_ABILITY:
                runs[f"sweep_{label}"] = (r, st, None)
        point["share_ratio"] = share_verdict(point["trainer"]["share"],
                                             point["baseline"]["share"])[1]
        sweep.append(point)
    target = next(p for p in sweep if p["ability"] == TARGET_ABILITY)
    tr_t = target["trainer"]
    out = {"assist_weak": weak, "assist_strong": strong, "assist_ratio": ratio,
           "max_hand_error_m": trainer_sum["max_hand_error_m"],
           "max_funnel_ratio": trainer_sum["max_funnel_ratio"],
           "max_velocity_ratio": trainer_sum["max_velocity_ratio"],
           "guard_events": trainer_sum["guard_events"],
           "patient": sweep_patient(sc_sweep, TARGET_ABILITY).parameters(),
           "baseline_share": target["baseline"]["share"], "trainer_share": tr_t["share"],
           "share_ratio": target["share_ratio"], "beyond_baseline": bool(beyond["met"])}
    ability_est = np.asarray(res.diagnostics["ability"], dtype=float) \
        if "ability" in res.diagnostics else np.zeros(len(res.t))
    details = {"session_patient": session.parameters(), "assist": dataclasses.asdict(assist),
               "error_allowance_rad": np.asarray(assist.error_max),
               "share_bound": assist.share_full,
               "session": {"trainer": trainer_sum, "baseline": baseline_sum,
                           "beyond": beyond,
                           "lap_metrics": {"trainer": laps, "baseline": base_laps}},
               "sweep": sweep, "sweep_duration_s": sweep_duration, "band": band,
               "target_ability": TARGET_ABILITY,
               "spring_rate_max": trainer_sum["spring_rate_max"],
               "spring_rate_bound": I3_DEFAULT,
               "ability_estimate_max": float(np.max(ability_est)),
               "_runs": runs, "_assist": assist, "_ability_estimate": ability_est}
    return out, details


SPEED_HISTORY = ("phase", "phase_rate", "period", "period_target", "ability", "assist_scale",
                 "error_filtered", "error_target",
                 "deflection", "guard_events", "theta_r", "z1")
"""What the adaptive-speed trainer keeps itself (the loop does not log a plain controller's
diagnostics when a link-torque stage is in it)."""


def period_limit(table: PhaseTable, nominal_period: float) -> float:
    """The fastest period the velocity bound μ_a allows on the task: T_0 / min_s r_cap(s), with
    r_cap the governor's cap of :func:`~sulpes.future.setup.phase_table` (margin·μ_a/|θ_m′|)."""
    return nominal_period / float(np.min(table.rate_cap))


def _first_time(t: np.ndarray, value: np.ndarray, since: float | None,
                level: float) -> float | None:
    """The first time at or after ``since`` that ``value`` reaches ``level`` (None: never)."""
    if since is None:
        return None
    hits = np.flatnonzero((t >= since) & (value >= level))
    return float(t[hits[0]]) if hits.size else None


def study_speed(robot: Robot, sc: Scenario, traj: Any, assist: AssistParams
                ) -> tuple[dict[str, Any], dict[str, Any]]:
    """``uppac_speed`` on the session's acting patient, who follows the trainer's warped cue
    online (:class:`~sulpes.future.setup.CueStage`); the period runs from the fastest the
    velocity bound allows (computed from the task) up to 8 s."""
    cycle = sc.task.cycle
    # the table covers the run at any period down to 3 s, below every limit μ_a allows
    horizon = max(sc.duration * cycle / 3.0, cycle) + 3.0
    table = phase_table(robot, sc.task, horizon, velocity_bound=sc.uppac.lens.amplitude,
                        spring_stiffness=sc.admittance.spring_stiffness)
    limit = period_limit(table, cycle)
    speed = SpeedParams(nominal_period=cycle, period_min=limit, period_max=8.0)
    trainer = make_trainer("uppac_speed", sc, robot.nq, assist=assist, speed=speed, table=table,
                           history=SPEED_HISTORY)
    assert isinstance(trainer, Trainer)  # a time warp keeps Python stages
    model = session_patient(sc)
    times = 0.5 * sc.dt * np.arange(2 * len(traj) - 1)
    ability = schedule_on(model.voluntary.ability, times) \
        if model.voluntary is not None else np.zeros(len(times))
    stage = CueStage(model, sc.dt, trainer, table, need_tables(robot, table), traj, ability)
    result, _ = run_acting(robot, sc, trainer, traj, model, stage=stage)
    result.diagnostics.update(trainer.history)
    d = result.diagnostics
    phase = np.asarray(d["phase"], dtype=float)
    period = np.asarray(d["period"], dtype=float)
    done = np.flatnonzero(phase >= cycle)
    calibration_end = float(result.t[done[0]]) if done.size else math.inf
    verdict = speed_verdict(result.t, period, calibration_end, limit, speed.period_max)
    fr, vr = constraint_ratios(result, sc)
    laps = lap_metrics(result, stage, sc, phase=phase)
    margin = 0.85
    out = {"period_limit_s": limit, "period_min_s": verdict["period_min_s"],
           "period_max_s": verdict["period_max_s"],
           "reached_by_adaptation": bool(verdict["met"]),
           "max_hand_error_m": float(np.max(hand_error(result, sc, phase))),
           "max_funnel_ratio": fr, "guard_events": guard_total(result)}
    ability_est = np.asarray(d["ability"], dtype=float)
    after = result.t >= calibration_end
    details = {"rate_cap_max": float(np.max(table.rate_cap)),
               "rate_cap_min": float(np.min(table.rate_cap)),
               "governor_margin": margin,
               "motor_speed_use_at_nominal": margin / float(np.min(table.rate_cap)),
               "period_limit_without_margin_s": limit * margin,
               "calibration_end_s": calibration_end, "verdict": verdict,
               "max_velocity_ratio": vr, "spring_rate_max": spring_rate_max(result),
               "ability_max_after_calibration": float(np.max(ability_est[after]))
               if after.any() else None,
               "ability_min_after_peak": float(np.min(ability_est[after][int(np.argmax(
                   ability_est[after])):])) if after.any() else None,
               "lap_metrics": laps, "patient": model.parameters(),
               "slow_end_asked_at_s": _first_time(result.t, np.asarray(d["period_target"],
                                                                        dtype=float),
                                                  verdict["minimum_at_s"],
                                                  speed.period_max - TOL_PERIOD),
               "run_end_s": float(result.t[-1]),
               "_runs": {"speed": result}, "_speed": speed, "_stage": stage}
    return out, details


def study_timing(robot: Robot, options: StudyOptions,
                 progress: Callable[[str], None] | None = None
                 ) -> tuple[dict[str, Any], dict[str, Any]]:
    """UPPAC and ``uppac_hw`` on case 1 over control periods × measurement delays."""
    base = case1(options.timing_duration)
    traj = solve_joint_trajectory(robot, base.task, plant_times(base))
    paper: list[list[bool]] = []
    variant: list[list[bool]] = []
    cells: list[dict[str, Any]] = []
    for period in options.control_periods:
        row_p: list[bool] = []
        row_v: list[bool] = []
        for delay in options.delays:
            lag = math.ceil(delay / period - 1e-9) if delay > 0 else 0
            effective = lag * period
            sc = dataclasses.replace(base, control_period=None if abs(period - base.dt) < 1e-12
                                     else period, measurement_delay=effective)
            cell: dict[str, Any] = {"control_period_s": period, "delay_s": delay,
                                    "effective_delay_s": effective}
            for label, row in (("paper", row_p), ("variant", row_v)):
                controller: Any = "uppac" if label == "paper" else make_trainer(
                    "uppac_hw", sc, robot.nq, delay=effective, robot=robot)
                try:
                    result = run_scenario(robot, sc, controller, trajectory=traj)
                    ok, info = holds(result, sc)
                except (SulpesError, ArithmeticError, ValueError) as err:
                    ok, info = False, {"error": f"{type(err).__name__}: {str(err)[:160]}"}
                row.append(ok)
                cell[label] = {"holds": ok, **info}
                if progress is not None:
                    progress(f"timing {label} period {period * 1e3:g} ms delay "
                             f"{delay * 1e3:g} ms: {'holds' if ok else 'fails'}")
            cells.append(cell)
        paper.append(row_p)
        variant.append(row_v)
    out = {"control_period_s": list(options.control_periods), "delay_s": list(options.delays),
           "paper_holds": paper, "variant_holds": variant}
    return out, {"cells": cells, "duration_s": options.timing_duration,
                 "variant_gains": {"impedance_damping_max": HW_IMPEDANCE_DAMPING,
                                   "impedance_loop_gain_max": HW_LOOP_GAIN,
                                   "link_inertia": link_inertia(robot).tolist(),
                                   "c2": HW_C2}}
