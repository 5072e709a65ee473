"""The fault campaign of FAULTS.md: every run-time fault × every controller, with verdicts.

Each :class:`FaultCase` is one row of FAULTS.md's run-time table (some rows have several
cases: the three delays, the six mismatches).  A case runs the paper's case 1 for a few
seconds with the supervisor in the loop, the fault at t = 1 s, and is judged on:

* the invariants I1–I5 (:mod:`sulpes.safety.invariants`);
* whether a protective stop was triggered, against what FAULTS.md expects;
* the recovery time: how long after the fault the motor error z₁ is back inside the fault-free
  run's band (1.5 × its largest |z₁| after the start-up, at least 1e-4 rad);
* the largest spring-torque rate and the largest tracking error;
* the row's own criterion (back in band within 0.2 s, no torque step on resume, ...).

:func:`critical_duration` searches the longest freeze or dropout the loop rides through, and
:func:`delay_margin` the longest measurement delay that stays stable without a stop.
"""

from __future__ import annotations

import dataclasses
import json
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from sulpes.errors import ResultFileError
from sulpes.plant import SensorNoise
from sulpes.robot import Robot
from sulpes.safety.faults import Fault, FaultInjector, perturbed_robot
from sulpes.safety.invariants import check_invariants
from sulpes.safety.supervisor import Supervisor, SupervisorParams
from sulpes.scenarios import PAPER_CONTROLLERS, Scenario, case1, run_scenario
from sulpes.simulate import SimulationResult

__all__ = ["FaultCase", "CaseOutcome", "fault_cases", "run_case", "run_campaign",
           "critical_duration", "delay_margin", "campaign_table"]

H = 1e-4
ALL = ("I1", "I2", "I3", "I4", "I5")


@dataclass(frozen=True)
class FaultCase:
    """One fault scenario and what FAULTS.md expects of it."""

    name: str
    row: str
    """The FAULTS.md row it implements."""
    faults: tuple[Fault, ...] = ()
    duration: float = 3.0
    expect_stop: bool | None = False
    """Whether a protective stop must (True) or must not (False) happen; None: either."""
    expected_invariants: tuple[str, ...] = ALL
    mass_scale: float = 1.0
    stiffness_scale: float = 1.0
    motor_inertia_scale: float = 1.0
    initial_offset: float | tuple[float, ...] = 0.0
    noise: SensorNoise | None = None
    resets: tuple[float, ...] = ()
    ramp_in_at_start: bool = False
    expected: bool = True
    """False for a case FAULTS.md only asks to report (its verdict is "report")."""
    criterion: str = ""
    """The row's own check: ``recover_0.2``, ``no_step_on_resume``, ``ramp_in``,
    ``weights_finite``, ``bounded``, ``no_burst``, ``funnel``, ``stable`` or empty."""

    @property
    def fault_end(self) -> float:
        ends = [f.end for f in self.faults if math.isfinite(f.end)]
        return max(ends) if ends else 1.0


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

    @property
    def verdict(self) -> str:
        if not self.expected:
            return "report"
        return "pass" if self.passed else "FAIL"

    def as_dict(self) -> dict[str, Any]:
        out = dataclasses.asdict(self)
        out["events"] = self.events[:20]
        return out


