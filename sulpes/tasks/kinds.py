"""The hand's task P_d(t): the :class:`Task` interface and its kinds.

Every task gives the desired position of the task point (the robot's end-effector frame) in the
world frame, and its first two time derivatives, vectorised over time::

    task.position(t)      P_d(t)  [m]      shape (3,) for a scalar t, (N, 3) for t of shape (N,)
    task.velocity(t)      Ṗ_d(t)  [m/s]
    task.acceleration(t)  P̈_d(t)  [m/s²]

The kinds (``kind`` is the ``[task] kind`` key of a run config):

* ``circle`` (:class:`CircleTask`): SPEC §2's circle, in any plane (centre, normal, radius).
* ``figure_eight`` (:class:`FigureEightTask`): a lemniscate of Gerono in any plane.
* ``reach`` (:class:`ReachTask`): minimum-jerk point-to-point reaching, out and back, with dwell
  times at both ends (the classic rehabilitation exercise).
* ``path`` (:class:`SampledPathTask`): a sampled hand path (a CSV file or arrays of t, x, y, z),
  resampled by a cubic spline through every sample that starts and ends at rest (zero
  velocity and acceleration), so P_d is C² everywhere.

Each task also names a plane (``plane``: rows u, v; ``normal`` = u × v; ``origin``, a point of
it): the plane the task lies in when it is planar, else the plane that best fits it.  Metrics
and plots project on it, the viewer looks at it, and a planar arm's task must lie in the arm's
plane of motion (:mod:`sulpes.tasks.ik` checks this).

Tasks are frozen dataclasses of plain numbers, so ``dataclasses.asdict(task)`` is their
complete description (a CSV path task records the file, not its samples).

The interface and its helpers are in :mod:`sulpes.tasks.base`; each kind has its module
(:mod:`~sulpes.tasks.circle`, :mod:`~sulpes.tasks.figure_eight`, :mod:`~sulpes.tasks.reach`,
:mod:`~sulpes.tasks.path`), and this one gathers them.
"""

from __future__ import annotations

from sulpes.tasks.base import Task, plane_axes
from sulpes.tasks.circle import CircleTask
from sulpes.tasks.figure_eight import FigureEightTask
from sulpes.tasks.path import SampledPathTask, read_path_csv
from sulpes.tasks.reach import ReachTask

__all__ = ["CircleTask", "FigureEightTask", "ReachTask", "SampledPathTask", "TASK_KINDS", "Task",
           "plane_axes", "read_path_csv"]


TASK_KINDS: dict[str, type[Task]] = {
    "circle": CircleTask,
    "figure_eight": FigureEightTask,
    "reach": ReachTask,
    "path": SampledPathTask,
}
"""The ``[task] kind`` names and their classes."""
