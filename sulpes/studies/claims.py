"""The paper's claims for a reproduced case, each checked against our numbers.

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

import dataclasses
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from sulpes.sim.result import SimulationResult
from sulpes.studies.metrics import STEADY_AFTER_S, signals_for_metrics
from sulpes.studies.scenarios import Scenario

__all__ = ["Claim", "DISPLAY_NAMES", "REASONS", "REFERENCE_IMPLEMENTATION", "case2_claims",
           "case_claims", "explain", "reference_claims"]


DISPLAY_NAMES = {"uppac": "UPPAC", "nnsmc": "NN-SMC", "blftc": "BLFTC", "pd": "PD"}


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
    why: str | None = None
    """Why the claim may not reproduce, one of :data:`REASONS`' keys, where SPEC knows the
    cause; ``None`` where no cause is known (then a miss counts as a real disagreement)."""
    note: str = ""
    """The cause in one or two sentences, with the SPEC sections that give it."""

    @property
    def verdict(self) -> str:
        if self.reproduced is None:
            return "not measurable"
        return "reproduced" if self.reproduced else "not reproduced"

    @property
    def reason(self) -> str:
        """The :data:`REASONS` key a miss is grouped under (``"disagreement"`` without a known
        cause)."""
        return self.why or "disagreement"


REASONS = {
    "self_contradiction": ("where the paper contradicts itself",
                           "the paper contradicts itself (its own equations or its other "
                           "numbers cannot give what its text says)"),
    "assumed": ("that hang on an [ASSUMED] value",
                "the claim hangs on a value the paper does not give ([ASSUMED] in SPEC)"),
    "disagreement": ("real disagreement(s) or not explained",
                     "real disagreement, or not explained"),
}
"""Why a claim does not reproduce: key → (short, long) label, in the order of the report."""

_BLFTC = ("The paper does not give BLFTC's law (ref. [33] was not found); SPEC §9 (~52) "
          "assumes the textbook form, which tracks z₁ about 100× better than UPPAC (SPEC §17 "
          "item 9). The torque error follows z₁ (τ_s − τ_r = K_s z₁ + B_s ż₁, SPEC §5).")
_START = ("STD of u and u̇ are dominated by the first ~0.5 s, so by the start, which the paper "
          "does not give (SPEC §11 [ASSUMED]; a perturbed start doubles STD u, SPEC §17 item "
          "12).")
_START_VELOCITY = ("Whether a baseline leaves the constraint at start-up depends on the start, "
                   "which the paper does not give (SPEC §11 [ASSUMED]). From the "
                   "droop-equilibrium start the velocity peak is the circle's own motion, the "
                   "same for all three; a start at rest breaks μ_a at once (SPEC §17 item 8).")
_ENDPOINT_RATIO = ("The end-point error is the impedance's droop under gravity (G/K_a ≈ 3e-3 "
                   "rad), the same for every controller: inner-loop errors of the size the paper "
                   "reports move the link by ~3e-7 rad. The paper's absolute end-point MAE "
                   "(reproduced) and these ratios cannot both hold unless the ratios come from "
                   "a start-up transient (SPEC §15).")
_UPPAC_Z1 = ("No cause known. SPEC §15's independent implementation finds the same values as "
             "this one, so it is not an implementation error.")
_NNSMC = ("No cause known. NN-SMC's law is [ASSUMED] as well (ref. [39] not found, SPEC §9), "
          "but nothing shows that this is the cause.")
_CASE2_TORQUE_BAND = ("The band is set by the measurement noise (K_a × 1e-4 rad = 0.3 N·m); the "
                      "noise's distribution, and noise on the velocities, are [ASSUMED] (SPEC "
                      "§10). SPEC §15's independent implementation finds ±0.44 N·m.")
_CASE2_ENDPOINT = ("The end-point error is the impedance's droop under gravity (SPEC §15), set by "
                   "the link masses and the gravity direction, which are [ASSUMED] (SPEC §2).")
_KP = ("Under the paper's patient model (5)–(6) the patient's share of the torque is "
       "k_p K_p/K_a ≤ 2.8 %, so k_p cannot change the assistive torque this much (SPEC §10, "
       "§16 item 10).")

_WHY: list[tuple[str, str | None, str]] = [
    # (a substring of the claim's text, REASONS key or None, note); the first match wins.
    ("UPPAC MAE z₁", None, _UPPAC_Z1),
    ("UPPAC STD z₁", None, _UPPAC_Z1),
    ("of z₁: UPPAC / BLFTC", "assumed", _BLFTC),
    ("of τ_r − τ_s: UPPAC / BLFTC", "assumed", _BLFTC),
    ("BLFTC tracks z₁ worse", "assumed", _BLFTC),
    ("STD of u", "assumed", _START),                  # u and u̇, against both baselines
    ("violates the complex velocity constraint at start-up", "assumed", _START_VELOCITY),
    ("of end-point error: UPPAC", "self_contradiction", _ENDPOINT_RATIO),
    (": UPPAC / NN-SMC", None, _NNSMC),
    ("Elbow assistive-torque error within", "assumed", _CASE2_TORQUE_BAND),
    ("End-point steady error within", "assumed", _CASE2_ENDPOINT),
    ("Assistive torque decreases", "self_contradiction", _KP),
    ("Peak assistive torque over 10–20 s", "self_contradiction", _KP),
]
"""The known cause of each claim that may miss, from SPEC (never from our numbers)."""


def explain(claims: Sequence[Claim]) -> list[Claim]:
    """``claims`` with the cause SPEC gives for each (``why``, ``note``); verdicts unchanged."""
    out = []
    for claim in claims:
        match = next(((why, note) for key, why, note in _WHY if key in claim.text), None)
        out.append(claim if match is None or claim.why is not None or claim.note else
                   dataclasses.replace(claim, why=match[0], note=match[1]))
    return out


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
    return explain(claims)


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
    return explain(claims)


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
