"""The figures of the future-work study's ``report.md`` (fig_noise, fig_assist, fig_speed,
fig_timing).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from sulpes.future.measures import hand_error, patient_record
from sulpes.studies.scenarios import Scenario

__all__ = ["study_figures"]


def study_figures(out: Path, det: dict[str, Any], fut: dict[str, Any], sc2: Scenario) -> list[str]:
    """Draw the study's figures into the folder ``out``; returns the names of the files written."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    made = []
    runs = det["noise"]["_runs"]
    fig, axes = plt.subplots(2, 1, figsize=(8, 5), sharex=True)
    for j, ax in enumerate(axes):
        for label, res in runs.items():
            ax.plot(res.t, res.motor_torque[:, j], lw=0.5, label=label)
        ax.set_ylabel(f"u joint {j + 1} [N·m]")
    axes[0].legend()
    axes[1].set_xlabel("t [s]")
    fig.suptitle("Noise: motor torque, UPPAC vs uppac_kf (case 2, same noise)")
    fig.savefig(out / "fig_noise.png", dpi=110)
    plt.close(fig)
    made.append("fig_noise.png")

    ad = det["adaptive_admittance"]
    fig, axes = plt.subplots(4, 1, figsize=(8.5, 11))
    for ax in axes[1:3]:
        ax.sharex(axes[0])
    colours = {"baseline": "tab:gray", "trainer": "tab:blue"}
    names = {"baseline": "plain UPPAC", "trainer": "uppac_aan (assist as needed)"}
    window = sc2.task.cycle / 5
    for label in ("baseline", "trainer"):
        res, stage, laps = ad["_runs"][label]
        rec = patient_record(res, stage)
        kernel = np.ones(max(round(window / max(float(np.median(np.diff(rec["t"]))), 1e-9)), 1))
        robot = np.convolve(np.abs(rec["robot"]).sum(axis=1), kernel, "same")
        total = robot + np.convolve(np.abs(rec["patient"]).sum(axis=1), kernel, "same")
        with np.errstate(invalid="ignore", divide="ignore"):
            axes[0].plot(rec["t"], robot / total, color=colours[label], lw=1,
                         label=f"{names[label]} ({window:g} s mean)")
        for k, t0, t1, share in zip(laps["lap"], laps["t_start"], laps["t_end"], laps["share"],
                                    strict=True):
            axes[0].hlines(share, t0, t1, color=colours[label], lw=3,
                           label=f"{names[label]}, per lap" if k == laps["lap"][0] else None)
        need = np.convolve(np.abs(rec["need"]).sum(axis=1), kernel, "same")
        vol = np.convolve(np.abs(rec["voluntary"]).sum(axis=1), kernel, "same")
        with np.errstate(invalid="ignore", divide="ignore"):
            axes[1].plot(rec["t"], vol / need, color=colours[label], lw=1,
                         label=f"effort, {names[label]}")
        axes[2].plot(res.t, hand_error(res, sc2) * 100, color=colours[label], lw=0.6,
                     label=names[label])
        if label == "trainer":
            axes[1].plot(rec["t"], rec["ability"], "k--", lw=1, label="true ability a(t)")
            axes[1].plot(res.t, ad["_ability_estimate"], color="tab:orange", lw=1,
                         label="trainer's ability estimate â")
    end = float(ad["_runs"]["trainer"][0].t[-1])
    axes[0].axvspan(0, min(sc2.task.cycle, end), color="0.9", label="calibration lap", zorder=0)
    axes[0].set_ylabel("robot's share of the joint torque")
    axes[0].set_ylim(0, 1.05)
    axes[0].legend(fontsize=7, loc="lower left")
    axes[0].set_title("Therapy session: recovery, then fatigue (same patient, same seed)")
    axes[1].set_ylabel("patient's effort |τ_v|/|τ_need|")
    axes[1].set_ylim(0, 1.05)
    axes[1].legend(fontsize=7)
    axes[2].axhline(ad["band"] * 100, color="r", lw=0.8, ls=":", label="band")
    axes[2].set_ylabel("hand error [cm]")
    axes[2].set_xlabel("t [s]")
    axes[2].legend(fontsize=7)
    sweep = ad["sweep"]
    abilities = [p["ability"] for p in sweep]
    for label in ("baseline", "trainer"):
        axes[3].plot(abilities, [np.nan if p[label]["share"] is None else p[label]["share"]
                                 for p in sweep], "o-", color=colours[label],
                     label=names[label])
    axes[3].set_xlabel("patient's ability (constant)")
    axes[3].set_ylabel("robot's share (laps after calibration)")
    axes[3].set_ylim(0, 1.05)
    axes[3].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(out / "fig_assist.png", dpi=110)
    plt.close(fig)
    made.append("fig_assist.png")

    sd = det["adaptive_speed"]
    res = sd["_runs"]["speed"]
    d = res.diagnostics
    rec = patient_record(res, sd["_stage"])
    fig, axes = plt.subplots(3, 1, figsize=(8, 7), sharex=True)
    axes[0].plot(res.t, d["ability"], label="ability estimate â")
    axes[0].plot(rec["t"], rec["ability"], "k--", label="true ability a(t)")
    axes[0].legend(fontsize=8)
    axes[1].plot(res.t, d["period"], label="period T_0/ṡ")
    axes[1].plot(res.t, d["period_target"], "--", label="T(â)")
    axes[1].axhline(fut["adaptive_speed"]["period_limit_s"], color="r", lw=0.8, ls=":",
                    label="μ_a limit")
    axes[1].axvline(sd["calibration_end_s"], color="0.5", lw=0.8, label="end of calibration")
    axes[1].set_ylabel("[s]")
    axes[1].legend(fontsize=8)
    axes[2].plot(res.t, hand_error(res, sc2, np.asarray(d["phase"])) * 100)
    axes[2].set_ylabel("hand error [cm]")
    axes[2].set_xlabel("t [s]")
    fig.savefig(out / "fig_speed.png", dpi=110)
    plt.close(fig)
    made.append("fig_speed.png")

    t = fut["timing"]
    fig, axes = plt.subplots(1, 2, figsize=(9, 3.5))
    for ax, key, title in ((axes[0], "paper_holds", "UPPAC"), (axes[1], "variant_holds",
                                                                "uppac_hw")):
        ax.imshow(np.asarray(t[key], dtype=float), cmap="RdYlGn", vmin=0, vmax=1)
        ax.set_xticks(range(len(t["delay_s"])), [f"{x * 1e3:g}" for x in t["delay_s"]])
        ax.set_yticks(range(len(t["control_period_s"])),
                      [f"{x * 1e3:g}" for x in t["control_period_s"]])
        ax.set_xlabel("delay [ms]")
        ax.set_ylabel("control period [ms]")
        ax.set_title(f"{title}: green holds")
    fig.tight_layout()
    fig.savefig(out / "fig_timing.png", dpi=110)
    plt.close(fig)
    made.append("fig_timing.png")
    return made
