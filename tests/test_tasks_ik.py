"""Joint references for every task kind: planar arms, 3D tasks with a null-space posture."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from sulpes.errors import ConfigError, WorkspaceError
from sulpes.model.robot import load_robot
from sulpes.tasks import (
    CircleTask,
    FigureEightTask,
    ReachTask,
    SampledPathTask,
    arm_plane,
    solve_joint_trajectory,
)

ROOT = Path(__file__).resolve().parents[1]

PANDA_SIDECAR = """
[end_effector]
frame = "panda_hand"
offset = [0.0, 0.0, 0.1]

[locked]
{locked}
panda_finger_joint1 = 0.02
panda_finger_joint2 = 0.02
""" + "".join(f"""
[joints.panda_joint{j}]
motor_inertia = 1.0
motor_damping = 0.5
stiffness = 30.0
damping = 2.0
torque_limit = 87.0
""" for j in range(1, 8))


def panda(tmp_path: Path, locked: dict[str, float]):
    from sulpes.model.resources import example_robot_data_urdf

    text = PANDA_SIDECAR.format(locked="\n".join(f"{k} = {v}" for k, v in locked.items()))
    for name in locked:  # a locked joint has no drive
        j = name[-1]
        text = text.replace(f"""
[joints.panda_joint{j}]
motor_inertia = 1.0
motor_damping = 0.5
stiffness = 30.0
damping = 2.0
torque_limit = 87.0
""", "")
    sidecar = tmp_path / "panda.sea.toml"
    sidecar.write_text(text)
    return load_robot(example_robot_data_urdf("panda"), sea=sidecar)


def check_trajectory(robot, task, traj, fk_tolerance=1e-10):
    """FK of θ_d lies on the task; θ̇_d, θ̈_d are the derivatives of θ_d (away from jerk jumps)."""
    h = traj.t[1] - traj.t[0]
    hand = np.array([robot.end_effector_position(q) for q in traj.theta[::7]])
    assert np.max(np.linalg.norm(hand - task.position(traj.t[::7]), axis=1)) < fk_tolerance
    keep = np.ones(len(traj.t) - 2, dtype=bool)
    breaks = task.breakpoints(traj.t[0], traj.t[-1])
    if len(breaks):
        keep = np.min(np.abs(traj.t[1:-1, None] - breaks[None, :]), axis=1) > 2 * h
    fd_velocity = (traj.theta[2:] - traj.theta[:-2]) / (2 * h)
    fd_acceleration = (traj.dtheta[2:] - traj.dtheta[:-2]) / (2 * h)
    assert np.max(np.abs(fd_velocity - traj.dtheta[1:-1])[keep]) < 1e-6
    assert np.max(np.abs(fd_acceleration - traj.ddtheta[1:-1])[keep]) < 1e-5
    assert np.max(np.abs(traj.dtheta)) > 0.05  # the test sees real motion


def rest_path(duration: float = 2.0, count: int = 41):
    t = np.linspace(0.0, duration, count)
    s = t / duration
    phi = 2 * np.pi * s**3 * (10 - 15 * s + 6 * s**2)
    return t, np.column_stack([0.38 + 0.1 * np.sin(phi), 0 * t, -0.05 + 0.08 * np.sin(0.5 * phi)])


PLANAR_TASKS = {
    "figure_eight": FigureEightTask(period=4.0),
    "reach": ReachTask(move_time=0.8, dwell_start=0.2, dwell_goal=0.3),
    "path": SampledPathTask.from_arrays(*rest_path()),
}


@pytest.mark.parametrize("name", PLANAR_TASKS)
def test_two_joint_arm_tracks_planar_tasks(arm, name):
    task = PLANAR_TASKS[name]
    traj = solve_joint_trajectory(arm, task, np.arange(0.0, 2.5, 1e-4))
    check_trajectory(arm, task, traj)
    exact = solve_joint_trajectory(arm, task, np.arange(0.0, 2.5, 1e-4), knot_spacing=0.0)
    np.testing.assert_allclose(traj.theta, exact.theta, rtol=0, atol=1e-12)
    np.testing.assert_allclose(traj.ddtheta, exact.ddtheta, rtol=0, atol=1e-6)


def test_planar_arm_plane_is_found(arm):
    normal, offset = arm_plane(arm)
    np.testing.assert_allclose(normal, [0, -1, 0], atol=1e-12)
    assert offset == 0.0


def test_tilted_task_on_a_planar_arm_names_the_plane_and_its_offset(arm):
    task = FigureEightTask(axis_u=(1.0, 0.0, 0.0), axis_v=(0.0, 0.6, 0.8), period=4.0)
    with pytest.raises(WorkspaceError, match=r"leaves the arm's plane of motion.*normal "
                       r"n = \[0\.0, -1\.0, 0\.0\] and offset d = 0\.000000000 m.*tilted 36\.9°"
                       r".*first point off the arm's plane is at t = 0\.0001 s") as info:
        solve_joint_trajectory(arm, task, np.arange(0.0, 1.0, 1e-4))
    assert info.value.time == pytest.approx(1e-4)
    # the reach of a planar arm is not the problem, so the message does not blame it
    assert "reaches about" not in str(info.value)


def test_offset_task_on_a_planar_arm(arm):
    reach = ReachTask(start=(0.3, 0.02, 0.0), goal=(0.45, 0.02, 0.1))
    with pytest.raises(WorkspaceError, match=r"parallel to it at offset -0\.020000000 m, "
                       r"0\.020000 m away.*t = 0\.0000 s"):
        solve_joint_trajectory(arm, reach, np.arange(0.0, 1.0, 1e-2))


def test_reach_out_of_range_names_the_reach(arm):
    task = ReachTask(start=(0.3, 0.0, 0.0), goal=(0.7, 0.0, 0.0), move_time=1.0,
                     dwell_start=0.0)
    with pytest.raises(WorkspaceError, match=r"cannot be reached.*reaches about 0\.\d+–0\.6\d\d m"
                       ) as info:
        solve_joint_trajectory(arm, task, np.arange(0.0, 2.0, 1e-3))
    distance = np.linalg.norm(np.array(info.value.point)[[0, 2]])
    assert 0.6 <= distance < 0.601  # the first point beyond the reach


def test_three_joint_planar_arm_tracks_a_figure_eight():
    arm3 = load_robot(ROOT / "urdf" / "sulpes_arm_3dof.urdf")
    task = FigureEightTask(center=(0.38, 0.0, -0.05), width=0.2, height=0.1, period=4.0)
    traj = solve_joint_trajectory(arm3, task, np.arange(0.0, 1.0, 1e-4),
                                  posture=np.array([-0.25, 1.35, 0.0]))
    check_trajectory(arm3, task, traj)


@pytest.fixture(scope="module")
def panda4(tmp_path_factory):
    return panda(tmp_path_factory.mktemp("panda4"),
                 {"panda_joint3": 0.0, "panda_joint5": 0.0, "panda_joint7": 0.785})


def test_panda_is_not_planar_and_tracks_a_tilted_circle(panda4):
    assert panda4.nq == 4 and arm_plane(panda4) is None
    task = CircleTask.in_plane(center=(0.5, 0.0, 0.45), normal=(1.0, 0.5, 1.0), radius=0.1,
                               period=4.0)
    traj = solve_joint_trajectory(panda4, task, np.arange(0.0, 1.0, 1e-4))
    check_trajectory(panda4, task, traj)
    # the redundancy is resolved by the posture: its gradient has no part in the null space
    mid = 0.5 * (panda4.position_lower + panda4.position_upper)
    for q in traj.theta[::1000]:
        jac = panda4.end_effector_jacobian(q)
        null = np.eye(4) - np.linalg.pinv(jac) @ jac
        assert np.linalg.norm(null @ (q - mid)) < 1e-9


def test_panda_minimum_jerk_reach(panda4):
    task = ReachTask(start=(0.45, -0.15, 0.35), goal=(0.55, 0.15, 0.55), move_time=0.6,
                     dwell_start=0.1, dwell_goal=0.1)
    traj = solve_joint_trajectory(panda4, task, np.arange(0.0, 1.4, 1e-4))
    check_trajectory(panda4, task, traj)


def test_more_redundant_joints_use_the_null_space_projector(tmp_path):
    robot = panda(tmp_path, {"panda_joint7": 0.785})  # six joints, three redundant
    weights = np.array([1.0, 2.0, 1.0, 1.0, 0.5, 1.0])
    task = CircleTask.in_plane(center=(0.45, 0.1, 0.4), normal=(0.0, 0.4, 1.0), radius=0.08,
                               period=3.0)
    traj = solve_joint_trajectory(robot, task, np.arange(0.0, 0.5, 1e-4),
                                  posture_weights=weights)
    check_trajectory(robot, task, traj)
    mid = 0.5 * (robot.position_lower + robot.position_upper)
    for q in traj.theta[::1000]:
        jac = robot.end_effector_jacobian(q)
        null = np.eye(6) - np.linalg.pinv(jac) @ jac
        assert np.linalg.norm(null @ (weights * (q - mid))) < 1e-9


def test_two_joints_that_are_not_planar_are_refused(tmp_path):
    robot = panda(tmp_path, {f"panda_joint{j}": v for j, v in
                             ((3, 0.0), (4, -1.5), (5, 0.0), (6, 1.8), (7, 0.785))})
    assert robot.nq == 2
    with pytest.raises(ConfigError, match=r"does not move in a plane.*three or more"):
        solve_joint_trajectory(robot, CircleTask(), np.arange(0.0, 0.1, 1e-2))


def test_panda_out_of_reach_names_the_3d_reach(panda4):
    task = CircleTask.in_plane(center=(1.2, 0.0, 0.5), normal=(1.0, 0.0, 0.0), radius=0.1)
    with pytest.raises(WorkspaceError, match=r"t = 0\.0000 s.*cannot be reached.*reaches about "
                       r"\d\.\d+–\d\.\d+ m from its first joint in 3D") as info:
        solve_joint_trajectory(panda4, task, np.arange(0.0, 0.1, 1e-2))
    assert info.value.reach[1] < 1.0  # the Panda's reach, less than the circle's 1.2 m


def test_a_continuous_joint_has_no_limits_to_sample(arm_text, write_urdf, arm):
    text = arm_text.replace('<joint name="shoulder" type="revolute">',
                            '<joint name="shoulder" type="continuous">', 1)
    robot = load_robot(write_urdf(text))
    assert np.isinf(robot.position_lower[0]) and np.isinf(robot.position_upper[0])
    task = CircleTask()
    times = np.arange(0.0, 1.0, 1e-4)
    traj = solve_joint_trajectory(robot, task, times)
    check_trajectory(robot, task, traj)
    np.testing.assert_allclose(traj.theta, solve_joint_trajectory(arm, task, times).theta,
                               atol=1e-9)  # the same elbow-down branch as the limited arm


@pytest.mark.parametrize("joints", ["arm3", "panda4", "panda6"])
def test_the_posture_rows_are_the_exact_gradient(joints, panda4, tmp_path):
    """A's posture rows (the kinematic Hessian's ∂g/∂q) agree with central differences of g,
    which converge to them as h² (cross product, cofactors and null-space projector)."""
    from sulpes.tasks.ik import _TaskIk
    from sulpes.tasks.kinds import plane_axes

    if joints == "arm3":
        robot = load_robot(ROOT / "urdf" / "sulpes_arm_3dof.urdf")
        rows = np.array(plane_axes(arm_plane(robot)[0]))
    else:
        robot = panda4 if joints == "panda4" else panda(tmp_path, {"panda_joint7": 0.785})
        rows = np.eye(3)
    rng = np.random.default_rng(3)
    solver = _TaskIk(robot, rows, 1e-12, 50, None, rng.uniform(0.5, 2.0, robot.nq))
    m = len(rows)
    for _ in range(5):
        q = rng.uniform(-1.0, 1.0, robot.nq)
        a = solver.jacobian(q).copy()
        np.testing.assert_allclose(a[:m], rows @ robot.end_effector_jacobian(q), atol=1e-14)
        scale = np.max(np.abs(a[m:]))
        errors = [np.max(np.abs(a[m:] - solver._posture_gradient_fd(q, h))) / scale
                  for h in (1e-3, 1e-4)]
        assert errors[1] < 1e-6 and errors[1] < 0.02 * errors[0]  # h²: 100× smaller


def test_a_repeating_task_is_solved_for_one_cycle_and_repeated(arm, monkeypatch):
    import sulpes.tasks.ik as ik

    task = CircleTask(period=0.5)
    times = 1e-3 * np.arange(1301)             # 1.3 s: two cycles and part of a third
    tiled = solve_joint_trajectory(arm, task, times, cache=False)
    per = 500
    assert np.array_equal(tiled.theta[per:2 * per], tiled.theta[:per])   # repeated exactly
    assert np.array_equal(tiled.ddtheta[2 * per:], tiled.ddtheta[:len(times) - 2 * per])
    monkeypatch.setattr(ik, "_samples_per_cycle", lambda *args: 0)
    solved = solve_joint_trajectory(arm, task, times, cache=False)
    assert not np.array_equal(solved.theta[per:2 * per], solved.theta[:per])
    # the same IK at the same task points: a continued solve agrees to the IK's resolution
    for key, tolerance in (("theta", 1e-12), ("dtheta", 1e-10), ("ddtheta", 1e-7)):
        np.testing.assert_allclose(getattr(tiled, key), getattr(solved, key), rtol=0,
                                   atol=tolerance)


def test_only_a_repeating_task_on_a_grid_of_its_cycle_is_repeated(arm):
    from sulpes.tasks.ik import _samples_per_cycle

    times = 1e-3 * np.arange(1301)
    assert _samples_per_cycle(CircleTask(period=0.5), times, True) == 500
    later = 1e-4 * np.arange(49_999, 70_001)  # a plant grid far from 0: its steps round apart
    assert _samples_per_cycle(CircleTask(period=0.5), later, True) == 5000
    assert _samples_per_cycle(CircleTask(period=0.5004), times, True) == 0  # not whole steps
    assert _samples_per_cycle(CircleTask(period=2.0), times, True) == 0     # under a cycle
    assert _samples_per_cycle(CircleTask(period=0.5), times - 0.1, True) == 0  # from t < 0
    assert _samples_per_cycle(CircleTask(period=0.5), times, False) == 0    # not uniform
    path = SampledPathTask.from_arrays(np.linspace(0.0, 0.5, 6),
                                       np.tile([0.35, 0.0, 0.0], (6, 1)))
    assert _samples_per_cycle(path, times, True) == 0                        # does not repeat
