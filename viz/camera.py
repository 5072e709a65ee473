"""The camera that looks at a task: square on to the plane that best fits it, tilted up over a
vertical plane, and far enough back that the whole path and the arm are in view.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import meshcat
import numpy as np
import pinocchio as pin

from .scene import _ROOT, ArmScene

if TYPE_CHECKING:
    from sulpes import SimulationResult

__all__ = ["frame_camera", "look_at_task", "task_normal", "view_direction"]


_CAMERA_FOV_DEG = 75.0
"""meshcat's default perspective camera: vertical field of view [deg]."""

_EYE_LIFT = 0.35
"""Upward tilt of the view over a vertical task plane (tan of ~19°): the ground is never
seen edge-on."""


def task_normal(points: np.ndarray) -> np.ndarray:
    """Unit normal of the plane that best fits ``points`` (N, 3); for points on a line, the
    normal of the vertical plane through it (world −y for a line in x–z)."""
    points = np.asarray(points, dtype=float).reshape(-1, 3)
    points = points[::max(len(points) // 4000, 1)]  # a path of 200k samples: 4000 will do
    centre = points.mean(axis=0)
    if len(points) < 3:
        return np.array([0.0, -1.0, 0.0])
    _, sigma, vt = np.linalg.svd(points - centre, full_matrices=False)  # vt: (3, 3)
    if sigma[0] < 1e-9:
        return np.array([0.0, -1.0, 0.0])
    if sigma[1] < 1e-6 * sigma[0]:  # a line: look at it from the side, horizontally
        direction = vt[0]
        for hint in (np.array([0.0, -1.0, 0.0]), np.array([1.0, 0.0, 0.0])):
            normal = hint - (hint @ direction) * direction
            if np.linalg.norm(normal) > 1e-6:
                return normal / np.linalg.norm(normal)
    return vt[2] / np.linalg.norm(vt[2])


def view_direction(normal: np.ndarray) -> np.ndarray:
    """From where the camera looks at a plane of ``normal``: along the normal, from its upper
    side (from the front, −y, for a vertical plane), raised to at least ~19° above the horizon
    so that the ground is never seen edge-on, and tipped a little off the vertical for a
    horizontal plane (the orbit controls cannot look straight down)."""
    n = np.asarray(normal, dtype=float) / np.linalg.norm(normal)
    if abs(n[2]) > 0.2:
        n = n if n[2] > 0 else -n
    else:
        front = -n[1] if abs(n[1]) > 1e-9 else n[0]
        n = n if front >= 0 else -n
    lowest = np.sin(np.arctan(_EYE_LIFT))
    highest = 0.95
    horizontal = n[:2] if np.linalg.norm(n[:2]) > 1e-9 else np.array([0.0, -1.0])
    horizontal = horizontal / np.linalg.norm(horizontal)
    height = float(np.clip(n[2], lowest, highest))
    eye = np.append(horizontal * np.sqrt(1 - height**2), height)
    return eye / np.linalg.norm(eye)


def frame_camera(vis: meshcat.Visualizer, points: np.ndarray, normal: np.ndarray,
                 distance: float | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Point the default camera at the centre of ``points`` (N, 3) [m], far enough that they
    all fit in view, looking at the plane of ``normal`` (see :func:`view_direction`).  Call it
    after :meth:`ArmScene.draw`.

    Returns:
        The target (3,) and the camera position (3,), world frame [m].
    """
    points = np.asarray(points, dtype=float).reshape(-1, 3)
    low, high = points.min(axis=0), points.max(axis=0)
    centre = 0.5 * (low + high)
    radius = float(np.max(np.linalg.norm(points - centre, axis=1))) + 0.05
    if distance is None:
        distance = 1.1 * radius / np.sin(np.radians(_CAMERA_FOV_DEG) / 2)
    offset = distance * view_direction(normal)
    # meshcat's orbit controls always look at (and turn about) the world origin, so the scene,
    # its ground grid and axes are shifted to put ``centre`` there.  Call this after drawing.
    shift = pin.SE3(np.eye(3), -centre).homogeneous
    for node in (_ROOT, "/Grid", "/Axes"):
        vis[node].set_transform(shift)
    vis["/Cameras/default"].set_transform(np.eye(4))
    # The camera's own frame is three.js's y-up frame, rotated +90° about world x.
    vis["/Cameras/default/rotated/<object>"].set_property(
        "position", [float(offset[0]), float(offset[2]), float(-offset[1])])
    return centre, centre + offset


def look_at_task(vis: meshcat.Visualizer, result: SimulationResult,
                 distance: float | None = None, *, scene: ArmScene | None = None) -> None:
    """Point the default camera at the task and the robot, looking at the task's plane.

    The view is centred on the desired path and (with ``scene``) the robot at the run's first
    sample, from far enough that both fit, along the normal of the plane that best fits the
    path, lifted so that the ground is not seen edge-on (:func:`frame_camera`).
    """
    points = np.asarray(result.p_desired, dtype=float)
    normal = task_normal(points)
    if scene is not None:
        points = np.vstack([points, scene.points(result.theta_link[0])])
    frame_camera(vis, points, normal, distance)
