"""Hand tasks and their joint-space references.

:mod:`sulpes.tasks.kinds` holds the :class:`Task` interface and its kinds (circle, figure-eight,
minimum-jerk reach, sampled path); :mod:`sulpes.tasks.ik` maps any task to θ_d, θ̇_d, θ̈_d, and
:mod:`sulpes.tasks.cache` keeps its results, keyed by content, for later calls.
``sulpes.tasks`` re-exports the same names.
"""

from sulpes.tasks.ik import JointTrajectory, arm_plane, reach, solve_joint_trajectory
from sulpes.tasks.kinds import (
    TASK_KINDS,
    CircleTask,
    FigureEightTask,
    ReachTask,
    SampledPathTask,
    Task,
    plane_axes,
    read_path_csv,
)

__all__ = ["TASK_KINDS", "CircleTask", "FigureEightTask", "JointTrajectory", "ReachTask",
           "SampledPathTask", "Task", "arm_plane", "plane_axes", "reach", "read_path_csv",
           "solve_joint_trajectory"]
