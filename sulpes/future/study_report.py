"""The text of the future-work study's ``report.md``: the verdicts, then a section per study.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from sulpes.future.options import StudyOptions
from sulpes.future.setup import HW_C2, HW_IMPEDANCE_DAMPING, HW_LOOP_GAIN
from sulpes.future.verdicts import baseline_checks, num, target_verdicts

__all__ = ["report_text"]


def _grid_table(t: dict[str, Any], key: str) -> list[str]:
    head = "| period \\ delay | " + " | ".join(f"{d * 1e3:g} ms" for d in t["delay_s"]) + " |"
    lines = [head, "|---|" + "---|" * len(t["delay_s"])]
    for p, row in zip(t["control_period_s"], t[key], strict=True):
        lines.append(f"| {p * 1e3:g} ms | " + " | ".join("holds" if v else "**fails**"
                                                        for v in row) + " |")
    return lines


def _assist_section(fut: dict[str, Any], det: dict[str, Any], figures: list[str]) -> list[str]:
    a, ad = fut["adaptive_admittance"], det["adaptive_admittance"]
    sess = ad["session"]
    lines = [
        "## 2. Assist as needed on a patient who acts (uppac_aan against plain UPPAC)",
        "",
        f"Patient: `{a['patient']['name']}` (docs/patients.md): voluntary effort, slacking "
        "(error-based effort with forgetting), three-compartment fatigue, on top of the paper's "
        "(5); the same patient and seed for both controllers. Trainer settings from the model: "
        f"e*_max {np.round(ad['error_allowance_rad'], 4).tolist()} rad, s_full "
        f"{ad['share_bound']:.3f}, τ̄_ref "
        f"{np.round(ad['assist']['reference_torque'], 3).tolist()} N·m. Shares, efforts and "
        "ratios are over whole laps of the task after the calibration lap (definitions: "
        "docs/future-work.md).",
        "",
        "**Share over abilities** (constant ability; "
        f"{ad['sweep_duration_s']:g} s runs):",
        "",
        "| ability | UPPAC share | trainer share | ratio | UPPAC effort | trainer effort | "
        "trainer max hand error [cm] |",
        "|---|---|---|---|---|---|---|",
    ]
    for p in ad["sweep"]:
        b, t = p["baseline"], p["trainer"]
        lines.append(f"| {p['ability']:g} | {num(b['share'])} | {num(t['share'])} | "
                     f"{num(p['share_ratio'])} | {num(b['effort'])} | {num(t['effort'])} | "
                     f"{t['max_hand_error_m'] * 100:.2f} |")
    lines += ["", "**Therapy session** (ability 0.1 → 1.0 → 0.1, case 2's schedule), per lap:",
              "", "| lap | mean ability | UPPAC share | trainer share | UPPAC effort | "
              "trainer effort | trainer hand error max [cm] | trainer funnel / velocity ratio "
              "|", "|---|---|---|---|---|---|---|---|"]
    lt, lb = sess["lap_metrics"]["trainer"], sess["lap_metrics"]["baseline"]
    for k in range(len(lt["lap"])):
        lines.append(f"| {int(lt['lap'][k]) + 1} | {lt['ability'][k]:.3f} | "
                     f"{lb['share'][k]:.3f} | {lt['share'][k]:.3f} | {lb['effort'][k]:.3f} | "
                     f"{lt['effort'][k]:.3f} | {lt['hand_error_max_m'][k] * 100:.2f} | "
                     f"{lt['funnel_ratio_max'][k]:.3f} / {lt['velocity_ratio_max'][k]:.3f} |")
    if not len(lt["lap"]):
        lines.append("| – | no whole lap after the calibration lap in this run | | | | | | |")
    fat = sess["trainer"]["fatigued_max"]
    lines += ["", f"Mean |τ_r| over the laps of lowest ability "
              f"{np.round(a['assist_weak'], 3).tolist()} N·m, of highest "
              f"{np.round(a['assist_strong'], 3).tolist()} N·m (assist_ratio "
              f"{num(a['assist_ratio'])}). Fatigue: the largest fatigued fraction M_F in the "
              f"session was {num(fat)} (Frey-Law's rates act over minutes; the session's fall "
              "of ability is its schedule).", "",
              "![assist](fig_assist.png)" if "fig_assist.png" in figures else "", ""]
    return lines


def _speed_section(fut: dict[str, Any], det: dict[str, Any], figures: list[str]) -> list[str]:
    s, sd = fut["adaptive_speed"], det["adaptive_speed"]
    return [
        "## 3. Adaptive training speed (uppac_speed)",
        "",
        f"The fastest period the velocity bound allows on this task: T_0/min r_cap = "
        f"{s['period_limit_s']:.2f} s (the governor keeps the motor within "
        f"{sd['governor_margin']:.2f} μ_a; at the nominal {sd['_speed'].nominal_period:g} s the "
        f"motor already needs {sd['motor_speed_use_at_nominal']:.0%} of μ_a; without the "
        f"margin the limit would be {sd['period_limit_without_margin_s']:.2f} s). Period "
        f"after the calibration lap {num(s['period_min_s'], '.2f')}–"
        f"{num(s['period_max_s'], '.2f')} s; reached by adaptation: "
        f"{'yes' if s['reached_by_adaptation'] else 'no'}. Max hand error from the warped path "
        f"{s['max_hand_error_m'] * 100:.2f} cm; the acting patient follows the trainer's cue "
        "online. Ability estimate after calibration: at most "
        f"{num(sd['ability_max_after_calibration'], '.2f')}, after its peak down to "
        f"{num(sd['ability_min_after_peak'], '.2f')}.",
        "",
        "![speed](fig_speed.png)" if "fig_speed.png" in figures else "",
        "",
    ]


def report_text(fut: dict[str, Any], det: dict[str, Any], options: StudyOptions,
                figures: list[str], wall: float) -> str:
    """The text of ``report.md``: the verdicts, then a section per study (``fut`` is
    ``future.json``'s content, ``det`` the details; ``wall`` the study's wall time [s])."""
    verdicts = target_verdicts(fut, det, options)
    n = fut["noise"]
    lines = [
        "# The paper's future work, measured (sulpes study future-work)",
        "",
        f"Case 2 over {25 * options.duration_scale:g} s (k_p schedule scaled by "
        f"{options.duration_scale:g}); timing runs of {options.timing_duration:g} s on case 1 "
        f"(short runs: divergence shows within the first second). Band "
        f"{options.band * 100:g} cm. Wall time {wall:.0f} s. Methods: docs/future-work.md.",
        "",
        "## Verdicts",
        "",
        "| target | met | measured |",
        "|---|---|---|",
    ]
    for name, ok, text in verdicts:
        lines.append(f"| {name} | {'yes' if ok else '**no**'} | {text} |")
    checks = baseline_checks(fut, det)
    lines += [
        "",
        "Each adaptation verdict, evaluated with plain UPPAC (the same patient and seed) in the "
        "trainer's place, must fail: "
        + ", ".join(f"{k} {'fails' if v else '**passes**'}" for k, v in checks.items()) + ".",
    ]
    lines += [
        "",
        "## 1. Noise (uppac_kf: lag-free angle filters, then UPPAC)",
        "",
        f"STD u per joint: UPPAC {np.round(n['baseline_input_std'], 3).tolist()} N·m, "
        f"uppac_kf {np.round(n['robust_input_std'], 3).tolist()} N·m. True MAE z1: UPPAC "
        f"{np.array2string(np.asarray(n['baseline_motor_error_mae']), precision=3)} rad, "
        f"uppac_kf {np.array2string(np.asarray(n['robust_motor_error_mae']), precision=3)} "
        "rad.",
        "",
        "![noise](fig_noise.png)" if "fig_noise.png" in figures else "",
        "",
        *_assist_section(fut, det, figures),
        *_speed_section(fut, det, figures),
        "## 4. Hardware timing",
        "",
        "Delays are realised as whole control periods, rounded up (0.5 ms at a 1 or 2 ms period "
        "is one period). Holds = finite, no guard event, both constraint ratios < 1, no "
        "saturation.",
        "",
        "UPPAC (the paper's gains):",
        "",
        *_grid_table(fut["timing"], "paper_holds"),
        "",
        f"uppac_hw (B_a = {HW_IMPEDANCE_DAMPING:g}, with a delay min({HW_IMPEDANCE_DAMPING:g}, "
        f"{HW_LOOP_GAIN:g} M_jj/h) per joint, instead of "
        f"300; c_2 = {HW_C2:g} instead of 500; delay predictor with the link model "
        "θ̈_l = F_l + τ_s/M_jj; angle filters; K_a, K_s, B_s, c_1, the funnels and the lens "
        "unchanged):",
        "",
        *_grid_table(fut["timing"], "variant_holds"),
        "",
        "![timing](fig_timing.png)" if "fig_timing.png" in figures else "",
        "",
    ]
    return "\n".join(lines)
