"""``report.md`` and the figures of a reproduced case: the paper's claims beside our numbers.

Each claim of the paper (SPEC §13) gets the paper's value, ours, and a verdict:

* a ratio "UPPAC is X % of the baseline" is *reproduced* when ours lies within a factor of two
  of X (X/2 … 2X) and below 100 % (UPPAC really is better); a bound "less than X %" when ours is
  below X;
* an absolute number (UPPAC's own MAE, say) is reproduced within a factor of two;
* a property (no constraint violated, a baseline violates at start-up, a band) when it holds.

Ratios combine joints (or end-point axes) by summing each side's MAE/STD first, as SPEC §13
recommends, and per-joint ratios are shown as well.  Nothing here is tuned towards the paper:
the verdicts are computed from the metrics as they come.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from sulpes.metrics import STEADY_AFTER_S, signals_for_metrics
from sulpes.result import SimulationResult
from sulpes.scenarios import Scenario

__all__ = [
    "Claim",
    "REFERENCE_IMPLEMENTATION",
    "case_claims",
    "case2_claims",
    "reference_claims",
    "render_report",
    "write_figures",
]


@dataclass(frozen=True)
class Claim:
    """One statement of the paper and its check."""

    text: str
    """What the paper says."""
    paper: str
    """The paper's value, as printed."""
    ours: str
    """Our measured value."""
    reproduced: bool | None
    """The verdict; ``None`` where ours could not be measured."""

    @property
    def verdict(self) -> str:
        if self.reproduced is None:
            return "not measurable"
        return "reproduced" if self.reproduced else "not reproduced"


def _sum(values: Sequence[float | None]) -> float:
    return float(sum(v for v in values if v is not None)) if all(
        v is not None for v in values) else math.nan


def _pct(x: float) -> str:
    return "n/a" if not math.isfinite(x) else f"{100 * x:.1f} %"


def _sci(x: float | None) -> str:
    return "n/a" if x is None or not math.isfinite(x) else f"{x:.3g}"


def _ratio_claim(text: str, ours: float, value: float, bound: bool,
                 per_joint: Sequence[float] = ()) -> Claim:
    """A claim "UPPAC = value × baseline" (or "< value" if ``bound``)."""
    detail = f" (per joint {', '.join(_pct(r) for r in per_joint)})" if len(per_joint) else ""
    paper = f"{'< ' if bound else ''}{100 * value:.1f} %"
    if not math.isfinite(ours):
        return Claim(text, paper, "n/a", None)
    ok = ours < value if bound else value / 2 <= ours <= 2 * value and ours < 1
    return Claim(text, paper, _pct(ours) + detail, ok)


def _metric(metrics: dict[str, Any], name: str, key: str) -> list[float | None]:
    return list(metrics["controllers"][name][key])


