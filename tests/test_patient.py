from __future__ import annotations

import math

import numpy as np
import pytest

from sulpes.errors import ConfigError
from sulpes.model.patient import (
    ConstantActivity,
    Patient,
    PiecewiseLinearActivity,
    case2_activity,
    case2_tremor,
)


def test_patient_torque_is_spec_eq5():
    patient = Patient(activity=ConstantActivity(0.1))
    tau = patient.torque(0.0, np.array([0.1, 0.2]), np.array([0.0, 1.0]),
                         np.array([0.2, 0.2]), np.array([0.5, 0.0]))
    np.testing.assert_allclose(tau, 0.1 * np.array([85 * 0.1 + 15 * 0.5, 85 * 0.0 - 15 * 1.0]))


def test_case2_schedule_and_tremor():
    kp = case2_activity()
    assert [kp(t) for t in (0, 4.9, 5, 10, 15, 20, 25, 30)] == pytest.approx(
        [0.1, 0.1, 0.1, 0.55, 1.0, 0.55, 0.1, 0.1])
    tremor = case2_tremor()
    np.testing.assert_allclose(tremor(0.3), [0.15 * math.sin(3.0), 0.05 * math.cos(3.0)])
    patient = Patient(activity=kp, tremor=tremor)
    zero = np.zeros(2)
    np.testing.assert_allclose(patient.torque(0.3, zero, zero, zero, zero), tremor(0.3))


def test_the_loops_patient_grid_takes_the_same_tremor_from_a_whole_grid():
    """A tremor with ``at`` (the case-2 one) fills the patient grid in one call; a plain
    callable is called at each half step.  Both give the grid to the last bit, on a run that
    starts at 0 and on one that starts later on the plant grid."""
    from sulpes.sim.loop_setup import patient_grid
    from sulpes.tasks import JointTrajectory

    tremor = case2_tremor()
    for t0 in (0.0, 12.3456):
        t = t0 + 1e-4 * np.arange(2001)
        trajectory = JointTrajectory(t, np.zeros((len(t), 2)), np.zeros((len(t), 2)),
                                     np.zeros((len(t), 2)))
        grid = patient_grid(Patient(tremor=tremor), trajectory, 1e-4)
        plain = patient_grid(Patient(tremor=lambda x: tremor(x)), trajectory, 1e-4)
        assert np.array_equal(grid, plain)
        assert np.abs(grid[2]).max() > 0.1

    class Doubled(type(tremor)):  # changes __call__ alone: the grid must call it
        def __call__(self, t):
            return 2.0 * super().__call__(t)

    doubled = patient_grid(Patient(tremor=Doubled(tremor.amplitude, tremor.angular_frequency,
                                                  tremor.phase)), trajectory, 1e-4)
    assert np.array_equal(doubled[2], 2.0 * grid[2])

    class Odd:  # an unrelated attribute named ``at`` is not a grid method
        at = 3

        def __call__(self, t):
            return 0.1

    odd = patient_grid(Patient(activity=Odd()), trajectory, 1e-4)
    assert np.all(odd[3] == 0.1)


def test_user_schedule_is_any_callable():
    patient = Patient(activity=lambda t: 0.5 if t > 1 else 0.0)
    x = np.array([0.1, 0.1])
    assert np.all(patient.torque(0.5, x, x, x + 1, x) == 0)
    assert np.all(patient.torque(2.0, x, x, x + 1, x) > 0)


@pytest.mark.parametrize("build", [
    lambda: ConstantActivity(1.5),
    lambda: PiecewiseLinearActivity((0.0, 0.0), (0.1, 0.2)),
    lambda: Patient(stiffness=(85.0,), damping=(15.0, 15.0)),
    lambda: Patient(stiffness=(85.0, float("nan"))),
])
def test_bad_patient_parameters(build):
    with pytest.raises(ConfigError):
        build()


# ---------------------------------------------------------------------- patients who act
from sulpes.model.patient import (  # noqa: E402
    Fatigue,
    PatientModel,
    PatientStage,
    Slacking,
    Spasticity,
    Voluntary,
    fatigue_step,
    patient_model_from_table,
    slacking_step,
    spasticity_law,
    spasticity_step,
    voluntary_law,
)


