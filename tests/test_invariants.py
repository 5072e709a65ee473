"""Planted failures: every invariant and every part of a campaign criterion catches a fault put
into a log on purpose (as test_architecture plants a forbidden import).  One short real run is
the clean log; each test breaks one thing in a copy and checks that exactly that check fails."""

from __future__ import annotations

import copy
import dataclasses
import math

import numpy as np
import pytest

from sulpes.errors import ConfigError
from sulpes.safety import Fault, SupervisorParams, check_invariants
from sulpes.studies.campaign import FaultCase, judge, simulate_case

H = 1e-4
START = 0.1  # the planted fault's time [s]


@pytest.fixture(scope="module")
def clean(arm):
    case = FaultCase("nominal", "clean", duration=0.25)
    result, supervisor, scenario = simulate_case(arm, case, "uppac")
    return result, supervisor.params, scenario


def copy_of(result):
    out = dataclasses.replace(result)
    for f in dataclasses.fields(result):
        value = getattr(result, f.name)
        if isinstance(value, np.ndarray):
            setattr(out, f.name, value.copy())
    out.diagnostics = {k: np.array(v, copy=True) for k, v in result.diagnostics.items()}
    out.metadata = copy.deepcopy(result.metadata)
    return out


def invariants(result, params):
    return check_invariants(result, torque_limit=params.torque_limit,
                            spring_torque_rate_limit=params.spring_torque_rate_limit,
                            position_lower=params.position_lower,
                            position_upper=params.position_upper,
                            range_margin=params.range_margin)


def k_of(result, t):
    return int(np.argmin(np.abs(result.t - t)))


def test_the_clean_log_holds_every_invariant(clean):
    result, params, _ = clean
    report = invariants(result, params)
    assert all(report.held.values()), report.as_dict()


@pytest.mark.parametrize(("signal", "value", "broken"), [
    ("motor_torque_cmd", math.nan, {"I1", "I1.command"}),
    ("motor_torque_cmd", math.inf, {"I1", "I1.command"}),
    ("drive_command", -math.inf, {"I1", "I1.drive"}),
    ("motor_torque_cmd", 1.5 * 200.0, {"I2", "I2.command"}),
    ("drive_command", -1.01 * 200.0, {"I2", "I2.drive"}),
])
def test_i1_i2_are_checked_before_the_drive_saturates(clean, signal, value, broken):
    result, params, _ = clean
    bad = copy_of(result)
    k = k_of(bad, START)
    target = bad.motor_torque_cmd if signal == "motor_torque_cmd" else \
        bad.diagnostics["drive_command"]
    target[k, 0] = value
    # What the drive applied stays clean: a check on it alone could not fail.
    assert np.all(np.isfinite(bad.motor_torque)) and np.all(np.abs(bad.motor_torque) <= 200)
    report = invariants(bad, params)
    assert {key for key, ok in report.held.items() if not ok} == broken
    assert report.first_violation[sorted(broken)[0]] == pytest.approx(bad.t[k])


def test_a_missed_cycle_or_a_stop_is_not_a_non_finite_command(clean):
    result, params, _ = clean
    bad = copy_of(result)
    k = k_of(bad, START)
    bad.motor_torque_cmd[k:k + 3] = math.nan  # the controller was not called ...
    bad.metadata["faults"] = [Fault("missed_cycles", float(bad.t[k]), 3 * H).as_dict()]
    if "controller_ran" in bad.diagnostics:  # ... as the loop records it
        bad.diagnostics["controller_ran"][k:k + 3] = 0.0
    assert invariants(bad, params).held["I1"]
    bad.diagnostics.pop("controller_ran", None)  # without the record: from the fault schedule
    assert invariants(bad, params).held["I1"]
    later = k_of(bad, START + 0.05)
    bad.motor_torque_cmd[later] = 1e9  # ... or its command was ignored during a stop
    bad.diagnostics["supervisor_state"][later:] = 1
    assert invariants(bad, params).held["I2"]
    bad.diagnostics["supervisor_state"][later:] = 0
    assert not invariants(bad, params).held["I2.command"]