def case_claims(case: int, metrics: dict[str, Any]) -> list[Claim]:
    """The paper's claims for ``case``, checked against ``metrics`` (the metrics.json dict)."""
    ctrl = metrics["controllers"]
    claims: list[Claim] = []
    if "uppac" not in ctrl:
        return claims
    up = ctrl["uppac"]

    def ratio(key: str, baseline: str, joint: int | None = None) -> tuple[float, list[float]]:
        ours, theirs = up[key], ctrl[baseline][key]
        per = [a / b if a is not None and b else math.nan for a, b in zip(ours, theirs,
                                                                             strict=True)]
        if joint is not None:
            return per[joint], per
        total = _sum(theirs)
        return (_sum(ours) / total if total else math.nan), per

    # Constraints: the paper's central safety claim.
    claims.append(Claim(
        "UPPAC keeps z₁ inside the prescribed funnel for the whole run", "max ratio < 1",
        ", ".join(_sci(v) for v in up["max_funnel_ratio"]),
        all(v is not None and v < 1 for v in up["max_funnel_ratio"])))
    claims.append(Claim(
        "UPPAC keeps θ̇ₘ inside the complex state constraint for the whole run",
        "max ratio < 1", ", ".join(_sci(v) for v in up["max_velocity_ratio"]),
        all(v is not None and v < 1 for v in up["max_velocity_ratio"])))
    claims.append(Claim("UPPAC needs no domain guard (the barrier never fails)", "0 events",
                        str(up["guard_events"]), up["guard_events"] == 0))

    if case == 1:
        absolute = [
            ("UPPAC MAE z₁, shoulder [rad]", "motor_error_mae", 0, 5.15e-5),
            ("UPPAC MAE z₁, elbow [rad]", "motor_error_mae", 1, 2.52e-4),
            ("UPPAC STD z₁, shoulder [rad]", "motor_error_std", 0, 6.16e-5),
            ("UPPAC STD z₁, elbow [rad]", "motor_error_std", 1, 2.60e-4),
            ("UPPAC MAE end point, x [m]", "endpoint_error_mae", 0, 1.79e-4),
            ("UPPAC MAE end point, y [m]", "endpoint_error_mae", 1, 5.19e-4),
            ("UPPAC STD u, shoulder [N·m]", "input_std", 0, 2.84),
            ("UPPAC STD u, elbow [N·m]", "input_std", 1, 0.53),
        ]
        for text, key, joint, paper in absolute:
            ours = up[key][joint] if joint < len(up[key]) else None
            ok = None if ours is None else paper / 2 <= ours <= 2 * paper
            claims.append(Claim(text + " (within ×2)", f"{paper:.3g}", _sci(ours), ok))
        steady = up.get("steady") or {}
        bands = [("shoulder", 0, 1.0e-3, 1.2e-3), ("elbow", 1, 1.0e-3, 1.3e-3)]
        for label, joint, low, high in bands:
            if steady:
                top = steady["max_funnel_ratio"][joint]
                ok = top is not None and top < 1
                claims.append(Claim(
                    f"UPPAC steady z₁ ({label}) within (−{low:g}, {high:g}) rad, t > 2 s",
                    "inside", f"max funnel ratio {_sci(top)}", ok))
        table = [
            ("MAE of z₁", "motor_error_mae", {"nnsmc": (0.141, False), "blftc": (0.276, False)}),
            ("STD of z₁", "motor_error_std", {"nnsmc": (0.138, False), "blftc": (0.353, False)}),
            ("MAE of τ_r − τ_s", "torque_error_mae",
             {"nnsmc": (0.079, False), "blftc": (0.132, False)}),
            ("STD of τ_r − τ_s", "torque_error_std",
             {"nnsmc": (0.335, True), "blftc": (0.405, True)}),
            ("MAE of end-point error", "endpoint_error_mae",
             {"nnsmc": (0.184, False), "blftc": (0.283, False)}),
            ("STD of end-point error", "endpoint_error_std",
             {"nnsmc": (0.230, False), "blftc": (0.606, False)}),
        ]
        for label, key, baselines in table:
            for base, (value, bound) in baselines.items():
                if base in ctrl:
                    ours, per = ratio(key, base)
                    text = f"{label}: UPPAC / {DISPLAY_NAMES[base]} (summed)"
                    claims.append(_ratio_claim(text, ours, value, bound, per))
        per_joint_table = [
            ("STD of u", "input_std", {"nnsmc": ((0.74, True), (0.59, True)),
                                       "blftc": ((0.712, False), (0.369, False))}),
            ("STD of u̇", "input_rate_std", {"nnsmc": ((0.25, True), (0.17, True)),
                                             "blftc": ((0.11, True), (0.063, True))}),
        ]
        for label, key, per_base in per_joint_table:
            for base, joints in per_base.items():
                if base not in ctrl:
                    continue
                for joint, (value, bound) in enumerate(joints):
                    ours, _ = ratio(key, base, joint)
                    name = ("shoulder", "elbow")[joint] if joint < 2 else f"joint {joint}"
                    claims.append(_ratio_claim(f"{label} ({name}): UPPAC / {DISPLAY_NAMES[base]}",
                                               ours, value, bound))
        for base in ("nnsmc", "blftc"):
            if base in ctrl:
                ratios = ctrl[base]["max_velocity_ratio"]
                worst = max((math.inf if v is None else v) for v in ratios)
                claims.append(Claim(
                    f"{DISPLAY_NAMES[base]} violates the complex velocity constraint at start-up",
                    "violates", f"max ratio {_sci(worst)}", worst >= 1))
        if "nnsmc" in ctrl:
            ours, per = ratio("motor_error_mae", "nnsmc")
            claims.append(Claim("NN-SMC tracks z₁ worse than UPPAC (MAE, summed)", "worse",
                                f"UPPAC/NN-SMC = {_pct(ours)}", ours < 1))
        if "blftc" in ctrl:
            ours, per = ratio("motor_error_mae", "blftc")
            claims.append(Claim("BLFTC tracks z₁ worse than UPPAC (MAE, summed)", "worse",
                                f"UPPAC/BLFTC = {_pct(ours)}", ours < 1))
    return claims


