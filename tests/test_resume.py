"""A run started at t_0 and a run that continues another (``simulate(..., resume=...)``): two
chunks [0, T) and [T, 2T) chained through the end state are one run of 2T, bit for bit with the
same reference, through ``simulate`` and ``run_scenario``, with and without a supervisor and a
fault injector; with a reference solved per chunk they differ only by the IK's last bits."""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np
import pytest

from sulpes.errors import ConfigError, TimeStepError
from sulpes.safety import Fault, FaultInjector
from sulpes.safety.supervisor import Supervisor, SupervisorParams
from sulpes.sim.loop import simulate
from sulpes.sim.result import SimulationResult
from sulpes.sim.resume import Resume
from sulpes.studies.scenarios import case2, make_controller, plant_times, run_scenario
from sulpes.tasks import JointTrajectory, solve_joint_trajectory

T = 0.1
"""One chunk [s]: 1000 samples at case 2's 10 kHz."""
SIGNALS = ("t", "theta_link", "dtheta_link", "theta_motor", "dtheta_motor", "meas_theta_link",
           "meas_theta_motor", "meas_spring_torque", "theta_d", "motor_torque_cmd",
           "motor_torque", "assist_torque_ref", "patient_torque", "p_desired")


def _window(trajectory: JointTrajectory, start: int, stop: int) -> JointTrajectory:
    """Samples ``start`` … ``stop`` − 1 of ``trajectory`` (their times kept)."""
    return dataclasses.replace(trajectory, t=trajectory.t[start:stop],
                               theta=trajectory.theta[start:stop],
                               dtheta=trajectory.dtheta[start:stop],
                               ddtheta=trajectory.ddtheta[start:stop])


@pytest.fixture(scope="module")
def long(arm: Any) -> dict[str, Any]:
    """Case 2 (its k_p(t) schedule, tremor and sensor noise) over 2T, and its reference."""
    scenario = case2(2 * T)
    trajectory = solve_joint_trajectory(arm, scenario.task, plant_times(scenario))
    k = round(T / scenario.dt)
    return {"scenario": scenario, "trajectory": trajectory,
            "halves": (_window(trajectory, 0, k + 1), _window(trajectory, k, 2 * k + 1))}


def _joined(a: SimulationResult, b: SimulationResult, name: str) -> np.ndarray:
    return np.concatenate([getattr(a, name), getattr(b, name)])


def _stages(arm: Any, supervised: bool, faulty: bool) -> dict[str, Any]:
    """A supervisor and a fault injector whose faults straddle the chunks' boundary: a bias
    across it, a missed cycle at its first sample, a link torque (the pin.aba path) and a
    spike train (the injector's own random draws) across it."""
    stages: dict[str, Any] = {}
    if supervised:
        stages["supervisor"] = Supervisor(SupervisorParams.for_robot(arm), arm.nq)
    if faulty:
        faults = [Fault("bias", T - 0.02, 0.04, "theta_motor", 0, magnitude=0.002),
                  Fault("missed_cycles", T, 3e-4),
                  Fault("link_torque", T - 0.01, 0.03, joint=1, magnitude=5.0),
                  Fault("spike_train", T - 0.005, 0.01, "theta_link", 1, magnitude=1e-3,
                        probability=0.2)]
        stages["faults"] = FaultInjector(faults, arm.nq, 1e-4, seed=7)
    return stages


@pytest.mark.parametrize(("supervised", "faulty"), [(False, False), (True, False),
                                                    (False, True), (True, True)])
def test_two_chunks_are_one_run_bit_for_bit(arm: Any, long: dict[str, Any], supervised: bool,
                                            faulty: bool) -> None:
    sc, first, second = long["scenario"], *long["halves"]
    kw = {"task": sc.task, "patient": sc.patient, "noise": sc.noise, "seed": sc.seed}
    one = simulate(arm, make_controller(sc, "uppac", arm.nq), duration=2 * T,
                   trajectory=long["trajectory"], **kw, **_stages(arm, supervised, faulty))
    controller = make_controller(sc, "uppac", arm.nq)
    stages = _stages(arm, supervised, faulty)
    a = simulate(arm, controller, duration=T, trajectory=first, **kw, **stages)
    b = simulate(arm, controller, duration=T, trajectory=second, resume=Resume.of(a), **kw,
                 **stages)
    assert b.t[0] == T and a.metadata["resume"]["t"] == T
    for name in SIGNALS:
        assert np.array_equal(_joined(a, b, name), getattr(one, name), equal_nan=True), name
    # A controller skipped by a timing fault leaves its diagnostic rows as they stand in the
    # loop's I/O array, and a continued run's array is new: at the samples skipped at the very
    # start of the second chunk (the missed cycle at T) those rows and the command the
    # unsupervised drive holds (before the injector) are logged as zeros; the physics, every
    # signal above, is the run's.
    ran = np.ones(len(one.t), dtype=bool) if not faulty else \
        one.diagnostics["controller_ran"].astype(bool)
    k = round(T / sc.dt)
    kept = np.ones(len(one.t), dtype=bool)
    while faulty and not ran[k]:
        kept[k] = False
        k += 1
    for key in ("z1", "guard_events", "drive_command"):
        assert np.array_equal(_joined_diag(a, b, key)[kept], one.diagnostics[key][kept],
                              equal_nan=True), key
    assert b.metadata["final_state"] == one.metadata["final_state"]
    assert b.metadata["resume"] == one.metadata["resume"]  # the noise stream included
    if supervised:
        assert np.array_equal(_joined_diag(a, b, "supervisor_state"),
                              one.diagnostics["supervisor_state"])
        assert b.metadata["events"] == one.metadata["events"]
    if faulty:
        assert np.array_equal(_joined_diag(a, b, "controller_ran"),
                              one.diagnostics["controller_ran"])
        assert 1 <= np.count_nonzero(~kept) <= 3  # the missed cycle at T (3e-4 s)


