"""Each measurement carries the time it was taken, and the trainer's predictor reads its age."""

from __future__ import annotations

import dataclasses
import math

import numpy as np

import sulpes.future  # noqa: F401  (registers uppac_hw)
from sulpes.controllers import Controller, Trainer
from sulpes.controllers.future_laws import PREDICTOR_GAINS
from sulpes.model.robot import load_robot
from sulpes.safety import Fault, FaultInjector
from sulpes.signals import Command, Measurement, Reference
from sulpes.studies.scenarios import case1, make_controller, run_scenario

H = 1e-4


class _Recorder(Controller):
    """Holds the arm still and records each sample's age and drive report."""

    name = "recorder"

    def __init__(self, n: int) -> None:
        self.n = n
        self.ages: list[float] = []
        self.applied: list[float] = []

    def reset(self) -> None:
        self.ages.clear()
        self.applied.clear()

    def step(self, measurement: Measurement, reference: Reference, dt: float) -> Command:
        self.ages.append(measurement.t - measurement.taken)
        self.applied.append(math.nan if measurement.applied_torque is None
                            else float(measurement.applied_torque[0]))
        return Command(np.full(self.n, 1.0 + len(self.ages)))


def test_the_loop_says_how_old_its_delayed_samples_are():
    robot = load_robot("sulpes_arm")
    scenario = dataclasses.replace(case1(0.002), measurement_delay=3 * H)
    recorder = _Recorder(robot.nq)
    run_scenario(robot, scenario, recorder)
    # the first sample is held while fewer than three exist, then every sample is 3 periods old
    np.testing.assert_allclose(np.array(recorder.ages) / H, [0, 1, 2] + [3] * 17, atol=1e-6)


def test_a_delay_fault_delivers_old_samples_with_their_time_and_the_current_report():
    robot = load_robot("sulpes_arm")
    scenario = case1(0.003)
    recorder = _Recorder(robot.nq)
    faults = FaultInjector([Fault("delay", 0.001, 0.0, magnitude=5 * H)], robot.nq, H)
    run_scenario(robot, scenario, recorder, faults=faults)
    ages = np.round(np.array(recorder.ages) / H).astype(int).tolist()
    assert ages[:10] == [0] * 10                      # before the fault
    assert ages[10:15] == [1, 2, 3, 4, 5]             # the last sample before it, held, ageing
    assert ages[15:] == [5] * 15
    # the drive's report is the command of the period just gone, never a delayed one
    np.testing.assert_allclose(recorder.applied[1:], np.arange(2.0, 31.0), rtol=0, atol=1e-12)


def test_the_predictor_predicts_over_each_samples_own_age():
    robot = load_robot("sulpes_arm")
    scenario = case1(0.01)
    built = make_controller(scenario, "uppac_hw", robot.nq, robot=robot)
    assert built.params.predictor is not None and built.params.predictor.delay == 0.0
    # the Python trainer runs the compiled trainer's stages (test_trainer_kernel.py: the same
    # numbers), and its predictor can be watched sample by sample
    trainer = Trainer(built.params, robot.nq)
    steps = []
    original = trainer._predict

    def watched(m, dt):
        out = original(m, dt)
        steps.append(int(trainer._predictor_gains[PREDICTOR_GAINS.index.delay_steps, 0]))
        return out

    trainer._predict = watched
    faults = FaultInjector([Fault("delay", 0.004, 0.0, magnitude=20 * H)], robot.nq, H)
    run_scenario(robot, scenario, trainer, faults=faults)
    # the last sample before the fault is held while it ages to the fault's 20 periods
    assert steps[:40] == [0] * 40 and steps[40:60] == list(range(1, 21)) \
        and steps[60:] == [20] * 40


def test_periods_without_a_call_hold_the_last_command_in_the_predictors_history():
    # a skipped or missed cycle: the drive held the last command through it, so the predictor's
    # history (one command per period, newest first) gets that command once per period
    robot = load_robot("sulpes_arm")
    scenario = case1(0.01)
    trainer = make_controller(scenario, "uppac_hw", robot.nq, robot=robot)
    n = robot.nq
    reference = Reference(0.0, np.zeros(n), np.zeros(n), np.zeros(n))

    def sample(t):
        return Measurement(t=t, theta_motor=np.zeros(n), dtheta_motor=np.zeros(n),
                           theta_link=np.zeros(n), dtheta_link=np.zeros(n),
                           spring_torque=np.zeros(n), applied_torque=None)

    trainer.step(sample(0.0), reference, H)
    trainer.step(sample(H), reference, H)
    before = trainer._commands[:3].copy()
    assert not np.array_equal(before[0], before[1])  # (so the test can tell them apart)
    trainer.step(sample(4 * H), reference, H)  # periods 2 and 3 had no call
    after = trainer._commands
    # newest first: this call's command, then the held command of periods 1, 2 and 3
    np.testing.assert_array_equal(after[1], before[0])
    np.testing.assert_array_equal(after[2], before[0])
    np.testing.assert_array_equal(after[3], before[0])
    np.testing.assert_array_equal(after[4], before[1])


def test_a_trainer_built_for_a_delay_runs_through_skipped_cycles():
    """A call after skipped cycles spans several periods (the cycle counts them): the predictor
    still counts its delay and history in the control period it was built for (the first
    sample's), and the run goes on.  Judged against the same run without the skip: up to the
    skip the commands are the same; the call after it steps by 3 N·m (measured), and 30 ms
    later the two agree to 0.5 N·m."""
    robot = load_robot("sulpes_arm")
    period = 1e-3
    scenario = dataclasses.replace(case1(0.1), control_period=period,
                                   measurement_delay=period)
    runs = {}
    for name, faults in (("plain", ()), ("skipped", (Fault("missed_cycles", 0.0505, 0.002),))):
        trainer = make_controller(scenario, "uppac_hw", robot.nq, robot=robot)
        injector = FaultInjector(list(faults), robot.nq, scenario.dt)
        runs[name] = run_scenario(robot, scenario, trainer, faults=injector)
    plain, skipped = runs["plain"], runs["skipped"]
    before = plain.t < 0.0505
    np.testing.assert_array_equal(skipped.motor_torque_cmd[before], plain.motor_torque_cmd[before])
    ran = np.isfinite(skipped.motor_torque_cmd).all(axis=1)
    assert np.round(skipped.t[~ran] / period).astype(int).tolist() == [51, 52]  # skipped
    gap = np.abs(skipped.motor_torque_cmd - plain.motor_torque_cmd)
    assert np.max(gap[ran]) < 5.0
    assert np.max(gap[skipped.t > 0.083]) < 0.5