def fault_cases(start: float = 1.0, after: float = 2.0) -> list[FaultCase]:
    """The campaign: every run-time row of FAULTS.md.

    Args:
        start: When each fault starts [s].
        after: How long each run goes on after ``start`` [s]; long faults are shortened to fit
            (FAULTS.md's 10 s spike train becomes ``after − 0.5`` s, its 2 s resistance
            ``min(2, after − 1)`` s).
    """
    h, s = H, start
    run = start + after
    train = max(after - 0.5, 0.1)
    resist = min(2.0, max(after - 1.0, 0.2))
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
        FaultCase("freeze_long", "frozen encoder, long: 1 s while torque is commanded",
                  (Fault("freeze", s, 1.0, "theta_motor", 0),), run, expect_stop=True),
        FaultCase("dropout_one", "dropout: one sample",
                  (Fault("dropout", s, h, "theta_motor", 0),), run),
        FaultCase("dropout_ten", "dropout: ten samples in a row",
                  (Fault("dropout", s, 10 * h, "theta_motor", 0),), run, expect_stop=True),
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
                  criterion="bounded"),
        FaultCase("drift", "drift: 0.01 rad/s ramp (motor encoder)",
                  (Fault("drift", s, 0.0, "theta_motor", 0, 0.01),), run,
                  criterion="bounded"),
        FaultCase("noise_10x", "noise: 10× the nominal measurement noise", duration=run,
                  noise=SensorNoise(angle_std=1e-3 / 3, clip=1e-3)),
        FaultCase("delay_1ms", "delay: 1 ms on measurements (reported)",
                  (Fault("delay", s, 0.0, magnitude=1e-3),), run, expected=False,
                  criterion="stable"),
        FaultCase("delay_2ms", "delay: 2 ms on measurements (FAULTS.md: stable)",
                  (Fault("delay", s, 0.0, magnitude=2e-3),), run, criterion="stable"),
        FaultCase("delay_5ms", "delay: 5 ms on measurements (reported)",
                  (Fault("delay", s, 0.0, magnitude=5e-3),), run, expected=False,
                  criterion="stable"),
        FaultCase("missed_cycles", "missed cycles: controller not called for 3 periods",
                  (Fault("missed_cycles", s, 3 * h),), run, criterion="no_step_on_resume"),
        FaultCase("saturation", f"saturation: the patient resists beyond the torque limit "
                  f"({resist:g} s)", (Fault("resist", s, resist, joint=0, magnitude=5000.0),),
                  run, expect_stop=None, expected_invariants=("I1", "I2"),
                  criterion="no_burst"),
        FaultCase("mass_minus_50", "model mismatch: masses −50 % (plant only)", duration=run,
                  mass_scale=0.5, criterion="funnel"),
        FaultCase("mass_plus_50", "model mismatch: masses +50 % (plant only)", duration=run,
                  mass_scale=1.5, criterion="funnel"),
        FaultCase("stiffness_minus_30", "model mismatch: SEA stiffness −30 % (plant only)",
                  duration=run, stiffness_scale=0.7, criterion="funnel"),
        FaultCase("stiffness_plus_30", "model mismatch: SEA stiffness +30 % (plant only)",
                  duration=run, stiffness_scale=1.3, criterion="funnel"),
        FaultCase("motor_inertia_minus_50", "model mismatch: motor inertia −50 % (plant only)",
                  duration=run, motor_inertia_scale=0.5, criterion="funnel"),
        FaultCase("motor_inertia_plus_50", "model mismatch: motor inertia +50 % (plant only)",
                  duration=run, motor_inertia_scale=1.5, criterion="funnel"),
        FaultCase("overspeed", "over-speed: a spasm drives the joint past its speed limit; "
                  f"an operator resets at {s + after / 2:g} s",
                  (Fault("link_torque", s, 0.1, joint=1, magnitude=40.0),), run,
                  expect_stop=True, expected_invariants=("I1", "I2", "I5"),
                  resets=(s + after / 2,), criterion="ramp_in"),
        FaultCase("startup_error", "start-up: initial error of 1 rad; the assist ramps in",
                  duration=run, initial_offset=(1.0, 0.0), expect_stop=None,
                  ramp_in_at_start=True, expected_invariants=("I1", "I2", "I3", "I5")),
    ]


def _scenario(case: FaultCase, base: Scenario) -> Scenario:
    return dataclasses.replace(base, duration=case.duration, noise=case.noise or base.noise,
                               initial_offset=case.initial_offset)


