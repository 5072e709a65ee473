"""The fault campaign's outputs: the fault × controller table, ``faults.md`` and ``faults.json``.

:func:`campaign_table` is the Markdown table of the verdicts, :func:`campaign_markdown` the
whole ``faults.md`` (the table, one line per verdict, each row's criterion, the searches and
what was skipped) and :func:`write_campaign` writes it with ``faults.json`` (strict JSON: a
non-finite number becomes its name).
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from sulpes.errors import ResultFileError
from sulpes.studies.campaign_cases import CaseOutcome, FaultCase, fault_cases

__all__ = ["campaign_table", "campaign_markdown", "write_campaign"]


def campaign_table(outcomes: Sequence[CaseOutcome]) -> str:
    """The fault × controller table as Markdown."""
    lines = ["| fault | controller | I1 | I2 (cmd/drive) | I3 | I4 | I5 | stop | recovery [s] | "
             "max dτ_s/dt [N·m/s] | max z₁ [rad] | max funnel ratio | guards | verdict |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for o in outcomes:
        mark = {k: "✓" if v else "✗" for k, v in o.invariants.items()}
        i2 = f"{mark.get('I2.command', '?')}/{mark.get('I2.drive', '?')}"
        recovery = "n/a" if o.recovery_s is None else f"{o.recovery_s:.4f}"
        funnel = "n/a" if o.max_funnel_ratio is None else f"{o.max_funnel_ratio:.3g}"
        lines.append(f"| {o.case} | {o.controller} | {mark['I1']} | {i2} | "
                     f"{mark['I3']} | {mark['I4']} | {mark['I5']} | "
                     f"{'yes' if o.stop else 'no'} | {recovery} | {o.max_spring_rate:.1f} | "
                     f"{o.max_tracking_error:.3g} | {funnel} | {o.guard_events} | "
                     f"**{o.verdict}** |")
    return "\n".join(lines)


def campaign_markdown(outcomes: Sequence[CaseOutcome], extras: dict[str, Any], *,
                      cases: Sequence[FaultCase] | None = None,
                      skipped: Sequence[str] = ()) -> str:
    """``faults.md``: the table, one line per verdict, the rows that ran, and what was skipped.

    Args:
        outcomes: The verdicts.
        extras: Critical durations and delay margins (empty when skipped).
        cases: The cases that ran (default: those named in ``outcomes``).
        skipped: Sections that did not run, each a short sentence.
    """
    ran = {o.case for o in outcomes}
    rows = {c.name: c for c in (cases if cases is not None else fault_cases()) if c.name in ran}
    lines = ["# Fault campaign (FAULTS.md)", "",
             "Case 1 with the supervisor in the loop.  A row passes when every part of its "
             "criterion holds; ✗ marks the parts that did not.", "", campaign_table(outcomes),
             "", "## Verdicts", ""]
    for o in outcomes:
        lines.append(f"- **{o.case} / {o.controller}: {o.verdict}** — {o.line}")
    lines += ["", "## Cases that ran", ""]
    for name, case in rows.items():
        crit = f"stop {'required' if case.expect_stop else 'forbidden'}"
        if case.detect_within is not None:
            crit += f" within {case.detect_within * 1e3:g} ms, motor held at standstill " \
                    f"within {case.stop_time:g} s and the arm in its range until the reset"
        crit += "; tracking: " + ("funnel ratio < 1, no guard event" if case.z1_bound is None
                                  else f"|z₁| ≤ {case.z1_bound:.3g} rad")
        crit += f"; protects {', '.join(case.expected_invariants)}"
        if case.criterion:
            crit += f"; {case.criterion}"
        lines.append(f"- **{name}**: {case.row}. Criterion: {crit}.")
    lines += ["", "## Critical durations and delay margin", ""]
    lines += [f"- {k}: {v}" for k, v in extras.items()]
    if skipped:
        lines += ["", "## Skipped", ""] + [f"- {s}" for s in skipped]
    return "\n".join(lines) + "\n"


def write_campaign(out: Path, outcomes: Sequence[CaseOutcome], extras: dict[str, Any], *,
                   force: bool = False, cases: Sequence[FaultCase] | None = None,
                   skipped: Sequence[str] = ()) -> None:
    """``faults.md`` (table, verdict lines, extras) and ``faults.json`` into ``out``; each
    written to a temporary file next to it and renamed into place."""
    from sulpes.atomic import atomic_write_text

    targets = [out / "faults.md", out / "faults.json"]
    if any(p.exists() for p in targets) and not force:
        raise ResultFileError(f"{out} already holds a campaign; pass --force to overwrite it.")
    out.mkdir(parents=True, exist_ok=True)
    atomic_write_text(out / "faults.json", json.dumps(_strict(
        {"outcomes": [o.as_dict() for o in outcomes], "extras": extras,
         "skipped": list(skipped)}), indent=2, default=str, allow_nan=False) + "\n")
    atomic_write_text(out / "faults.md", campaign_markdown(outcomes, extras, cases=cases,
                                                           skipped=skipped))


def _strict(value: Any) -> Any:
    """``value`` for strict JSON: a non-finite number becomes its name (``"nan"``, ``"inf"``,
    ``"-inf"``), keys become strings."""
    if isinstance(value, float) and not math.isfinite(value):
        return repr(value)
    if isinstance(value, dict):
        return {str(k): _strict(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_strict(v) for v in value]
    return value