def case2_claims(result: SimulationResult, scenario: Scenario) -> list[Claim]:
    """Case 2's time-domain claims, from UPPAC's run (SPEC §13, case 2)."""
    s = signals_for_metrics(result, scenario)
    t = s["t"]
    steady = t > STEADY_AFTER_S
    claims = []
    z1_max = float(np.max(np.abs(s["z1"][steady]))) if np.any(steady) else math.nan
    claims.append(Claim("UPPAC z₁ shakes within (−0.001, 0.001) rad (t > 2 s)", "|z₁| < 1e-3",
                        _sci(z1_max), None if math.isnan(z1_max) else z1_max < 1e-3))
    n = s["torque_error"].shape[1]
    if n >= 2 and np.any(steady):
        elbow = float(np.max(np.abs(s["torque_error"][steady, 1])))
        claims.append(Claim("Elbow assistive-torque error within (−0.3, 0.3) N·m (t > 2 s)",
                            "|τ_r − τ_s| < 0.3", _sci(elbow), elbow < 0.3))
    if np.any(steady):
        ep = float(np.max(np.abs(s["endpoint_error"][steady])))
        claims.append(Claim("End-point steady error within 0.001 m (t > 2 s)", "< 1e-3 m",
                            _sci(ep), ep < 1e-3))
    tau_r = np.abs(result.assist_torque_ref).sum(axis=1)

    def peak(a: float, b: float) -> float:
        mask = (t >= a) & (t < b)
        return float(np.max(tau_r[mask])) if np.any(mask) else math.nan

    p = [peak(5.0 * k, 5.0 * (k + 1)) for k in range(5)]
    if all(math.isfinite(v) for v in p):
        # A change smaller than 10 % of the peak is not the "gradual decrease" the paper plots.
        ok = p[2] < 0.9 * p[1] and p[4] > p[3] / 0.9
        claims.append(Claim(
            "Assistive torque decreases over 5–15 s and increases after 15 s",
            "decrease, then increase (each by > 10 %)",
            "peak Σ|τ_r| per 5 s: " + ", ".join(f"{v:.2f}" for v in p) + " N·m", ok))
    ratio = peak(10.0, 20.0) / peak(0.0, 5.0)
    if math.isfinite(ratio):
        claims.append(Claim("Peak assistive torque over 10–20 s is half that over 0–5 s",
                            "≈ 50 % (within ±20 %)", _pct(ratio), 0.4 <= ratio <= 0.6))
    return claims


