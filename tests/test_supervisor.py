"""The supervisor on hand-made measurements: every check, the stop, and the explicit reset."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sulpes.errors import ConfigError
from sulpes.safety import NORMAL, STOPPED, STOPPING, Supervisor, SupervisorParams
from sulpes.signals import Measurement

H = 1e-4


def params(**overrides):
    limits = {"torque_limit": (200.0, 150.0), "position_lower": (-2.0, 0.0),
              "position_upper": (1.5, 2.7), "velocity_limit": (3.0, 3.0)}
    return SupervisorParams(**{**limits, **overrides})


def sample(t, theta_m=(-0.5, 1.5), dtheta_m=(0.1, 0.1), theta_l=(-0.6, 1.4),
           dtheta_l=(0.1, 0.1), spring=(8.0, 1.0)):
    arr = lambda x: np.array(x, dtype=float)  # noqa: E731
    return Measurement(t, arr(theta_m), arr(dtheta_m), arr(theta_l), arr(dtheta_l), arr(spring))


def stream(sup, steps, start=0.0, **kwargs):
    """Feed a smooth trajectory: positions advance with the velocities."""
    out = []
    for k in range(steps):
        t = start + k * H
        theta_m = np.array(kwargs.get("theta_m", (-0.5, 1.5))) + 0.1 * t
        theta_l = np.array(kwargs.get("theta_l", (-0.6, 1.4))) + 0.1 * t
        m = sample(t, theta_m, (0.1, 0.1), theta_l, (0.1, 0.1), kwargs.get("spring", (8.0, 1.0)))
        out.append(sup.check(m, H))
    return out


def test_command_is_saturated_rate_limited_and_never_non_finite():
    sup = Supervisor(params(torque_rate_limit=1e4), 2)
    m = sup.check(sample(0.0), H)
    first = sup.command(0.0, H, np.array([9.0, 1.0]), m)
    np.testing.assert_allclose(first, [9.0, 1.0])           # within 1 N·m of the spring's 8, 1
    big = sup.command(H, H, np.array([1e6, -1e6]), m)
    np.testing.assert_allclose(big, [10.0, 0.0])           # 1e4 N·m/s × 1e-4 s = 1 N·m
    held = sup.command(2 * H, H, np.array([math.nan, math.inf]), m)
    np.testing.assert_allclose(held, big)
    assert [e.kind for e in sup.events] == ["nonfinite_command"]
    sup2 = Supervisor(params(), 2)
    m2 = sup2.check(sample(0.0), H)
    np.testing.assert_allclose(sup2.command(0.0, H, np.array([1e6, -1e6]), m2), [108.0, -99.0])
    for k in range(1, 5):
        out = sup2.command(k * H, H, np.array([1e6, -1e6]), m2)
    np.testing.assert_allclose(out, [200.0, -150.0])


def test_spike_is_rejected_and_held():
    sup = Supervisor(params(), 2)
    stream(sup, 10)
    t = 10 * H
    spiky = sample(t, theta_m=(-0.5 + 0.1 * t + 0.5, 1.5 + 0.1 * t), theta_l=(-0.6 + 0.1 * t,
                                                                                1.4 + 0.1 * t))
    out = sup.check(spiky, H)
    assert abs(out.theta_motor[0] - (-0.5 + 0.1 * t)) < 1e-6
    assert sup.events[-1].kind == "spike" and sup.events[-1].joint == 0
    assert not sup.stopped


def test_a_small_step_is_reacquired_a_large_one_stops():
    sup = Supervisor(params(), 2)
    stream(sup, 10)
    for k in range(10, 16):
        t = k * H
        out = sup.check(sample(t, theta_m=(-0.5 + 0.1 * t + 0.06, 1.5 + 0.1 * t),
                               theta_l=(-0.6 + 0.1 * t, 1.4 + 0.1 * t)), H)
    assert "reacquire" in [e.kind for e in sup.events] and not sup.stopped
    assert abs(out.theta_motor[0] - (-0.5 + 0.1 * t + 0.06)) < 1e-9
    stuck = Supervisor(params(), 2)
    stream(stuck, 10)
    for k in range(10, 20):
        stuck.check(sample(k * H, theta_m=(0.0, 1.5 + 0.1 * k * H)), H)
    assert stuck.stopped


def test_dropouts_hold_then_stop():
    sup = Supervisor(params(), 2)
    stream(sup, 10)
    out = sup.check(sample(10 * H, theta_m=(math.nan, 1.5)), H)
    assert np.all(np.isfinite(out.theta_motor)) and not sup.stopped
    for k in range(11, 17):
        sup.check(sample(k * H, theta_m=(math.nan, 1.5)), H)
    assert sup.stopped
    assert any(e.kind == "stop" and "bad samples in a row" in sup.events[i - 1].reason
               for i, e in enumerate(sup.events))


def test_frozen_encoder_is_detected_only_when_long():
    sup = Supervisor(params(), 2)
    stream(sup, 10)
    frozen = sample(10 * H)
    for k in range(10, 10 + 200):  # 20 ms
        sup.check(Measurement(k * H, frozen.theta_motor, frozen.dtheta_motor,
                              np.array([-0.6, 1.4]) + 0.1 * k * H, frozen.dtheta_link,
                              frozen.spring_torque), H)
    assert not sup.stopped
    for k in range(210, 210 + 400):  # 60 ms in all
        sup.check(Measurement(k * H, frozen.theta_motor, frozen.dtheta_motor,
                              np.array([-0.6, 1.4]) + 0.1 * k * H, frozen.dtheta_link,
                              frozen.spring_torque), H)
    assert sup.stopped and any(e.kind == "frozen" for e in sup.events)


@pytest.mark.parametrize(("kwargs", "kind"), [
    ({"dtheta_l": (4.0, 0.1)}, "overspeed"),
    ({"theta_l": (-2.2, 1.4)}, "range"),
])
def test_monitors_stop(kwargs, kind):
    sup = Supervisor(params(), 2)
    sup.check(sample(0.0, **kwargs), H)
    assert sup.stopped and sup.events[0].kind == kind


def test_spring_torque_rate_stops():
    sup = Supervisor(params(spring_torque_rate_limit=100.0), 2)
    for k in range(6):
        sup.check(sample(k * H, spring=(8.0 + 0.05 * k, 1.0)), H)  # 500 N·m/s
    assert sup.stopped and any(e.kind == "spring_rate" for e in sup.events)


def test_spring_rate_is_measured_over_its_window_and_acts_after_two_windows():
    """A rate beyond the limit stops once two windows (3 samples each) have seen it in a row,
    4 samples after it began, not before."""
    sup = Supervisor(params(spring_torque_rate_limit=100.0), 2)
    for k in range(4):
        sup.check(sample(k * H, spring=(8.0, 1.0)), H)
    for k in range(4, 10):
        sup.check(sample(k * H, spring=(8.0 + 0.012 * (k - 3), 1.0)), H)  # 120 N·m/s
        if k < 7:
            assert not sup.stopped, k
    rate = [e for e in sup.events if e.kind == "spring_rate"]
    assert len(rate) == 1 and rate[0].joint == 0 and rate[0].t == pytest.approx(7 * H)


def test_a_one_sample_spring_torque_outlier_is_not_a_rate_but_a_step_is():
    for shape, stops in (({20: 1.0}, False), ({20: 1.0, 21: 1.0}, True)):
        sup = Supervisor(params(), 2)
        for k in range(40):
            sup.check(sample(k * H, spring=(8.0 + shape.get(k, 0.0), 1.0)), H)
        assert sup.stopped == stops, shape
    sup = Supervisor(params(), 2)
    for k in range(40):  # a 1 N·m step: 3333 N·m/s over the window
        sup.check(sample(k * H, spring=(8.0 + (1.0 if k >= 20 else 0.0), 1.0)), H)
    assert sup.stopped and sup.events[0].kind == "spring_rate"
    assert sup.events[0].t == pytest.approx(21 * H)


def test_sensor_noise_that_sample_differences_read_as_a_rate_does_not_stop():
    """Spring-torque noise of ±0.04 N·m reads 800 N·m/s sample to sample at 10 kHz; its change
    over the 3-sample window is at most 267 N·m/s, within the 500 N·m/s limit."""
    sup = Supervisor(params(), 2)
    for k in range(400):
        sup.check(sample(k * H, spring=(8.0 + 0.04 * (-1) ** k, 1.0)), H)
    assert not sup.stopped and not [e for e in sup.events if e.kind == "spring_rate"]
    sup = Supervisor(params(rate_violation_samples=1), 2)  # a window of one sample reads 800
    for k in range(4):
        sup.check(sample(k * H, spring=(8.0 + 0.04 * (-1) ** k, 1.0)), H)
    assert sup.stopped and sup.events[0].kind == "spring_rate"


def test_spring_rate_window_longer_than_its_memory_is_refused():
    with pytest.raises(ConfigError, match="rate_violation_samples.*at most 16"):
        Supervisor(params(rate_violation_samples=17), 2)


def test_stop_holds_the_motor_where_it_began_and_needs_an_explicit_reset():
    sup = Supervisor(params(hold_stiffness=2000.0, hold_damping=80.0, ramp_in_rate=50.0), 2)
    m = sup.check(sample(0.0), H)
    sup.command(0.0, H, np.array([12.0, 3.0]), m)
    sup.check(sample(H, dtheta_l=(5.0, 0.1)), H)  # over-speed
    assert sup.state == STOPPING
    moving = sample(2 * H, dtheta_m=(0.1, 0.1))
    first = sup.command(2 * H, H, np.array([12.0, 3.0]), moving)
    # The drive drops to the spring torque the patient feels (8, 1), then holds the motor at
    # θ_m = (-0.5, 1.5): feedforward 8, 1 N·m, 2000 N·m/rad and 80 N·m·s/rad.
    np.testing.assert_allclose(first, [8.0 - 80.0 * 0.1, 1.0 - 80.0 * 0.1])
    assert sup.state == STOPPING                      # the motor still moves
    pushed = sample(3 * H, theta_m=(-0.49, 1.5), dtheta_m=(0.0, 0.0))
    held = sup.command(3 * H, H, np.array([12.0, 3.0]), pushed)
    np.testing.assert_allclose(held, [8.0 - 2000.0 * 0.01, 1.0])
    assert sup.state == STOPPED                       # motor at standstill: held
    assert [e.kind for e in sup.events][-1] == "stopped"
    still = sample(4 * H, dtheta_m=(0.0, 0.0), dtheta_l=(0.0, 0.0))
    for k in range(4, 2000):                          # no automatic restart
        out = sup.command(k * H, H, np.array([12.0, 3.0]), still)
    np.testing.assert_allclose(out, [8.0, 1.0])
    assert sup.state == STOPPED and "standstill" in [e.kind for e in sup.events]
    sup.reset(0.3)
    assert sup.state == NORMAL
    m = sup.check(sample(0.3), H)
    first = sup.command(0.3, H, np.array([8.5, 1.2]), m)
    # The drive starts from the held torque (8, 1), never from zero: nothing drops; it is
    # not held to the ramp itself (the felt torque is, below).
    np.testing.assert_allclose(first, [8.5, 1.2])
    # While the felt spring torque stays within 50 N·m/s of the (8, 1) N·m it had at the
    # reset (+ the 0.5 N·m tolerance), the assist goes on ...
    for k in range(1, 200):
        t = 0.3 + k * H
        felt = (8.0 + 49.0 * k * H, 1.0 - 49.0 * k * H)
        m = sup.check(sample(t, spring=felt, dtheta_m=(0.0, 0.0), dtheta_l=(0.0, 0.0)), H)
        sup.command(t, H, np.array([8.5, 1.2]), m)
    assert sup.state == NORMAL
    # ... and one that leaves it faster is a protective stop (ramp_in) on that joint.
    for k in range(200, 400):
        t = 0.3 + k * H
        felt = (8.0 + 49.0 * k * H, 1.0 - 49.0 * 0.02 - 300.0 * (k - 199) * H)
        m = sup.check(sample(t, spring=felt, dtheta_m=(0.0, 0.0), dtheta_l=(0.0, 0.0)), H)
        sup.command(t, H, np.array([8.5, 1.2]), m)
    ramp = [e for e in sup.events if e.kind == "ramp_in"]
    assert sup.stopped and len(ramp) == 1 and ramp[0].joint == 1
    # 0.98 N·m away, then 300 N·m/s against the envelope's 50 (+ 0.5 N·m): beyond it once
    # 250 N·m/s × τ > 0.52 N·m, the 21st sample
    assert ramp[0].t == pytest.approx(0.3 + 220 * H)
    assert [e.kind for e in sup.events].count("reset") == 1


def _drive(sup, commands, assist=None, spring=(8.0, 1.0)):
    """Feed a still measurement and the controller's ``commands`` (rows) to ``sup``."""
    out = []
    for k, torque in enumerate(commands):
        m = sup.check(sample(k * H, dtheta_m=(0.0, 0.0), dtheta_l=(0.0, 0.0), spring=spring,
                             theta_m=(-0.5, 1.5), theta_l=(-0.6, 1.4)), H)
        out.append(sup.command(k * H, H, np.asarray(torque, dtype=float), m,
                               None if assist is None else np.asarray(assist, dtype=float)))
    return np.array(out)


