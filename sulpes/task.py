"""The hand's task and its joint-space reference (kept for ``from sulpes.task import ...``).

The code lives in :mod:`sulpes.tasks`: the :class:`Task` interface and its kinds in
:mod:`sulpes.tasks.kinds`, the IK in :mod:`sulpes.tasks.ik`.
"""

from sulpes.tasks import (
    TASK_KINDS,
    CircleTask,
    FigureEightTask,
    JointTrajectory,
    ReachTask,
    SampledPathTask,
    Task,
    arm_plane,
    plane_axes,
    reach,
    read_path_csv,
    solve_joint_trajectory,
)

__all__ = ["TASK_KINDS", "CircleTask", "FigureEightTask", "JointTrajectory", "ReachTask",
           "SampledPathTask", "Task", "arm_plane", "plane_axes", "reach", "read_path_csv",
           "solve_joint_trajectory"]
