"""The future-work study's targets and their verdicts: each says whether it is met and why,
every number in its text the run's own (docs/future-work.md).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from sulpes.future.options import StudyOptions

__all__ = ["I3_DEFAULT", "TOL_PERIOD", "baseline_checks", "beyond_verdict", "num", "share_verdict",
           "speed_verdict", "target_verdicts"]


I3_DEFAULT = 500.0
"""The supervisor's default spring-torque-rate bound [N·m/s] (I3), for the report."""


TOL_PERIOD = 0.05
"""How close [s] the period must come to an end of its range to count as reaching it."""


def share_verdict(trainer_share: float | None, baseline_share: float | None,
                  factor: float = 0.5) -> tuple[bool, float | None]:
    """The trainer's robot share is at most ``factor`` × the baseline's (same patient, same
    seed, same laps).  Returns (met, trainer/baseline)."""
    if trainer_share is None or baseline_share is None or not (
            math.isfinite(trainer_share) and math.isfinite(baseline_share)) or \
            baseline_share <= 0:
        return False, None
    ratio = trainer_share / baseline_share
    return ratio <= factor, ratio


def beyond_verdict(trainer: dict[str, Any], baseline: dict[str, Any],
                   times: float = 2.0) -> dict[str, Any]:
    """The share falls with recovery and rises with fatigue beyond the baseline.

    Over the measured laps (after the calibration lap) of a recovery-then-fatigue session,
    the *strong* laps are those whose mean true ability is at least the median of the laps',
    *early* the laps before the first strong one, *late* those after the last.  For each
    controller c: fall_c = S_c(early) − S_c(strong), rise_c = S_c(late) − S_c(strong) (means
    over the laps).  Met when fall_T − fall_B and rise_T − rise_B both exceed ``times`` × the
    baseline's lap-to-lap spread (the standard deviation of its lap shares) and zero."""
    ability = np.asarray(baseline.get("ability", []), dtype=float)
    s_t = np.asarray(trainer.get("share", []), dtype=float)
    s_b = np.asarray(baseline.get("share", []), dtype=float)
    out: dict[str, Any] = {"met": False, "laps": len(s_b)}
    if len(s_b) < 3 or len(s_t) != len(s_b):
        out["why"] = f"needs at least 3 whole laps after the calibration lap, has {len(s_b)}"
        return out
    strong = ability >= np.median(ability)
    first, last = int(np.argmax(strong)), len(strong) - 1 - int(np.argmax(strong[::-1]))
    early, late = np.arange(len(strong)) < first, np.arange(len(strong)) > last
    if not early.any() or not late.any():
        out["why"] = "the session has no weak lap before and after its strong laps"
        return out

    def fall_rise(share: np.ndarray) -> tuple[float, float]:
        mid = float(np.mean(share[strong]))
        return float(np.mean(share[early])) - mid, float(np.mean(share[late])) - mid

    fall_t, rise_t = fall_rise(s_t)
    fall_b, rise_b = fall_rise(s_b)
    spread = float(np.std(s_b))
    beyond_fall, beyond_rise = fall_t - fall_b, rise_t - rise_b
    out.update(fall_trainer=fall_t, rise_trainer=rise_t, fall_baseline=fall_b,
               rise_baseline=rise_b, beyond_fall=beyond_fall, beyond_rise=beyond_rise,
               baseline_spread=spread, threshold=times * spread,
               strong_laps=[int(k) for k in np.asarray(baseline["lap"])[strong]],
               early_laps=[int(k) for k in np.asarray(baseline["lap"])[early]],
               late_laps=[int(k) for k in np.asarray(baseline["lap"])[late]])
    out["met"] = bool(beyond_fall > 0 and beyond_rise > 0 and beyond_fall >= times * spread
                      and beyond_rise >= times * spread)
    return out


def speed_verdict(t: np.ndarray, period: np.ndarray, calibration_end: float, limit: float,
                  slowest: float, tol: float = TOL_PERIOD) -> dict[str, Any]:
    """The period spans [``limit``, ``slowest``], both ends reached after the calibration lap
    by adaptation.  After calibration the period starts at ``slowest`` (the ability estimate
    is held at 0 while the first lap calibrates), so the fast end is the smallest period after
    the calibration lap, and the slow end counts only after that minimum: the period must come
    back to ``slowest``.  Both within ``tol``."""
    t, period = np.asarray(t, dtype=float), np.asarray(period, dtype=float)
    after = t >= calibration_end
    out: dict[str, Any] = {"met": False, "period_min_s": None, "period_max_s": None,
                           "minimum_at_s": None}
    if not after.any():
        return out
    p_after = period[after]
    k = int(np.argmin(p_after))
    out["period_min_s"] = float(p_after[k])
    out["minimum_at_s"] = float(t[after][k])
    out["period_max_s"] = float(np.max(p_after[k:]))
    out["met"] = bool(out["period_min_s"] <= limit + tol
                      and out["period_max_s"] >= slowest - tol)
    return out


