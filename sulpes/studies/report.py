"""``report.md`` and the figures of a reproduced case: the paper's claims beside our numbers.

This module writes the text of ``report.md``; the claims and their checks are in
:mod:`sulpes.studies.claims`, the figures in :mod:`sulpes.studies.case_figures`, and both are
importable from
here as well (:mod:`sulpes.studies.claims` says how each claim is judged).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

from sulpes.studies.case_figures import (
    CONTROLLER_STYLES,
    STARTUP_S,
    LineStyle,
    style_of,
    write_figures,
)
from sulpes.studies.claims import (
    DISPLAY_NAMES,
    REASONS,
    REFERENCE_IMPLEMENTATION,
    Claim,
    _sci,
    case2_claims,
    case_claims,
    explain,
    reference_claims,
)
from sulpes.studies.metrics import STEADY_AFTER_S
from sulpes.studies.scenarios import Scenario

__all__ = [
    "CONTROLLER_STYLES",
    "Claim",
    "REASONS",
    "REFERENCE_IMPLEMENTATION",
    "case_claims",
    "case2_claims",
    "explain",
    "reference_claims",
    "render_report",
    "write_figures",
    # re-exported from sulpes.studies.claims and sulpes.studies.case_figures
    "DISPLAY_NAMES",
    "LineStyle",
    "STARTUP_S",
    "style_of",
]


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


NOT_REPRODUCED_MEANS = (
    "\"Not reproduced\" means that our number falls outside the claim's tolerance (a ratio "
    "within a factor of two of the paper's and below 100 %, a bound below the paper's, an "
    "absolute number within ×2, a property that holds). It does not by itself mean that "
    "sulpes or the paper is wrong: the paper leaves many values out (SPEC marks them "
    "[ASSUMED]), some of its statements cannot all hold under its own equations, and its "
    "baselines' laws are not given. Each miss below is filed under the cause SPEC knows for "
    "it; a miss without a known cause is counted as a real disagreement. Whether the code "
    "implements the equations correctly is what the agreement with the independent "
    "implementation tests.")
"""The paragraph of ``report.md`` that says what a "not reproduced" verdict means."""


def headline(case: int, metrics: dict[str, Any], claims: Sequence[Claim]) -> list[str]:
    """The opening lines of ``report.md``: the independent implementation first, then the
    paper's claims with the causes of the misses, then the timing."""
    lines = []
    reference = reference_claims(case, metrics)
    if reference:
        agree = sum(1 for c in reference if c.reproduced)
        lines.append(f"**Same equations, independent code: {agree} of {len(reference)} metrics "
                     "agree with an independent implementation of the spec (within ×2, SPEC "
                     "§15).**")
    confirmed = sum(1 for c in claims if c.reproduced)
    missed = [c for c in claims if c.reproduced is False]
    parts = [f"{sum(1 for c in missed if c.reason == key)} {short}"
             for key, (short, _) in REASONS.items() if any(c.reason == key for c in missed)]
    unmeasured = sum(1 for c in claims if c.reproduced is None)
    lines.append(f"**The paper's claims: {confirmed} of {len(claims)} reproduced, {len(missed)} "
                 "not" + (f" ({'; '.join(parts)})" if parts else "") +
                 (f", {unmeasured} not measurable" if unmeasured else "") + ".**")
    compile_s = metrics.get("compile_time_s")
    runs = metrics["controllers"]
    simulated = math.fsum(v["wall_time_s"] for v in runs.values())
    timing = ", ".join(f"{k} {v['wall_time_s']:.1f} s" for k, v in runs.items())
    if compile_s is not None:
        lines.append(f"Compiled in {compile_s:.1f} s, simulated in {simulated:.1f} s ({timing}).")
    else:
        lines.append(f"Simulated in {simulated:.1f} s ({timing}).")
    return lines


def _claim_rows(claims: Sequence[Claim], notes: bool) -> list[str]:
    if notes:
        rows = ["| claim | paper | ours | verdict | why |", "|---|---|---|---|---|"]
        rows += [f"| {c.text} | {c.paper} | {c.ours} | **{c.verdict}** | {c.note} |"
                 for c in claims]
    else:
        rows = ["| claim | paper | ours | verdict |", "|---|---|---|---|"]
        rows += [f"| {c.text} | {c.paper} | {c.ours} | **{c.verdict}** |" for c in claims]
    return rows


def render_report(case: int, scenario: Scenario, metrics: dict[str, Any],
                  claims: list[Claim], figures: Sequence[str]) -> str:
    """The text of ``report.md``.

    It opens with the agreement with SPEC §15's independent implementation, then the paper's
    claims (reproduced, then the misses grouped by their cause, :data:`REASONS`), the timing
    (compilation apart from simulation), the metrics and the figures.
    """
    lines = [f"# Case {case}: the paper's claims beside this reproduction", ""]
    lines += [line for h in headline(case, metrics, claims) for line in (h, "")]
    lines += [
        scenario.description,
        f"Duration {metrics['duration_s']:g} s, h = {metrics['dt_s']:g} s (RK4, zero-order "
        "hold). Verdicts are computed from the metrics below; nothing is tuned toward the paper.",
        "",
        "## What \"not reproduced\" means",
        "",
        NOT_REPRODUCED_MEANS,
        "",
    ]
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
    confirmed = [c for c in claims if c.reproduced]
    lines += ["## The paper's claims", "", f"### Reproduced ({len(confirmed)})", ""]
    lines += _claim_rows(confirmed, notes=False) if confirmed else ["None."]
    lines += [""]
    for key, (_, label) in REASONS.items():
        group = [c for c in claims if c.reproduced is False and c.reason == key]
        if group:
            lines += [f"### Not reproduced: {label} ({len(group)})", ""]
            lines += [*_claim_rows(group, notes=True), ""]
    unmeasured = [c for c in claims if c.reproduced is None]
    if unmeasured:
        lines += [f"### Not measurable ({len(unmeasured)})", ""]
        lines += [*_claim_rows(unmeasured, notes=True), ""]
    lines += ["## Metrics, full run (per joint; end point per in-plane axis x, y)", ""]
    lines += _metrics_table(metrics, "full")
    lines += ["", f"## Metrics, t > {STEADY_AFTER_S:g} s", ""]
    lines += _metrics_table(metrics, "steady")
    lines += ["", "## Timing", ""]
    compile_s = metrics.get("compile_time_s")
    if compile_s is not None:
        lines += [f"Compiling: {compile_s:.1f} s. A short warm-up run of each controller "
                  "compiles the numba kernels (or loads them from numba's cache) before the "
                  "timed runs; it is close to 0 s when an earlier case of the same command "
                  "compiled them already.", ""]
    lines += ["Simulating (wall time of each run, compilation excluded): " + ", ".join(
        f"{k} {v['wall_time_s']:.1f} s" for k, v in metrics["controllers"].items()) + ".", ""]
    if figures:
        lines += ["## Figures", "",
                  "Each controller has one colour and line style in every figure: " +
                  ", ".join(f"{CONTROLLER_STYLES[k].label} {CONTROLLER_STYLES[k].describe()}"
                            for k in metrics["controllers"] if k in CONTROLLER_STYLES) +
                  ". Where the curves coincide each controller gets a panel on its own scale; "
                  f"the first {STARTUP_S:g} s (the start-up transient) have their own panels.",
                  ""] + [f"![{f}]({f})" for f in figures] + [""]
    return "\n".join(lines)