def test_i3_catches_a_spring_torque_step(clean):
    result, params, _ = clean
    bad = copy_of(result)
    bad.spring_torque[k_of(bad, START):, 1] += 0.06  # 600 N·m/s for one sample
    report = invariants(bad, params)
    assert not report.held["I3"] and report.worst["I3"] > 500
    assert [k for k, ok in report.held.items() if not ok] == ["I3"]


def test_i4_catches_a_link_beyond_its_range(clean):
    result, params, _ = clean
    bad = copy_of(result)
    k = k_of(bad, START)
    bad.theta_link[k:, 1] = params.position_upper[1] + 0.06
    bad.dtheta_link[k - 1:k + 1, 1] = 1e5  # the jump is explained: only I4 may fail
    report = invariants(bad, params)
    assert not report.held["I4"] and report.worst["I4"] == pytest.approx(0.06)
    assert report.held["I5"]


@pytest.mark.parametrize("plant", ["jump", "nan", "time"])
def test_i5_catches_an_unexplained_jump_a_nan_state_or_time_going_back(clean, plant):
    result, params, _ = clean
    bad = copy_of(result)
    k = k_of(bad, START)
    if plant == "jump":
        bad.theta_link[k:, 0] += 0.01  # 0.01 rad in 0.1 ms at ~0.2 rad/s
    elif plant == "nan":
        bad.dtheta_motor[k, 0] = math.nan
    else:
        bad.t[k] = bad.t[k - 2]
    report = invariants(bad, params)
    assert not report.held["I5"]


def test_a_log_without_the_drive_command_is_refused(clean):
    result, params, _ = clean
    bad = copy_of(result)
    del bad.diagnostics["drive_command"]
    with pytest.raises(ConfigError, match="drive_command"):
        invariants(bad, params)


# ------------------------------------------------------------------ campaign criteria
def verdict(case, result, params, scenario, band=1e-3):
    return judge(case, result, scenario, params=params, band=band)


def with_stop(result, t_stop, zero_after, *, reset=None):
    """A log in which a protective stop starts at ``t_stop`` and the motor is held at
    standstill ``zero_after`` seconds later (until ``reset``); the drive ramps to zero."""
    bad = copy_of(result)
    k = k_of(bad, t_stop)
    bad.metadata["events"] = [{"t": float(bad.t[k]), "kind": "stop", "joint": 0,
                               "reason": "protective stop (planted)"}]
    bad.diagnostics["supervisor_state"][k:] = 1
    drive = bad.diagnostics["drive_command"]
    z = k_of(bad, t_stop + zero_after)
    ramp = np.linspace(1.0, 0.0, z - k + 1)[:, None]
    drive[k:z + 1] = drive[k] * ramp
    drive[z + 1:] = 0.0
    bad.dtheta_motor[z + 1:] = 0.0
    if reset is not None:
        r = k_of(bad, reset)
        bad.metadata["events"].append({"t": float(bad.t[r]), "kind": "reset", "joint": None,
                                       "reason": "planted"})
        bad.diagnostics["supervisor_state"][r:] = 0
    return bad


FAULT = (Fault("dropout", START, 10 * H, "theta_motor", 0),)


def test_the_clean_log_passes_its_criterion(clean):
    result, params, scenario = clean
    outcome = verdict(FaultCase("nominal", "clean", duration=0.25), result, params, scenario)
    assert outcome.passed, outcome.line


def test_a_stop_where_none_is_allowed_fails(clean):
    result, params, scenario = clean
    outcome = verdict(FaultCase("x", "x", FAULT, 0.25), with_stop(result, START, 0.05),
                      params, scenario)
    assert outcome.failed == ["stop"] and "none allowed" in outcome.line


def test_a_missing_stop_fails(clean):
    result, params, scenario = clean
    case = FaultCase("x", "x", FAULT, 0.25, expect_stop=True, detect_within=1e-3)
    outcome = verdict(case, result, params, scenario)
    assert outcome.failed == ["stop"] and "one is required" in outcome.line


