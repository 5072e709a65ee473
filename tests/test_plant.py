"""The SEA plant: energy, springs, saturation, sensors, and the droop-equilibrium start."""

from __future__ import annotations

import numpy as np
import pytest

from sulpes.controllers import AdmittanceParams, ImpedanceAdmittance
from sulpes.errors import TimeStepError
from sulpes.model.plant import (
    NonFiniteCommandError,
    PlantState,
    SeaPlant,
    SensorNoise,
    droop_equilibrium,
    held_start,
    max_stable_step,
    spring_torques,
)
from sulpes.tasks import CircleTask, solve_joint_trajectory

START = PlantState(theta_link=np.array([-0.8, 1.6]), dtheta_link=np.array([0.5, -0.3]),
                   theta_motor=np.array([-0.5, 1.7]), dtheta_motor=np.array([-0.2, 0.4]))


def energies(plant: SeaPlant, steps: int) -> np.ndarray:
    out = np.empty(steps + 1)
    out[0] = plant.energy()
    zero = np.zeros(2)
    for k in range(steps):
        plant.step(zero)
        out[k + 1] = plant.energy()
    return out


def test_undamped_unforced_arm_conserves_energy(arm):
    from sulpes.model.plant import EndStops

    robot = arm.with_drives(motor_damping=0.0, damping=0.0)
    far = EndStops(arm.position_lower - 10.0, arm.position_upper + 10.0, np.full(2, 5000.0),
                   np.zeros(2))  # never reached: the SEA arm alone
    energy = energies(SeaPlant(robot, START, 1e-4, end_stops=far), 50_000)  # 5 s
    drift = np.max(np.abs(energy - energy[0])) / abs(energy[0])
    assert drift < 1e-6, drift
    assert np.ptp(energy) > 0  # energy is exchanged, not trivially constant
    # With undamped end stops in its range the arm bounces off them and keeps its energy (to
    # RK4's error where a stop engages); with the default, damped ones it loses some.
    bare = EndStops(arm.position_lower, arm.position_upper, np.full(2, 5000.0), np.zeros(2))
    bounced = energies(SeaPlant(robot, START, 1e-4, end_stops=bare), 20_000)  # both stops hit
    assert np.max(np.abs(bounced - bounced[0])) / abs(bounced[0]) < 1e-3      # measured 1.1e-4
    damped = energies(SeaPlant(robot, START, 1e-4), 20_000)
    assert damped[-1] < damped[0] - 0.1 * abs(damped[0])                      # −3.08 → −4.78 J


def test_damped_arm_never_gains_energy(arm):
    energy = energies(SeaPlant(arm, START, 1e-4), 20_000)
    increments = np.diff(energy)
    assert np.max(increments) <= 1e-12 * abs(energy[0])
    assert energy[-1] < energy[0] - 0.1  # and it really dissipates


def test_spring_torque_is_eq3_for_a_joint_and_for_whole_logs():
    """SPEC eq. (3) once (sulpes.model.plant_kernel.spring_torque): the RK4 stage calls it per joint,
    the plant's sensors and the loop's log on arrays, the gains broadcast along a log's rows."""
    from sulpes.model.plant import spring_torque

    assert spring_torque(100.0, 2.0, 0.5, 0.25, 1.0, 3.0) == 21.0  # 100·0.25 + 2·(1 − 3)
    k, b = np.array([100.0, 200.0]), np.array([2.0, 3.0])
    theta_m = np.array([[0.5, 0.0], [0.0, 0.25]])
    theta_l = np.array([[0.25, 0.0], [0.5, 0.0]])
    dtheta_m = np.array([[1.0, 1.0], [0.0, 0.0]])
    dtheta_l = np.array([[3.0, 0.0], [0.0, 2.0]])
    np.testing.assert_array_equal(spring_torque(k, b, theta_m, theta_l, dtheta_m, dtheta_l),
                                  [[21.0, 3.0], [-50.0, 44.0]])


def test_zero_deflection_gives_zero_spring_torque(arm):
    state = PlantState(np.array([0.3, 1.0]), np.array([0.2, -0.1]), np.array([0.3, 1.0]),
                       np.array([0.2, -0.1]))
    plant = SeaPlant(arm, state, 1e-4)
    np.testing.assert_array_equal(plant.spring_torque(), [0.0, 0.0])
    np.testing.assert_array_equal(plant.measure().spring_torque, [0.0, 0.0])
    deflected = PlantState(state.theta_link, state.dtheta_link, state.theta_motor + np.array([0.1, -0.2]),
                           state.dtheta_motor + np.array([1.0, 0.0]))
    np.testing.assert_allclose(SeaPlant(arm, deflected, 1e-4).spring_torque(), [3.0 + 2.0, -6.0])