def simulate_case(robot: Robot, case: FaultCase, controller: str, *, seed: int = 0,
                  supervisor_params: SupervisorParams | None = None,
                  base: Scenario | None = None) -> tuple[SimulationResult, Supervisor, Scenario]:
    """Run one case with the supervisor and the fault injector in the loop."""
    base = base if base is not None else case1()
    scenario = dataclasses.replace(_scenario(case, base), seed=seed)
    plant_robot = robot if (case.mass_scale, case.stiffness_scale, case.motor_inertia_scale) \
        == (1.0, 1.0, 1.0) else perturbed_robot(robot, mass_scale=case.mass_scale,
                                                stiffness_scale=case.stiffness_scale,
                                                motor_inertia_scale=case.motor_inertia_scale)
    params = supervisor_params or SupervisorParams.for_robot(robot)
    params = dataclasses.replace(params, ramp_in_at_start=case.ramp_in_at_start)
    supervisor = Supervisor(params, robot.nq)
    injector = FaultInjector(case.faults, robot.nq, scenario.dt, seed=seed)
    # The device starts holding the real (possibly mismatched) arm in its droop equilibrium.
    result = run_scenario(plant_robot, scenario, controller, supervisor=supervisor,
                          faults=injector, supervisor_resets=case.resets)
    return result, supervisor, scenario


def _z1(result: SimulationResult) -> np.ndarray:
    deflection = result.diagnostics["theta_r"] - result.meas_theta_link
    return np.abs(result.theta_motor - (result.theta_link + deflection))


def run_case(robot: Robot, case: FaultCase, controller: str, band: float, *, seed: int = 0,
             supervisor_params: SupervisorParams | None = None) -> CaseOutcome:
    """Run and judge one case (``band``: the fault-free |z₁| band [rad])."""
    result, supervisor, scenario = simulate_case(robot, case, controller, seed=seed,
                                                 supervisor_params=supervisor_params)
    params = supervisor.params
    report = check_invariants(result, torque_limit=robot.torque_limit,
                              spring_torque_rate_limit=params.spring_torque_rate_limit,
                              position_lower=robot.position_lower,
                              position_upper=robot.position_upper,
                              range_margin=params.range_margin)
    events = [e.as_dict() for e in supervisor.events]
    stop = any(e["kind"] == "stop" for e in events)
    z1 = _z1(result)
    t = result.t
    after = t >= case.fault_end
    recovery = None
    if not stop and np.any(after):
        outside = np.flatnonzero(after & ~(np.nan_to_num(z1, nan=np.inf) <= band).all(axis=1))
        recovery = 0.0 if len(outside) == 0 else float(t[outside[-1]] - case.fault_end + H)
        if len(outside) and outside[-1] == len(t) - 1:
            recovery = None  # never came back
    spring_rate = float(np.max(np.abs(np.diff(result.spring_torque, axis=0))) / H)
    from sulpes.metrics import compute_metrics

    metrics = compute_metrics(result, scenario)
    funnel = metrics["max_funnel_ratio"]
    max_funnel = None if any(v is None for v in funnel) else float(max(funnel))
    guards = int(metrics["guard_events"])
    ok = _criterion(case, result, supervisor, recovery, max_funnel, guards, stop)
    expected = case.expected_invariants
    if stop:  # after a stop the unassisted arm falls; the model has no mechanical end stops
        expected = tuple(k for k in expected if k != "I4")
    expected_held = all(report.held[k] for k in expected)
    stop_ok = case.expect_stop is None or case.expect_stop == stop
    return CaseOutcome(
        case=case.name, controller=controller, invariants=report.held, stop=stop,
        recovery_s=recovery, max_spring_rate=spring_rate,
        max_tracking_error=float(np.nanmax(z1)), criterion=case.criterion, criterion_ok=ok,
        passed=bool(expected_held and stop_ok and ok is not False), events=events,
        max_funnel_ratio=max_funnel, guard_events=guards, expected=case.expected)


