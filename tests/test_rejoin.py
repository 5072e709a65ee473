"""A restart after an operator's reset is bumpless: the restarted controller's reference
rejoins the task's from where the arm is held (``sulpes.safety.supervisor.Rejoin``)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from sulpes.controllers import AdmittanceParams
from sulpes.controllers.base import Controller
from sulpes.errors import ConfigError
from sulpes.safety import Supervisor, SupervisorParams
from sulpes.safety.faults import Fault, FaultInjector
from sulpes.safety.supervisor import Rejoin
from sulpes.signals import (
    DDTHETA_D,
    DTHETA_D,
    DTHETA_L,
    IO_ROWS,
    TAU_S,
    THETA_D,
    THETA_L,
    Command,
)
from sulpes.studies.scenarios import case1, make_controller, run_scenario


@dataclasses.dataclass(frozen=True)
class _Params:
    outer: AdmittanceParams = dataclasses.field(
        default_factory=lambda: AdmittanceParams(impedance_stiffness=(3000.0, 1500.0)))


class Recorder(Controller):
    """Records the reference it is given."""

    name = "recorder"
    params = _Params()

    def __init__(self) -> None:
        self.seen: list[np.ndarray] = []

    def reset(self) -> None:
        pass

    def compute(self, io, t, dt):
        self.seen.append(io[THETA_D:DDTHETA_D + 1].copy())
        return None

    def step(self, measurement, reference, dt):  # pragma: no cover - compute is used
        return Command(np.zeros(2))


def _io(theta_d, dtheta_d, theta_l=(0.1, -0.2), dtheta_l=(0.0, 0.05), tau_s=(9.0, -3.0)):
    io = np.zeros((IO_ROWS, 2))
    io[THETA_L], io[DTHETA_L], io[TAU_S] = theta_l, dtheta_l, tau_s
    io[THETA_D], io[DTHETA_D], io[DDTHETA_D] = theta_d, dtheta_d, (1.0, -1.0)
    return io


def test_the_start_is_no_restart_and_a_restart_rejoins_the_task():
    inner = Recorder()
    law = Rejoin(inner, rejoin_time=2.0)
    law.reset()                                  # the start of a run: nothing changes
    io = _io((0.5, 0.5), (0.7, -0.6))
    law.compute(io, 0.0, 1e-4)
    assert np.array_equal(inner.seen[-1], io[THETA_D:DDTHETA_D + 1])
    law.reset()                                  # an operator's restart
    io = _io((0.5, 0.5), (0.7, -0.6))
    law.compute(io, 3.0, 1e-4)
    theta, dtheta, ddtheta = inner.seen[-1]
    # where the arm is, offset so that (6) gives the torque the spring holds, at rest with it
    assert theta == pytest.approx([0.1 + 9.0 / 3000.0, -0.2 - 3.0 / 1500.0])
    assert dtheta == pytest.approx([0.0, 0.05])
    assert ddtheta == pytest.approx([0.0, 0.0])
    assert io[THETA_D].tolist() == [0.5, 0.5]    # the loop's row (the log) keeps the task's
    # the gap (0.57 rad with the velocity's take-up) sets T: never faster than 0.15 rad/s
    assert law.length == pytest.approx(1.875 * (0.5 - 0.103 + 0.25 * 0.7) / 0.15)
    law.compute(_io((0.6, 0.4), (0.7, -0.6)), 3.0 + law.length / 2, 1e-4)
    halfway = inner.seen[-1][0]
    assert np.all(np.abs(halfway - [0.6, 0.4]) > 1e-3)   # still rejoining at T/2
    law.compute(_io((0.8, 0.2), (0.7, -0.6)), 3.0 + law.length, 1e-4)
    assert np.array_equal(inner.seen[-1][0], [0.8, 0.2])  # the task's from t0 + T on


def test_the_rejoin_is_smooth_and_never_runs_far_from_the_arm_and_the_task():
    law = Rejoin(Recorder(), rejoin_time=2.0, match_time=0.5)
    law.begin(0.0, np.array([0.3, -0.5]), np.array([-0.7, 0.6]), np.array([1.5, -2.0]))
    times = np.linspace(0.0, 1.999, 4000)
    shift = np.array([law.offset(t) for t in times])       # (time, δ/δ̇/δ̈, joint)
    # value, velocity and acceleration at t₀ are the arm's, and they are continuous
    np.testing.assert_allclose(shift[0], [[0.3, -0.5], [-0.7, 0.6], [1.5, -2.0]])
    dt = times[1] - times[0]
    np.testing.assert_allclose(np.diff(shift[:, 0], axis=0) / dt,
                               0.5 * (shift[1:, 1] + shift[:-1, 1]), atol=2e-3)
    np.testing.assert_allclose(np.diff(shift[:, 1], axis=0) / dt,
                               0.5 * (shift[1:, 2] + shift[:-1, 2]), atol=2e-2)
    # bounded by the gap plus the short velocity and acceleration take-up (max of h₁ 0.198,
    # of h₂ 0.0173), never an extrapolation of the arm's motion
    bound = np.abs([0.3, -0.5]) + 0.198 * 0.5 * np.abs([-0.7, 0.6]) + 0.0173 * 0.25 * 2.0
    assert np.all(np.abs(shift[:, 0]) <= bound + 1e-9)
    assert np.all(np.abs(shift[-1, :2]) < 1e-5)             # nothing left at t₀ + T
    assert np.all(np.abs(shift[-1, 2]) < 1e-2)


def test_bad_rejoin_times_are_refused():
    with pytest.raises(ConfigError, match="rejoin_time"):
        Rejoin(Recorder(), rejoin_time=0.0)
    with pytest.raises(ConfigError, match="match_time.*must not exceed"):
        Rejoin(Recorder(), rejoin_time=0.2, match_time=0.5)


def _restart(arm, wrap: bool):
    """UPPAC stopped by a 10-sample dropout at 0.2 s; the operator resets at 0.6 s, while the
    task's reference has moved on for 0.4 s."""
    scenario = case1(duration=0.62)
    law = make_controller(scenario, "uppac", 2)
    sup = Supervisor(SupervisorParams.for_robot(arm), 2)
    faults = FaultInjector((Fault("dropout", 0.2, 1e-3, "theta_motor", 0),), 2, 1e-4)
    r = run_scenario(arm, scenario, Rejoin(law) if wrap else law, supervisor=sup,
                     faults=faults, supervisor_resets=(0.6,))
    k = round(0.6 / 1e-4)
    return r, k


