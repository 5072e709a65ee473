"""The task: a Cartesian circle P_d(t) for the hand, and its joint-space reference θ_d(t).

SPEC §2 ("Desired trajectory" and "Kinematics")::

    P_d(t) = c + r [cos(φ0 + s ω t) u + sin(φ0 + s ω t) v],   ω = 2π / T_c,  s = ±1
    θ_d  : iterative IK on the end-effector frame position (Newton on the in-plane error)
    θ̇_d = J⁻¹ Ṗ_d ,    θ̈_d = J⁻¹ (P̈_d − J̇ θ̇_d)

J is Pinocchio's world-aligned linear frame Jacobian projected on the circle's plane (u, v), and
J̇ comes from ``pinocchio.getFrameJacobianTimeVariation``.  Nothing here is specific to one
robot: any URDF whose task point moves in the circle's plane with two joints works.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, NoReturn

import numpy as np

from sulpes.errors import ConfigError, SingularityError, WorkspaceError
from sulpes.robot import Robot
from sulpes.signals import Reference

__all__ = ["CircleTask", "JointTrajectory", "reach", "solve_joint_trajectory"]

_PLANE_TOLERANCE = 1e-9
"""Largest distance of the task point from the circle's plane [m]."""


def _vector3(key: str, value: tuple[float, float, float] | np.ndarray) -> np.ndarray:
    arr = np.asarray(value, dtype=float)
    if arr.shape != (3,) or not np.all(np.isfinite(arr)):
        raise ConfigError(key, value, "must be three finite numbers")
    return arr


@dataclass(frozen=True)
class CircleTask:
    """The desired hand path P_d(t), a circle in the plane spanned by ``axis_u`` and ``axis_v``.

    Defaults are SPEC §2's: centre (0.35, 0) m in front of the shoulder, radius 0.15 m, period
    5 s, counter-clockwise from (0.50, 0); the arm's plane is world x (forward) – z (up).
    """

    center: tuple[float, float, float] = (0.35, 0.0, 0.0)
    """Circle centre in the world frame [m]."""
    radius: float = 0.15
    """[m], > 0."""
    period: float = 5.0
    """T_c, time for one turn [s], > 0."""
    counter_clockwise: bool = True
    """Turn from ``axis_u`` towards ``axis_v`` (True) or the other way."""
    start_angle: float = 0.0
    """φ0 [rad]: the start point is ``center + radius·(cos φ0 u + sin φ0 v)``."""
    axis_u: tuple[float, float, float] = (1.0, 0.0, 0.0)
    """First in-plane unit vector, world frame."""
    axis_v: tuple[float, float, float] = (0.0, 0.0, 1.0)
    """Second in-plane unit vector, orthogonal to ``axis_u``."""

    def __post_init__(self) -> None:
        _vector3("task.center", self.center)
        u = _vector3("task.axis_u", self.axis_u)
        v = _vector3("task.axis_v", self.axis_v)
        for key, value in (("task.radius", self.radius), ("task.period", self.period)):
            if not (math.isfinite(value) and value > 0):
                raise ConfigError(key, value, "must be finite and > 0")
        if not math.isfinite(self.start_angle):
            raise ConfigError("task.start_angle", self.start_angle, "must be finite")
        if abs(np.linalg.norm(u) - 1) > 1e-9 or abs(np.linalg.norm(v) - 1) > 1e-9 \
                or abs(u @ v) > 1e-9:
            raise ConfigError("task.axis_u/axis_v", (self.axis_u, self.axis_v),
                              "the plane axes must be orthonormal unit vectors")

    @property
    def plane(self) -> np.ndarray:
        """Rows u and v, shape (2, 3)."""
        return np.array([self.axis_u, self.axis_v], dtype=float)

    @property
    def normal(self) -> np.ndarray:
        """Unit normal u × v of the circle's plane, shape (3,)."""
        return np.cross(self.axis_u, self.axis_v)

    def _angle(self, t: np.ndarray) -> tuple[np.ndarray, float]:
        omega = (1.0 if self.counter_clockwise else -1.0) * 2.0 * math.pi / self.period
        return self.start_angle + omega * np.asarray(t, dtype=float), omega

    def position(self, t: float | np.ndarray) -> np.ndarray:
        """P_d(t) in the world frame [m], shape (3,) or (N, 3)."""
        phi, _ = self._angle(np.asarray(t))
        return self._combine(np.cos(phi), np.sin(phi), 1.0)

    def velocity(self, t: float | np.ndarray) -> np.ndarray:
        """Ṗ_d(t) [m/s], shape (3,) or (N, 3)."""
        phi, omega = self._angle(np.asarray(t))
        return self._combine(-np.sin(phi), np.cos(phi), omega, offset=False)

    def acceleration(self, t: float | np.ndarray) -> np.ndarray:
        """P̈_d(t) [m/s²], shape (3,) or (N, 3)."""
        phi, omega = self._angle(np.asarray(t))
        return self._combine(-np.cos(phi), -np.sin(phi), omega**2, offset=False)

    def _combine(self, a: np.ndarray, b: np.ndarray, scale: float,
                 offset: bool = True) -> np.ndarray:
        u = np.asarray(self.axis_u, dtype=float)
        v = np.asarray(self.axis_v, dtype=float)
        out = self.radius * scale * (np.multiply.outer(a, u) + np.multiply.outer(b, v))
        return out + np.asarray(self.center, dtype=float) if offset else out


