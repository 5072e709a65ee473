"""The IK's content-keyed cache: same arrays as a fresh solve, keyed by content, read-only."""

from __future__ import annotations

import dataclasses

import numpy as np
import pinocchio as pin
import pytest

from sulpes.errors import ConfigError
from sulpes.model.robot import load_robot
from sulpes.tasks import CircleTask, SampledPathTask, cache, solve_joint_trajectory

TIMES = np.arange(0.0, 0.2, 1e-4)


@pytest.fixture(autouse=True)
def fresh_cache():
    """Each test starts from an empty cache with the default limit, and leaves it so."""
    limit = cache.info().limit
    cache.clear()
    yield
    cache.set_limit(limit / 2**20)
    cache.clear()


def same_arrays(a, b) -> bool:
    return all(np.array_equal(getattr(a, k), getattr(b, k))
               for k in ("t", "theta", "dtheta", "ddtheta"))


def test_a_cached_result_is_the_uncached_solve(arm):
    task = CircleTask()
    fresh = solve_joint_trajectory(arm, task, TIMES, cache=False)
    first = solve_joint_trajectory(arm, task, TIMES)
    second = solve_joint_trajectory(arm, task, TIMES)
    assert same_arrays(fresh, first) and second is first
    info = cache.info()
    assert (info.entries, info.hits, info.misses) == (1, 1, 1)
    assert info.bytes == sum(a.nbytes for a in (first.t, first.theta, first.dtheta,
                                                 first.ddtheta))


def test_two_separately_loaded_copies_of_a_robot_share_an_entry(arm_text, write_urdf):
    one = load_robot(write_urdf(arm_text, "one.urdf"))
    two = load_robot(write_urdf(arm_text, "two.urdf"))
    assert one.model is not two.model
    first = solve_joint_trajectory(one, CircleTask(), TIMES)
    assert solve_joint_trajectory(two, CircleTask(), TIMES.copy()) is first
    # drives and inertias are not read by the IK: a drive study shares the reference
    assert solve_joint_trajectory(one.with_drives(damping=0.0), CircleTask(), TIMES) is first
    assert cache.info().hits == 2


def _misses(robot, task, times, **options) -> bool:
    before = cache.info().misses
    solve_joint_trajectory(robot, task, times, **options)
    return cache.info().misses == before + 1


def test_what_the_ik_reads_is_in_the_key(arm, arm_text, write_urdf):
    task = CircleTask()
    solve_joint_trajectory(arm, task, TIMES)
    assert not _misses(arm, task, TIMES)
    # a joint limit, in the URDF or on the loaded robot
    limited = load_robot(write_urdf(arm_text.replace('upper="2.7"', 'upper="2.6"')))
    assert _misses(limited, task, TIMES)
    assert _misses(dataclasses.replace(arm, position_lower=arm.position_lower - 0.1), task,
                   TIMES)
    # the end-effector offset
    offset = load_robot(write_urdf(arm_text.replace(
        '<sulpes:end_effector frame="hand" xyz="0 0 0"/>',
        '<sulpes:end_effector frame="hand" xyz="0.001 0 0"/>')))
    assert _misses(offset, task, TIMES)
    # a link length (a joint placement) in a copy of the model
    model = pin.Model(arm.model)
    placement = model.jointPlacements[2]
    placement.translation = placement.translation + np.array([0.001, 0.0, 0.0])
    model.jointPlacements[2] = placement
    longer = dataclasses.replace(arm, model=model, data=model.createData())
    assert _misses(longer, task, TIMES)
    # a task parameter, the time grid, an option
    assert _misses(arm, dataclasses.replace(task, radius=0.149), TIMES)
    assert _misses(arm, CircleTask(period=4.0), TIMES)
    assert _misses(arm, task, TIMES + 1e-4)
    assert _misses(arm, task, TIMES[:-1])
    assert _misses(arm, task, TIMES, position_tolerance=1e-11)
    assert _misses(arm, task, TIMES, knot_spacing=0.0)
    # and nothing else: the very first inputs still hit
    assert not _misses(arm, task, TIMES)