REFERENCE_IMPLEMENTATION = {
    # SPEC §15: an independent NumPy implementation of the same spec (not the paper's code),
    # full-run metrics per joint / axis.
    1: {
        "uppac": {"motor_error_mae": (1.47e-5, 1.14e-5), "motor_error_std": (1.81e-5, 1.38e-5),
                  "torque_error_mae": (5.0e-4, 3.6e-4), "endpoint_error_mae": (1.69e-4, 7.45e-4),
                  "input_std": (1.61, 0.89), "input_rate_std": (313.0, 858.0)},
        "nnsmc": {"motor_error_mae": (1.19e-4, 3.38e-5), "motor_error_std": (7.3e-5, 3.2e-5),
                  "torque_error_mae": (3.6e-3, 1.0e-3), "input_std": (1.61, 0.92),
                  "input_rate_std": (332.0, 1280.0)},
        "blftc": {"motor_error_mae": (1.6e-7, 3.1e-8), "motor_error_std": (1.9e-7, 3.7e-8),
                  "torque_error_mae": (1.2e-4, 2.6e-5), "input_std": (1.63, 1.39),
                  "input_rate_std": (3760.0, 17400.0)},
    },
    2: {
        "uppac": {"motor_error_mae": (1.18e-5, 1.07e-5), "motor_error_std": (1.5e-5, 1.35e-5),
                  "torque_error_mae": (3.0e-2, 6.8e-2), "endpoint_error_mae": (1.67e-4, 7.37e-4),
                  "input_std": (50.0, 61.0), "input_rate_std": (7.0e5, 8.5e5)},
    },
}
"""SPEC §15's reference numbers, for the "same spec, independent code" comparison."""


def reference_claims(case: int, metrics: dict[str, Any]) -> list[Claim]:
    """Our metrics against SPEC §15's independent implementation, each within a factor of 2."""
    claims = []
    for name, values in REFERENCE_IMPLEMENTATION.get(case, {}).items():
        if name not in metrics["controllers"]:
            continue
        ours_all = metrics["controllers"][name]
        for key, reference in values.items():
            ours = ours_all[key]
            ok = all(o is not None and r / 2 <= o <= 2 * r
                     for o, r in zip(ours, reference, strict=False))
            claims.append(Claim(f"{DISPLAY_NAMES[name]} {key.replace('_', ' ')}",
                                ", ".join(f"{r:.3g}" for r in reference),
                                ", ".join(_sci(o) for o in ours), ok))
    return claims


def _metrics_table(metrics: dict[str, Any], window: str) -> list[str]:
    rows = ["| controller | MAE z₁ [rad] | STD z₁ [rad] | MAE τ_r−τ_s [N·m] | MAE end point [m] | "
            "STD u [N·m] | STD u̇ [N·m/s] | max funnel ratio | max velocity ratio | saturated "
            "samples | guards |",
            "|---|---|---|---|---|---|---|---|---|---|---|"]
    for name, m in metrics["controllers"].items():
        m = m if window == "full" else m.get("steady") or {}
        if not m:
            continue

        def cell(key: str, m: dict[str, Any] = m) -> str:
            return ", ".join(_sci(v) for v in m[key])

        rows.append(f"| {name} | {cell('motor_error_mae')} | {cell('motor_error_std')} | "
                    f"{cell('torque_error_mae')} | {cell('endpoint_error_mae')} | "
                    f"{cell('input_std')} | {cell('input_rate_std')} | "
                    f"{cell('max_funnel_ratio')} | {cell('max_velocity_ratio')} | "
                    f"{', '.join(str(v) for v in m['saturated_samples'])} | "
                    f"{m['guard_events']} |")
    return rows