@dataclass(frozen=True)
class JointTrajectory:
    """θ_d, θ̇_d, θ̈_d sampled at times ``t``; arrays of shape (N, n)."""

    t: np.ndarray
    theta: np.ndarray
    dtheta: np.ndarray
    ddtheta: np.ndarray

    def __len__(self) -> int:
        return len(self.t)

    def reference(self, k: int) -> Reference:
        """The k-th sample as a :class:`~sulpes.signals.Reference`."""
        return Reference(t=float(self.t[k]), theta=self.theta[k], dtheta=self.dtheta[k],
                         ddtheta=self.ddtheta[k])

    def midpoints(self) -> tuple[np.ndarray, np.ndarray]:
        """θ_d and θ̇_d halfway between consecutive samples, shape (N−1, n) each.

        Cubic Hermite interpolation of θ_d (from θ_d, θ̇_d) and of θ̇_d (from θ̇_d, θ̈_d); the
        interpolation error is O(Δt⁴), far below anything the RK4 plant step resolves.
        """
        dt = np.diff(self.t)[:, None]
        theta_mid = 0.5 * (self.theta[:-1] + self.theta[1:]) \
            + dt / 8.0 * (self.dtheta[:-1] - self.dtheta[1:])
        dtheta_mid = 0.5 * (self.dtheta[:-1] + self.dtheta[1:]) \
            + dt / 8.0 * (self.ddtheta[:-1] - self.ddtheta[1:])
        return theta_mid, dtheta_mid


def reach(robot: Robot, task: CircleTask, samples: int = 4000, seed: int = 0
          ) -> tuple[float, float]:
    """Approximate (min, max) in-plane distance from the circle's centre's origin of the arm.

    Distances are measured from the first joint's origin, in the circle's plane, over random
    configurations inside the joint limits [m].  Used to explain workspace errors.
    """
    rng = np.random.default_rng(seed)
    base = robot.model.jointPlacements[1].translation
    plane = task.plane
    lo, hi = robot.position_lower, robot.position_upper
    distances = []
    for q in rng.uniform(lo, hi, size=(samples, robot.nq)):
        distances.append(np.linalg.norm(plane @ (robot.end_effector_position(q) - base)))
    return float(min(distances)), float(max(distances))


