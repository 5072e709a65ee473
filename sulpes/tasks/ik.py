"""The task's joint-space reference θ_d(t), θ̇_d(t), θ̈_d(t), by inverse kinematics.

SPEC §2 ("Kinematics"), generalised to any task (:class:`~sulpes.tasks.Task`) and any number of
actuated joints::

    θ_d(t)  solves  B (P_d(t) − p(θ)) = 0            (the position task, m rows)
                    g(θ) = 0                          (the posture, n − m rows, if n > m)
    θ̇_d = A⁻¹ [B Ṗ_d ; 0],    θ̈_d = A⁻¹ [B (P̈_d − J̇ θ̇_d) ; −ġ_q θ̇_d]

with J Pinocchio's world-aligned linear frame Jacobian of the task point, J̇ from
``pinocchio.getFrameJacobianTimeVariation``, and A = [B J ; ∂g/∂θ] (solved in the least-squares
sense where it has more rows than columns; the system is consistent, so the solution is exact).

* A **planar arm** (its task point moves in one plane, as every arm whose joint axes are
  parallel does) tracks planar tasks: B holds the two in-plane axes (m = 2).  The task must lie
  in the arm's plane of motion; :func:`arm_plane` finds that plane.
* Any other arm tracks 3D position tasks: B = I (m = 3), with three or more joints.
* Joints beyond m are redundant.  The posture ½ (θ − θ_r)ᵀ W (θ − θ_r) is minimised on the
  task's self-motion (the null space of B J), whose stationarity is g(θ) = 0: for one redundant
  joint g = zᵀ W (θ − θ_r) with z the null vector of B J (the cross product of its rows, or the
  cofactors for m = 3); for more, g = (I − (BJ)⁺ BJ) W (θ − θ_r).  ∂g/∂θ is exact, from the
  kinematic Hessian of the task point (:mod:`sulpes.tasks.posture`, compiled, for one redundant
  joint).  θ_d is a smooth function of P_d(t), so θ̇_d and θ̈_d are its exact derivatives (up
  to the central second difference of g along θ̇_d in θ̈_d's posture row, far below the tests'
  tolerances).

Solving is a per-run fixed cost that studies repeat, so :func:`solve_joint_trajectory` keeps
its results in a content-keyed cache (:mod:`sulpes.tasks.cache`): a second call with the same
robot geometry and limits, task, times and options returns the first call's (read-only)
trajectory at once.

The Newton solver of one point is :mod:`sulpes.tasks.ik_solver`; the first point's starts and
the error that explains an unreachable point are :mod:`sulpes.tasks.ik_workspace`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from sulpes.errors import ConfigError, SingularityError, WorkspaceError
from sulpes.model.robot import Robot
from sulpes.tasks import cache as ik_cache
from sulpes.tasks.ik_solver import (
    _limits,
    _mid_range,
    _quiet,
    _sample_configurations,
    _singular_values,
    _TaskIk,
)
from sulpes.tasks.ik_workspace import _first_solution, _raise_unreachable
from sulpes.tasks.kinds import Task, plane_axes
from sulpes.tasks.trajectory import JointTrajectory

__all__ = ["JointTrajectory", "arm_plane", "reach", "solve_joint_trajectory"]

_PLANE_TOLERANCE = 1e-9
"""Largest distance of a task point from a planar arm's plane of motion [m]."""

_PLANAR_RANK_TOLERANCE = 1e-9
"""σ₃/σ₁ of the stacked task-point Jacobians below which an arm counts as planar."""


# ===================================================================== the arm's plane


def arm_plane(robot: Robot) -> tuple[np.ndarray, float] | None:
    """The plane a planar arm's task point moves in, or None for an arm that is not planar.

    The arm is planar when the task-point Jacobians at random configurations inside the joint
    limits span only two directions.

    Returns:
        (n, d): unit normal n (world frame) and offset d [m]; the task point p always has
        n·p = d.  The normal's sign makes its largest component negative (the shipped arm's
        plane x–z gets n = (0, −1, 0), the normal of its default circle).
    """
    configurations = _sample_configurations(robot, 8, seed=1)
    mid = _mid_range(robot)
    stacked = np.hstack([robot.end_effector_jacobian(q) for q in [mid, *configurations]])
    left, sigma, _ = np.linalg.svd(stacked, full_matrices=False)
    if sigma[0] == 0 or sigma[2] > _PLANAR_RANK_TOLERANCE * sigma[0]:
        return None
    normal = left[:, 2]
    if normal[np.argmax(np.abs(normal))] > 0:
        normal = -normal
    normal = np.where(np.abs(normal) < 1e-12, 0.0, normal) + 0.0  # no −0.0 in messages
    normal /= np.linalg.norm(normal)
    offsets = [normal @ robot.end_effector_position(q) for q in [mid, *configurations]]
    if np.ptp(offsets) > _PLANE_TOLERANCE:
        return None
    offset = float(np.mean(offsets))
    return normal, (0.0 if abs(offset) < 1e-12 else offset)