def test_a_command_beyond_its_factor_for_n_cycles_stops():
    sup = Supervisor(params(command_factor=1.5, command_cycles=50), 2)
    _drive(sup, [[8.0, 1.0]] + [[8.0, 1.51 * 150.0]] * 49)
    assert not sup.stopped                            # 49 cycles: not yet
    _drive(sup, [[8.0, 1.51 * 150.0]])
    assert sup.stopped
    cause = next(e for e in sup.events if e.kind == "command_limit")
    assert cause.joint == 1 and "1.51 × the drive's limit" in cause.reason
    other = Supervisor(params(command_factor=1.5, command_cycles=50), 2)
    _drive(other, [[8.0, 1.49 * 150.0]] * 400)      # clipped, but within the factor
    assert not other.stopped


def test_tracking_away_from_the_controllers_assist_reference_stops():
    sup = Supervisor(params(tracking_bound=10.0, tracking_cycles=100), 2)
    _drive(sup, [[8.0, 1.0]] * 99, assist=[8.0 + 10.5, 1.0])
    assert not sup.stopped
    _drive(sup, [[8.0, 1.0]], assist=[8.0 + 10.5, 1.0])
    assert sup.stopped
    assert [e.kind for e in sup.events][:2] == ["tracking", "stop"]
    quiet = Supervisor(params(tracking_bound=10.0, tracking_cycles=100), 2)
    _drive(quiet, [[8.0, 1.0]] * 400, assist=[8.0 + 9.5, 1.0])
    _drive(quiet, [[8.0, 1.0]] * 400)                 # no assist reference: no monitor
    assert not quiet.stopped


