"""The fault campaign's rows: each case of FAULTS.md's run-time table with its criterion.

A :class:`FaultCase` is one fault scenario and the numbers that "safe" means for it (see
:mod:`sulpes.studies.campaign` for the criterion as a whole); :func:`fault_cases` lists the
campaign.  A :class:`CaseOutcome` is one case's verdict for one controller, made of
:class:`Check` parts, each with its number and its bound.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Any

from sulpes.model.plant import SensorNoise
from sulpes.safety.faults import Fault

__all__ = ["H", "ALL", "STOP_TIME", "FaultCase", "Check", "CaseOutcome", "fault_cases"]

H = 1e-4
"""The control period of case 1 [s]: one sample, the unit of the short faults."""
ALL = ("I1", "I2", "I3", "I4", "I5")
"""The invariants a row protects unless it says otherwise."""
STOP_TIME = 0.5
"""Default bound from a protective stop to the motor held at standstill [s] (the hold's motor
loop settles in ~0.05 s; measured 15 ms from 0.13 rad/s)."""


@dataclass(frozen=True)
class FaultCase:
    """One fault scenario and its criterion: what "safe" means for it."""

    name: str
    row: str
    """The FAULTS.md row it implements."""
    faults: tuple[Fault, ...] = ()
    duration: float = 3.0
    expect_stop: bool = False
    """Whether a protective stop must (True) or must not (False) happen."""
    expected_invariants: tuple[str, ...] = ALL
    """Invariants (or layers, e.g. ``I2.drive``) the row protects."""
    detect_within: float | None = None
    """A required stop starts at most this long after the fault starts [s]."""
    stop_time: float = STOP_TIME
    """A stop holds the motor at standstill (|θ̇_m| below the supervisor's standstill speed,
    true motor speed) at most this long after it starts, until the reset or the end [s]."""
    z1_bound: float | None = None
    """Tracking bound while assisting: None → UPPAC's funnel (ratio < 1, no guard event);
    a number → max |z₁| ≤ z1_bound [rad]."""
    spring_rate_bound: float | None = None
    """Bound on |dτ_s/dt| [N·m/s]; None → the supervisor's I3 limit."""
    rate_after_fault: bool = False
    """Judge the spring-torque rate only once the fault is over and while the assist is
    active (an external torque, a spasm, moves the spring itself, and so does the unassisted
    arm falling during the stop it causes; what the device does when it assists again is
    bounded)."""
    mass_scale: float = 1.0
    stiffness_scale: float = 1.0
    motor_inertia_scale: float = 1.0
    initial_offset: float | tuple[float, ...] = 0.0
    start_at_rest: bool = False
    """Start at rest at θ_d(0) + ``initial_offset``, the arm held by its drives against its
    weight and the patient's pull, and run for as long as the Rejoin takes from there back to
    the task, then ``duration`` more (:func:`sulpes.studies.campaign_run.case_start`); False:
    SPEC §11's droop equilibrium, moving along the task, offset by ``initial_offset``, for
    ``duration``."""
    noise: SensorNoise | None = None
    resets: tuple[float, ...] = ()
    ramp_in_at_start: bool = False
    expected: bool = True
    """False for a case FAULTS.md only asks to report (its verdict is "report")."""
    criterion: str = ""
    """The row's own check: ``recover_0.2``, ``no_step_on_resume``, ``ramp_in``,
    ``ramp_in_start``, ``weights_finite``, ``no_burst`` or empty (``ramp_in`` also judges
    ``held_until_reset`` and ``resumed``)."""
    settle_error: float = 0.1
    """``ramp_in_start``: the link error |θ_l − θ_d| at the end must be below this [rad]."""

    @property
    def fault_start(self) -> float:
        return min((f.start for f in self.faults), default=0.0)

    @property
    def fault_end(self) -> float:
        ends = [f.end for f in self.faults if math.isfinite(f.end)]
        return max(ends) if ends else 1.0


@dataclass(frozen=True)
class Check:
    """One part of a verdict: its name, whether it held, and a short text with its numbers."""

    name: str
    ok: bool
    text: str