@dataclass(frozen=True)
class _TaskSpace:
    """The rows B of the position task, and the arm's plane where it is planar."""

    rows: np.ndarray
    """B, shape (m, 3): the plane's axes (m = 2) or the identity (m = 3)."""
    arm_normal: np.ndarray | None = None
    arm_offset: float = 0.0


def _task_space(robot: Robot, task: Task) -> _TaskSpace:
    plane = arm_plane(robot)
    if plane is None:
        if robot.nq < 3:
            raise ConfigError(
                "robot", f"{robot.nq} joints ({', '.join(robot.joint_names)})",
                "this arm's task point does not move in a plane, so it can only track 3D "
                "position tasks, which need three or more actuated joints",
                "Unlock a joint, or lock joints so that the remaining axes are parallel.")
        return _TaskSpace(rows=np.eye(3))
    normal, offset = plane
    if task.planar and np.linalg.norm(np.cross(task.normal, normal)) < 1e-9:
        rows = task.plane
    else:
        u, v = plane_axes(normal)
        rows = np.array([u, v])
    return _TaskSpace(rows=rows, arm_normal=normal, arm_offset=offset)


def _check_in_arm_plane(space: _TaskSpace, task: Task, times: np.ndarray) -> None:
    """Raise a WorkspaceError naming the arm's plane if the task leaves it."""
    if space.arm_normal is None:
        return
    n, d = space.arm_normal, space.arm_offset
    points = task.position(times)
    off = points @ n - d
    bad = np.abs(off) > _PLANE_TOLERANCE
    if not np.any(bad):
        return
    k = int(np.argmax(bad))
    t, point = float(times[k]), points[k]
    task_normal = task.normal
    cosine = min(abs(float(task_normal @ n)), 1.0)
    tilt = math.degrees(math.acos(cosine))
    task_offset = float(task_normal @ task.origin)
    if task.planar and tilt < 1e-6:
        sign = 1.0 if task_normal @ n > 0 else -1.0
        relation = (f"parallel to it at offset {sign * task_offset:.9f} m, "
                    f"{abs(sign * task_offset - d):.6f} m away")
    elif task.planar:
        relation = f"offset {task_offset:.9f} m along it, tilted {tilt:.1f}° from the arm's plane"
    else:
        relation = "but the task is not planar"
    raise WorkspaceError(
        f"The task leaves the arm's plane of motion. This arm is planar: its task point moves "
        f"only in the plane n·p = d with normal n = {np.round(n, 9).tolist()} and offset "
        f"d = {d:.9f} m. The task's plane has normal {np.round(task_normal, 6).tolist()} "
        f"({relation}); its first point off the arm's plane is at t = {t:.4f} s, "
        f"{np.round(point, 6).tolist()} m, {off[k]:+.6f} m off. A planar arm's task must lie "
        f"in its plane of motion: use normal {np.round(n, 9).tolist()} (or axis_u, axis_v in "
        f"that plane) and a centre c with n·c = {d:.9f} m.", time=t, point=point)


def reach(robot: Robot, task: Task | None = None, samples: int = 4000, seed: int = 0
          ) -> tuple[float, float]:
    """Approximate (min, max) distance of the task point from the first joint's origin [m].

    Measured in the arm's plane of motion for a planar arm, in 3D otherwise, over random
    configurations inside the joint limits.  Used to explain workspace errors.
    """
    plane = arm_plane(robot)
    rows = np.eye(3) if plane is None else np.array(plane_axes(plane[0]))
    return _reach(robot, rows, samples, seed)


def _reach(robot: Robot, rows: np.ndarray, samples: int = 4000, seed: int = 0
           ) -> tuple[float, float]:
    rng = np.random.default_rng(seed)
    base = robot.model.jointPlacements[1].translation
    lo, hi = _limits(robot)
    distances = [np.linalg.norm(rows @ (robot.end_effector_position(q) - base))
                 for q in rng.uniform(lo, hi, size=(samples, robot.nq))]
    return float(min(distances)), float(max(distances))