def test_a_command_that_winds_up_while_clipped_stops():
    def fresh():
        return Supervisor(params(windup_cycles=100, windup_growth=0.5, command_factor=1e6), 2)

    growing = [[8.0, 160.0 + 1.0 * k] for k in range(100)]   # 160 → 259 N·m, clipped at 150
    sup = fresh()
    _drive(sup, growing[:99])
    assert not sup.stopped                            # grown by 98 ≥ 75, but 99 cycles
    _drive(sup, growing[99:])
    assert sup.stopped and next(e for e in sup.events if e.kind == "windup").joint == 1
    flat = fresh()
    _drive(flat, [[8.0, 200.0 + 0.1 * k] for k in range(400)])  # clipped, grown by 40 < 75
    assert not flat.stopped
    broken = fresh()                                  # an unclipped cycle restarts the count
    _drive(broken, [*growing[:60], [8.0, 100.0], *growing[60:]])
    assert not broken.stopped


def test_watchdog_ramps_down_and_stops_after_twenty_missed_cycles():
    sup = Supervisor(params(), 2)
    m = sup.check(sample(0.0), H)
    sup.command(0.0, H, np.array([8.0, 1.0]), m)
    out = [sup.command(k * H, H, None, m) for k in range(1, 4)]
    assert np.all(out[-1] < np.array([8.0, 1.0])) and not sup.stopped
    for k in range(4, 30):
        sup.command(k * H, H, None, m)
    assert sup.stopped and any(e.kind == "watchdog" for e in sup.events)