def test_voluntary_law_carries_a_fraction_of_the_need_within_the_capacity():
    need = np.array([6.0, -1.5])
    out, demand = np.empty(2), np.empty(2)
    voluntary_law(0.8, np.array([0.5, 1.0]), np.ones(2), np.full(2, np.inf), need, out, demand)
    np.testing.assert_allclose(out, [0.8 * 0.5 * 6.0, -0.8 * 1.5])
    np.testing.assert_allclose(demand, 0.0)  # no MVC given: no load
    # a fatigued muscle (capacity 0.3 of an MVC of 10 N·m) caps the torque, keeping its sign
    voluntary_law(1.0, np.ones(2), np.array([0.3, 0.3]), np.array([10.0, 10.0]),
                  np.array([5.0, -5.0]), out, demand)
    np.testing.assert_allclose(out, [3.0, -3.0])
    np.testing.assert_allclose(demand, [0.5, 0.5])
    # ability 0 is the paper's passive patient: nothing beyond (5)
    voluntary_law(0.0, np.ones(2), np.ones(2), np.full(2, np.inf), need, out, demand)
    assert np.all(out == 0.0)


def test_slacking_follows_its_first_order_closed_form():
    tau, e_full, dt = 5.0, 0.035, 1e-3
    effort = np.array([1.0, 0.2])
    error = np.array([0.0, 0.0175])  # the robot carries joint 1; joint 2 errs half of e_full
    for _ in range(3000):
        slacking_step(effort, error, np.full(2, tau), np.full(2, e_full), dt)
    t = 3.0
    expected = np.array([np.exp(-t / tau), 0.5 + (0.2 - 0.5) * np.exp(-t / tau)])
    np.testing.assert_allclose(effort, expected, rtol=1e-9)
    big = np.array([1.0, 1.0])  # errors beyond e_full: effort recovers to 1, never beyond
    for _ in range(100000):
        slacking_step(effort, big, np.full(2, tau), np.full(2, e_full), dt)
    np.testing.assert_allclose(effort, 1.0, atol=1e-8)
    assert np.all(effort <= 1.0)


def test_fatigue_compartments_follow_the_three_compartment_closed_forms():
    dt, n = 1e-4, 2
    ld = np.full(n, 10.0)
    # F = 0: no fatigue; M_A follows the target load with the rate L_D
    ma, mf, mr = np.zeros(n), np.zeros(n), np.ones(n)
    target = np.array([0.3, 0.6])
    for _ in range(2000):
        fatigue_step(ma, mf, mr, target, np.zeros(n), np.zeros(n), ld, ld, dt)
    np.testing.assert_allclose(ma, target * (1 - np.exp(-10.0 * 0.2)), rtol=2e-3)
    np.testing.assert_allclose(mf, 0.0)
    np.testing.assert_allclose(ma + mf + mr, 1.0, rtol=0, atol=1e-12)
    # sustained load: with M_A held at TL, M_F = (F TL/R)(1 − e^{−R t})
    f, r = np.array([0.0182, 0.00912]), np.array([0.00168, 0.00094])
    ma, mf, mr = target.copy(), np.zeros(n), 1 - target
    for _ in range(100000):  # 10 s
        fatigue_step(ma, mf, mr, target, f, r, ld, ld, dt)
    expected = f * target / r * (1 - np.exp(-r * 10.0))
    np.testing.assert_allclose(mf, expected, rtol=2e-2)
    np.testing.assert_allclose(ma + mf + mr, 1.0, atol=1e-12)
    # relaxing (TL = 0) empties the active compartment; recovery refills the resting one
    for _ in range(20000):
        fatigue_step(ma, mf, mr, np.zeros(n), f, r, ld, ld, dt)
    assert np.all(ma < 1e-6) and np.all(mr > 0.9)


def test_spasticity_resists_fast_stretch_with_a_catch_that_releases():
    th, gain, catch, tc, dt = np.full(2, 0.5), np.full(2, 0.5), np.full(2, 2.0), np.full(2, 0.1), 1e-4
    slow, out = np.zeros(2), np.empty(2)
    slow_v = np.array([0.3, -0.4])  # below the threshold: nothing
    spasticity_law(slow_v, slow, th, gain, catch, out)
    assert np.all(out == 0.0)
    v = np.array([1.5, -2.5])  # a sudden stretch: ρ = 1.0, 2.0
    rho = np.abs(v) - 0.5
    spasticity_law(v, slow, th, gain, catch, out)
    np.testing.assert_allclose(out, -np.sign(v) * (0.5 + 2.0) * rho)  # the catch
    for _ in range(2000):  # 0.2 s at the same speed
        spasticity_step(slow, v, th, tc, dt)
    spasticity_law(v, slow, th, gain, catch, out)
    np.testing.assert_allclose(out, -np.sign(v) * rho * (0.5 + 2.0 * np.exp(-0.2 / 0.1)),
                               rtol=1e-9)