def test_droop_equilibrium_starts_with_zero_motor_error(arm):
    traj = solve_joint_trajectory(arm, CircleTask(), np.array([0.0, 1e-4]))
    state = droop_equilibrium(arm, traj.reference(0))
    plant = SeaPlant(arm, state, 1e-4)
    # The springs carry the weight ...
    np.testing.assert_allclose(plant.spring_torque(), arm.gravity_torque(traj.theta[0]), atol=1e-12)
    # ... and the admittance reference starts where the motor is: z_1(0) = θ_m − θ_r = 0.
    outer = ImpedanceAdmittance(AdmittanceParams(), 2)
    out = outer.step(plant.measure(), traj.reference(0), 1e-4)
    np.testing.assert_allclose(state.theta_motor - out.theta_r, 0.0, atol=1e-12)
    np.testing.assert_allclose(out.assist_torque, arm.gravity_torque(traj.theta[0]), atol=1e-9)


def test_motor_torque_saturates_at_the_drive_limit(arm):
    plant = SeaPlant(arm, START, 1e-4)
    applied = plant.step(np.array([1000.0, -1000.0]))
    np.testing.assert_array_equal(applied, [200.0, -150.0])


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_non_finite_command_is_refused(arm, bad):
    plant = SeaPlant(arm, START, 1e-4)
    with pytest.raises(NonFiniteCommandError, match=r"not finite"):
        plant.step(np.array([0.0, bad]))


def test_too_large_step_names_the_bound(arm):
    bound = max_stable_step(arm, START.theta_link)
    assert 1e-3 < bound < 1.0
    SeaPlant(arm, START, 0.9 * bound)
    with pytest.raises(TimeStepError, match=r"too large for RK4.*Use plant_dt <= "):
        SeaPlant(arm, START, 1.1 * bound)
    with pytest.raises(TimeStepError, match=r"must be finite and > 0"):
        SeaPlant(arm, START, 0.0)


def test_sensor_noise_is_seeded_and_bounded(arm):
    noise = SensorNoise.case2()

    def readings(seed: int) -> np.ndarray:
        plant = SeaPlant(arm, START, 1e-4, noise=noise, seed=seed)
        return np.array([plant.measure().theta_motor for _ in range(2000)])

    a, b, c = readings(1), readings(1), readings(2)
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, c)
    error = a - START.theta_motor
    assert np.max(np.abs(error)) <= 1e-4
    assert np.std(error) == pytest.approx(1e-4 / 3, rel=0.1)


def test_exact_sensors_report_the_true_state(arm):
    plant = SeaPlant(arm, START, 1e-4)
    m = plant.measure()
    np.testing.assert_array_equal(m.theta_link, START.theta_link)
    np.testing.assert_array_equal(m.dtheta_motor, START.dtheta_motor)


# ----------------------------------------------------------------- mechanical end stops
def test_end_stop_torque_is_one_sided_and_zero_inside_the_range():
    from sulpes.model.plant import end_stop_torque

    k, b = 5000.0, 30.0
    assert end_stop_torque(0.5, 3.0, 0.0, 1.0, k, b) == 0.0           # inside: nothing
    assert end_stop_torque(1.01, 0.0, 0.0, 1.0, k, b) == pytest.approx(-50.0)
    assert end_stop_torque(1.01, 1.0, 0.0, 1.0, k, b) == pytest.approx(-80.0)   # damped
    assert end_stop_torque(1.01, -10.0, 0.0, 1.0, k, b) == 0.0        # never pulls the link in
    assert end_stop_torque(-0.01, 0.0, 0.0, 1.0, k, b) == pytest.approx(50.0)
    assert end_stop_torque(-0.01, 10.0, 0.0, 1.0, k, b) == 0.0
    assert end_stop_torque(40.0, 1.0, -np.inf, np.inf, k, b) == 0.0   # continuous joint


def test_end_stop_parameters_are_checked(arm):
    from sulpes.errors import ConfigError
    from sulpes.model.plant import END_STOP_DAMPING, END_STOP_STIFFNESS, EndStops

    stops = EndStops.for_robot(arm)
    np.testing.assert_array_equal(stops.lower, arm.position_lower)
    np.testing.assert_array_equal(stops.stiffness, [END_STOP_STIFFNESS] * 2)
    np.testing.assert_array_equal(stops.damping, [END_STOP_DAMPING] * 2)
    # The drive's full torque plus the arm's weight presses a stop in by less than I4's margin.
    assert np.all(stops.compliance(arm.torque_limit + 9.4) < 0.05)
    with pytest.raises(ConfigError, match="end_stop_stiffness"):
        EndStops(stops.lower, stops.upper, np.array([0.0, 1.0]), stops.damping)
    with pytest.raises(ConfigError, match="end_stop_damping"):
        EndStops(stops.lower, stops.upper, stops.stiffness, np.array([np.nan, 1.0]))
    with pytest.raises(ConfigError, match="end_stop_lower"):
        EndStops(stops.upper, stops.lower, stops.stiffness, stops.damping)