@pytest.mark.parametrize(("overrides", "key"), [
    ({"max_hold_samples": 0}, "max_hold_samples"),
    ({"freeze_time": -1.0}, "freeze_time"),
    ({"torque_rate_limit": 0.0}, "torque_rate_limit"),
])
def test_bad_supervisor_parameters(overrides, key):
    with pytest.raises(ConfigError, match=key):
        Supervisor(params(**overrides), 2)


def test_limits_come_from_the_urdf(arm):
    p = SupervisorParams.for_robot(arm)
    assert p.torque_limit == (200.0, 150.0) and p.velocity_limit == (3.0, 3.0)
    assert p.position_lower == (-2.0, 0.0)


def test_ramp_in_at_start_holds_the_felt_spring_torque_to_its_ramp():
    # (A command this far beyond the limit would stop after 50 cycles: command_limit.)
    sup = Supervisor(params(ramp_in_at_start=True, ramp_in_rate=50.0, command_factor=1e3), 2)
    m = sup.check(sample(0.0), H)                     # the spring holds (8, 1) N·m
    first = sup.command(0.0, H, np.array([-900.0, 300.0]), m)
    # The drive starts from the spring's torque, rate-limited (100 N·m per sample) ...
    np.testing.assert_allclose(first, [8.0 - 100.0, 1.0 + 100.0])
    # ... and a felt torque that leaves (8, 1) faster than 50 N·m/s (+ 0.5 N·m) stops (at
    # 490 N·m/s: within the spring-rate limit, 500 N·m/s, which a window of samples measures
    # to the last bit).
    for k in range(1, 200):
        felt = (8.0 - 490.0 * k * H, 1.0)
        m = sup.check(sample(k * H, spring=felt, dtheta_m=(0.0, 0.0), dtheta_l=(0.0, 0.0)),
                      H)
        sup.command(k * H, H, np.array([-900.0, 300.0]), m)
        if sup.stopped:
            break
    ramp = [e for e in sup.events if e.kind == "ramp_in"]
    assert len(ramp) == 1 and ramp[0].joint == 0
    assert ramp[0].t == pytest.approx(12 * H)         # 440 N·m/s × 12 samples > 0.5 + 50·H