def solve_joint_trajectory(
    robot: Robot,
    task: CircleTask,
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
) -> JointTrajectory:
    """Map the circle to joint space by IK on the end-effector frame (SPEC §2, Kinematics).

    The first point is solved from ``seed``, or from a grid of starts inside the joint limits
    (the solution nearest mid-range wins, which picks the elbow-down branch for a human arm
    whose elbow cannot hyper-extend); later points continue from a second-order prediction.

    On a fine uniform grid (spacing below ``knot_spacing``/2) the IK runs on knots
    ``knot_spacing`` apart and the samples between them come from quintic Hermite
    interpolation of θ_d, θ̇_d, θ̈_d; its error is O(Δ⁶), below 1e-15 rad for the paper's circle.
    The result is checked by forward kinematics on a few hundred samples against
    ``check_tolerance``; if the check fails, every sample is solved by IK instead.

    Args:
        robot: The loaded robot; the task point is its end-effector frame.
        task: The desired circle.
        times: Sample times [s], shape (N,), increasing.
        seed: Optional initial guess for θ_d(times[0]), shape (n,).
        singular_tolerance: Smallest allowed ratio σ_min/σ_max of the in-plane Jacobian.
        position_tolerance: IK convergence threshold on the in-plane position error [m].
        max_iterations: Newton iterations allowed per point.
        knot_spacing: Spacing of the IK knots on fine grids [s]; 0 solves every sample.
        check_tolerance: Largest allowed distance of FK(θ_d) from the circle [m].
        posture: Rest posture q_r of a three-joint arm [rad], shape (3,); default mid-range.
        posture_weights: W of the posture cost, shape (3,), positive; default ones.

    Raises:
        WorkspaceError: A point cannot be reached inside the joint limits, or the task point
            does not move in the circle's plane; names the first such time and point and the
            arm's reach.
        SingularityError: The in-plane Jacobian comes within ``singular_tolerance`` of rank loss.
    """
    times = np.asarray(times, dtype=float)
    options: dict[str, Any] = {"singular_tolerance": singular_tolerance,
                               "position_tolerance": position_tolerance,
                               "max_iterations": max_iterations, "posture": posture,
                               "posture_weights": posture_weights}
    steps = np.diff(times)
    uniform = len(times) > 3 and np.allclose(steps, steps[0], rtol=1e-9, atol=0.0)
    stride = int(knot_spacing // steps[0]) if uniform and knot_spacing > 0 else 1
    if stride < 2:
        return _solve_every_sample(robot, task, times, seed=seed, **options)
    knot_index = np.arange(0, len(times), stride)
    if knot_index[-1] != len(times) - 1:
        knot_index = np.append(knot_index, len(times) - 1)
    try:
        knots = _solve_every_sample(robot, task, times[knot_index], seed=seed, **options)
    except WorkspaceError as err:
        # Solve every sample up to the failing knot: that raises at the first failing sample.
        last = knot_index[min(int(np.searchsorted(times[knot_index], err.time)),
                              len(knot_index) - 1)]
        _solve_every_sample(robot, task, times[:last + 1], seed=seed, **options)
        raise
    trajectory = _hermite(knots, times)
    check = np.unique(np.linspace(0, len(times) - 1, 400).astype(int))
    hand = np.array([robot.end_effector_position(q) for q in trajectory.theta[check]])
    if np.max(np.linalg.norm(hand - task.position(times[check]), axis=1)) > check_tolerance:
        return _solve_every_sample(robot, task, times, seed=seed, **options)
    return trajectory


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
    task: CircleTask,
    times: np.ndarray,
    *,
    seed: np.ndarray | None,
    singular_tolerance: float,
    position_tolerance: float,
    max_iterations: int,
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
    solver = _TaskIk(robot, task, position_tolerance, max_iterations, posture, posture_weights)

    q = _first_solution(robot, task, solver, p_d[0], times[0], seed)
    solver.solve(q, p_d[0])  # refresh the out-of-plane distance for the chosen solution
    for k, t in enumerate(times):
        if k > 0:
            dt = times[k] - times[k - 1]
            guess = theta[k - 1] + dtheta[k - 1] * dt + 0.5 * ddtheta[k - 1] * dt * dt
            solved = solver.solve(guess, p_d[k])
            if solved is None or not _inside(robot, solved):
                _raise_unreachable(robot, task, t, p_d[k], "cannot be reached inside the "
                                   "joint limits (continuing from the previous point)")
            q = solved
        _check_in_plane(solver, task, t, p_d[k])
        sigma = np.linalg.svd(solver.task_jacobian(q), compute_uv=False)
        if sigma[-1] < singular_tolerance * sigma[0]:
            raise SingularityError(
                f"The circle comes within {singular_tolerance:g} (σ_min/σ_max = "
                f"{sigma[-1] / sigma[0]:.2e}) of a singularity at t = {t:.4f} s, point "
                f"{np.round(p_d[k], 6).tolist()} m, joints {np.round(q, 4).tolist()} rad. "
                "Move the circle away from the edge of the workspace or shrink its radius.",
                time=t, point=p_d[k])
        v = solver.velocity(q, v_d[k])
        theta[k], dtheta[k], ddtheta[k] = q, v, solver.acceleration(q, v, a_d[k])
    return JointTrajectory(t=times, theta=theta, dtheta=dtheta, ddtheta=ddtheta)


class _TaskIk:
    """Inverse kinematics of the in-plane task point, with a posture for a redundant joint.

    Two joints: F(q) = B (P_d − p(q)) = 0 with B the plane's rows.  Three joints (one more than
    the planar task needs): the posture ½ (q − q_r)ᵀ W (q − q_r) is minimised on the task's
    self-motion, whose stationarity is g(q) = z(q)ᵀ W (q − q_r) = 0 with z = J₁ × J₂ the null
    vector of the in-plane Jacobian.  Both cases are square systems solved by damped Newton
    (damped least squares on the augmented Jacobian), and the same augmented Jacobian gives
    θ̇_d and θ̈_d exactly as J⁻¹Ṗ_d and J⁻¹(P̈_d − J̇θ̇_d) do for two joints.
    """

    _DAMPING = 1e-10
    """λ² of the damped Newton step; the last, polishing step is undamped."""

    def __init__(self, robot: Robot, task: CircleTask, tolerance: float, max_iterations: int,
                 posture: np.ndarray | None, posture_weights: np.ndarray | None) -> None:
        n = robot.nq
        if n not in (2, 3):
            raise ConfigError(
                "robot", n, "the planar circle task needs two actuated joints, or three with the "
                "posture resolving the redundant one; other counts are not supported")
        self.robot = robot
        self.plane = task.plane
        self.normal = task.normal
        self.center = np.asarray(task.center, dtype=float)
        self.tolerance = tolerance
        self.max_iterations = max_iterations
        self.last_out_of_plane = 0.0
        self.redundant = n == 3
        mid = 0.5 * (robot.position_lower + robot.position_upper)
        self.posture = mid if posture is None else np.asarray(posture, dtype=float)
        self.weights = np.ones(n) if posture_weights is None else \
            np.asarray(posture_weights, dtype=float)
        if self.posture.shape != (n,) or not np.all(np.isfinite(self.posture)):
            raise ConfigError("ik.posture", self.posture.tolist(),
                              f"needs {n} finite joint angles")
        if self.weights.shape != (n,) or not np.all(self.weights > 0):
            raise ConfigError("ik.posture_weights", self.weights.tolist(),
                              f"needs {n} positive weights")

    # --- the task and its posture row
    def task_jacobian(self, q: np.ndarray) -> np.ndarray:
        """In-plane linear Jacobian of the task point, shape (2, n)."""
        return self.plane @ self.robot.end_effector_jacobian(q)

    def _posture_residual(self, q: np.ndarray) -> float:
        jac = self.task_jacobian(q)
        return float(np.cross(jac[0], jac[1]) @ (self.weights * (q - self.posture)))

    def _posture_gradient(self, q: np.ndarray, step: float = 1e-6) -> np.ndarray:
        eye = np.eye(len(q)) * step
        return np.array([(self._posture_residual(q + e) - self._posture_residual(q - e))
                         / (2 * step) for e in eye])

    def jacobian(self, q: np.ndarray) -> np.ndarray:
        """∂F/∂q of the (augmented) square system, shape (n, n)."""
        jac = self.task_jacobian(q)
        return np.vstack([jac, self._posture_gradient(q)]) if self.redundant else jac

    def velocity(self, q: np.ndarray, p_dot: np.ndarray) -> np.ndarray:
        """θ̇_d: J⁻¹ Ṗ_d (augmented with ġ = 0 for three joints)."""
        rhs = self.plane @ p_dot
        return np.linalg.solve(self.jacobian(q), np.append(rhs, 0.0) if self.redundant else rhs)

    def acceleration(self, q: np.ndarray, v: np.ndarray, p_ddot: np.ndarray) -> np.ndarray:
        """θ̈_d: J⁻¹ (P̈_d − J̇ θ̇_d) (augmented with g̈ = 0 for three joints)."""
        jdot = self.plane @ self.robot.end_effector_jacobian_dot(q, v)
        rhs = self.plane @ p_ddot - jdot @ v
        if self.redundant:
            eps = 1e-4 / max(float(np.linalg.norm(v)), 1e-12)
            curvature = (self._posture_residual(q + eps * v) - 2 * self._posture_residual(q)
                         + self._posture_residual(q - eps * v)) / eps**2
            rhs = np.append(rhs, -curvature)
        return np.linalg.solve(self.jacobian(q), rhs)

    def solve(self, q0: np.ndarray, target: np.ndarray) -> np.ndarray | None:
        q = np.array(q0, dtype=float)
        converged = False
        for _ in range(self.max_iterations):
            position = self.robot.end_effector_position(q)
            error = self.plane @ (target - position)
            if self.redundant:
                error = np.append(error, -self._posture_residual(q))
            if converged:
                self.last_out_of_plane = float(abs(self.normal @ (position - self.center)))
                return q
            # Once within tolerance, take one more (undamped) Newton step: it squares the
            # error, so the solution is exact to rounding and interpolated derivatives stay
            # clean.
            converged = bool(np.linalg.norm(error) < self.tolerance)
            jac = self.jacobian(q)
            try:
                if converged:
                    step = np.linalg.solve(jac, error)
                else:
                    step = np.linalg.solve(jac.T @ jac + self._DAMPING * np.eye(len(q)),
                                           jac.T @ error)
            except np.linalg.LinAlgError:
                return None
            norm = np.linalg.norm(step)
            if norm > 0.5:  # keep Newton from leaping across branches
                step *= 0.5 / norm
            q = q + step
        return None


def _inside(robot: Robot, q: np.ndarray) -> bool:
    return bool(np.all(q >= robot.position_lower) and np.all(q <= robot.position_upper))


def _first_solution(robot: Robot, task: CircleTask, solver: _TaskIk, target: np.ndarray,
                    t0: float, seed: np.ndarray | None) -> np.ndarray:
    lo, hi = robot.position_lower, robot.position_upper
    mid = 0.5 * (lo + hi)
    if seed is not None:
        starts = [np.asarray(seed, dtype=float)]
    else:
        grid = [np.linspace(lo[i], hi[i], 7)[1:-1] for i in range(robot.nq)]
        starts = [mid] + [np.array(p) for p in np.array(np.meshgrid(*grid)).reshape(robot.nq, -1).T]
    found = [q for q in (solver.solve(s, target) for s in starts)
             if q is not None and _inside(robot, q)]
    if not found:
        _raise_unreachable(robot, task, t0, target, "cannot be reached inside the joint limits")
    return min(found, key=lambda q: float(np.sum(((q - mid) / (hi - lo)) ** 2)))


def _check_in_plane(solver: _TaskIk, task: CircleTask, t: float, point: np.ndarray) -> None:
    if solver.last_out_of_plane > _PLANE_TOLERANCE:
        raise WorkspaceError(
            f"The end effector does not move in the circle's plane: at t = {t:.4f} s it sits "
            f"{solver.last_out_of_plane:.3g} m off the plane (normal "
            f"{np.round(task.normal, 6).tolist()}) at the in-plane point "
            f"{np.round(point, 6).tolist()} m. Choose center, axis_u and axis_v in the arm's "
            "plane of motion.", time=t, point=point)


def _raise_unreachable(robot: Robot, task: CircleTask, t: float, point: np.ndarray,
                       why: str) -> NoReturn:
    lo_reach, hi_reach = reach(robot, task)
    base = robot.model.jointPlacements[1].translation
    distance = float(np.linalg.norm(task.plane @ (point - base)))
    raise WorkspaceError(
        f"The circle point at t = {t:.4f} s, {np.round(point, 6).tolist()} m "
        f"({distance:.4f} m from the first joint), {why}. The arm reaches about "
        f"{lo_reach:.3f}–{hi_reach:.3f} m from its first joint in this plane; move or shrink "
        "the circle.", time=t, point=point, reach=(lo_reach, hi_reach))