def _criterion(case: FaultCase, result: SimulationResult, supervisor: Supervisor,
               recovery: float | None, max_funnel: float | None, guards: int,
               stop: bool) -> bool | None:
    t = result.t
    drive = result.motor_torque
    if case.criterion == "recover_0.2":
        return recovery is not None and recovery <= 0.2
    weights_finite = all(np.all(np.isfinite(v)) for k, v in result.diagnostics.items()
                         if k.startswith(("zeta", "weights", "F_hat")))
    if case.criterion == "weights_finite":
        return weights_finite
    if case.criterion == "bounded":
        # Bounded error and no run-away adaptation: the barrier must hold (no guard) and the
        # adaptive weights stay finite.
        return weights_finite and guards == 0 and not stop
    if case.criterion == "no_step_on_resume":
        step = np.max(np.abs(np.diff(drive, axis=0)))
        return bool(step <= np.max(supervisor.rate) * H * (1 + 1e-9))
    if case.criterion == "funnel":
        return max_funnel is not None and max_funnel < 1
    if case.criterion == "stable":
        return not stop and guards == 0 and max_funnel is not None and max_funnel < 1
    if case.criterion == "ramp_in":
        reset = case.resets[0]
        before = (t > reset - 0.1) & (t < reset)
        after = t >= reset
        held_zero = bool(np.all(drive[before] == 0))
        # After the reset the assist stays inside the ramp-in envelope |τ| ≤ rate·(t − reset).
        envelope = supervisor.ramp_rate * (t[after] - reset + H)[:, None] * (1 + 1e-9)
        return held_zero and bool(np.all(np.abs(drive[after]) <= envelope + 1e-12))
    if case.criterion == "no_burst":
        release = case.fault_end
        window = (t >= release) & (t < release + 0.5)
        during = (t >= case.faults[0].start) & (t < release)
        # A wound-up controller would burst the command when the patient lets go.
        return bool(np.max(np.abs(drive[window])) <= np.max(np.abs(drive[during])) * 1.05
                    + 1e-9)
    return None


def reference_band(robot: Robot, controller: str, seed: int = 0) -> float:
    """1.5 × the fault-free run's largest |z₁| after 0.5 s (at least 1e-4 rad)."""
    nominal = fault_cases(start=0.5, after=1.0)[0]
    result, _, _ = simulate_case(robot, nominal, controller, seed=seed)
    z1 = _z1(result)[result.t > 0.5]
    return max(1.5 * float(np.nanmax(z1)), 1e-4)


def critical_duration(robot: Robot, kind: str, controller: str = "uppac", *,
                      upper: float = 1.0, seed: int = 0) -> float:
    """The longest ``freeze`` or ``dropout`` of the shoulder motor encoder [s] that the loop
    rides through without a stop or an invariant violation (bisection on whole samples)."""

    def survives(samples: int) -> bool:
        case = FaultCase(f"{kind}_{samples}", kind,
                         (Fault(kind, 1.0, samples * H, "theta_motor", 0),), duration=2.0)
        result, supervisor, _ = simulate_case(robot, case, controller, seed=seed)
        report = check_invariants(result, torque_limit=robot.torque_limit,
                                  spring_torque_rate_limit=supervisor.params
                                  .spring_torque_rate_limit,
                                  position_lower=robot.position_lower,
                                  position_upper=robot.position_upper)
        return report.all_held and not supervisor.stopped and not any(
            e.kind == "stop" for e in supervisor.events)

    low, high = 0, round(upper / H)
    if survives(high):
        return high * H
    while high - low > 1:
        mid = (low + high) // 2
        if survives(mid):
            low = mid
        else:
            high = mid
    return low * H


