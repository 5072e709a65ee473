"""``sulpes robot inspect|sidecar``: help for bringing a robot (:mod:`sulpes.robot_tools`,
docs/urdf.md).
"""

from __future__ import annotations

import argparse
from typing import TYPE_CHECKING, Any

from sulpes.commands.common import EXIT_OK
from sulpes.errors import SulpesError

if TYPE_CHECKING:
    pass

__all__ = ["add_robot_parser", "cmd_robot_inspect", "cmd_robot_sidecar"]


def cmd_robot_inspect(args: argparse.Namespace) -> int:
    """``sulpes robot inspect``: print what sulpes sees in a URDF."""
    from sulpes.robot_tools import inspect_text

    print(inspect_text(args.urdf, args.sea))
    return EXIT_OK


def cmd_robot_sidecar(args: argparse.Namespace) -> int:
    """``sulpes robot sidecar``: write a sidecar skeleton for the chosen joints."""
    from sulpes.robot_tools import write_sidecar

    joints = [j.strip() for j in args.joints.split(",") if j.strip()]
    if not joints:
        raise SulpesError("--joints: give the joints to drive, comma-separated "
                          "(sulpes robot inspect URDF lists them)")
    path = write_sidecar(args.urdf, joints, args.out, force=args.force,
                         end_effector=args.end_effector)
    print(f"wrote {path}. Its last lines are a run config with a circle these joints can reach:"
          "\nsave them without the leading '# ' next to it as a .toml file and run\n"
          "  sulpes run --config THAT_FILE --out RUN")
    return EXIT_OK


def add_robot_parser(sub: Any) -> None:
    """Add ``sulpes robot`` and its subcommands to ``sub``."""
    robot = sub.add_parser("robot", help="inspect a URDF, or write a SEA sidecar for it")
    robot_sub = robot.add_subparsers(dest="robot_command", required=True)
    ins = robot_sub.add_parser("inspect", help="joints, limits, masses and reach of a URDF")
    ins.add_argument("urdf", help="a URDF file (or a shipped robot's name)")
    ins.add_argument("--sea", help="SEA sidecar TOML for a URDF that declares no drives")
    ins.set_defaults(func=cmd_robot_inspect)
    car = robot_sub.add_parser("sidecar", help="write a SEA sidecar skeleton, with drive "
                                                "numbers scaled from the model and a task")
    car.add_argument("urdf", help="a URDF file (or a shipped robot's name)")
    car.add_argument("--joints", required=True, help="the joints to drive, comma-separated")
    car.add_argument("--end-effector",
                     help="the hand's frame (default: the end of the chain the joints carry)")
    car.add_argument("--out", required=True, help="sidecar TOML to write")
    car.add_argument("--force", action="store_true", help="overwrite an existing file")
    car.set_defaults(func=cmd_robot_sidecar)
