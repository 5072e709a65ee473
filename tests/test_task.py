"""The circle and its joint-space reference."""

from __future__ import annotations

import numpy as np
import pytest

from sulpes.errors import ConfigError, SingularityError, WorkspaceError
from sulpes.tasks import CircleTask, solve_joint_trajectory


def spec_ik(p: np.ndarray, l1: float = 0.3, l2: float = 0.3) -> np.ndarray:
    """SPEC §2's closed-form elbow-down IK in the arm's (x, z) plane."""
    x, y = p[:, 0], p[:, 2]
    c2 = (x**2 + y**2 - l1**2 - l2**2) / (2 * l1 * l2)
    t2 = np.arctan2(np.sqrt(1 - c2**2), c2)
    t1 = np.arctan2(y, x) - np.arctan2(l2 * np.sin(t2), l1 + l2 * np.cos(t2))
    return np.column_stack([t1, t2])


def test_circle_defaults_and_derivatives():
    task = CircleTask()
    np.testing.assert_allclose(task.position(0.0), [0.5, 0, 0])
    np.testing.assert_allclose(task.position(1.25), [0.35, 0, 0.15], atol=1e-15)  # CCW: up first
    t, eps = np.linspace(0, 5, 11), 1e-6
    np.testing.assert_allclose(task.velocity(t), (task.position(t + eps) - task.position(t - eps)) / (2 * eps), atol=1e-8)
    np.testing.assert_allclose(task.acceleration(t), (task.velocity(t + eps) - task.velocity(t - eps)) / (2 * eps), atol=1e-7)
    assert np.allclose(CircleTask(counter_clockwise=False).position(1.25), [0.35, 0, -0.15])


def test_forward_kinematics_of_the_reference_lies_on_the_circle(arm):
    task = CircleTask()
    times = np.arange(0.0, 5.0, 1e-3)
    traj = solve_joint_trajectory(arm, task, times)
    hand = np.array([arm.end_effector_position(q) for q in traj.theta])
    assert np.max(np.linalg.norm(hand - task.position(times), axis=1)) < 1e-9
    np.testing.assert_allclose(traj.theta, spec_ik(task.position(times)), atol=1e-9)
    # SPEC §2: θ1 ∈ [−1.52, −0.44], θ2 ∈ [1.17, 2.46] over the circle.
    np.testing.assert_allclose(traj.theta.min(axis=0), [-1.52, 1.17], atol=0.01)
    np.testing.assert_allclose(traj.theta.max(axis=0), [-0.44, 2.46], atol=0.01)


def test_velocity_and_acceleration_match_finite_differences(arm):
    task = CircleTask()
    h = 1e-4
    times = np.arange(0.0, 5.0, h)
    traj = solve_joint_trajectory(arm, task, times)
    fd_velocity = (traj.theta[2:] - traj.theta[:-2]) / (2 * h)
    fd_acceleration = (traj.dtheta[2:] - traj.dtheta[:-2]) / (2 * h)
    assert np.max(np.abs(fd_velocity - traj.dtheta[1:-1])) < 1e-6
    assert np.max(np.abs(fd_acceleration - traj.ddtheta[1:-1])) < 1e-5
    assert np.max(np.abs(traj.dtheta)) > 0.5  # the test sees real motion


def test_midpoints_are_the_reference_at_half_steps(arm):
    task = CircleTask()
    h = 1e-3
    coarse = solve_joint_trajectory(arm, task, np.arange(0.0, 1.0, h))
    fine = solve_joint_trajectory(arm, task, np.arange(0.0, 1.0 - h / 2, h / 2))
    theta_mid, dtheta_mid = coarse.midpoints()
    np.testing.assert_allclose(theta_mid, fine.theta[1::2], atol=1e-11)
    np.testing.assert_allclose(dtheta_mid, fine.dtheta[1::2], atol=1e-9)


def test_out_of_reach_circle_names_time_point_and_reach(arm):
    # Starts at 0.3 m from the shoulder and goes out to 0.7 m > 0.6 m.
    task = CircleTask(center=(0.5, 0.0, 0.0), radius=0.2, start_angle=np.pi)
    with pytest.raises(WorkspaceError, match=r"t = \d+\.\d+ s.*cannot be reached.*reaches about") as info:
        solve_joint_trajectory(arm, task, np.arange(0.0, 5.0, 1e-2))
    assert 0 < info.value.time < 5.0
    assert info.value.reach is not None and info.value.reach[1] == pytest.approx(0.6, abs=0.01)
    distance = np.linalg.norm(np.array(info.value.point)[[0, 2]])
    assert 0.6 < distance < 0.61  # the first point beyond the reach, not a later one


def test_singularity_is_reported(arm):
    task = CircleTask(center=(0.45, 0.0, 0.0), radius=0.1495)  # passes 0.5995 m from the shoulder
    with pytest.raises(SingularityError, match=r"singularity at t = 0\.0000 s"):
        solve_joint_trajectory(arm, task, np.arange(0.0, 1.0, 1e-2), singular_tolerance=0.02)


def test_circle_outside_the_arm_plane_is_rejected(arm):
    task = CircleTask(center=(0.35, 0.0, 0.0), axis_u=(1, 0, 0), axis_v=(0, 1, 0))
    with pytest.raises(WorkspaceError):
        solve_joint_trajectory(arm, task, np.arange(0.0, 1.0, 1e-2))


def test_shifted_plane_is_out_of_plane(arm):
    task = CircleTask(center=(0.35, 0.1, 0.0))  # arm plane is y = 0
    with pytest.raises(WorkspaceError, match=r"leaves the arm.s plane of motion.*offset d = 0\.000000000 m.*0\.100000 m away"):
        solve_joint_trajectory(arm, task, np.arange(0.0, 1.0, 1e-2))


@pytest.mark.parametrize(("kwargs", "key"), [
    ({"radius": 0.0}, "task.radius"), ({"period": float("nan")}, "task.period"),
    ({"axis_v": (1, 0, 0)}, "task.axis_u/axis_v"), ({"center": (0, 0)}, "task.center"),
])
def test_bad_circle_parameters(kwargs, key):
    with pytest.raises(ConfigError, match=key.replace("/", ".")):
        CircleTask(**kwargs)


def test_knot_interpolation_equals_solving_every_sample(arm):
    task = CircleTask()
    times = np.arange(0.0, 1.0, 1e-4)
    fast = solve_joint_trajectory(arm, task, times)
    exact = solve_joint_trajectory(arm, task, times, knot_spacing=0.0)
    np.testing.assert_allclose(fast.theta, exact.theta, rtol=0, atol=1e-13)
    np.testing.assert_allclose(fast.dtheta, exact.dtheta, rtol=0, atol=1e-10)
    np.testing.assert_allclose(fast.ddtheta, exact.ddtheta, rtol=0, atol=1e-7)


def test_out_of_reach_on_a_fine_grid_names_the_first_sample(arm):
    task = CircleTask(center=(0.5, 0.0, 0.0), radius=0.2, start_angle=np.pi)
    times = np.arange(0.0, 5.0, 1e-4)
    with pytest.raises(WorkspaceError) as fine:
        solve_joint_trajectory(arm, task, times)
    with pytest.raises(WorkspaceError) as exact:
        solve_joint_trajectory(arm, task, times, knot_spacing=0.0)
    assert fine.value.time == exact.value.time
