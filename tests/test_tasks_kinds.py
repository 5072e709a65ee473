"""The task kinds: derivatives, shapes, geometry, CSV input, bad input, serialisation."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

from sulpes.errors import ConfigError
from sulpes.tasks import (
    TASK_KINDS,
    CircleTask,
    FigureEightTask,
    ReachTask,
    SampledPathTask,
    Task,
    plane_axes,
    read_path_csv,
)


def _ellipse_samples(count: int = 60, duration: float = 3.0):
    t = np.linspace(0.0, duration, count)
    s = t / duration
    phi = 2 * np.pi * s**3 * (10 - 15 * s + 6 * s**2)  # starts and ends at rest
    points = np.column_stack([0.35 + 0.12 * np.sin(phi), np.zeros(count),
                              0.05 * (1 - np.cos(phi))])
    return t, points


TASKS = {
    "circle": CircleTask(),
    "tilted_circle": CircleTask.in_plane(center=(0.5, 0.0, 0.45), normal=(1.0, 0.5, 1.0),
                                         radius=0.1, period=4.0),
    "figure_eight": FigureEightTask(),
    "figure_eight_cw": FigureEightTask(counter_clockwise=False, start_angle=0.3),
    "reach": ReachTask(),
    "reach_no_dwell": ReachTask(dwell_start=0.0, dwell_goal=0.0),
    "path": SampledPathTask.from_arrays(*_ellipse_samples()),
}


@pytest.mark.parametrize("name", TASKS)
def test_derivatives_match_finite_differences(name):
    task = TASKS[name]
    assert isinstance(task, Task)
    t = np.linspace(-0.3, 2.5 * task.cycle, 997)
    breaks = task.breakpoints(-1.0, 3 * task.cycle)
    if len(breaks):  # the jerk jumps there, so central differences of Ṗ_d straddle a kink
        t = t[np.min(np.abs(t[:, None] - breaks[None, :]), axis=1) > 1e-5]
    eps = 1e-6
    fd_v = (task.position(t + eps) - task.position(t - eps)) / (2 * eps)
    fd_a = (task.velocity(t + eps) - task.velocity(t - eps)) / (2 * eps)
    scale_v = max(np.abs(task.velocity(t)).max(), 1e-3)
    scale_a = max(np.abs(task.acceleration(t)).max(), 1e-3)
    assert np.abs(task.velocity(t)).max() > 0.01  # the task moves
    np.testing.assert_allclose(task.velocity(t), fd_v, atol=1e-7 * scale_v + 1e-8)
    np.testing.assert_allclose(task.acceleration(t), fd_a, atol=1e-6 * scale_a + 1e-7)


@pytest.mark.parametrize("name", TASKS)
def test_vectorised_shapes_and_continuity(name):
    task = TASKS[name]
    assert task.position(0.7).shape == (3,)
    assert task.velocity(np.array([0.1, 0.2])).shape == (2, 3)
    t = np.linspace(0, 2 * task.cycle, 4001)
    np.testing.assert_allclose(task.position(t)[1234], task.position(t[1234]), rtol=0, atol=0)
    # C²: acceleration has no jumps (steps between neighbours shrink with the spacing)
    acc = task.acceleration(t)
    assert np.max(np.abs(np.diff(acc, axis=0))) < 0.05 * max(np.abs(acc).max(), 1e-9) + 1e-9
    plane = task.plane
    np.testing.assert_allclose(plane @ plane.T, np.eye(2), atol=1e-12)
    if task.planar:  # every point lies in the named plane
        off = (task.position(t) - task.origin) @ task.normal
        assert np.max(np.abs(off)) < 1e-12


@pytest.mark.parametrize("name", TASKS)
def test_tasks_are_serialisable(name):
    task = TASKS[name]
    description = dataclasses.asdict(task)
    assert description["kind"] == task.kind and TASK_KINDS[task.kind] is type(task)
    json.dumps(description)
    rebuilt = type(task)(**{k: v for k, v in description.items() if k != "kind"})
    np.testing.assert_array_equal(rebuilt.position(np.linspace(0, 3, 7)),
                                  task.position(np.linspace(0, 3, 7)))


def test_circle_from_normal_is_the_default_circle():
    default = CircleTask()
    same = CircleTask.in_plane(center=(0.35, 0.0, 0.0), normal=(0.0, -1.0, 0.0), radius=0.15)
    assert (same.axis_u, same.axis_v) == (default.axis_u, default.axis_v)
    t = np.linspace(0, 5, 50)
    np.testing.assert_array_equal(same.position(t), default.position(t))
    u, v = plane_axes((0.0, 0.0, 2.0))
    np.testing.assert_allclose(np.cross(u, v), [0, 0, 1])
    tilted = TASKS["tilted_circle"]
    np.testing.assert_allclose(tilted.normal, np.array([1.0, 0.5, 1.0]) / 1.5)
    radii = np.linalg.norm(tilted.samples() - np.asarray(tilted.center), axis=1)
    np.testing.assert_allclose(radii, 0.1)


def test_figure_eight_geometry():
    task = FigureEightTask(center=(0.3, 0.0, 0.1), width=0.2, height=0.1, period=4.0)
    np.testing.assert_allclose(task.position([0.0, 2.0, 4.0]), [[0.3, 0, 0.1]] * 3, atol=1e-15)
    points = task.samples(4001)
    np.testing.assert_allclose(np.ptp(points, axis=0), [0.2, 0.0, 0.1], atol=1e-6)


def test_reach_dwells_and_moves_with_minimum_jerk():
    task = ReachTask(start=(0.3, 0.0, 0.0), goal=(0.5, 0.0, 0.1), move_time=1.0,
                     dwell_start=0.5, dwell_goal=0.25)
    assert task.cycle == 2.75
    np.testing.assert_allclose(task.position([-1.0, 0.0, 0.4]), [task.start] * 3)
    np.testing.assert_allclose(task.position([1.5, 1.7]), [task.goal] * 2)
    np.testing.assert_allclose(task.position(1.0), [0.4, 0.0, 0.05])  # halfway, by symmetry
    np.testing.assert_allclose(task.position(2.75 + 1.0), [0.4, 0.0, 0.05])  # repeats
    for t in (0.5, 1.5, 1.75, 2.75):  # at rest where each movement starts and ends
        np.testing.assert_allclose(task.velocity(t), 0.0, atol=1e-12)
        np.testing.assert_allclose(task.acceleration(t), 0.0, atol=1e-9)
    # peak speed of a minimum-jerk move: 1.875 · distance / T
    speeds = np.linalg.norm(task.velocity(np.linspace(0.5, 1.5, 10001)), axis=1)
    assert speeds.max() == pytest.approx(1.875 * np.hypot(0.2, 0.1), rel=1e-6)
    np.testing.assert_allclose(task.breakpoints(0.0, 3.0), [0.5, 1.5, 1.75, 2.75])


def test_sampled_path_passes_through_samples_and_rests_at_the_ends():
    t, points = _ellipse_samples()
    task = SampledPathTask.from_arrays(t, points)
    np.testing.assert_allclose(task.position(t), points, atol=1e-15)
    np.testing.assert_allclose(task.velocity([t[0], t[-1], t[-1] + 1]), 0.0, atol=1e-14)
    np.testing.assert_allclose(task.acceleration([t[0], t[-1]]), 0.0, atol=1e-12)  # C² rests
    np.testing.assert_allclose(task.position(t[-1] + 5), points[-1])
    # C² across the spline's knots: left and right limits of the acceleration agree
    eps = 1e-9
    left, right = task.acceleration(t[1:-1] - eps), task.acceleration(t[1:-1] + eps)
    np.testing.assert_allclose(left, right, atol=1e-6)
    # the resampled path is close to the curve it samples (smooth resampling)
    fine = np.linspace(0, 3, 301)
    s = fine / 3
    phi = 2 * np.pi * s**3 * (10 - 15 * s + 6 * s**2)
    exact = np.column_stack([0.35 + 0.12 * np.sin(phi), 0 * fine, 0.05 * (1 - np.cos(phi))])
    assert np.abs(task.position(fine) - exact).max() < 1e-4


def test_path_csv_round_trip_and_errors(tmp_path):
    t, points = _ellipse_samples(20)
    csv = tmp_path / "hand.csv"
    csv.write_text("# recorded hand path\nt,x,y,z\n" + "\n".join(
        f"{float(a)!r},{p[0]!r},{p[1]!r},{p[2]!r}" for a, p in zip(t, points.tolist(), strict=True)) + "\n")
    times, read = read_path_csv(csv)
    np.testing.assert_array_equal(times, t)
    np.testing.assert_array_equal(read, points)
    task = SampledPathTask(csv=str(csv))
    assert dataclasses.asdict(task)["csv"] == str(csv) and dataclasses.asdict(task)["points"] == ()
    np.testing.assert_array_equal(task.position(t), SampledPathTask.from_arrays(t, points).position(t))

    bad = tmp_path / "bad.csv"
    bad.write_text("t,x,y,z\n0,0.3,0,0\n0.1,0.3,zero,0\n")
    with pytest.raises(ConfigError, match=r"bad\.csv:3: must be four numbers"):
        SampledPathTask(csv=str(bad))
    bad.write_text("0,0.3,0,0\n0.1,0.3,0\n")
    with pytest.raises(ConfigError, match=r"bad\.csv:2: must have four columns"):
        SampledPathTask(csv=str(bad))
    bad.write_text("0,0.3,0,0\n0.2,0.3,0,0\n0.1,0.3,0,0\n")
    with pytest.raises(ConfigError, match=r"sample times must increase strictly \(sample 3"):
        SampledPathTask(csv=str(bad))
    bad.write_text("0,0.3,0,nan\n1,0.3,0,0\n")
    with pytest.raises(ConfigError, match=r"bad\.csv:1: must be finite"):
        SampledPathTask(csv=str(bad))
    with pytest.raises(ConfigError, match=r"missing\.csv.*cannot be read"):
        SampledPathTask(csv=str(tmp_path / "missing.csv"))


@pytest.mark.parametrize(("build", "key"), [
    (lambda: ReachTask(goal=ReachTask().start), "task.goal"),
    (lambda: ReachTask(move_time=0.0), "task.move_time"),
    (lambda: ReachTask(dwell_goal=-1.0), "task.dwell_goal"),
    (lambda: ReachTask(start=(0.0, 0.0)), "task.start"),
    (lambda: FigureEightTask(width=float("inf")), "task.width"),
    (lambda: FigureEightTask(axis_v=(1.0, 0.0, 0.0)), "task.axis_u/axis_v"),
    (lambda: CircleTask.in_plane(center=(0, 0, 0), normal=(0, 0, 0), radius=0.1), "task.normal"),
    (lambda: CircleTask.in_plane(center=(0, 0, 0), normal=(0, 0, 1), radius=0.1,
                                 axis_u=(0, 0, 1)), "task.axis_u"),
    (lambda: SampledPathTask(), "task"),
    (lambda: SampledPathTask(times=(0.0, 1.0), points=((0, 0, 0),)), "task.points"),
    (lambda: SampledPathTask(times=(0.0,), points=((0, 0, 0),)), "task.times"),
    (lambda: SampledPathTask(times=(0.0, 1.0), points=((0, 0, 0), (0, 0, 1)), csv="x.csv"),
     "task.csv"),
])
def test_bad_task_parameters(build, key):
    with pytest.raises(ConfigError) as info:
        build()
    assert info.value.key == key


def test_a_path_that_does_not_end_at_rest_warns():
    t = np.linspace(0.0, 2.0, 41)
    moving = np.column_stack([0.3 + 0.1 * t, 0 * t, 0 * t])  # constant speed from start to end
    with pytest.warns(UserWarning) as record:
        SampledPathTask.from_arrays(t, moving)
    messages = [str(w.message) for w in record]
    assert any("does not start at rest" in m and "within 0.025 s" in m for m in messages)
    assert any("does not end at rest" in m for m in messages)
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("error")
        SampledPathTask.from_arrays(*_ellipse_samples())  # starts and ends at rest: no warning