class _Limp:
    """An unassisted arm: no motor torque, whatever it measures."""

    @staticmethod
    def make():
        from sulpes.controllers.base import Controller
        from sulpes.signals import Command

        class Limp(Controller):
            name = "limp"

            def reset(self) -> None:
                pass

            def step(self, measurement, reference, dt):
                return Command(np.zeros(len(measurement.theta_link)))

        return Limp()


def test_an_unassisted_arm_falls_against_its_end_stop_and_stays_within_its_compliance(arm):
    """The shoulder's range ends at −0.5 rad here (a sidecar's narrower limit): the limp arm
    falls from the horizontal, the stop catches it within the range plus the stop's compliance;
    without the stop (the same arm with its range 3 rad wider) it falls 0.9 rad past −0.5."""
    import dataclasses

    from sulpes.model.plant import EndStops
    from sulpes.sim.loop import simulate

    low = np.array([-0.5, 0.0])
    narrow = dataclasses.replace(arm, position_lower=low)
    wide = dataclasses.replace(arm, position_lower=low - 3.0,
                               position_upper=arm.position_upper + 3.0)
    trajectory = solve_joint_trajectory(arm, CircleTask(), 1e-4 * np.arange(20_001))
    start = PlantState(np.array([0.0, 0.5]), np.zeros(2), np.array([0.0, 0.5]), np.zeros(2))
    beyond = {}
    for name, robot in (("stop", narrow), ("none", wide)):
        r = simulate(robot, _Limp.make(), duration=2.0, initial_state=start,
                     trajectory=trajectory)
        beyond[name] = np.max(np.maximum(low - r.theta_link, r.theta_link - arm.position_upper),
                              axis=0)
        if name == "stop":
            final = np.maximum(low - r.theta_link[-1], r.theta_link[-1] - arm.position_upper)
    stops = EndStops.for_robot(narrow)
    bound = stops.compliance(arm.torque_limit + np.abs(arm.gravity_torque(np.zeros(2))))
    assert 0.0 < beyond["stop"][0] <= bound[0]           # it did hit the stop, and held there
    assert beyond["stop"][0] < 0.05                       # inside invariant I4's margin
    assert final[0] <= 2 * stops.compliance(arm.gravity_torque(low))[0] + 1e-3
    assert beyond["none"][0] > 0.5                         # what the stop prevented


def test_the_held_start_is_at_rest_and_in_balance(arm):
    """The held start (a start-up with the arm away from the task): the links and motors
    still, each spring carrying the weight less the patient's pull, so eqs. (1)-(3) give no
    acceleration; the droop equilibrium offset by the same 1 rad is out of balance."""
    trajectory = solve_joint_trajectory(arm, CircleTask(), np.linspace(0.0, 0.01, 101))
    first = trajectory.reference(0)
    theta = np.asarray(first.theta) + np.array([1.0, 0.0])
    pull = np.array([1.5, -0.3])
    start = held_start(arm, theta, pull)
    assert np.array_equal(start.theta_link, theta)
    assert not np.any(start.dtheta_link) and not np.any(start.dtheta_motor)
    tau_s = spring_torques(arm.spring_stiffness, arm.spring_damping, start.theta_motor,
                           start.theta_link, start.dtheta_motor, start.dtheta_link)
    link = arm.forward_dynamics(theta, np.zeros(2), tau_s + pull)
    assert np.max(np.abs(link)) < 1e-9
    droop = droop_equilibrium(arm, first, offset=np.array([1.0, 0.0]))
    tau_s = spring_torques(arm.spring_stiffness, arm.spring_damping, droop.theta_motor,
                           droop.theta_link, droop.dtheta_motor, droop.dtheta_link)
    assert np.max(np.abs(arm.forward_dynamics(droop.theta_link, droop.dtheta_link, tau_s))) > 50


def test_the_held_start_names_a_wrong_posture_or_pull(arm):
    from sulpes.errors import ConfigError

    for theta, pull in (([0.1], 0.0), ([0.1, 0.2], [1.0, 2.0, 3.0]), ([0.1, np.nan], 0.0)):
        with pytest.raises(ConfigError, match="held start"):
            held_start(arm, np.array(theta), np.array(pull))
