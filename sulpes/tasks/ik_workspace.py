"""The IK's first point (solved from a set of starts inside the joint limits) and the
:class:`~sulpes.errors.WorkspaceError` that says why a task point is not reached.
"""

from __future__ import annotations

import math
from typing import NoReturn

import numpy as np

from sulpes.errors import WorkspaceError
from sulpes.model.robot import Robot
from sulpes.tasks.ik_solver import _limits, _sample_configurations, _TaskIk

__all__: list[str] = []


_RANDOM_STARTS = 96
"""Starts of the first IK point for arms of four or more joints (a grid for fewer)."""


def _first_solution(robot: Robot, solver: _TaskIk, target: np.ndarray,
                    t0: float, seed: np.ndarray | None) -> np.ndarray:
    lo, hi = _limits(robot)
    mid = 0.5 * (lo + hi)
    if seed is not None:
        starts = [np.asarray(seed, dtype=float)]
    elif robot.nq <= 3:
        grid = [np.linspace(lo[i], hi[i], 7)[1:-1] for i in range(robot.nq)]
        starts = [mid] + [np.array(p) for p in np.array(np.meshgrid(*grid)).reshape(robot.nq, -1).T]
    else:
        starts = [mid, *_sample_configurations(robot, _RANDOM_STARTS, seed=2)]
    found = [q for q in (solver.solve(s, target) for s in starts)
             if q is not None and solver.inside(q)]
    if not found:
        _raise_unreachable(robot, solver.rows, t0, target, continuing=False)
    if robot.nq <= 3:
        return min(found, key=lambda q: float(np.sum(((q - mid) / (hi - lo)) ** 2)))
    return min(found, key=solver.posture_cost)


_CONE_DEGREES = 10.0
"""Half-angle of the cone around a task point's direction in which its reach is sampled."""

_REACHED = 1e-4
"""A task point this close to a posture inside the joint limits counts as reachable [m]."""


def _nearest_reachable(robot: Robot, rows: np.ndarray, target: np.ndarray,
                       starts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The posture inside the joint limits whose task point comes nearest ``target`` (on the
    task's rows), and that point: projected Gauss–Newton from the ``starts``."""
    lo, hi = _limits(robot)
    best_q, best_p, best_gap = starts[0], robot.end_effector_position(starts[0]), math.inf
    for start in starts:
        q = np.array(start, dtype=float)
        for _ in range(60):
            error = rows @ (target - robot.end_effector_position(q))
            jac = rows @ robot.end_effector_jacobian(q)
            step = np.linalg.solve(jac.T @ jac + 1e-6 * np.eye(len(q)), jac.T @ error)
            norm = float(np.linalg.norm(step))
            if norm > 0.3:
                step *= 0.3 / norm
            q = np.clip(q + step, lo, hi)
            if norm < 1e-12:
                break
        p = robot.end_effector_position(q)
        gap = float(np.linalg.norm(rows @ (target - p)))
        if gap < best_gap:
            best_q, best_p, best_gap = q, p, gap
    return best_q, best_p


def _raise_unreachable(robot: Robot, rows: np.ndarray, t: float, point: np.ndarray, *,
                       continuing: bool) -> NoReturn:
    """A WorkspaceError that says why the point is not reached.

    Every distance in the message is measured the same way: from the first joint's origin,
    in the arm's plane for a planar arm, in 3D otherwise; the reach is sampled over postures
    inside the joint limits, overall and within a cone around the point's direction.
    """
    rng = np.random.default_rng(0)
    lo, hi = _limits(robot)
    postures = rng.uniform(lo, hi, size=(4000, robot.nq))
    base = robot.model.jointPlacements[1].translation
    reached = np.array([rows @ (robot.end_effector_position(q) - base) for q in postures])
    radii = np.linalg.norm(reached, axis=1)
    offset = rows @ (point - base)
    distance = float(np.linalg.norm(offset))
    closest = np.argsort(np.linalg.norm(reached - offset, axis=1))[:6]
    q_near, p_near = _nearest_reachable(robot, rows, point, postures[closest])
    gap = float(np.linalg.norm(rows @ (point - p_near)))
    near_radius = float(np.linalg.norm(rows @ (p_near - base)))
    lo_reach = min(float(radii.min()), near_radius)
    hi_reach = max(float(radii.max()), near_radius)
    where = "in the arm's plane" if len(rows) == 2 else "in 3D"
    head = (f"The task point at t = {t:.4f} s, {np.round(point, 6).tolist()} m "
            f"({distance:.4f} m from the first joint's origin {np.round(base, 4).tolist()} m, "
            f"{where}), cannot be reached inside the joint limits"
            f"{' continuing from the previous point' if continuing else ''}. The arm reaches "
            f"about {lo_reach:.3f}–{hi_reach:.3f} m from its first joint {where} (sampled "
            "over its joint limits).")
    if gap <= _REACHED:
        why = (f" The point itself is reachable (joints {np.round(q_near, 4).tolist()} rad "
               f"put the hand {gap:.1e} m from it), but "
               + ("the motion from the previous point runs into a joint limit on the way "
                  "(the arm would have to switch posture)." if continuing else
                  "the IK did not converge to it from its starting postures (it lies at the "
                  "edge of the workspace)."))
        fix = " Move the task away from the joint limits, or give ik.posture near that " \
              "posture."
    else:
        if distance > hi_reach:
            cause = f"it lies {distance - hi_reach:.4f} m beyond the arm's longest reach"
        elif distance < lo_reach:
            cause = f"it lies {lo_reach - distance:.4f} m inside the arm's shortest reach"
        else:
            cosine = (reached @ offset) / np.maximum(radii * max(distance, 1e-12), 1e-12)
            cone = radii[cosine >= math.cos(math.radians(_CONE_DEGREES))]
            if distance < 1e-9:
                cause = "it is the first joint's origin itself"
            elif len(cone) >= 3:
                cause = (f"its distance is within the overall reach, but in its direction "
                         f"(within {_CONE_DEGREES:g}°) the joint limits let the arm reach "
                         f"only {cone.min():.3f}–{cone.max():.3f} m")
            else:
                cause = (f"its distance is within the overall reach, but no posture inside "
                         f"the joint limits points the arm within {_CONE_DEGREES:g}° of its "
                         "direction")
        why = (f" It is out of reach: {cause}. The nearest point found that the arm "
               f"reaches is {np.round(p_near, 4).tolist()} m, {gap:.4f} m away (joints "
               f"{np.round(q_near, 4).tolist()} rad).")
        fix = " Move or shrink the task, or unlock a joint."
    raise WorkspaceError(head + why + fix, time=t, point=point, reach=(lo_reach, hi_reach),
                         distance=distance, nearest=p_near)