def test_through_the_loop_the_restart_starts_from_the_held_torque(arm):
    r, k = _restart(arm, wrap=True)
    kinds = [e["kind"] for e in r.metadata["events"]]
    assert kinds.index("stop") < kinds.index("reset")
    felt = r.meas_spring_torque[k]
    # τ_r at the restart is the torque the spring holds (the reference offset by τ_s/K_a) ...
    assert np.all(np.abs(r.assist_torque_ref[k] - felt) < 0.5), (r.assist_torque_ref[k], felt)
    # ... and the restarted law's first commands stay within the drive's limit
    assert np.all(np.abs(r.motor_torque_cmd[k:k + 10]) <= arm.torque_limit)
    # the log keeps the task's reference
    assert np.all(np.abs(r.theta_d[k] - r.theta_link[k]) > 0.05)


def test_through_the_loop_without_the_rejoin_the_restart_asks_for_the_whole_gap(arm):
    r, k = _restart(arm, wrap=False)
    # the impedance law (6) sees the gap the task's reference opened during the stop
    assert np.max(np.abs(r.assist_torque_ref[k]) / arm.torque_limit) > 1.0


def test_the_soft_limit_bends_a_reference_towards_an_end_without_a_step():
    from sulpes.safety.rejoin import soft_limit

    r = np.linspace(2.0, 4.0, 20001)
    bent = np.array([soft_limit(x, 1.0, 0.0, 2.6, 2.7) for x in r])  # r moving at 1 rad/s
    assert np.all(bent[:, 0] < 2.7) and np.array_equal(bent[r <= 2.6, 0], r[r <= 2.6])
    step = np.diff(bent[:, 0])
    assert np.all(step > 0) and np.max(np.abs(np.diff(step))) < 1e-7   # continuous slope
    # the rate is the value's derivative along the path (r moves at 1 rad/s)
    np.testing.assert_allclose(step / np.diff(r), 0.5 * (bent[1:, 1] + bent[:-1, 1]),
                               atol=1e-6)
    low = soft_limit(-1.95, -1.0, 0.0, -1.9, -2.0)  # the lower end: bent upwards
    assert -2.0 < low[0] < -1.9 and 0 > low[1] > -1.0
    assert soft_limit(2.65, 1.0, 0.0, 2.7, 2.7) == (2.65, 1.0, 0.0)  # no band: as it is


def test_a_restart_near_an_end_of_the_range_keeps_the_reference_inside_it():
    # the elbow held at 2.64 rad of its [0, 2.7]; the task's elbow at 1.9 rad, swinging up
    # at 0.7 rad/s: the offset reference (the task's + 0.74 rad) would run past 2.7
    for bounded in (False, True):
        inner = Recorder()
        law = Rejoin(inner, position_range=((-2.0, 0.0), (1.5, 2.7)) if bounded else None)
        law.compute(_io((0.0, 1.9), (0.0, 0.0)), 0.0, 1e-4)   # the first sample: no restart
        law.reset()
        elbow = []
        for k in range(int(1.5 / 1e-3)):
            t = 1.0 + k * 1e-3
            task = 1.9 + 0.7 * (t - 1.0)
            law.compute(_io((0.0, task), (0.0, 0.7), theta_l=(0.0, 2.64), dtheta_l=(0.0, 0.0),
                            tau_s=(0.0, 0.0)), t, 1e-3)
            elbow.append(inner.seen[-1][:, 1])
        elbow = np.array(elbow)
        assert elbow[0, 0] == pytest.approx(2.64)   # it starts where the arm is
        if bounded:
            assert elbow[:, 0].max() < 2.7
            assert np.max(np.abs(np.diff(elbow[:, 0]))) < 1.0e-3   # no step: ≤ 1 rad/s
        else:
            assert elbow[:, 0].max() > 2.8   # the unbounded rejoin asks past the end
