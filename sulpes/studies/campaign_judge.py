"""Judging one campaign run on its log alone: the checks of a case's criterion.

:func:`judge` turns a run's log (``result``, its events in ``result.metadata``) into a
:class:`~sulpes.studies.campaign_cases.CaseOutcome`: the invariants, the stop (must or must not,
how soon, the motor at standstill, the arm held), tracking while assisting, the spring-torque
rate, the recovery into the fault-free band and the row's own check.  Nothing here runs a
simulation, so a planted failure in a fake log is caught the same way as a real one.

z₁ is the true motor error of :func:`sulpes.studies.metrics.true_motor_error` (the one recipe,
shared with the metrics): θ_m − θ_r on the true state, the campaign judging its magnitude.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np

from sulpes.safety.invariants import InvariantReport, check_invariants
from sulpes.safety.supervisor import NORMAL, SupervisorParams
from sulpes.studies.campaign_cases import CaseOutcome, Check, FaultCase, H
from sulpes.studies.metrics import signals_for_metrics, true_motor_error
from sulpes.studies.scenarios import Scenario

if TYPE_CHECKING:
    from sulpes import SimulationResult

__all__ = ["judge"]


def _z1(result: SimulationResult) -> np.ndarray:
    """|z₁| on the true state [rad], shape (N, n): the magnitude of
    :func:`~sulpes.studies.metrics.true_motor_error`."""
    return np.abs(true_motor_error(result))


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

    Raises:
        ConfigError: The controller logged no motor reference ``theta_r`` (nor a
            ``deflection``), so z₁ cannot be judged.
    """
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