def render_report(case: int, scenario: Scenario, metrics: dict[str, Any],
                  claims: list[Claim], figures: Sequence[str]) -> str:
    """The text of ``report.md``: the paper's claims, SPEC §15's cross-check, the metrics."""
    confirmed = [c for c in claims if c.reproduced]
    refuted = [c for c in claims if c.reproduced is False]
    lines = [
        f"# Case {case}: the paper's claims beside this reproduction",
        "",
        scenario.description,
        f"Duration {metrics['duration_s']:g} s, h = {metrics['dt_s']:g} s (RK4, zero-order "
        "hold). Verdicts are computed from the metrics below; nothing is tuned toward the paper.",
        "",
        f"**{len(confirmed)} of {len(claims)} claims reproduced, {len(refuted)} not.**",
        "",
        "## Claims",
        "",
        "| claim | paper | ours | verdict |",
        "|---|---|---|---|",
    ]
    lines += [f"| {c.text} | {c.paper} | {c.ours} | **{c.verdict}** |" for c in claims]
    lines += ["", "Confirmed: " + ("; ".join(c.text for c in confirmed) or "none") + ".", "",
              "Not confirmed: " + ("; ".join(c.text for c in refuted) or "none") + ".", ""]
    reference = reference_claims(case, metrics)
    if reference:
        agree = sum(1 for c in reference if c.reproduced)
        lines += ["## Against an independent implementation of the same spec (SPEC §15)", "",
                  "These numbers come from independent code written from the same equations, not "
                  "from the paper: a large difference here points at an implementation error, "
                  "not at the paper. Within a factor of 2 counts as agreement.", "",
                  f"**{agree} of {len(reference)} agree.**", "",
                  "| metric | SPEC §15 | ours | verdict |", "|---|---|---|---|"]
        lines += [f"| {c.text} | {c.paper} | {c.ours} | "
                  f"**{'agrees' if c.reproduced else 'differs'}** |" for c in reference]
        lines += [""]
    lines += ["## Metrics, full run (per joint; end point per in-plane axis x, y)", ""]
    lines += _metrics_table(metrics, "full")
    lines += ["", f"## Metrics, t > {STEADY_AFTER_S:g} s", ""]
    lines += _metrics_table(metrics, "steady")
    lines += ["", "Wall time spent simulating: " + ", ".join(
        f"{k} {v['wall_time_s']:.1f} s" for k, v in metrics["controllers"].items()) + ".", ""]
    if figures:
        lines += ["## Figures", ""] + [f"![{f}]({f})" for f in figures] + [""]
    return "\n".join(lines)


# ============================================================================= figures

DISPLAY_NAMES = {"uppac": "UPPAC", "nnsmc": "NN-SMC", "blftc": "BLFTC", "pd": "PD"}

_COLOURS = {"uppac": "tab:red", "nnsmc": "tab:blue", "blftc": "tab:green", "pd": "tab:purple"}


