"""A protective stop holds the arm: the drive holds its motor where the stop began and the
spring carries the arm (FAULTS.md, "The protective stop").  Through the real loop."""

from __future__ import annotations

import dataclasses

import numpy as np

from sulpes.controllers.base import Controller
from sulpes.model.patient import ConstantActivity, Patient
from sulpes.model.plant import PlantState, SensorNoise
from sulpes.safety import STOPPED, Supervisor, SupervisorParams
from sulpes.safety.faults import Fault, FaultInjector
from sulpes.safety.supervisor import Rejoin
from sulpes.signals import Command
from sulpes.sim.loop import simulate
from sulpes.studies.scenarios import case1, make_controller, run_scenario
from sulpes.tasks import CircleTask, solve_joint_trajectory

PASSIVE = Patient(activity=ConstantActivity(0.0))
"""A patient who does not move: what the hold alone does (an active one moves the held arm
against the spring)."""


class Constant(Controller):
    """Asks for a fixed motor torque (the one that holds the arm where it starts)."""

    name = "constant"

    def __init__(self, torque: np.ndarray) -> None:
        self.torque = torque

    def reset(self) -> None:
        pass

    def step(self, measurement, reference, dt):
        return Command(self.torque.copy())


def worst_posture(arm) -> np.ndarray:
    """The posture inside the range (0.1 rad in) where the arm's weight is largest."""
    grid = [np.linspace(lo + 0.1, hi - 0.1, 29) for lo, hi in zip(arm.position_lower,
                                                                   arm.position_upper,
                                                                   strict=True)]
    postures = np.array(np.meshgrid(*grid)).reshape(2, -1).T
    weight = [np.linalg.norm(arm.gravity_torque(q)) for q in postures]
    return postures[int(np.argmax(weight))]


class Dropping(Supervisor):
    """The old protective stop: the drive lets go (zero torque) once stopped."""

    def command(self, t, dt, torque, measurement, assist=None):
        out = super().command(t, dt, torque, measurement, assist)
        return np.zeros_like(out) if self.stopped else out


def hold_at_the_worst_posture(arm, supervisor_class, duration):
    q = worst_posture(arm)
    weight = arm.gravity_torque(q)
    start = PlantState(q.copy(), np.zeros(2), q + weight / arm.spring_stiffness, np.zeros(2))
    steps = round(duration / 1e-4)
    trajectory = solve_joint_trajectory(arm, CircleTask(), 1e-4 * np.arange(steps + 1))
    sup = supervisor_class(SupervisorParams.for_robot(arm), 2)
    faults = FaultInjector((Fault("dropout", 0.05, 1e-3, "theta_motor", 0),), 2, 1e-4)
    # Case 2's sensor noise, so that nothing is bit-for-bit still (a noise-free arm at rest
    # reads as a frozen encoder).
    r = simulate(arm, Constant(weight), duration=duration, initial_state=start,
                 trajectory=trajectory, patient=PASSIVE, supervisor=sup, faults=faults,
                 noise=SensorNoise.case2(), seed=3, log_every=10)
    stop = next(e for e in r.metadata["events"] if e["kind"] == "stop")
    held = r.t >= stop["t"] - 1e-12
    hand = np.linalg.norm(r.p_endpoint[held] - r.p_endpoint[held][0], axis=1)
    return r, sup, stop, held, hand, weight


def test_a_stop_at_the_worst_posture_holds_the_arm_for_ten_seconds(arm):
    r, sup, stop, held, hand, weight = hold_at_the_worst_posture(arm, Supervisor, 10.1)
    assert np.linalg.norm(weight) > 9.0                 # the shoulder horizontal: 9.4 N·m
    assert "dropout" in stop["reason"] and abs(stop["t"] - 0.0505) < 1e-3
    assert sup.state == STOPPED
    assert r.t[-1] - stop["t"] >= 10.0 - 1e-9
    assert hand.max() <= 0.02, hand.max()              # within 2 cm of where it stopped
    theta = r.theta_link[held]
    assert np.all(theta >= arm.position_lower) and np.all(theta <= arm.position_upper)
    # The drive carries the weight through the spring; no torque beyond what holding needs.
    np.testing.assert_allclose(r.diagnostics["drive_command"][-1], weight, atol=0.5)


def test_a_stop_that_lets_go_drops_the_arm(arm):
    """The check above can fail: with the old stop (the drive lets go) the arm falls."""
    _, _, _, _, hand, _ = hold_at_the_worst_posture(arm, Dropping, 1.5)
    assert hand.max() > 0.1, hand.max()


def test_a_stop_in_motion_holds_the_arm_and_the_restart_ramps_in_from_the_held_torque(arm):
    """UPPAC tracking the circle, stopped by a dropout at 0.5 s with the arm moving: the hand
    comes to rest within 2 cm; an operator's reset at 1.5 s restarts the assist (through
    ``Rejoin``) from the torque that held the arm: the felt torque leaves it within the
    ramp-in, and the assist goes on."""
    scenario = dataclasses.replace(case1(duration=2.0), patient=PASSIVE)
    sup = Supervisor(SupervisorParams.for_robot(arm), 2)
    faults = FaultInjector((Fault("dropout", 0.5, 1e-3, "theta_motor", 0),), 2, 1e-4)
    law = Rejoin(make_controller(scenario, "uppac", 2))
    r = run_scenario(arm, scenario, law, supervisor=sup, faults=faults,
                     supervisor_resets=(1.5,))
    kinds = [e["kind"] for e in r.metadata["events"]]
    assert kinds.index("stop") < kinds.index("stopped") < kinds.index("reset")
    stop = next(e["t"] for e in r.metadata["events"] if e["kind"] == "stop")
    moving = np.abs(r.dtheta_link[round(stop / 1e-4)])
    assert np.max(moving) > 0.1                         # it was moving when it stopped
    held = (r.t >= stop) & (r.t < 1.5)
    hand = np.linalg.norm(r.p_endpoint[held] - r.p_endpoint[held][0], axis=1)
    assert hand.max() <= 0.02, hand.max()
    drive = r.diagnostics["drive_command"]
    k = round(1.5 / 1e-4)
    assert abs(drive[k - 1][0]) > 5.0                   # the held torque is not zero ...
    felt = r.spring_torque[k:]                          # ... and the felt torque leaves it
    envelope = 50.0 * (r.t[k:] - r.t[k] + 1e-4)[:, None]  # within the 50 N·m/s ramp-in
    assert np.all(np.abs(felt - felt[0]) <= envelope + 1e-9), np.max(np.abs(felt - felt[0])
                                                                      - envelope)
    assert kinds.count("stop") == 1                      # and the assist goes on
