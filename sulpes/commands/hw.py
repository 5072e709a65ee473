"""``sulpes hw run``: the hardware seam and the real-time loop (:mod:`sulpes.hw`,
docs/hardware.md).
"""

from __future__ import annotations

import argparse
from typing import TYPE_CHECKING, Any

from sulpes.commands.common import EXIT_FAILED, EXIT_OK, run_config

if TYPE_CHECKING:
    pass

__all__ = ["add_hw_parser", "cmd_hw_run"]


def cmd_hw_run(args: argparse.Namespace) -> int:
    """``sulpes hw run``: the real-time loop against the sim or canopen backend."""
    from sulpes.hw.run import hw_run_config, run_held, summary_lines

    # The config is resolved once (its controller built once); the rate is --rate, else
    # 1 / [run] control_period of the config.
    output = hw_run_config(run_config(args), args.out, backend=args.backend, rate_hz=args.rate,
                           plant_dt=args.plant_dt, supervisor=not args.no_supervisor,
                           realtime=args.realtime, interface=args.interface,
                           channel=args.channel, actuation=args.actuation, force=args.force,
                           miss_limit=args.miss_limit,
                           watchdog_periods=args.watchdog_periods)
    for line in summary_lines(output.timing):
        print(line)
    print(f"wrote {output.folder}/config.toml, metrics.json, result.npz, timing.json and "
          "timing.png")
    # 0 only when the run held (every cycle, no stop, the assist never held at zero); 1 when it
    # stopped or ended early, and on an error.
    return EXIT_OK if run_held(output.timing) else EXIT_FAILED


def add_hw_parser(sub: Any) -> None:
    """Add ``sulpes hw`` and its subcommands to ``sub``."""
    hw = sub.add_parser("hw", help="run a controller in real time against a drive")
    hw_sub = hw.add_subparsers(dest="hw_command", required=True)
    run = hw_sub.add_parser("run", help="the real-time loop against the sim or canopen backend")
    run.add_argument("--backend", choices=("sim", "canopen"), required=True)
    run.add_argument("--controller", required=True,
                     help="uppac, nnsmc, blftc, pd, or an extension: uppac_kf, uppac_aan, "
                          "uppac_speed, uppac_hw")
    run.add_argument("--rate", type=float,
                     help="control rate [Hz] (default: 1 / [run] control_period of --config)")
    run.add_argument("--duration", type=float, required=True, help="run length [s]")
    run.add_argument("--out", required=True, help="output folder")
    run.add_argument("--config", help="TOML run config (robot, case, gains)")
    run.add_argument("--urdf", help="robot description (default: the shipped arm)")
    run.add_argument("--sea", help="SEA sidecar TOML")
    run.add_argument("--case", type=int, choices=(1, 2), help="paper case (default 1)")
    run.add_argument("--plant-dt", type=float, default=5e-4,
                     help="plant step of the sim backend and the emulator [s] (default 5e-4)")
    run.add_argument("--no-supervisor", action="store_true",
                     help="send the controller's torque to the drive without the supervisor")
    run.add_argument("--realtime", type=int, default=0, metavar="PRIORITY",
                     help="SCHED_FIFO priority 1-99 for the loop (default 0: normal)")
    run.add_argument("--interface", default="udp",
                     help="python-can interface (udp: the drive emulator in its own process "
                          "on a loopback bus; virtual: in this process; socketcan: real drives)")
    run.add_argument("--channel", help="CAN channel (default: a fresh virtual channel)")
    run.add_argument("--actuation", choices=("sync", "receipt"), default="sync",
                     help="RPDO actuation: at the next SYNC (default) or on receipt")
    run.add_argument("--miss-limit", type=int, default=3,
                     help="missed deadlines in a row that stop (default 3)")
    run.add_argument("--watchdog-periods", type=int, default=3,
                     help="drive watchdog: periods without a target that fault (default 3)")
    run.add_argument("--force", action="store_true", help="overwrite an existing run folder")
    run.add_argument("--quiet", action="store_true", help=argparse.SUPPRESS)
    run.set_defaults(func=cmd_hw_run)