def _decimate(n: int, target: int = 4000) -> slice:
    return slice(None, None, max(n // target, 1))


def write_figures(out: Path, case: int, results: dict[str, SimulationResult],
                  scenario: Scenario) -> list[str]:
    """PNG figures matching the paper's Figs. 3–8 (case 1) or 9–13 (case 2); returns names."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    first = 3 if case == 1 else 9
    names = ["motor_tracking", "phase_portrait", "assistive_torque", "endpoint",
             "adaptive_weights"] + (["control_input"] if case == 1 else [])
    files = []
    signals = {k: signals_for_metrics(r, scenario) for k, r in results.items()}
    any_result = next(iter(results.values()))
    n = any_result.theta_link.shape[1]
    joints = [("shoulder", "elbow")[j] if n == 2 else f"joint {j + 1}" for j in range(n)]
    sl = _decimate(len(any_result.t))
    t = any_result.t[sl]
    from sulpes.controllers import Funnel, Lens

    funnel = Funnel(scenario.uppac.funnel, n).at(any_result.t)
    lens = Lens(scenario.uppac.lens, n)

    for offset, name in enumerate(names):
        number = first + offset
        fig, axes = plt.subplots(n, 2, figsize=(11, 3.2 * n),
                                 squeeze=False)
        for j in range(n):
            left, right = axes[j]
            if name == "motor_tracking":
                up = results.get("uppac", any_result)
                left.plot(t, up.diagnostics["theta_r"][sl, j], "r--", label="θ_r (reference)")
                left.plot(t, up.theta_motor[sl, j], "k", lw=0.8, label="θ_m (UPPAC)")
                left.set_ylabel(f"motor {j + 1} ({joints[j]}) [rad]")
                for k, s in signals.items():
                    right.plot(t, s["z1"][sl, j], color=_COLOURS.get(k), lw=0.8, label=k)
                right.plot(t, funnel.upper[sl, j], "k:", label="funnel")
                right.plot(t, -funnel.lower[sl, j], "k:")
                right.set_ylabel("z₁ [rad]")
            elif name == "phase_portrait":
                z = np.linspace(-lens.width[j], lens.width[j], 400)
                bound = lens.true_bound(np.repeat(z[:, None], n, axis=1))[:, j]
                for ax in (left, right):
                    ax.plot(z, bound, "k--", label="complex constraint")
                    ax.plot(z, -bound, "k--")
                    ax.set_xlabel("z₁ [rad]")
                for k, s in signals.items():
                    left.plot(s["z1"][sl, j], results[k].dtheta_motor[sl, j],
                              color=_COLOURS.get(k), lw=0.6, label=k)
                    right.plot(s["z1"][sl, j], results[k].dtheta_motor[sl, j],
                               color=_COLOURS.get(k), lw=0.6, label=k)
                zmax = max(float(np.max(np.abs(s["z1"][:, j]))) for s in signals.values())
                right.set_xlim(-1.2 * zmax, 1.2 * zmax)
                right.set_title("zoom on the motion")
                left.set_ylabel(f"θ̇_m {joints[j]} [rad/s]")
            elif name == "assistive_torque":
                for k, r in results.items():
                    left.plot(t, r.spring_torque[sl, j], color=_COLOURS.get(k), lw=0.8,
                              label=f"τ_s {k}")
                    right.plot(t, signals[k]["torque_error"][sl, j], color=_COLOURS.get(k),
                               lw=0.8, label=k)
                left.plot(t, results.get("uppac", any_result).assist_torque_ref[sl, j], "k--",
                          lw=0.8, label="τ_r (UPPAC)")
                left.set_ylabel(f"{joints[j]} torque [N·m]")
                right.set_ylabel("τ_r − τ_s [N·m]")
            elif name == "endpoint":
                if j == 0:
                    plane = scenario.task.plane
                    p_d = any_result.p_desired[sl] @ plane.T
                    left.plot(p_d[:, 0], p_d[:, 1], "k--", label="P_d")
                    for k, r in results.items():
                        p = r.p_endpoint[sl] @ plane.T
                        left.plot(p[:, 0], p[:, 1], color=_COLOURS.get(k), lw=0.8, label=k)
                    left.set_aspect("equal")
                    left.set_xlabel("x [m]")
                    left.set_ylabel("y [m]")
                else:
                    left.axis("off")
                axis = "xy"[j] if j < 2 else str(j)
                if j < 2:
                    for k, s in signals.items():
                        right.plot(t, s["endpoint_error"][sl, j], color=_COLOURS.get(k), lw=0.8,
                                   label=k)
                    right.set_ylabel(f"end-point error {axis} [m]")
                else:
                    right.axis("off")
            elif name == "adaptive_weights":
                weights = results["uppac"].diagnostics if "uppac" in results else {}
                if "zeta1_sum" in weights:
                    left.plot(t, weights["zeta1_sum"][sl, j], "r", lw=0.8)
                    right.plot(t, weights["zeta2_sum"][sl, j], "r", lw=0.8)
                left.set_ylabel(f"Σ ζ̂₁ ({joints[j]})")
                right.set_ylabel(f"Σ ζ̂₂ ({joints[j]})")
            elif name == "control_input":
                for k, r in results.items():
                    left.plot(t, r.motor_torque[sl, j], color=_COLOURS.get(k), lw=0.8, label=k)
                    right.plot(t[1:], np.diff(r.motor_torque[sl, j]) / np.diff(t),
                               color=_COLOURS.get(k), lw=0.6, label=k)
                left.set_ylabel(f"u {joints[j]} [N·m]")
                right.set_ylabel("u̇ (decimated) [N·m/s]")
            for ax in (left, right):
                if ax.axison:
                    ax.grid(alpha=0.3)
                    if not ax.get_xlabel():
                        ax.set_xlabel("t [s]")
        for ax in axes[0]:
            if ax.axison and ax.get_legend_handles_labels()[0]:
                ax.legend(fontsize=7, loc="best")
        fig.suptitle(f"Case {case}, Fig. {number}: {name.replace('_', ' ')}")
        fig.tight_layout()
        filename = f"fig{number:02d}_{name}.png"
        fig.savefig(out / filename, dpi=110)
        plt.close(fig)
        files.append(filename)
    return files