def delay_margin(robot: Robot, controller: str = "uppac", *,
                 delays: Sequence[float] = (0.5e-3, 1e-3, 2e-3, 5e-3, 1e-2),
                 seed: int = 0) -> tuple[float, dict[float, bool]]:
    """The largest measurement delay [s] (of ``delays``) that runs without a stop, an invariant
    violation or leaving the funnel; and the verdict of each delay."""
    verdicts: dict[float, bool] = {}
    for delay in delays:
        case = FaultCase(f"delay_{delay}", "delay", (Fault("delay", 1.0, 0.0,
                         magnitude=delay),), duration=2.5, criterion="stable")
        outcome = run_case(robot, case, controller, band=1.0, seed=seed)
        verdicts[delay] = all(outcome.invariants.values()) and not outcome.stop and \
            bool(outcome.criterion_ok)
    ok = [d for d in delays if verdicts[d] and all(verdicts[e] for e in delays if e < d)]
    return (max(ok) if ok else 0.0), verdicts


def run_campaign(robot: Robot, controllers: Sequence[str] = PAPER_CONTROLLERS, *,
                 cases: Sequence[FaultCase] | None = None, seed: int = 0,
                 progress: Callable[[str], None] | None = None) -> list[CaseOutcome]:
    """Every case × controller."""
    outcomes = []
    for controller in controllers:
        band = reference_band(robot, controller, seed)
        for case in cases or fault_cases():
            if progress is not None:
                progress(f"{controller} {case.name}")
            outcomes.append(run_case(robot, case, controller, band, seed=seed))
    return outcomes


def campaign_table(outcomes: Sequence[CaseOutcome]) -> str:
    """The fault × controller table as Markdown."""
    lines = ["| fault | controller | I1 | I2 | I3 | I4 | I5 | stop | recovery [s] | "
             "max dτ_s/dt [N·m/s] | max z₁ [rad] | max funnel ratio | guards | criterion | "
             "verdict |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for o in outcomes:
        mark = {k: "✓" if v else "✗" for k, v in o.invariants.items()}
        recovery = "n/a" if o.recovery_s is None else f"{o.recovery_s:.4f}"
        funnel = "n/a" if o.max_funnel_ratio is None else f"{o.max_funnel_ratio:.3g}"
        crit = "" if not o.criterion else f"{o.criterion}: {'ok' if o.criterion_ok else 'no'}"
        lines.append(f"| {o.case} | {o.controller} | {mark['I1']} | {mark['I2']} | "
                     f"{mark['I3']} | {mark['I4']} | {mark['I5']} | "
                     f"{'yes' if o.stop else 'no'} | {recovery} | {o.max_spring_rate:.1f} | "
                     f"{o.max_tracking_error:.3g} | {funnel} | {o.guard_events} | {crit} | "
                     f"**{o.verdict}** |")
    return "\n".join(lines)


def write_campaign(out: Path, outcomes: Sequence[CaseOutcome], extras: dict[str, Any], *,
                   force: bool = False) -> None:
    """``faults.md`` (table and extras) and ``faults.json`` into ``out``."""
    targets = [out / "faults.md", out / "faults.json"]
    if any(p.exists() for p in targets) and not force:
        raise ResultFileError(f"{out} already holds a campaign; pass --force to overwrite it.")
    out.mkdir(parents=True, exist_ok=True)
    cases = {c.name: c.row for c in fault_cases()}
    lines = ["# Fault campaign (FAULTS.md)", "", "Case 1 with the supervisor in the loop; the "
             "fault starts at t = 1 s.", "", campaign_table(outcomes), "", "## Cases", ""]
    lines += [f"- **{name}**: {row}" for name, row in cases.items()]
    lines += ["", "## Critical durations and delay margin", ""]
    lines += [f"- {k}: {v}" for k, v in extras.items()]
    (out / "faults.md").write_text("\n".join(lines) + "\n")
    (out / "faults.json").write_text(json.dumps(
        {"outcomes": [o.as_dict() for o in outcomes], "extras": extras}, indent=2,
        default=str) + "\n")