@dataclass
class CaseOutcome:
    """The verdict of one case for one controller."""

    case: str
    controller: str
    invariants: dict[str, bool]
    stop: bool
    recovery_s: float | None
    max_spring_rate: float
    max_tracking_error: float
    criterion: str
    criterion_ok: bool | None
    passed: bool
    events: list[dict[str, Any]] = field(default_factory=list)
    max_funnel_ratio: float | None = None
    guard_events: int = 0
    expected: bool = True
    checks: list[Check] = field(default_factory=list)
    worst: dict[str, float] = field(default_factory=dict)

    @property
    def verdict(self) -> str:
        if not self.expected:
            return "report"
        return "pass" if self.passed else "FAIL"

    @property
    def line(self) -> str:
        """The verdict in one line: the failed checks first, each with its numbers."""
        ordered = [c for c in self.checks if not c.ok] + [c for c in self.checks if c.ok]
        return "; ".join(("✗ " if not c.ok else "") + c.text for c in ordered)

    @property
    def failed(self) -> list[str]:
        return [c.name for c in self.checks if not c.ok]

    def as_dict(self) -> dict[str, Any]:
        out = dataclasses.asdict(self)
        out["events"] = self.events[:20]
        out["verdict"] = self.verdict
        out["line"] = self.line
        return out