def target_verdicts(fut: dict[str, Any], det: dict[str, Any], options: StudyOptions
                    ) -> list[tuple[str, bool, str]]:
    """Every target of the study as (target, met, what was measured), noise first and timing
    last; every number in a text is the run's."""
    n, t = fut["noise"], fut["timing"]
    out: list[tuple[str, bool, str]] = []
    b_std, r_std = float(np.sum(n["baseline_input_std"])), float(np.sum(n["robust_input_std"]))
    out.append(("Noise: STD u at least 5x lower (joint-summed)", r_std * 5 <= b_std,
                f"{b_std:.3g} -> {r_std:.3g} N·m ({b_std / max(r_std, 1e-300):.1f}x)"))
    b_mae = float(np.sum(n["baseline_motor_error_mae"]))
    r_mae = float(np.sum(n["robust_motor_error_mae"]))
    out.append(("Noise: true MAE z1 at most 2x UPPAC's", r_mae <= 2 * b_mae,
                f"{r_mae:.3g} vs {b_mae:.3g} rad ({r_mae / max(b_mae, 1e-300):.2f}x)"))
    ok = bool(np.all(np.asarray(n["robust_max_funnel_ratio"]) < 1)
              and np.all(np.asarray(n["robust_max_velocity_ratio"]) < 1))
    out.append(("Noise: both constraint ratios < 1", ok,
                f"funnel {np.round(n['robust_max_funnel_ratio'], 3).tolist()}, velocity "
                f"{np.round(n['robust_max_velocity_ratio'], 3).tolist()}"))
    out.append(("Noise: no guard event", n["robust_guard_events"] == 0,
                f"{n['robust_guard_events']} guard events"))
    out.extend(_adaptation_verdicts(fut, det, options))
    try:
        i = [round(p, 9) for p in t["control_period_s"]].index(1e-3)
        j = [round(d, 9) for d in t["delay_s"]].index(1e-3)
        ok, text = bool(t["variant_holds"][i][j]), f"variant {'holds' if t['variant_holds'][i][j] else 'fails'}, paper {'holds' if t['paper_holds'][i][j] else 'fails'} at 1 ms / 1 ms"  # noqa: E501
    except ValueError:
        ok, text = False, "the grid has no 1 ms / 1 ms cell"
    out.append(("Timing: the variant holds at 1 ms with a 1 ms delay", ok, text))
    return out


def num(value: Any, fmt: str = ".3f") -> str:
    """``value`` as the report writes it: ``n/a`` where it is missing or not finite."""
    return "n/a" if value is None or (isinstance(value, float) and not math.isfinite(value)) \
        else format(value, fmt)


