"""Help for bringing a new robot: what sulpes sees in a URDF, and a sidecar to start from.

* :func:`inspect_text` (``sulpes robot inspect URDF [--sea FILE]``): every joint with its type,
  whether it moves, and its limits; each link's mass and the total; the frames that can carry
  the task point; the reach of that point; the SEA drives, and what a sidecar must still give.
* :func:`sidecar_skeleton` and :func:`write_sidecar` (``sulpes robot sidecar URDF --joints
  a,b,c --out FILE``): a sidecar TOML that drives the chosen joints, locks every other one and
  names the task point.  Its drive numbers are the shipped arm's scaled by the joint-inertia
  ratio of :mod:`sulpes.studies.gains`, each with a comment that says where it comes from, and it
  ends
  with a run config for a circle that sulpes' own inverse kinematics has checked to be
  reachable by the chosen joints.

A URDF is a path, a robot shipped with sulpes (``sulpes_arm``) or a robot of
example-robot-data's loaders (``panda``, ``ur5``).

The package's modules, each one job: :mod:`~sulpes.robot_tools.tree` (the URDF's tree, finding
a URDF by name), :mod:`~sulpes.robot_tools.reach` (the model and the task point's reach),
:mod:`~sulpes.robot_tools.inspection` (``inspect``), :mod:`~sulpes.robot_tools.circle` (a
reachable task) and :mod:`~sulpes.robot_tools.drafting` (``sidecar``).
"""

from sulpes.robot_tools.circle import CircleSuggestion, suggest_circle
from sulpes.robot_tools.drafting import SidecarPlan, plan_sidecar, sidecar_skeleton, write_sidecar
from sulpes.robot_tools.inspection import inspect_text
from sulpes.robot_tools.reach import REACH_SAMPLES, frame_positions, reach_range
from sulpes.robot_tools.tree import find_urdf

__all__ = ["CircleSuggestion", "SidecarPlan", "find_urdf", "frame_positions", "inspect_text",
           "plan_sidecar", "reach_range", "sidecar_skeleton", "suggest_circle", "write_sidecar",
           "REACH_SAMPLES"]
