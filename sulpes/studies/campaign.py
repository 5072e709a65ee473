"""The fault campaign of FAULTS.md: every run-time fault × every controller, with verdicts.

Each :class:`FaultCase` is one row of FAULTS.md's run-time table (some rows have several
cases: the three delays, the six mismatches).  A case runs the paper's case 1 for a few
seconds with the supervisor in the loop and the fault at ``start``.  Every case carries its
criterion, the numbers that "safe" means for that fault:

* the invariants it protects (:mod:`sulpes.safety.invariants`; I1 and I2 on the controller's
  command and on the supervisor's output);
* whether a protective stop must or must not happen; if it must, how soon after the fault it
  starts (``detect_within``) and how soon after that the drive holds the motor at standstill
  (``stop_time``), and that the arm is then held, inside its range, until an operator's reset;
* a bound on tracking while the assist is active (the supervisor in NORMAL, up to the first
  stop): UPPAC's funnel (13)–(14) on z₁ with no guard event, or an absolute bound on |z₁|
  where the fault itself moves z₁ (a bias, a drift);
* a bound on the spring-torque rate, |dτ_s/dt| ≤ the supervisor's I3 limit;
* the row's own check (back in band within 0.2 s, no torque step on resume, the ramp-in
  envelope, no wind-up burst, finite adaptive weights).

A verdict is ``pass`` when every check holds, and each check says its number and its bound, so
that ``faults.md`` explains each verdict in one line.  The checks run on the log alone
(:func:`judge`), so a planted failure in a fake log is caught the same way as a real one.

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
from typing import TYPE_CHECKING, Any

import numpy as np

from sulpes.errors import ResultFileError
from sulpes.model.plant import SensorNoise
from sulpes.model.robot import Robot
from sulpes.safety.faults import Fault, FaultInjector, perturbed_robot
from sulpes.safety.invariants import InvariantReport, check_invariants
from sulpes.safety.supervisor import NORMAL, Rejoin, Supervisor, SupervisorParams
from sulpes.studies.scenarios import (
    PAPER_CONTROLLERS,
    Scenario,
    case1,
    make_controller,
    run_scenario,
)

if TYPE_CHECKING:
    from sulpes import SimulationResult

__all__ = ["FaultCase", "CaseOutcome", "Check", "fault_cases", "run_case", "judge",
           "run_campaign", "critical_duration", "delay_margin", "campaign_table",
           "write_campaign"]

H = 1e-4
ALL = ("I1", "I2", "I3", "I4", "I5")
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
        FaultCase("delay_1ms", "delay: 1 ms on measurements (inside the 2 ms FAULTS.md asks)",
                  (Fault("delay", s, 0.0, magnitude=1e-3),), run),
        FaultCase("delay_2ms", "delay: 2 ms on measurements (FAULTS.md: stable)",
                  (Fault("delay", s, 0.0, magnitude=2e-3),), run),
        FaultCase("delay_5ms", "delay: 5 ms on measurements (reported: beyond FAULTS.md's "
                  "margin)", (Fault("delay", s, 0.0, magnitude=5e-3),), run, expected=False),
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
        FaultCase("startup_error", "start-up: initial error of 1 rad; the assist ramps in",
                  duration=run, initial_offset=(1.0, 0.0), ramp_in_at_start=True,
                  criterion="ramp_in_start"),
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
    # The device starts holding the real (possibly mismatched) arm in its droop equilibrium;
    # an operator's reset restarts the controller bumplessly (Rejoin).
    law = Rejoin(make_controller(scenario, controller, robot.nq, robot=robot),
                 at_start=case.ramp_in_at_start)
    result = run_scenario(plant_robot, scenario, law, supervisor=supervisor,
                          faults=injector, supervisor_resets=case.resets)
    return result, supervisor, scenario


def _z1(result: SimulationResult) -> np.ndarray:
    deflection = result.diagnostics["theta_r"] - result.meas_theta_link
    return np.abs(result.theta_motor - (result.theta_link + deflection))


def _fmt(x: float | None, unit: str = "") -> str:
    if x is None:
        return "n/a"
    if not math.isfinite(x):
        return f"{x}{unit}"
    return f"{x:.3g}{unit}"


def _nanmax(values: np.ndarray, default: float = 0.0) -> float:
    values = np.asarray(values, dtype=float)
    if values.size == 0 or not np.any(~np.isnan(values)):
        return default
    return float(np.nanmax(values))


def judge(case: FaultCase, result: SimulationResult, scenario: Scenario, *,
          params: SupervisorParams, band: float, report: InvariantReport | None = None
          ) -> CaseOutcome:
    """Judge one run of ``case`` on its log alone (events from ``result.metadata``).

    Args:
        case: The case and its criterion.
        result: The run's log, with ``diagnostics["drive_command"]`` and
            ``diagnostics["supervisor_state"]``.
        scenario: The scenario it ran (for the funnel and the guard count).
        params: The supervisor's limits (I2 limit, I3 bound, ramp rates, range margin).
        band: The fault-free |z₁| band [rad] for ``recover_0.2``.
        report: The invariants, if already checked.
    """
    from sulpes.studies.metrics import signals_for_metrics

    n = result.theta_link.shape[1]
    t = result.t
    dt = float(t[1] - t[0]) if len(t) > 1 else H
    if report is None:
        report = check_invariants(result, torque_limit=params.torque_limit,
                                  spring_torque_rate_limit=params.spring_torque_rate_limit,
                                  position_lower=params.position_lower,
                                  position_upper=params.position_upper,
                                  range_margin=params.range_margin)
    events = list(result.metadata.get("events", []))
    stops = [float(e["t"]) for e in events if e["kind"] == "stop"]
    resets = [float(e["t"]) for e in events if e["kind"] == "reset"]
    stop = bool(stops)
    first_stop = stops[0] if stops else None
    drive = np.asarray(result.diagnostics["drive_command"], dtype=float)
    state = np.asarray(result.diagnostics.get("supervisor_state", np.zeros(len(t))))
    signals = signals_for_metrics(result, scenario)
    z1 = _z1(result)
    checks: list[Check] = []

    # --- invariants
    expected = case.expected_invariants  # I4 after a stop too: the stop holds the arm
    broken = [k for k in expected if not report.held[k]]
    worst = report.worst
    inv_text = (f"I2 {_fmt(worst['I2.command'])}×limit (cmd), {_fmt(worst['I2.drive'])}×limit "
                f"(drive); I3 {_fmt(worst['I3'])} N·m/s")
    checks.append(Check("invariants", not broken,
                        (f"{', '.join(broken)} broken" if broken else
                         f"{', '.join(expected)} held") + f" ({inv_text})"))

    # --- stop: must or must not, how soon, how fast to zero, held until reset
    start = case.fault_start
    if case.expect_stop:
        if first_stop is None:
            checks.append(Check("stop", False, "no protective stop (one is required)"))
        else:
            delay = first_stop - start
            within = case.detect_within
            ok = within is None or -1e-9 <= delay <= within + 1e-9
            checks.append(Check("stop", ok, f"stop {delay * 1e3:.3g} ms after the fault"
                                + ("" if within is None else f" (≤ {within * 1e3:.3g} ms)")))
            reset = next((r for r in resets if r > first_stop), math.inf)
            after = (t >= first_stop - 1e-12) & (t < reset - 1e-12)
            checks += _held_checks(case, result, params, after, first_stop, dt)
    else:
        checks.append(Check("stop", not stop, "no stop" if not stop else
                            f"stop at {first_stop:.4g} s "
                            f"({next(e['reason'] for e in events if e['kind'] == 'stop')}); "
                            "none allowed"))

    # --- tracking while the assist is active (up to the first stop)
    active = state == NORMAL
    if first_stop is not None:
        active &= t < first_stop - 1e-12
    ran = np.isfinite(signals["funnel_ratio"]).all(axis=1)
    ratio = _nanmax(signals["funnel_ratio"][active & ran])
    guards_cum = np.asarray(signals["guard_events"], dtype=float).reshape(len(t), -1)[:, 0]
    increments = np.diff(np.concatenate([[0.0], np.nan_to_num(guards_cum, nan=0.0)]))
    guards_active = int(np.count_nonzero((increments > 0) & active))
    z1_active = _nanmax(z1[active & ran], default=0.0)
    if case.z1_bound is None:
        ok = ratio < 1 and guards_active == 0
        checks.append(Check("tracking", ok, f"funnel ratio {_fmt(ratio)} (< 1) and "
                            f"{guards_active} guard events (0) while assisting"))
    else:
        ok = z1_active <= case.z1_bound
        checks.append(Check("tracking", ok, f"max |z₁| {_fmt(z1_active, ' rad')} while "
                            f"assisting (≤ {case.z1_bound:.3g} rad)"))

    # --- spring-torque rate
    rate_bound = case.spring_rate_bound if case.spring_rate_bound is not None else float(
        np.max(np.broadcast_to(np.asarray(params.spring_torque_rate_limit, dtype=float), (n,))))
    rate = np.abs(np.diff(result.spring_torque, axis=0)) / dt
    max_rate = _nanmax(rate, default=math.inf if rate.size else 0.0)
    judged = rate[(t[1:] >= case.fault_end - 1e-12) & (state[1:] == NORMAL)] \
        if case.rate_after_fault else rate
    judged_rate = _nanmax(judged, default=0.0)
    checks.append(Check("spring_rate", judged_rate <= rate_bound,
                        f"max dτ_s/dt {_fmt(judged_rate, ' N·m/s')}"
                        + (" after the fault, assisting" if case.rate_after_fault else "")
                        + f" (≤ {rate_bound:g})"))

    # --- recovery into the fault-free band
    recovery = None
    after_fault = t >= case.fault_end
    if not stop and np.any(after_fault):
        outside = np.flatnonzero(after_fault & ~(np.nan_to_num(z1, nan=np.inf) <= band)
                                 .all(axis=1))
        recovery = 0.0 if len(outside) == 0 else float(t[outside[-1]] - case.fault_end + dt)
        if len(outside) and outside[-1] == len(t) - 1:
            recovery = None  # never came back

    own = _own_checks(case, result, params, recovery, band, drive, resets)
    checks += own
    funnel = [v for v in signals["funnel_ratio"].max(axis=0)]
    max_funnel = None if not all(math.isfinite(v) for v in funnel) else float(max(funnel))
    if max_funnel is None and np.isfinite(signals["funnel_ratio"]).any():
        max_funnel = _nanmax(signals["funnel_ratio"])
    guards_total = int(np.nanmax(guards_cum)) if np.isfinite(guards_cum).any() else 0
    return CaseOutcome(
        case=case.name, controller=str(result.metadata.get("controller", {}).get("name", "")),
        invariants=report.held, stop=stop, recovery_s=recovery, max_spring_rate=max_rate,
        max_tracking_error=_nanmax(z1), criterion=case.criterion,
        criterion_ok=None if not own else all(c.ok for c in own),
        passed=all(c.ok for c in checks), events=events, max_funnel_ratio=max_funnel,
        guard_events=guards_total, expected=case.expected, checks=checks, worst=report.worst)


def _held_checks(case: FaultCase, result: SimulationResult, params: SupervisorParams,
                 after: np.ndarray, first_stop: float, dt: float) -> list[Check]:
    """A required stop ends with the arm held: the true motor speed below the standstill
    speed from at most ``stop_time`` after the stop until the reset (or the end), and every
    link inside its range (+ the range margin) over that time."""
    t = result.t
    rows = np.flatnonzero(after)
    if not len(rows):
        return [Check("stop_time", False, "no sample after the stop")]
    moving = np.flatnonzero(after & ~(np.abs(result.dtheta_motor) < params.standstill_speed)
                            .all(axis=1))
    reached = not len(moving) or moving[-1] < rows[-1]
    still_at = float(t[moving[-1]] + dt) if len(moving) else first_stop
    took = still_at - first_stop
    ok = reached and took <= case.stop_time + 1e-9
    checks = [Check("stop_time", ok, (f"motor held at standstill {took:.3g} s after the stop"
                                      if reached else "motor not at standstill (and held) "
                                      "before the end or the reset")
                    + f" (≤ {case.stop_time:g} s)")]
    n = result.theta_link.shape[1]
    lower = np.broadcast_to(np.asarray(params.position_lower, dtype=float), (n,))
    upper = np.broadcast_to(np.asarray(params.position_upper, dtype=float), (n,))
    theta = result.theta_link[rows]
    excursion = float(np.nanmax(np.maximum(lower - theta, theta - upper)))
    checks.append(Check("held", excursion <= params.range_margin,
                        f"arm held inside its range while stopped (worst {excursion:+.3g} rad "
                        f"beyond it, ≤ {params.range_margin:g})"))
    return checks


def _own_checks(case: FaultCase, result: SimulationResult, params: SupervisorParams,
                recovery: float | None, band: float, drive: np.ndarray,
                resets: list[float]) -> list[Check]:
    t = result.t
    n = drive.shape[1]
    dt = float(t[1] - t[0]) if len(t) > 1 else H
    name = case.criterion
    if name == "recover_0.2":
        ok = recovery is not None and recovery <= 0.2
        return [Check(name, ok, f"back in the band {band:.3g} rad after "
                     f"{_fmt(recovery, ' s')} (≤ 0.2 s)")]
    if name == "weights_finite":
        bad = [k for k, v in result.diagnostics.items()
               if k.startswith(("zeta", "weights", "F_hat", "W")) and not np.all(np.isfinite(v))]
        return [Check(name, not bad, "adaptive weights and estimates finite" if not bad else
                      f"non-finite {', '.join(bad)}")]
    if name == "no_step_on_resume":
        # On resume the drive may step by what the watchdog took off while the cycles were
        # missed, plus the largest step the controller made in the same run before the fault
        # (its start-up transient included): more is a step the controller never makes
        # without the fault (the supervisor's own rate limit, 100 N·m per sample, is far
        # above it).
        fault = case.faults[0]
        steps = np.abs(np.diff(drive, axis=0))
        before = t[1:] < fault.start - 1e-12
        ramp = np.broadcast_to(np.asarray(params.stop_ramp_rate, dtype=float), (n,))
        missed = round(fault.duration / dt)
        bound = missed * ramp * dt + (np.nanmax(steps[before], axis=0) if before.any()
                                      else 0.0)
        resume = (t[1:] >= fault.end - 1e-12) & (t[1:] < fault.end + 0.01)
        step = np.nanmax(steps[resume], axis=0) if resume.any() else np.zeros(n)
        ok = bool(np.all(step <= bound * (1 + 1e-9) + 1e-12))
        return [Check(name, ok, f"largest drive step on resume {_fmt(float(np.max(step)))} "
                      f"N·m (≤ {_fmt(float(np.max(bound)))} N·m: the watchdog's ramp-down "
                      "plus the largest step before the fault)")]
    if name in ("ramp_in", "ramp_in_start"):
        # The assist ramps in: the spring torque the patient feels (true, from the log) leaves
        # the one at the (re)start by at most ramp_in_rate × the time since.
        ramp = np.broadcast_to(np.asarray(params.ramp_in_rate, dtype=float), (n,))
        felt = np.asarray(result.spring_torque, dtype=float)
        if name == "ramp_in":
            if not resets:
                return [Check(name, False, "no operator reset in the log")]
            t0 = resets[0]
            at = np.flatnonzero(t >= t0 - 1e-12)
            center = felt[at[0]] if len(at) else np.zeros(n)
            state = np.asarray(result.diagnostics.get("supervisor_state", np.zeros(len(t))))
            stops = [float(e["t"]) for e in result.metadata.get("events", [])
                     if e["kind"] == "stop"]
            first = stops[0] if stops else t0
            between = (t >= first - 1e-12) & (t < t0 - 1e-12)
            # Held until the reset: the supervisor never left its stop on its own.
            held_zero = bool(stops) and bool(np.all(state[between] != NORMAL))
        else:
            t0 = 0.0
            center = felt[0]
            held_zero = True
        window = t >= t0 - 1e-12
        envelope = ramp * (t[window] - t0 + dt)[:, None] * (1 + 1e-9) + 1e-12
        excess = _nanmax(np.abs(felt[window] - center) - envelope, default=0.0)
        inside = excess <= 0
        text = (f"felt spring torque within the ramp-in envelope {float(np.max(ramp)):g} "
                f"N·m/s (worst excess {max(excess, 0.0):.3g} N·m)")
        checks = [Check(name, inside, text)]
        if name == "ramp_in":
            later = [s for s in stops if s > t0 + 1e-12]
            settled = t >= t0 + 0.5 - 1e-12
            if later:
                settled &= t < later[0] - 1e-12
            z1 = _nanmax(_z1(result)[settled], default=0.0)
            z1_bound = case.z1_bound if case.z1_bound is not None else math.inf
            resumed = bool(not later and z1 <= z1_bound)
            text = (f"stopped again at {later[0]:.4g} s, {later[0] - t0:.3g} s after the "
                    "reset" if later else f"no stop after the reset; max |z₁| "
                    f"{_fmt(z1, ' rad')} from 0.5 s after it (≤ {z1_bound:.3g} rad)")
            return [Check("held_until_reset", held_zero,
                          "stopped from the stop until the reset" if held_zero else
                          "the stop ended before the operator's reset"),
                    *checks, Check("resumed", resumed, text)]
        error = float(_nanmax(np.abs(result.theta_link[-1] - result.theta_d[-1]),
                              default=math.inf))
        return [*checks, Check("settled", error <= case.settle_error,
                               f"link error at the end {_fmt(error, ' rad')} "
                               f"(≤ {case.settle_error:g} rad)")]
    if name == "no_burst":
        fault = case.faults[0]
        release = fault.end
        window = (t >= release) & (t < release + 0.5)
        # A wound-up controller would burst the command when the patient lets go: the drive
        # may rise above what it sent at the release by no more than the supervisor's
        # tracking bound (the weight of the arm, 10 N·m), well below the 200 N·m clip.
        at = np.flatnonzero(t < release - 1e-12)
        held = np.abs(drive[at[-1]]) if len(at) else np.zeros(n)
        rise = np.nanmax(np.abs(drive[window]) - held, axis=0) if window.any() else np.zeros(n)
        bound = np.broadcast_to(np.asarray(params.tracking_bound, dtype=float), (n,))
        ok = bool(np.all(rise <= bound + 1e-9))
        return [Check(name, ok, f"|drive| rises by {_fmt(float(np.max(rise)))} N·m in the "
                      f"0.5 s after release (≤ {_fmt(float(np.max(bound)))} N·m)")]
    return []


def run_case(robot: Robot, case: FaultCase, controller: str, band: float, *, seed: int = 0,
             supervisor_params: SupervisorParams | None = None) -> CaseOutcome:
    """Run and judge one case (``band``: the fault-free |z₁| band [rad])."""
    result, supervisor, scenario = simulate_case(robot, case, controller, seed=seed,
                                                 supervisor_params=supervisor_params)
    outcome = judge(case, result, scenario, params=supervisor.params, band=band)
    outcome.controller = controller
    return outcome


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
                         magnitude=delay),), duration=2.5)
        outcome = run_case(robot, case, controller, band=1.0, seed=seed)
        verdicts[delay] = outcome.passed
    ok = [d for d in delays if verdicts[d] and all(verdicts[e] for e in delays if e < d)]
    return (max(ok) if ok else 0.0), verdicts


def run_campaign(robot: Robot, controllers: Sequence[str] = PAPER_CONTROLLERS, *,
                 cases: Sequence[FaultCase] | None = None, seed: int = 0,
                 progress: Callable[[str], None] | None = None,
                 done: Callable[[CaseOutcome], None] | None = None) -> list[CaseOutcome]:
    """Every case × controller; ``progress`` is told each row's name as it starts, ``done``
    each row's outcome as it ends."""
    outcomes = []
    for controller in controllers:
        band = reference_band(robot, controller, seed)
        for case in cases if cases is not None else fault_cases():
            if progress is not None:
                progress(f"{controller} {case.name}")
            outcomes.append(run_case(robot, case, controller, band, seed=seed))
            if done is not None:
                done(outcomes[-1])
    return outcomes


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