def _adaptation_verdicts(fut: dict[str, Any], det: dict[str, Any], options: StudyOptions
                         ) -> list[tuple[str, bool, str]]:
    """The assist-as-needed and adaptive-speed verdicts; every number in a text is the run's."""
    a, s = fut["adaptive_admittance"], fut["adaptive_speed"]
    ad, sd = det["adaptive_admittance"], det["adaptive_speed"]
    out: list[tuple[str, bool, str]] = []
    target = next(p for p in ad["sweep"] if p["ability"] == ad["target_ability"])
    tr, bl = target["trainer"], target["baseline"]
    met, ratio = share_verdict(a["trainer_share"], a["baseline_share"])
    text = (f"robot share {num(a['trainer_share'])} vs UPPAC {num(a['baseline_share'])} "
            f"(ratio {num(ratio)}) over laps {_laps(tr['laps'])} of "
            f"{ad['sweep_duration_s']:g} s runs; patient effort {num(tr['effort'])} vs UPPAC "
            f"{num(bl['effort'])}")
    if not met and ratio is not None:
        allowance = float(np.max(ad["error_allowance_rad"]))
        e_full = float(np.max(np.atleast_1d(ad["session_patient"]["slacking"][
            "full_effort_error"])))
        text += (f". Why missed: the slacking patient keeps an effort ε = min(|e|/e_full, 1); "
                 f"the band lets the trainer allow at most e* = {allowance:.4f} rad against "
                 f"e_full = {e_full:.4f} rad, so the effort it can draw is at most "
                 f"{min(allowance / e_full, 1.0):.2f} of the ability "
                 f"{ad['target_ability']:g}, and the robot keeps at least about "
                 f"{1 - ad['target_ability'] * min(allowance / e_full, 1.0) - _imp_share(ad):.2f}"
                 " of the torque")
    out.append((f"Assist as needed (ability {ad['target_ability']:g}): robot share <= 0.5 x "
                "UPPAC's on the same patient and seed", met, text))
    ok = (tr["max_hand_error_m"] <= options.band
          and bool(np.all(np.asarray(tr["max_funnel_ratio"]) < 1))
          and bool(np.all(np.asarray(tr["max_velocity_ratio"]) < 1))
          and tr["guard_events"] == 0 and tr["spring_rate_max"] <= I3_DEFAULT)
    out.append((f"Assist as needed (ability {ad['target_ability']:g}): hand within the band, "
                "both ratios < 1, I3 held", ok,
                f"max hand error {tr['max_hand_error_m'] * 100:.2f} cm (band "
                f"{options.band * 100:g} cm), funnel "
                f"{np.round(tr['max_funnel_ratio'], 3).tolist()}, velocity "
                f"{np.round(tr['max_velocity_ratio'], 3).tolist()}, guards "
                f"{tr['guard_events']}, max |dτ_s/dt| {tr['spring_rate_max']:.1f} N·m/s "
                f"(I3 bound {I3_DEFAULT:g})"))
    beyond = ad["session"]["beyond"]
    if "beyond_fall" in beyond:
        text = (f"share falls with recovery by {beyond['fall_trainer']:+.3f} (UPPAC "
                f"{beyond['fall_baseline']:+.3f}) and rises with fatigue by "
                f"{beyond['rise_trainer']:+.3f} (UPPAC {beyond['rise_baseline']:+.3f}); "
                f"beyond UPPAC {beyond['beyond_fall']:+.3f} and {beyond['beyond_rise']:+.3f} "
                f"against 2 x UPPAC's lap-to-lap spread {beyond['threshold']:.3f} (laps: early "
                f"{_laps(beyond['early_laps'])}, strong {_laps(beyond['strong_laps'])}, late "
                f"{_laps(beyond['late_laps'])})")
    else:
        text = beyond.get("why", "not measured")
    out.append(("Session: the share falls with recovery and rises with fatigue beyond UPPAC "
                "(>= 2x its lap-to-lap spread)", bool(beyond["met"]), text))
    sess = ad["session"]["trainer"]
    out.append(("Session: hand within the band", sess["max_hand_error_m"] <= options.band,
                f"max {sess['max_hand_error_m'] * 100:.2f} cm (band {options.band * 100:g} cm)"))
    ok = bool(np.all(np.asarray(sess["max_funnel_ratio"]) < 1)
              and np.all(np.asarray(sess["max_velocity_ratio"]) < 1)
              and sess["guard_events"] == 0)
    out.append(("Session: constraints held (and I3)", ok and sess["spring_rate_max"] <=
                I3_DEFAULT,
                f"funnel {np.round(sess['max_funnel_ratio'], 3).tolist()}, velocity "
                f"{np.round(sess['max_velocity_ratio'], 3).tolist()}, guards "
                f"{sess['guard_events']}, max |dτ_s/dt| {sess['spring_rate_max']:.1f} N·m/s"))
    sp = sd["_speed"]
    v = sd["verdict"]
    text = (f"{num(s['period_min_s'], '.2f')}-{num(s['period_max_s'], '.2f')} s after the "
            f"calibration lap (ends at {num(sd['calibration_end_s'], '.2f')} s) against "
            f"{s['period_limit_s']:.2f}-{sp.period_max:g} s; the slow end counted after the "
            f"period's minimum (at {num(v['minimum_at_s'], '.2f')} s)")
    if not s["reached_by_adaptation"]:
        parts = []
        a_max = sd["ability_max_after_calibration"]
        if (s["period_min_s"] is None or s["period_min_s"] > s["period_limit_s"] + TOL_PERIOD
                ) and a_max is not None:
            parts.append(f"the ability estimate reached at most {a_max:.2f}, which asks for "
                         f"T = {sp.period_max - a_max * (sp.period_max - sp.period_min):.2f} s")
        if s["period_max_s"] is None or s["period_max_s"] < sp.period_max - TOL_PERIOD:
            a_min = sd["ability_min_after_peak"]
            asked = None if a_min is None else sp.period_max - a_min * (sp.period_max -
                                                                         sp.period_min)
            if asked is not None and asked >= sp.period_max - TOL_PERIOD and \
                    sd["slow_end_asked_at_s"] is not None:
                parts.append(f"the ability estimate fell to {a_min:.2f} (asking for "
                             f"{asked:.2f} s) at {sd['slow_end_asked_at_s']:.2f} s, but the "
                             f"period follows its target with τ_s = {sp.time_constant:g} s and "
                             f"|s̈| <= {sp.accel_max:g}/s and had reached "
                             f"{num(s['period_max_s'], '.2f')} s when the run ended at "
                             f"{sd['run_end_s']:.2f} s")
            else:
                parts.append(f"after its peak the ability estimate fell only to "
                             f"{num(a_min, '.2f')}, which asks for T = {num(asked, '.2f')} s")
        if parts and sd["ability_max_after_calibration"] is not None:
            parts.append(f"the patient's effort lags their ability by the slacking time "
                         f"constant ({sd['patient']['slacking']['time_constant']:g} s) and the "
                         f"estimate averages over a lap ({sp.nominal_period:g} s of phase)")
        if v["minimum_at_s"] is None:
            parts.append("the run ends within the calibration lap")
        text += " Why missed: " + "; ".join(parts) + "." if parts else ""
    out.append((f"Adaptive speed: period spans the μ_a limit {s['period_limit_s']:.2f} s to "
                f"{sp.period_max:g} s, both reached after the calibration lap",
                bool(s["reached_by_adaptation"]), text))
    out.append(("Adaptive speed: hand within the band", s["max_hand_error_m"] <= options.band,
                f"max {s['max_hand_error_m'] * 100:.2f} cm from the warped path"))
    ok = bool(np.all(np.asarray(s["max_funnel_ratio"]) < 1)) and s["guard_events"] == 0 and \
        bool(np.all(np.asarray(sd["max_velocity_ratio"]) < 1))
    out.append(("Adaptive speed: constraints held", ok,
                f"funnel {np.round(s['max_funnel_ratio'], 3).tolist()}, velocity "
                f"{np.round(sd['max_velocity_ratio'], 3).tolist()}, guards {s['guard_events']}"))
    return out