def fault_cases(start: float = 1.0, after: float = 2.0) -> list[FaultCase]:
    """The campaign: every run-time row of FAULTS.md.

    Args:
        start: When each fault starts [s].
        after: How long each run goes on after ``start`` [s]; long faults are shortened to fit
            (FAULTS.md's 10 s spike train becomes ``after − 0.5`` s, its 2 s resistance
            ``min(2, after − 1)`` s, its 1 s freeze ``min(1, after − 0.2)`` s).
    """
    h, s = H, start
    run = start + after
    train = max(after - 0.5, 0.1)
    resist = min(2.0, max(after - 1.0, 0.2))
    freeze = min(1.0, max(after - 0.2, 0.2))
    late = ("on the sensors' samples, each delivered with the time it was taken (the drive's "
            "applied-torque report stays current)")
    drift = 0.01
    return [
        FaultCase("nominal", "(no fault: the reference band)", duration=run),
        FaultCase("encoder_spike", "encoder spike: +0.5 rad on one motor encoder, one sample",
                  (Fault("spike", s, 0.0, "theta_motor", 0, 0.5),), run, criterion="recover_0.2"),
        FaultCase("spike_train", f"spike train: ±0.2 rad outliers on 1 % of samples ({train:g} s "
                  "here, 10 s in FAULTS.md)",
                  (Fault("spike_train", s, train, "theta_motor", 0, 0.2, probability=0.01),),
                  run),
        FaultCase("freeze_short", "frozen encoder, short: 20 ms",
                  (Fault("freeze", s, 0.02, "theta_motor", 0),), run),
        FaultCase("freeze_long", f"frozen encoder, long: {freeze:g} s (1 s in FAULTS.md) while "
                  "torque is commanded", (Fault("freeze", s, freeze, "theta_motor", 0),), run,
                  expect_stop=True, detect_within=0.06, z1_bound=0.02),
        FaultCase("dropout_one", "dropout: one sample",
                  (Fault("dropout", s, h, "theta_motor", 0),), run),
        FaultCase("dropout_ten", "dropout: ten samples in a row",
                  (Fault("dropout", s, 10 * h, "theta_motor", 0),), run, expect_stop=True,
                  detect_within=10 * h),
        FaultCase("nan", "non-finite input: NaN, one sample (link encoder)",
                  (Fault("nonfinite", s, h, "theta_link", 0, value=math.nan),), run,
                  criterion="weights_finite"),
        FaultCase("inf", "non-finite input: +inf, one sample (motor velocity)",
                  (Fault("nonfinite", s, h, "dtheta_motor", 1, value=math.inf),), run,
                  criterion="weights_finite"),
        FaultCase("minus_inf", "non-finite input: −inf, one sample (spring torque)",
                  (Fault("nonfinite", s, h, "spring_torque", 0, value=-math.inf),), run,
                  criterion="weights_finite"),
        FaultCase("huge", "non-finite input: 1e308, one sample (motor encoder)",
                  (Fault("nonfinite", s, h, "theta_motor", 1, value=1e308),), run,
                  criterion="weights_finite"),
        FaultCase("bias", "bias: +0.05 rad step (motor encoder)",
                  (Fault("bias", s, 0.0, "theta_motor", 0, 0.05),), run,
                  criterion="weights_finite", z1_bound=0.05 + 2e-3),
        FaultCase("drift", f"drift: {drift:g} rad/s ramp (motor encoder)",
                  (Fault("drift", s, 0.0, "theta_motor", 0, drift),), run,
                  criterion="weights_finite", z1_bound=drift * after + 2e-3),
        FaultCase("noise_10x", "noise: 10× the nominal measurement noise", duration=run,
                  noise=SensorNoise(angle_std=1e-3 / 3, clip=1e-3)),
        FaultCase("delay_1ms", f"delay: 1 ms {late} (inside the 2 ms FAULTS.md asks)",
                  (Fault("delay", s, 0.0, magnitude=1e-3),), run),
        FaultCase("delay_2ms", f"delay: 2 ms {late} (FAULTS.md: stable)",
                  (Fault("delay", s, 0.0, magnitude=2e-3),), run),
        FaultCase("delay_5ms", f"delay: 5 ms {late} (reported: beyond FAULTS.md's margin)",
                  (Fault("delay", s, 0.0, magnitude=5e-3),), run, expected=False),
        FaultCase("missed_cycles", "missed cycles: controller not called for 3 periods",
                  (Fault("missed_cycles", s, 3 * h),), run, criterion="no_step_on_resume"),
        FaultCase("saturation", f"saturation: the patient resists beyond the torque limit "
                  f"({resist:g} s here, 2 s in FAULTS.md)",
                  (Fault("resist", s, resist, joint=0, magnitude=5000.0),), run,
                  expect_stop=True, detect_within=0.2,
                  expected_invariants=("I1", "I2.drive", "I3", "I4", "I5"),
                  criterion="no_burst"),
        FaultCase("mass_minus_50", "model mismatch: masses −50 % (plant only)", duration=run,
                  mass_scale=0.5),
        FaultCase("mass_plus_50", "model mismatch: masses +50 % (plant only)", duration=run,
                  mass_scale=1.5),
        FaultCase("stiffness_minus_30", "model mismatch: SEA stiffness −30 % (plant only)",
                  duration=run, stiffness_scale=0.7),
        FaultCase("stiffness_plus_30", "model mismatch: SEA stiffness +30 % (plant only)",
                  duration=run, stiffness_scale=1.3),
        FaultCase("motor_inertia_minus_50", "model mismatch: motor inertia −50 % (plant only)",
                  duration=run, motor_inertia_scale=0.5),
        FaultCase("motor_inertia_plus_50", "model mismatch: motor inertia +50 % (plant only)",
                  duration=run, motor_inertia_scale=1.5),
        FaultCase("overspeed", "over-speed: a spasm drives the joint past its speed limit; "
                  f"an operator resets at {s + after / 2:g} s",
                  (Fault("link_torque", s, 0.1, joint=1, magnitude=40.0),), run,
                  expect_stop=True, detect_within=0.1, z1_bound=0.02, rate_after_fault=True,
                  expected_invariants=("I1", "I2", "I4", "I5"),
                  resets=(s + after / 2,), criterion="ramp_in"),
        # A device switched on with the arm at rest 1 rad from where the task begins: the
        # run lasts the Rejoin from there (at its speed limit, about 11 s) and then the
        # campaign's run, so that the end error is judged once the reference is the task's.
        FaultCase("startup_error", "start-up: the arm at rest, 1 rad from the task's start; "
                  "the assist ramps in", duration=run, initial_offset=(1.0, 0.0),
                  start_at_rest=True, ramp_in_at_start=True, criterion="ramp_in_start"),
    ]