# ===================================================================== the trajectory


def solve_joint_trajectory(
    robot: Robot,
    task: Task,
    times: np.ndarray,
    *,
    seed: np.ndarray | None = None,
    singular_tolerance: float = 1e-3,
    position_tolerance: float = 1e-12,
    max_iterations: int = 50,
    knot_spacing: float = 2e-3,
    check_tolerance: float = 1e-10,
    posture: np.ndarray | None = None,
    posture_weights: np.ndarray | None = None,
    cache: bool = True,
) -> JointTrajectory:
    """Map the task to joint space by IK on the end-effector frame (SPEC §2, Kinematics).

    The first point is solved from ``seed``, or from a set of starts inside the joint limits
    (the solution nearest mid-range wins, which picks the elbow-down branch for a human arm
    whose elbow cannot hyper-extend; with four or more joints, the one of least posture cost);
    later points continue from a second-order prediction.

    On a fine uniform grid (spacing below ``knot_spacing``/2) the IK runs on knots
    ``knot_spacing`` apart and the samples between them come from quintic Hermite
    interpolation of θ_d, θ̇_d, θ̈_d; its error is O(Δ⁶), below 1e-15 rad for the paper's circle.
    The result is checked by forward kinematics on a few hundred samples against
    ``check_tolerance``; if the check fails, every sample is solved by IK instead.

    Args:
        robot: The loaded robot; the task point is its end-effector frame.
        task: The hand's task (any :class:`~sulpes.tasks.Task`).
        times: Sample times [s], shape (N,), increasing.
        seed: Optional initial guess for θ_d(times[0]), shape (n,).
        singular_tolerance: Smallest allowed ratio σ_min/σ_max of the task Jacobian B J.
        position_tolerance: IK convergence threshold on the task error [m].
        max_iterations: Newton iterations allowed per point.
        knot_spacing: Spacing of the IK knots on fine grids [s]; 0 solves every sample.
        check_tolerance: Largest allowed distance of FK(θ_d) from the task [m].
        posture: Rest posture θ_r of a redundant arm [rad], shape (n,); default mid-range.
        posture_weights: W of the posture cost, shape (n,), positive; default ones.
        cache: Reuse the result of an earlier call with the same content (robot geometry and
            limits, task, times and options; see :mod:`sulpes.tasks.cache`) and keep this
            one for later calls; False always solves.

    Returns:
        The reference; its arrays are read-only (they may be shared with other callers
        through the cache): take ``.copy()`` of one to modify it.

    Raises:
        WorkspaceError: A point cannot be reached inside the joint limits, or a planar arm's
            task leaves the arm's plane of motion; names the first such time and point, and
            the arm's reach or its plane and offset.
        SingularityError: The task Jacobian comes within ``singular_tolerance`` of rank loss,
            or a redundant arm's system (with its posture rows) is singular.
        ConfigError: The arm cannot track this kind of task (joint count, posture shape).
    """
    times = np.asarray(times, dtype=float)
    options: dict[str, Any] = {"seed": seed, "singular_tolerance": singular_tolerance,
                               "position_tolerance": position_tolerance,
                               "max_iterations": max_iterations, "knot_spacing": knot_spacing,
                               "check_tolerance": check_tolerance, "posture": posture,
                               "posture_weights": posture_weights}
    digest = None
    if cache and ik_cache.enabled():
        try:
            digest = ik_cache.key(robot, task, times, options)
        except (TypeError, ValueError):  # unhashable input: the solver says what is wrong
            digest = None
    return ik_cache.cached(digest, lambda: _solve(robot, task, times, **options))