def test_a_path_file_is_keyed_by_its_samples(arm, tmp_path):
    path = tmp_path / "path.csv"
    t = np.linspace(0.0, 0.2, 11)
    s = t / 0.2
    along = s**3 * (10 - 15 * s + 6 * s**2)  # from rest to rest

    def write(dx: float, style: str) -> SampledPathTask:
        rows = [",".join(style % float(x) for x in (ti, 0.40 + dx + 0.02 * a, 0.0, -0.05))
                for ti, a in zip(t, along, strict=True)]
        path.write_text("t,x,y,z\n" + "\n".join(rows) + "\n")
        return SampledPathTask(csv=str(path))

    first = solve_joint_trajectory(arm, write(0.0, "%r"), TIMES)
    # the same numbers written differently: the same samples, a hit
    assert solve_joint_trajectory(arm, write(0.0, "%.17e"), TIMES) is first
    # the same file name with other samples: a miss
    assert _misses(arm, write(0.01, "%r"), TIMES)


def test_no_caller_can_corrupt_the_cache(arm):
    times = TIMES.copy()
    first = solve_joint_trajectory(arm, CircleTask(), times)
    kept = first.theta.copy()
    for array in (first.t, first.theta, first.dtheta, first.ddtheta):
        with pytest.raises(ValueError, match="read-only"):
            array[0] = 1.0
        with pytest.raises(ValueError):
            array.flags.writeable = True
    with pytest.raises(ValueError, match="read-only"):
        first.reference(0).theta[0] = 1.0
    times[0] = -1.0  # the caller's own times stay the caller's
    assert times.flags.writeable and first.t[0] == 0.0
    again = solve_joint_trajectory(arm, CircleTask(), TIMES)
    assert again is first and np.array_equal(again.theta, kept)
    # an uncached solve gives read-only arrays too: one behaviour for every caller
    assert not solve_joint_trajectory(arm, CircleTask(), TIMES, cache=False).theta.flags.writeable


def test_the_cache_is_bounded_by_memory(arm):
    task = CircleTask()
    size = len(TIMES) * (1 + 3 * arm.nq) * 8
    cache.set_limit(2.5 * size / 2**20)  # room for two trajectories
    first = solve_joint_trajectory(arm, task, TIMES)
    solve_joint_trajectory(arm, task, TIMES + 1e-4)
    assert solve_joint_trajectory(arm, task, TIMES) is first  # now the most recently used
    solve_joint_trajectory(arm, task, TIMES + 2e-4)  # evicts TIMES + 1e-4
    info = cache.info()
    assert info.entries == 2 and info.bytes <= info.limit
    assert solve_joint_trajectory(arm, task, TIMES) is first
    assert _misses(arm, task, TIMES + 1e-4)
    cache.set_limit(0)  # off: every call solves
    assert cache.info().entries == 0
    one = solve_joint_trajectory(arm, task, TIMES)
    assert solve_joint_trajectory(arm, task, TIMES) is not one
    with pytest.raises(ConfigError, match="MiB"):
        cache.set_limit(-1)


def test_bad_options_still_get_the_solvers_error(arm):
    with pytest.raises(ConfigError, match="ik.posture"):
        solve_joint_trajectory(arm, CircleTask(), TIMES, posture=np.array(["a", "b"]))
    with pytest.raises(ConfigError, match="ik.posture"):
        solve_joint_trajectory(arm, CircleTask(), TIMES, posture=np.array([0.0, 0.0, 0.0]))


def test_the_disk_cache_is_shared_across_processes_and_safe(arm, tmp_path, monkeypatch):
    from sulpes.tasks import ik

    folder = tmp_path / "ik"
    monkeypatch.setenv("SULPES_IK_CACHE_DIR", str(folder))
    first = solve_joint_trajectory(arm, CircleTask(), TIMES)
    files = list(folder.iterdir())
    assert len(files) == 1 and files[0].suffix == ".npz"  # no temporary file left
    cache.clear()  # as a new process: only the disk holds it

    def no_solve(*args, **kwargs):
        raise AssertionError("solved again")

    with monkeypatch.context() as patch:
        patch.setattr(ik, "_solve", no_solve)
        loaded = solve_joint_trajectory(arm, CircleTask(), TIMES)
    assert same_arrays(loaded, first) and not loaded.theta.flags.writeable
    # a damaged file is ignored and replaced by a fresh solve
    cache.clear()
    files[0].write_bytes(files[0].read_bytes()[:100])
    again = solve_joint_trajectory(arm, CircleTask(), TIMES)
    assert same_arrays(again, first)
    cache.clear()
    with monkeypatch.context() as patch:
        patch.setattr(ik, "_solve", no_solve)
        assert same_arrays(solve_joint_trajectory(arm, CircleTask(), TIMES), first)
    # the folder is bounded: a limit below one file keeps none
    monkeypatch.setenv("SULPES_IK_CACHE_DIR_MB", "0.01")
    solve_joint_trajectory(arm, CircleTask(period=4.0), TIMES)
    assert list(folder.glob("*.npz")) == []