def _imp_share(ad: dict[str, Any]) -> float:
    """The share of the arm's torque the impedance (5) of an able patient supplies at the
    band's error: share_bound minus the effort part (both from the run's settings)."""
    allowance = float(np.max(ad["error_allowance_rad"]))
    e_full = float(np.max(np.atleast_1d(ad["session_patient"]["slacking"]["full_effort_error"])))
    return max(float(ad["share_bound"]) - min(allowance / e_full, 1.0), 0.0)


def _laps(laps: Any) -> str:
    laps = [int(k) + 1 for k in np.atleast_1d(laps)]
    if not laps:
        return "none"
    return f"{laps[0]}-{laps[-1]}" if len(laps) > 1 else str(laps[0])


def baseline_checks(fut: dict[str, Any], det: dict[str, Any]) -> dict[str, bool]:
    """Each adaptation verdict evaluated with plain UPPAC (the baseline) in the trainer's place:
    True where the baseline fails it, as a verdict that measures adaptation must."""
    ad, sd = det["adaptive_admittance"], det["adaptive_speed"]
    laps = ad["session"]["lap_metrics"]["baseline"]
    met_share, _ = share_verdict(fut["adaptive_admittance"]["baseline_share"],
                                 fut["adaptive_admittance"]["baseline_share"])
    met_beyond = beyond_verdict(laps, laps)["met"]
    res = sd["_runs"]["speed"]
    sp = sd["_speed"]
    constant = np.full(len(res.t), sp.nominal_period)  # UPPAC runs the task's own period
    met_speed = speed_verdict(res.t, constant, sd["calibration_end_s"],
                              fut["adaptive_speed"]["period_limit_s"], sp.period_max)["met"]
    return {"share": not met_share, "beyond_baseline": not met_beyond,
            "adaptive_speed": not met_speed}