def _stage(model: PatientModel, n_half: int = 41) -> PatientStage:
    theta = np.tile([0.1, 0.2], (n_half, 1))
    need = np.tile([4.0, -1.0], (n_half, 1))
    return PatientStage(model, 1e-3, theta=theta, need=need, ability=np.full(n_half, 0.6))


def test_stage_adds_the_voluntary_torque_and_keeps_the_true_state():
    stage = _stage(PatientModel(voluntary=Voluntary(0.6), slacking=Slacking()))
    theta, dtheta = np.array([0.1, 0.2]), np.zeros(2)
    for k in range(8):  # two plant steps of four RK4 stages, no error: effort slacks
        tau = stage.link_torque(1e-3 * (k // 4) + 0.5e-3 * ((k % 4 + 1) // 2),
                                theta, dtheta).copy()
    effort = np.exp(-1e-3 / 5.0)
    np.testing.assert_allclose(tau, 0.6 * effort * np.array([4.0, -1.0]))
    h = stage.history
    assert h["effort"].shape == (1, 2) and h["ability"][0] == 0.6
    stage.reset()
    np.testing.assert_allclose(stage.link_torque(0.0, theta, dtheta), [2.4, -0.6])


def test_ability_zero_is_the_papers_passive_patient_in_the_loop():
    from sulpes.model.patient import patient_stage
    from sulpes.model.robot import load_robot, shipped_urdf
    from sulpes.studies.scenarios import case1, plant_times, run_scenario
    from sulpes.tasks import solve_joint_trajectory

    robot = load_robot(shipped_urdf("sulpes_arm.urdf"))
    sc = case1(0.03)
    traj = solve_joint_trajectory(robot, sc.task, plant_times(sc))
    model = PatientModel(base=sc.patient, voluntary=Voluntary(0.0), slacking=Slacking(),
                         fatigue=Fatigue())
    stage = patient_stage(model, robot, traj, sc.dt)
    acting = run_scenario(robot, sc, "uppac", trajectory=traj, faults=stage)
    paper = run_scenario(robot, sc, "uppac", trajectory=traj)
    np.testing.assert_allclose(acting.theta_link, paper.theta_link, rtol=0, atol=1e-12)
    np.testing.assert_allclose(acting.motor_torque, paper.motor_torque, rtol=0, atol=1e-9)
    assert np.all(stage.history["torque"] == 0.0)


def test_patient_table_chooses_and_parameterises_the_laws():
    base = Patient()
    model = patient_model_from_table({"stiffness": [85.0, 85.0],
                                      "voluntary": {"ability": 0.8},
                                      "slacking": {"time_constant": 4.0},
                                      "fatigue": True,
                                      "spasticity": {"threshold": [0.4, 0.6]}}, base)
    assert model.name == "voluntary+slacking+fatigue+spasticity"
    assert model.voluntary is not None and model.voluntary.ability(3.0) == 0.8
    assert model.slacking == Slacking(time_constant=4.0)
    assert model.parameters()["fatigue"]["mvc"] == [20.0, 15.0]
    assert patient_model_from_table({}, base).name == "paper" and \
        not patient_model_from_table({}, base).acts
    case2 = patient_model_from_table({"voluntary": {"ability": "case2"}}, base)
    assert case2.voluntary is not None and case2.voluntary.ability(15.0) == 1.0


@pytest.mark.parametrize(("table", "key"), [
    ({"slacking": True}, "patient.slacking"),
    ({"voluntary": {"ability": 1.5}}, "patient.voluntary.ability"),
    ({"voluntary": {"strength": 1.0}}, "patient.voluntary.strength"),
    ({"voluntary": True, "fatigue": {"mvc": [20.0, -1.0]}}, "patient.fatigue.mvc"),
    ({"voluntary": True, "slacking": {"time_constant": 0.0}}, "patient.slacking.time_constant"),
    ({"spasticity": {"threshold": [0.5, 0.5, 0.5]}}, "patient.spasticity.threshold"),
    ({"spasticity": 3}, "patient.spasticity"),
])
def test_bad_patient_tables_name_the_key(table, key):
    with pytest.raises(ConfigError) as err:
        patient_model_from_table(table, Patient())
    assert err.value.key == key


def test_a_spastic_patient_alone_resists_fast_motion_in_the_stage():
    stage = _stage(PatientModel(spasticity=Spasticity(threshold=0.5, gain=1.0, catch_gain=0.0)))
    tau = stage.link_torque(0.0, np.array([0.1, 0.2]), np.array([2.0, -0.2]))
    np.testing.assert_allclose(tau, [-1.5, 0.0])  # joint 1: −(2.0 − 0.5); joint 2 below v_th
    assert stage.model.name == "spasticity"