def _solve(
    robot: Robot,
    task: Task,
    times: np.ndarray,
    *,
    seed: np.ndarray | None,
    singular_tolerance: float,
    position_tolerance: float,
    max_iterations: int,
    knot_spacing: float,
    check_tolerance: float,
    posture: np.ndarray | None,
    posture_weights: np.ndarray | None,
) -> JointTrajectory:
    space = _task_space(robot, task)
    _check_in_arm_plane(space, task, times)
    options: dict[str, Any] = {"singular_tolerance": singular_tolerance,
                               "position_tolerance": position_tolerance,
                               "max_iterations": max_iterations, "posture": posture,
                               "posture_weights": posture_weights, "space": space}
    steps = np.diff(times)
    uniform = len(times) > 3 and np.allclose(steps, steps[0], rtol=1e-9, atol=0.0)
    per_cycle = _samples_per_cycle(task, times, uniform)
    if per_cycle:
        # a repeating task: one cycle solved, the others are the same (the IK at the same
        # task points from the same first point; a continued solve agrees to its tolerance)
        one = _solve(robot, task, times[:per_cycle + 1], seed=seed,
                     singular_tolerance=singular_tolerance,
                     position_tolerance=position_tolerance, max_iterations=max_iterations,
                     knot_spacing=knot_spacing, check_tolerance=check_tolerance,
                     posture=posture, posture_weights=posture_weights)
        index = np.arange(len(times)) % per_cycle
        tiled = JointTrajectory(t=times, theta=one.theta[index], dtheta=one.dtheta[index],
                                ddtheta=one.ddtheta[index])
        if _fk_error(robot, task, tiled) <= check_tolerance:
            return tiled
    stride = int(knot_spacing // steps[0]) if uniform and knot_spacing > 0 else 1
    if stride < 2:
        return _solve_every_sample(robot, task, times, seed=seed, **options)
    knot_index = np.arange(0, len(times), stride)
    if knot_index[-1] != len(times) - 1:
        knot_index = np.append(knot_index, len(times) - 1)
    breaks = task.breakpoints(float(times[0]), float(times[-1]))
    if len(breaks):  # knots on both sides of each jerk jump: interpolate only smooth spans
        around = np.searchsorted(times, breaks)
        knot_index = np.unique(np.clip(np.concatenate([knot_index, around - 1, around]), 0,
                                       len(times) - 1))
    try:
        knots = _solve_every_sample(robot, task, times[knot_index], seed=seed, **options)
    except WorkspaceError as err:
        # Solve every sample up to the failing knot: that raises at the first failing sample.
        last = knot_index[min(int(np.searchsorted(times[knot_index], err.time)),
                              len(knot_index) - 1)]
        _solve_every_sample(robot, task, times[:last + 1], seed=seed, **options)
        raise
    trajectory = _hermite(knots, times)
    if _fk_error(robot, task, trajectory) > check_tolerance:
        return _solve_every_sample(robot, task, times, seed=seed, **options)
    return trajectory


def _fk_error(robot: Robot, task: Task, trajectory: JointTrajectory) -> float:
    """The largest distance [m] of the hand (forward kinematics of θ_d) from the task, over
    400 samples spread across the trajectory."""
    times = trajectory.t
    check = np.unique(np.linspace(0, len(times) - 1, 400).astype(int))
    hand = np.array([robot.end_effector_position(q) for q in trajectory.theta[check]])
    return float(np.max(np.linalg.norm(hand - task.position(times[check]), axis=1)))


def cycle_steps(task: Task, step: float) -> int:
    """The steps of ``step`` [s] in one cycle of a repeating task
    (:attr:`~sulpes.tasks.Task.repeats`) whose cycle is a whole number of them (to 1e-12,
    at least 2), else 0."""
    if not task.repeats or not step > 0.0:
        return 0
    cycle = task.cycle / step
    count = round(cycle)
    return count if count >= 2 and abs(cycle - count) <= 1e-12 * cycle else 0


def _samples_per_cycle(task: Task, times: np.ndarray, uniform: bool) -> int:
    """The samples of one cycle of a repeating task on a uniform grid from t ≥ 0 that covers
    more than a cycle (:func:`cycle_steps` at the grid's mean step); else 0 (the grid is
    solved as it is)."""
    if not (uniform and times[0] >= 0.0):
        return 0
    count = cycle_steps(task, float(times[-1] - times[0]) / (len(times) - 1))
    return count if len(times) > count + 1 else 0


def _hermite(knots: JointTrajectory, times: np.ndarray) -> JointTrajectory:
    """Quintic Hermite interpolation of (θ, θ̇, θ̈) given at the knots, evaluated at ``times``."""
    t_k = knots.t
    i = np.clip(np.searchsorted(t_k, times, side="right") - 1, 0, len(t_k) - 2)
    span = (t_k[i + 1] - t_k[i])[:, None]
    s = ((times - t_k[i]) / (t_k[i + 1] - t_k[i]))[:, None]
    p0, v0, a0 = knots.theta[i], knots.dtheta[i], knots.ddtheta[i]
    p1, v1, a1 = knots.theta[i + 1], knots.dtheta[i + 1], knots.ddtheta[i + 1]
    v0, v1, a0, a1 = v0 * span, v1 * span, a0 * span**2, a1 * span**2
    s2, s3, s4, s5 = s**2, s**3, s**4, s**5
    theta = ((1 - 10 * s3 + 15 * s4 - 6 * s5) * p0 + (s - 6 * s3 + 8 * s4 - 3 * s5) * v0
             + (0.5 * s2 - 1.5 * s3 + 1.5 * s4 - 0.5 * s5) * a0
             + (10 * s3 - 15 * s4 + 6 * s5) * p1 + (-4 * s3 + 7 * s4 - 3 * s5) * v1
             + (0.5 * s3 - s4 + 0.5 * s5) * a1)
    dtheta = ((-30 * s2 + 60 * s3 - 30 * s4) * p0 + (1 - 18 * s2 + 32 * s3 - 15 * s4) * v0
              + (s - 4.5 * s2 + 6 * s3 - 2.5 * s4) * a0 + (30 * s2 - 60 * s3 + 30 * s4) * p1
              + (-12 * s2 + 28 * s3 - 15 * s4) * v1 + (1.5 * s2 - 4 * s3 + 2.5 * s4) * a1) / span
    ddtheta = ((-60 * s + 180 * s2 - 120 * s3) * p0 + (-36 * s + 96 * s2 - 60 * s3) * v0
               + (1 - 9 * s + 18 * s2 - 10 * s3) * a0 + (60 * s - 180 * s2 + 120 * s3) * p1
               + (-24 * s + 84 * s2 - 60 * s3) * v1 + (3 * s - 12 * s2 + 10 * s3) * a1) / span**2
    return JointTrajectory(t=times, theta=theta, dtheta=dtheta, ddtheta=ddtheta)


def _solve_every_sample(
    robot: Robot,
    task: Task,
    times: np.ndarray,
    *,
    seed: np.ndarray | None,
    singular_tolerance: float,
    position_tolerance: float,
    max_iterations: int,
    space: _TaskSpace,
    posture: np.ndarray | None = None,
    posture_weights: np.ndarray | None = None,
) -> JointTrajectory:
    """IK, Jacobian velocity and acceleration at every sample of ``times``."""
    times = np.asarray(times, dtype=float)
    p_d = task.position(times)
    v_d = task.velocity(times)
    a_d = task.acceleration(times)
    n = robot.nq
    theta = np.empty((len(times), n))
    dtheta = np.empty_like(theta)
    ddtheta = np.empty_like(theta)
    solver = _TaskIk(robot, space.rows, position_tolerance, max_iterations, posture,
                     posture_weights)

    with _quiet():
        q = _first_solution(robot, solver, p_d[0], times[0], seed)
        m = len(solver.rows)
        for k, t in enumerate(times):
            if k > 0:
                dt = times[k] - times[k - 1]
                guess = theta[k - 1] + dtheta[k - 1] * dt + 0.5 * ddtheta[k - 1] * dt * dt
                solved = solver.solve(guess, p_d[k])
                if solved is None or not solver.inside(solved):
                    _raise_unreachable(robot, solver.rows, t, p_d[k], continuing=True)
                q = solved
            sigma = _singular_values(solver.jacobian(q)[:m])  # B J: A's first m rows
            if not sigma[-1] >= singular_tolerance * sigma[0]:
                raise SingularityError(
                    f"The task comes within {singular_tolerance:g} (σ_min/σ_max = "
                    f"{sigma[-1] / sigma[0]:.2e}) of a singularity at t = {t:.4f} s, point "
                    f"{np.round(p_d[k], 6).tolist()} m, joints {np.round(q, 4).tolist()} rad. "
                    "Move the task away from the edge of the workspace or make it smaller.",
                    time=t, point=p_d[k])
            v = solver.velocity(q, v_d[k])
            acceleration = solver.acceleration(q, v, a_d[k])
            if not math.isfinite(float(v.sum() + acceleration.sum())):
                raise SingularityError(
                    f"The IK's system (the task Jacobian with the posture rows) is singular at "
                    f"t = {t:.4f} s, point {np.round(p_d[k], 6).tolist()} m, joints "
                    f"{np.round(q, 4).tolist()} rad. Change ik.posture or ik.posture_weights, "
                    "or move the task.", time=t, point=p_d[k])
            theta[k], dtheta[k], ddtheta[k] = q, v, acceleration
    return JointTrajectory(t=times, theta=theta, dtheta=dtheta, ddtheta=ddtheta)