def test_a_late_stop_fails_and_a_prompt_one_passes(clean):
    result, params, scenario = clean
    case = FaultCase("x", "x", FAULT, 0.25, expect_stop=True, detect_within=1e-3)
    assert verdict(case, with_stop(result, START + 5e-4, 0.05), params, scenario).passed
    late = verdict(case, with_stop(result, START + 0.02, 0.05), params, scenario)
    assert late.failed == ["stop"] and "20 ms after the fault (≤ 1 ms)" in late.line


def test_a_slow_stop_fails(clean):
    result, params, scenario = clean
    case = FaultCase("x", "x", FAULT, 0.25, expect_stop=True, stop_time=0.05)
    outcome = verdict(case, with_stop(result, START, 0.1), params, scenario)
    assert outcome.failed == ["stop_time"]
    never = with_stop(result, START, 0.05)
    never.dtheta_motor[-1] = 1.0  # the motor not held at standstill
    assert verdict(case, never, params, scenario).failed == ["stop_time"]
    fallen = with_stop(result, START, 0.02)
    fallen.theta_link[-1, 1] = params.position_upper[1] + 0.06  # the arm not held in its range
    fallen.dtheta_link[-2:, 1] = 1e5  # explained motion (I5)
    assert set(verdict(case, fallen, params, scenario).failed) == {"invariants", "held"}


def test_leaving_the_funnel_or_a_guard_event_fails_tracking(clean):
    result, params, scenario = clean
    case = FaultCase("x", "x", FAULT, 0.25)
    bad = copy_of(result)
    k = k_of(bad, START)
    bad.theta_motor[k:k + 5, 0] += 0.02  # z1 = 0.02 rad: outside the funnel
    bad.dtheta_motor[k - 1:k + 6, 0] = 1e4  # explained motion: only tracking may fail
    outcome = verdict(case, bad, params, scenario)
    assert "tracking" in outcome.failed and "funnel ratio" in outcome.line
    guard = copy_of(result)
    guard.diagnostics["guard_events"][k:] += 1
    assert verdict(case, guard, params, scenario).failed == ["tracking"]


def test_an_absolute_tracking_bound_fails_beyond_it(clean):
    result, params, scenario = clean
    bad = copy_of(result)
    k = k_of(bad, START)
    bad.theta_motor[k:k + 5, 1] += 0.01
    bad.dtheta_motor[k - 1:k + 6, 1] = 1e4
    ok = verdict(FaultCase("x", "x", FAULT, 0.25, z1_bound=0.02), bad, params, scenario)
    assert "tracking" not in ok.failed
    tight = verdict(FaultCase("x", "x", FAULT, 0.25, z1_bound=0.005), bad, params, scenario)
    assert "tracking" in tight.failed and "≤ 0.005 rad" in tight.line


def test_a_fast_spring_torque_fails_its_rate_bound(clean):
    result, params, scenario = clean
    bad = copy_of(result)
    k = k_of(bad, START)
    bad.spring_torque[k:, 0] += np.minimum(np.arange(len(bad.t) - k), 10) * 0.06
    outcome = verdict(FaultCase("x", "x", FAULT, 0.25, expected_invariants=("I1", "I2")), bad,
                      params, scenario)
    assert outcome.failed == ["spring_rate"] and "max dτ_s/dt 60" in outcome.line
    after = verdict(FaultCase("x", "x", (Fault("link_torque", START, 0.02, joint=0),), 0.25,
                              expected_invariants=("I1", "I2"), rate_after_fault=True),
                    bad, params, scenario)
    assert "spring_rate" not in after.failed  # the planted rate ends inside the fault


def test_no_recovery_fails_recover_0_2(clean):
    result, params, scenario = clean
    case = FaultCase("x", "x", (Fault("spike", START, 0.0, "theta_motor", 0, 0.5),), 0.25,
                     criterion="recover_0.2")
    assert verdict(case, result, params, scenario).passed
    outcome = verdict(case, result, params, scenario, band=1e-7)  # never inside the band
    assert outcome.failed == ["recover_0.2"]


def test_poisoned_weights_fail_weights_finite(clean):
    result, params, scenario = clean
    case = FaultCase("x", "x", FAULT, 0.25, criterion="weights_finite")
    bad = copy_of(result)
    name = next(k for k in bad.diagnostics if k.startswith(("zeta", "F_hat")))
    bad.diagnostics[name][-1] = math.nan
    outcome = verdict(case, bad, params, scenario)
    assert outcome.failed == ["weights_finite"] and name in outcome.line