def test_a_reset_lets_a_fallen_arm_back_into_its_range_but_not_further_out():
    sup = Supervisor(params(), 2)
    sup.check(sample(0.0, theta_l=(-2.2, 1.4), dtheta_l=(0.0, 0.0)), H)  # fell below -2 - 0.05
    assert sup.stopped
    sup.reset(0.1)
    sup.check(sample(0.1, theta_l=(-2.2, 1.4), dtheta_l=(0.0, 0.0)), H)
    assert not sup.stopped                            # at rest outside: may be lifted back
    sup.check(sample(0.1 + H, theta_l=(-2.2, 1.4), dtheta_l=(0.2, 0.0)), H)
    assert not sup.stopped                            # coming back
    sup.check(sample(0.1 + 2 * H, theta_l=(-2.2, 1.4), dtheta_l=(-0.2, 0.0)), H)
    assert sup.stopped                                # moving further out: stop
    ranges = [e for e in sup.events if e.kind == "range"]
    assert len(ranges) == 2                           # one per stop, not one per sample


def test_one_event_per_cause_and_stop():
    sup = Supervisor(params(), 2)
    for k in range(50):
        sup.check(sample(k * H, dtheta_l=(4.0, 0.1)), H)
    kinds = [e.kind for e in sup.events]
    assert kinds.count("overspeed") == 1 and kinds.count("stop") == 1


def test_continuous_joints_have_no_range_or_speed_monitor():
    sup = Supervisor(SupervisorParams(torque_limit=(200.0, 150.0),
                                      position_lower=(-math.inf, 0.0),
                                      position_upper=(math.inf, 2.7),
                                      velocity_limit=(math.inf, 3.0)), 2)
    sup.check(sample(0.0, theta_l=(40.0, 1.4), dtheta_l=(50.0, 0.1)), H)
    assert not sup.stopped
    with pytest.raises(ConfigError, match="position_lower"):
        Supervisor(params(position_lower=(math.nan, 0.0)), 2)
    with pytest.raises(ConfigError, match="velocity_limit"):
        Supervisor(params(velocity_limit=(-math.inf, 3.0)), 2)


def test_held_spring_torque_samples_are_skipped_by_the_rate_window():
    """A dropout the supervisor holds (3 samples, within max_hold_samples) under a true rate of
    300 N·m/s (limit 500) is no rate: held samples are not in the window (the held value then
    the true one read 500 N·m/s over two windows and stopped); 3 NaN samples at the start too."""
    for rate, first in ((300.0, 20), (0.0, 0)):
        sup = Supervisor(params(), 2)
        for k in range(60):
            x = 8.0 + rate * k * H
            sup.check(sample(k * H, spring=(math.nan if first <= k < first + 3 else x, 1.0)), H)
        assert not [e for e in sup.events if e.kind == "spring_rate"], rate