def _joined_diag(a: SimulationResult, b: SimulationResult, key: str) -> np.ndarray:
    return np.concatenate([a.diagnostics[key], b.diagnostics[key]])


def test_a_fresh_start_from_the_end_state_is_not_the_same_run(arm: Any,
                                                              long: dict[str, Any]) -> None:
    """What ``resume`` carries matters: a new controller started at T from the same state
    (the controller's memory, the drive's torque and the noise stream lost) leaves the run."""
    sc, first, second = long["scenario"], *long["halves"]
    kw = {"task": sc.task, "patient": sc.patient, "noise": sc.noise, "seed": sc.seed}
    one = simulate(arm, make_controller(sc, "uppac", arm.nq), duration=2 * T,
                   trajectory=long["trajectory"], **kw)
    a = simulate(arm, make_controller(sc, "uppac", arm.nq), duration=T, trajectory=first, **kw)
    end = Resume.of(a)
    fresh = simulate(arm, make_controller(sc, "uppac", arm.nq), duration=T, trajectory=second,
                     initial_state=end.state, t0=end.t, **kw)
    assert fresh.t[0] == T and np.array_equal(fresh.theta_d, one.theta_d[len(a.t):])
    assert np.max(np.abs(fresh.theta_link - one.theta_link[len(a.t):])) > 1e-9


def test_run_scenario_chunks_with_their_own_reference(arm: Any, long: dict[str, Any]) -> None:
    """The soak's path: ``run_scenario`` chunks, each solving its reference at its own times,
    with a supervisor.  The IK of a chunk differs from the long one's in its last bits
    (knots elsewhere, 1e-15 rad), which UPPAC's time-delay estimate amplifies: measured
    (case 2, 0.2 s) 4e-12 rad in θ_l, 9e-11 rad in θ_m, 1.4e-3 N·m in τ_m."""
    sc = long["scenario"]
    half = dataclasses.replace(sc, duration=T)
    sup = SupervisorParams.for_robot(arm)
    one = run_scenario(arm, sc, "uppac", trajectory=long["trajectory"],
                       supervisor=Supervisor(sup, arm.nq))
    controller = make_controller(sc, "uppac", arm.nq)
    supervisor = Supervisor(sup, arm.nq)
    a = run_scenario(arm, half, controller, supervisor=supervisor)
    b = run_scenario(arm, half, controller, resume=Resume.of(a), supervisor=supervisor)
    assert np.array_equal(_joined(a, b, "t"), one.t)
    gap = {name: float(np.max(np.abs(_joined(a, b, name) - getattr(one, name))))
           for name in ("theta_d", "theta_link", "theta_motor", "motor_torque")}
    print(f"\nchunks with their own IK vs one run: {gap}")
    assert gap["theta_d"] <= 1e-13 and gap["theta_link"] <= 1e-10
    assert gap["theta_motor"] <= 1e-9 and gap["motor_torque"] <= 2e-2
    assert b.metadata["events"] == one.metadata["events"]


def test_a_run_from_t0_runs_on_its_own_clock(arm: Any, long: dict[str, Any]) -> None:
    sc = long["scenario"]
    result = run_scenario(arm, dataclasses.replace(sc, duration=T), "pd", t0=0.5,
                          log_every=10)
    assert result.t[0] == 0.5 and result.t[1] == pytest.approx(0.501)
    assert np.array_equal(result.p_desired, sc.task.position(result.t))
    reference = solve_joint_trajectory(arm, sc.task, np.array([0.5]))
    np.testing.assert_allclose(result.theta_d[0], reference.theta[0], rtol=0, atol=1e-12)
    assert result.metadata["t0_s"] == 0.5
    assert Resume.of(result).t == pytest.approx(0.6)  # the loop keeps the drive's last torque


def test_bad_starts_are_typed_errors(arm: Any, long: dict[str, Any]) -> None:
    sc = long["scenario"]
    controller = make_controller(sc, "pd", arm.nq)
    a = simulate(arm, controller, duration=0.01)
    end = Resume.of(a)
    with pytest.raises(ConfigError, match="resume"):
        simulate(arm, controller, duration=0.01, resume=end, initial_state=end.state)
    with pytest.raises(ConfigError, match="measurement delay"):
        simulate(arm, controller, duration=0.01, resume=end, control_period=2e-4,
                 measurement_delay=4e-4)
    with pytest.raises(TimeStepError, match="t0"):
        simulate(arm, controller, duration=0.01, t0=1.5e-4, control_period=1e-3)
    with pytest.raises(TimeStepError, match="t0"):
        simulate(arm, controller, duration=0.01, t0=-1.0)
    with pytest.raises(ConfigError, match="no end state"):
        Resume.of(dataclasses.replace(a, metadata={}))