def test_a_torque_step_on_resume_fails(clean):
    result, params, scenario = clean
    case = FaultCase("x", "x", (Fault("missed_cycles", START, 3 * H),), 0.25,
                     criterion="no_step_on_resume")
    bad = copy_of(result)
    bad.diagnostics["drive_command"][k_of(bad, START) + 3:, 0] += 150.0  # > 100 N·m/sample
    assert verdict(case, bad, params, scenario).failed[-1] == "no_step_on_resume"


def test_ramp_in_after_a_reset_is_checked(clean):
    result, params, scenario = clean
    case = FaultCase("x", "x", FAULT, 0.25, expect_stop=True, resets=(0.2,),
                     criterion="ramp_in")
    good = with_stop(result, START, 0.02, reset=0.2)
    r = k_of(good, 0.2)
    felt = good.spring_torque  # the ramp-in is judged on the torque the patient feels
    felt[r:] = felt[r] + 50.0 * (good.t[r:] - good.t[r] + H)[:, None] * 0.5
    assert verdict(case, good, params, scenario).passed
    burst = copy_of(good)
    # the felt torque rises at 125 N·m/s: past the 50 N·m/s envelope, inside I3's 500
    burst.spring_torque[r:, 1] += 100.0 * (good.t[r:] - good.t[r])
    assert verdict(case, burst, params, scenario).failed == ["ramp_in"]
    motor = copy_of(good)
    motor.diagnostics["drive_command"][r + 10, 1] += 5.0  # the motor's own torque: not judged
    assert verdict(case, motor, params, scenario).passed
    restart = copy_of(good)
    restart.diagnostics["supervisor_state"][r - 20:r] = 0  # left the stop before the reset
    assert "held_until_reset" in verdict(case, restart, params, scenario).failed


def test_the_start_up_ramp_and_settling_are_checked(clean):
    result, params, scenario = clean
    case = FaultCase("startup", "x", duration=0.25, criterion="ramp_in_start",
                     settle_error=0.1)
    bad = copy_of(result)
    bad.spring_torque[5, 0] += 2.0  # the felt torque 2 N·m off the start's at 0.5 ms
    assert "ramp_in_start" in verdict(case, bad, params, scenario).failed
    far = copy_of(result)
    far.theta_d[-1] += 0.5
    assert "settled" in verdict(case, far, params, scenario).failed


def test_a_burst_on_release_fails_no_burst(clean):
    result, params, scenario = clean
    case = FaultCase("x", "x", (Fault("resist", START, 0.05, joint=0, magnitude=5000.0),),
                     0.25, criterion="no_burst")
    assert "no_burst" not in verdict(case, result, params, scenario).failed
    bad = copy_of(result)
    bad.diagnostics["drive_command"][k_of(bad, START + 0.06), 0] = 150.0
    assert "no_burst" in verdict(case, bad, params, scenario).failed


def test_every_check_of_every_campaign_row_is_shown_to_fail_through_the_loop(clean):
    """Each check a campaign row judges by (on the clean log, every row's checks) has a planted
    failure that goes through the real loop in ``tests/test_planted.py``."""
    from sulpes.studies.campaign import fault_cases
    from tests.test_planted import PLANTED

    result, params, scenario = clean
    shown = {check for _, checks in PLANTED.values() for check in checks}
    for case in fault_cases(start=START, after=0.15):
        names = {c.name for c in verdict(case, result, params, scenario).checks}
        if case.expect_stop:
            names |= {"stop_time", "held"}
        assert names <= shown, (case.name, names - shown)
    layers = {layer for layers, _ in PLANTED.values() for layer in layers}
    assert {"I1.command", "I1.drive", "I2.command", "I2.drive", "I3", "I4", "I5"} <= layers


def test_params_for_the_clean_log_are_the_urdf_limits(clean, arm):
    _, params, _ = clean
    assert params == SupervisorParams.for_robot(arm)
