"""Which example-robot-data URDFs does ``load_robot`` accept, as they ship?

For every URDF in example-robot-data's share folder that Pinocchio itself loads
(``pinocchio.buildModelFromUrdf``, fixed base), load it with a generic SEA drive on every movable
joint and the last body frame as the task point, and print one row per file: accepted (with the
number of joints and of welded-link warnings) or refused (with the typed error and its reason).
The last line gives the share accepted.

    .venv/bin/python benchmarks/erd_survey.py
"""

from __future__ import annotations

import sys
import warnings
from pathlib import Path

import pinocchio as pin

from sulpes.errors import SulpesError, UrdfWarning
from sulpes.model.resources import example_robot_data_root
from sulpes.model.robot import SeaDrive, load_robot


def generic_drives(model: pin.Model) -> dict[str, SeaDrive]:
    """The shipped arm's shoulder drive on every joint of ``model`` (SPEC §2 values)."""
    return {name: SeaDrive(joint=name, motor_inertia=1.0, motor_damping=0.5, stiffness=30.0,
                           damping=2.0, torque_limit=200.0) for name in model.names[1:]}


def survey(root: Path) -> list[tuple[str, str, str]]:
    """(file, verdict, detail) for each URDF under ``root`` that Pinocchio loads."""
    rows = []
    for path in sorted(root.rglob("*.urdf")):
        name = str(path.relative_to(root))
        try:
            model = pin.buildModelFromUrdf(str(path))
        except (RuntimeError, ValueError) as err:
            rows.append((name, "pinocchio-fails", str(err).splitlines()[0][:80]))
            continue
        bodies = [f.name for f in model.frames if f.type == pin.FrameType.BODY]
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always", UrdfWarning)
            try:
                robot = load_robot(path, drives=generic_drives(model), end_effector=bodies[-1])
            except SulpesError as err:
                rows.append((name, "refused", f"{type(err).__name__}: "
                             f"{getattr(err, 'element', '')}: {getattr(err, 'problem', err)}"))
                continue
        welded = sum(issubclass(w.category, UrdfWarning) for w in caught)
        rows.append((name, "accepted", f"{robot.nq} joints, {welded} welded-link warnings"))
    return rows


def main() -> int:
    root = example_robot_data_root()
    if root is None:
        print("example-robot-data is not installed", file=sys.stderr)
        return 1
    rows = survey(root)
    width = max(len(r[0]) for r in rows)
    for name, verdict, detail in rows:
        print(f"{name:<{width}}  {verdict:<15}  {detail}")
    loads = [r for r in rows if r[1] != "pinocchio-fails"]
    accepted = sum(r[1] == "accepted" for r in loads)
    print(f"\nPinocchio loads {len(loads)} of {len(rows)} URDFs; load_robot accepts {accepted} "
          f"of those ({100 * accepted / len(loads):.0f} %), refuses {len(loads) - accepted}.")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
