"""The IK of one task point (:class:`_TaskIk`): damped Newton on the task and posture rows,
and the exact θ̇_d and θ̈_d from the same system (the equations are :mod:`sulpes.tasks.ik`'s),
with the joint limits it samples and the LAPACK calls it makes.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pinocchio as pin

from sulpes.errors import ConfigError
from sulpes.model.robot import Robot

__all__: list[str] = []


# ===================================================================== the joint limits


def _limits(robot: Robot) -> tuple[np.ndarray, np.ndarray]:
    """The joint limits [rad], with ±π where a joint has none (a continuous joint's ±inf)."""
    lo = np.where(np.isfinite(robot.position_lower), robot.position_lower, -math.pi)
    hi = np.where(np.isfinite(robot.position_upper), robot.position_upper, math.pi)
    return lo, hi


def _mid_range(robot: Robot) -> np.ndarray:
    lo, hi = _limits(robot)
    return 0.5 * (lo + hi)


def _sample_configurations(robot: Robot, count: int, seed: int) -> np.ndarray:
    lo, hi = _limits(robot)
    return np.random.default_rng(seed).uniform(lo, hi, size=(count, robot.nq))


class _TaskIk:
    """Inverse kinematics of the task point, with a posture for the redundant joints.

    F(q) = [B (P_d − p(q)) ; −g(q)] = 0, solved by damped Newton (damped least squares on
    A = ∂F/∂q, then one undamped polishing step); the same A gives θ̇_d and θ̈_d exactly.

    Its linear algebra calls LAPACK through NumPy's gufuncs directly (the same routines, and so
    the same numbers, as ``numpy.linalg.solve`` and ``svd``, without their per-call checks);
    use it inside :func:`_quiet`, where a singular system gives NaN instead of a warning.
    """

    _DAMPING = 1e-10
    """λ² of the damped Newton step; the last, polishing step is undamped."""

    def __init__(self, robot: Robot, rows: np.ndarray, tolerance: float, max_iterations: int,
                 posture: np.ndarray | None, posture_weights: np.ndarray | None) -> None:
        n = robot.nq
        self.rows = np.asarray(rows, dtype=float)
        m = len(self.rows)
        if n < m:
            raise ConfigError(
                "robot", f"{n} joints ({', '.join(robot.joint_names)})",
                f"a {'planar' if m == 2 else '3D position'} task needs at least {m} actuated "
                "joints", "Unlock more joints in the sidecar's [locked] table.")
        self.robot = robot
        self.tolerance = tolerance
        self.max_iterations = max_iterations
        self.redundancy = n - m
        self.redundant = self.redundancy > 0
        self._cached: tuple[bytes, tuple[np.ndarray, np.ndarray]] | None = None
        self._damping_eye = self._DAMPING * np.eye(n)
        self._system_cache: tuple[bytes, tuple[np.ndarray, np.ndarray, np.ndarray]] | None = None
        self._lower, self._upper = robot.position_lower, robot.position_upper
        mid = _mid_range(robot)
        self.posture = mid if posture is None else _floats("ik.posture", posture)
        self.weights = np.ones(n) if posture_weights is None else \
            _floats("ik.posture_weights", posture_weights)
        if self.posture.shape != (n,) or not np.all(np.isfinite(self.posture)):
            raise ConfigError("ik.posture", self.posture.tolist(),
                              f"needs {n} finite joint angles")
        if self.weights.shape != (n,) or not np.all(self.weights > 0):
            raise ConfigError("ik.posture_weights", self.weights.tolist(),
                              f"needs {n} positive weights")
        self._posture_zeros = np.zeros(1 if self.redundancy == 1 else n)

    # --- the task and its posture rows
    def task_jacobian(self, q: np.ndarray) -> np.ndarray:
        """Linear Jacobian of the task point on the task's rows, B J, shape (m, n)."""
        if self.redundant:
            return self._system(q)[1][:len(self.rows)]
        return self.rows @ self.robot.end_effector_jacobian(q)

    def _system(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """A redundant arm's task point p(q), A(q) = ∂F/∂q and posture residual g(q), from
        one kinematics pass; the last configuration's are kept."""
        key = q.tobytes()
        if self._system_cache is not None and self._system_cache[0] == key:
            return self._system_cache[1]
        robot = self.robot
        model, data, frame = robot.model, robot.data, robot.end_effector_frame_id
        pin.computeJointJacobians(model, data, q)
        position = pin.updateFramePlacement(model, data, frame).translation.copy()
        full = pin.getFrameJacobian(model, data, frame, pin.LOCAL_WORLD_ALIGNED)
        m, n = self.rows.shape[0], len(q)
        if self.redundancy == 1:
            from sulpes.tasks.posture import posture_system  # numba, loaded when first needed

            a = np.empty((m + 1, n))
            residual = np.array([posture_system(full, self.rows, self.weights, self.posture, q,
                                                a[:m], a[m])])
        else:
            jac, hessian = self._task_jacobian_and_hessian(full)
            residual = self._projected_residual(jac, q)
            a = np.vstack([jac, self._projected_gradient(jac, hessian, q)])
        result = (position, a, residual)
        self._system_cache = (key, result)
        return result

    def _posture_residual(self, q: np.ndarray) -> np.ndarray:
        """g(q): the posture gradient W (q − q_r) seen in the task's null space."""
        return self._system(q)[2]

    def _posture_gradient_fd(self, q: np.ndarray, step: float = 1e-6) -> np.ndarray:
        """∂g/∂q by central differences (a check of the exact one in :meth:`jacobian`)."""
        columns = [(self._posture_residual(q + e) - self._posture_residual(q - e)) / (2 * step)
                   for e in np.eye(len(q)) * step]
        return np.column_stack(columns)

    def _task_jacobian_and_hessian(self, full: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """B J and its derivatives H[k] = ∂(B J)/∂q_k, shapes (m, n) and (n, m, n), from the
        task point's 6-D Jacobian ``full`` (see :mod:`sulpes.tasks.posture`)."""
        linear, angular = full[:3].T, full[3:].T  # (n, 3) each
        index = np.arange(len(linear))
        low, high = np.minimum.outer(index, index), np.maximum.outer(index, index)
        d_linear = _cross(angular[low], linear[high])  # [i, k] = ∂v_i/∂q_k, (n, n, 3)
        hessian = np.einsum("ab,ikb->kai", self.rows, d_linear)
        return self.rows @ full[:3], hessian

    def _projected_residual(self, jac: np.ndarray, q: np.ndarray) -> np.ndarray:
        """g = (I − J⁺J) W (q − q_r) for two or more redundant joints."""
        gradient = self.weights * (q - self.posture)
        result: np.ndarray = gradient - jac.T @ np.linalg.solve(jac @ jac.T, jac @ gradient)
        return result

    def _projected_gradient(self, jac: np.ndarray, hessian: np.ndarray,
                            q: np.ndarray) -> np.ndarray:
        """∂g/∂q of :meth:`_projected_residual`: g = G − Jᵀ y with (J Jᵀ) y = J G."""
        gradient = self.weights * (q - self.posture)
        gram = jac @ jac.T
        y = np.linalg.solve(gram, jac @ gradient)
        weighted = np.diag(self.weights)  # ∂G/∂q
        d_rhs = (np.einsum("kab,b->ak", hessian, gradient) + jac @ weighted
                 - np.einsum("kab,b->ak", hessian @ jac.T, y)
                 - jac @ np.einsum("kab,a->bk", hessian, y))
        d_y = np.linalg.solve(gram, d_rhs)  # column k: ∂y/∂q_k
        result: np.ndarray = weighted - np.einsum("kab,a->bk", hessian, y) - jac.T @ d_y
        return result

    def _jacobian_dot(self, q: np.ndarray, v: np.ndarray) -> np.ndarray:
        """:meth:`~sulpes.model.robot.Robot.end_effector_jacobian_dot`, placing only the task
        point's frame."""
        robot = self.robot
        model, data, frame = robot.model, robot.data, robot.end_effector_frame_id
        pin.computeJointJacobiansTimeVariation(model, data, q, v)
        pin.updateFramePlacement(model, data, frame)
        jdot = pin.getFrameJacobianTimeVariation(model, data, frame, pin.LOCAL_WORLD_ALIGNED)
        result: np.ndarray = jdot[:3].copy()
        return result

    def _point(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """A non-redundant arm's task point p(q) and A(q) = B J(q), from one kinematics pass
        (the frame Jacobian's pass also places the frame); the last configuration's are kept."""
        key = q.tobytes()
        if self._cached is not None and self._cached[0] == key:
            return self._cached[1]
        robot = self.robot
        full = pin.computeFrameJacobian(robot.model, robot.data, q, robot.end_effector_frame_id,
                                        pin.LOCAL_WORLD_ALIGNED)
        position = robot.data.oMf[robot.end_effector_frame_id].translation.copy()
        result = (position, self.rows @ full[:3].copy())
        self._cached = (key, result)
        return result

    def jacobian(self, q: np.ndarray) -> np.ndarray:
        """A = ∂F/∂q of the (augmented) system, shape (m + rows of g, n)."""
        if self.redundant:
            return self._system(q)[1]
        return self._point(q)[1]

    def _solve_linear(self, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        if a.shape[0] == a.shape[1]:
            return _square_solve(a, b)
        return np.linalg.lstsq(a, b, rcond=None)[0]

    def _augment(self, task_rows: np.ndarray, posture_rows: np.ndarray | None) -> np.ndarray:
        if not self.redundant:
            return task_rows
        return np.concatenate((task_rows,
                               self._posture_zeros if posture_rows is None else posture_rows))

    def velocity(self, q: np.ndarray, p_dot: np.ndarray) -> np.ndarray:
        """θ̇_d: A⁻¹ [B Ṗ_d ; 0]."""
        return self._solve_linear(self.jacobian(q), self._augment(self.rows @ p_dot, None))

    def acceleration(self, q: np.ndarray, v: np.ndarray, p_ddot: np.ndarray) -> np.ndarray:
        """θ̈_d: A⁻¹ [B (P̈_d − J̇ θ̇_d) ; −∂²g/∂q² (θ̇_d, θ̇_d)]."""
        a = self.jacobian(q)
        jdot = self.rows @ self._jacobian_dot(q, v)
        rhs = self.rows @ p_ddot - jdot @ v
        curvature = None
        if self.redundant:
            eps = 1e-4 / max(math.sqrt(v.dot(v)), 1e-12)
            centre = self._posture_residual(q)
            curvature = -(self._posture_residual(q + eps * v) - 2 * centre
                          + self._posture_residual(q - eps * v)) / eps**2
        return self._solve_linear(a, self._augment(rhs, curvature))

    def solve(self, q0: np.ndarray, target: np.ndarray) -> np.ndarray | None:
        q = np.array(q0, dtype=float)
        converged = False
        redundant = self.redundant
        for _ in range(self.max_iterations):
            if redundant:
                position, jac, residual = self._system(q)
                error = np.concatenate((self.rows @ (target - position), -residual))
            else:
                position, jac = self._point(q)
                error = self.rows @ (target - position)
            if converged:
                return q
            # Once within tolerance, take one more (undamped) Newton step: it squares the
            # error, so the solution is exact to rounding and interpolated derivatives stay
            # clean.
            converged = bool(math.sqrt(error.dot(error)) < self.tolerance)
            try:
                if converged:
                    step = self._solve_linear(jac, error)
                else:
                    step = _square_solve(jac.T @ jac + self._damping_eye, jac.T @ error)
            except np.linalg.LinAlgError:
                return None
            norm = math.sqrt(step.dot(step))
            if not math.isfinite(norm):  # a singular system (NaN) or a diverging step
                return None
            if norm > 0.5:  # keep Newton from leaping across branches
                step *= 0.5 / norm
            q = q + step
        return None

    def inside(self, q: np.ndarray) -> bool:
        """Whether ``q`` lies inside the joint limits."""
        return bool((q >= self._lower).all() and (q <= self._upper).all())

    def posture_cost(self, q: np.ndarray) -> float:
        """½ (q − q_r)ᵀ W (q − q_r) [rad²]."""
        return 0.5 * float(np.sum(self.weights * (q - self.posture) ** 2))


def _floats(key: str, value: Any) -> np.ndarray:
    try:
        return np.asarray(value, dtype=float)
    except (TypeError, ValueError) as err:
        raise ConfigError(key, value, "must be a list of numbers, one per joint") from err


_lapack: Any
try:  # NumPy's LAPACK gufuncs, as numpy.linalg calls them
    from numpy.linalg import _umath_linalg as _lapack
except ImportError:  # pragma: no cover - a NumPy without them: the public functions
    _lapack = None


def _quiet() -> np.errstate:
    """The floating-point state the IK's loops run in: a singular solve gives NaN, no warning."""
    return np.errstate(invalid="ignore", divide="ignore", over="ignore", under="ignore")


def _square_solve(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``numpy.linalg.solve(a, b)`` for one square system and a vector; NaN where singular."""
    if _lapack is None:  # pragma: no cover
        try:
            return np.linalg.solve(a, b)
        except np.linalg.LinAlgError:
            return np.full(len(b), np.nan)
    result: np.ndarray = _lapack.solve1(a, b, signature="dd->d")
    return result


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``numpy.cross`` over the last axis (length 3), broadcast, without its axis handling."""
    a0, a1, a2 = a[..., 0], a[..., 1], a[..., 2]
    b0, b1, b2 = b[..., 0], b[..., 1], b[..., 2]
    return np.stack([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0], axis=-1)


def _singular_values(a: np.ndarray) -> np.ndarray:
    """``numpy.linalg.svd(a, compute_uv=False)`` of one matrix."""
    if _lapack is None:  # pragma: no cover
        return np.linalg.svd(a, compute_uv=False)
    result: np.ndarray = _lapack.svd(a, signature="d->d")
    return result
