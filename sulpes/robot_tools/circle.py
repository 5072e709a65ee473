"""A circle that a robot's task point can follow, checked by sulpes' own inverse kinematics
(the task a drafted sidecar suggests).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from sulpes.errors import ConfigError, WorkspaceError
from sulpes.robot_tools.reach import _UNBOUNDED

if TYPE_CHECKING:
    from sulpes.model.robot import Robot
    from sulpes.tasks import CircleTask, JointTrajectory

__all__ = ["CircleSuggestion", "suggest_circle"]


_TASK_PERIOD = 5.0
"""Period of the suggested circle [s] (the paper's)."""
_MAX_RADIUS = 0.15
"""Largest suggested circle radius [m] (the paper's)."""
_MIN_RADIUS = 0.02
"""Smallest suggested circle radius [m]."""
_LIMIT_MARGIN = 0.05
"""Least distance of the suggested circle's joint path from the joint limits [rad]."""


@dataclass(frozen=True)
class CircleSuggestion:
    """A circle the task point can follow (:func:`suggest_circle`)."""

    task: CircleTask
    normal: np.ndarray
    """The normal the circle was built from (write it as the run config's ``normal``)."""
    trajectory: JointTrajectory
    """Its joint path over one turn (101 samples)."""


def suggest_circle(robot: Robot, *, period: float = _TASK_PERIOD, seed: int = 0,
                   tries: int = 12) -> CircleSuggestion:
    """A circle the robot's task point can follow, checked by :func:`solve_joint_trajectory`.

    Postures inside the limits are scored by the two best singular values of the task
    Jacobian and their distance from the limits; the centre is the task point of a good
    posture, the plane is spanned by the two directions the arm moves its hand in best there
    (a planar arm's own plane), and the radius (2 to 15 cm) keeps the joint path inside the
    limits.  A candidate counts only if the IK solves one full turn, the joints stay
    ``_LIMIT_MARGIN`` inside their limits and below half their speed limits.

    Returns:
        The circle, its normal and its joint path over one turn.

    Raises:
        ConfigError: The joints cannot track a position task, or no candidate passed.
    """
    from sulpes.tasks import CircleTask, arm_plane, plane_axes, solve_joint_trajectory

    n = robot.nq
    plane = arm_plane(robot)
    if plane is None and n < 3:
        raise ConfigError("--joints", list(robot.joint_names),
                          "these two joints move the task point out of any one plane, so it "
                          "needs a 3-D task, and that needs three or more moving joints",
                          "Add a joint, or choose joints whose axes are parallel.")
    rows = np.eye(3) if plane is None else np.array(plane_axes(plane[0]))
    lo = np.where(np.isfinite(robot.position_lower), robot.position_lower, -_UNBOUNDED)
    hi = np.where(np.isfinite(robot.position_upper), robot.position_upper, _UNBOUNDED)
    span = hi - lo
    rng = np.random.default_rng(seed)
    postures = np.vstack([0.5 * (lo + hi), rng.uniform(lo + 0.2 * span, hi - 0.2 * span,
                                                       size=(200, n))])
    scored = []
    for q in postures:
        jac = rows @ robot.end_effector_jacobian(q)
        left, sigma, _ = np.linalg.svd(jac)
        margin = float(np.min(np.minimum(q - lo, hi - q)))
        if plane is None:
            conditioning = sigma[2] / sigma[0]
            if conditioning < 0.1:
                continue
            second = sigma[1]
        else:
            conditioning = sigma[1] / sigma[0]
            second = sigma[1]
        radius = min(_MAX_RADIUS, 0.5 * second * margin)
        radius = math.floor(radius * 100.0) / 100.0
        if radius >= _MIN_RADIUS:
            below = bool(robot.end_effector_position(q)[2] < 0.0)  # under the base: last
            scored.append((radius, below, conditioning, q, left))
    scored.sort(key=lambda s: (-s[0], s[1], -s[2]))
    times = np.linspace(0.0, period, 101)
    tried = []
    for radius, _, _, q, left in scored[:tries]:
        point = robot.end_effector_position(q)
        if plane is None:
            normal = np.round(left[:, 2], 3)
            normal = normal if normal[np.argmax(np.abs(normal))] > 0 else -normal
            center = np.round(point, 3)
        else:
            normal = plane[0]
            u, v = (np.asarray(a) for a in plane_axes(normal))
            center = plane[1] * normal + round(float(point @ u), 3) * u \
                + round(float(point @ v), 3) * v
        for r in (radius, math.floor(radius * 50.0) / 100.0):
            if r < _MIN_RADIUS:
                continue
            task = CircleTask.in_plane(center=tuple(center), normal=tuple(normal), radius=r,
                                       period=period)
            try:
                path = solve_joint_trajectory(robot, task, times)
            except WorkspaceError as err:
                tried.append(f"centre {center.round(3).tolist()} r {r}: {err}")
                continue
            inside = np.minimum(path.theta - robot.position_lower,
                                robot.position_upper - path.theta)
            fast = np.max(np.abs(path.dtheta) / robot.velocity_limit)
            if np.min(inside) < _LIMIT_MARGIN or fast > 0.5:
                tried.append(f"centre {center.round(3).tolist()} r {r}: too close to a limit")
                continue
            return CircleSuggestion(task, np.asarray(normal, dtype=float), path)
    raise ConfigError("--joints", list(robot.joint_names),
                      f"no circle of {_MIN_RADIUS * 100:.0f} cm or more was found that these "
                      f"joints can follow ({len(tried)} tried"
                      f"{': ' + tried[0] if tried else ''})",
                      "Choose other joints, or wider limits in the sidecar.")
