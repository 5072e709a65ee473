"""From simulation to a robot: the drive seam, the real-time loop, and the CANopen backend.

* :class:`Drive` (:mod:`sulpes.hw.drive`): ``open/enable/read/write/idle/quick_stop/close``;
* :class:`SimDrive` (:mod:`sulpes.hw.sim`): the simulator's SEA plant behind the seam;
* :class:`RealTimeLoop` (:mod:`sulpes.hw.runtime`): absolute deadlines, timing buffers, the
  missed-deadline policy, quick stop on every way out;
* :class:`CanopenDrive` (:mod:`sulpes.hw.canopen_drive`) and :class:`DriveEmulator`
  (:mod:`sulpes.hw.emulator`): CiA 402 cyclic synchronous torque over CAN, with the shipped
  EDS (:mod:`sulpes.hw.eds`); :class:`EmulatorProcess` runs the emulator in a process of its
  own on the loopback :class:`UdpBus` (:mod:`sulpes.hw.udpbus`); these need the ``hw`` extra
  (``pip install 'sulpes[hw]'``).

Names are imported lazily so that ``import sulpes.hw`` needs neither canopen nor python-can.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

_EXPORTS = {
    "Drive": "sulpes.hw.drive",
    "SimDrive": "sulpes.hw.sim",
    "RealTimeLoop": "sulpes.hw.runtime",
    "LoopParams": "sulpes.hw.runtime",
    "LoopRun": "sulpes.hw.runtime",
    "timing_summary": "sulpes.hw.runtime",
    "DriveLogic": "sulpes.hw.cia402",
    "DriveParams": "sulpes.hw.cia402",
    "State": "sulpes.hw.cia402",
    "CanopenDrive": "sulpes.hw.canopen_drive",
    "DriveEmulator": "sulpes.hw.emulator",
    "EmulatorProcess": "sulpes.hw.emulator_process",
    "UdpBus": "sulpes.hw.udpbus",
    "EDS_PATH": "sulpes.hw.eds",
    "hw_run": "sulpes.hw.run",
    "run_held": "sulpes.hw.run",
    "summary_lines": "sulpes.hw.run",
    "STATUSES": "sulpes.hw.runtime",
}

__all__ = [
    "Drive",
    "SimDrive",
    "RealTimeLoop",
    "LoopParams",
    "LoopRun",
    "timing_summary",
    "DriveLogic",
    "DriveParams",
    "State",
    "CanopenDrive",
    "DriveEmulator",
    "EmulatorProcess",
    "UdpBus",
    "EDS_PATH",
    "hw_run",
    "run_held",
    "summary_lines",
    "STATUSES",
]

if TYPE_CHECKING:
    from sulpes.hw.canopen_drive import CanopenDrive
    from sulpes.hw.cia402 import DriveLogic, DriveParams, State
    from sulpes.hw.drive import Drive
    from sulpes.hw.eds import EDS_PATH
    from sulpes.hw.emulator import DriveEmulator
    from sulpes.hw.emulator_process import EmulatorProcess
    from sulpes.hw.run import hw_run, run_held, summary_lines
    from sulpes.hw.runtime import STATUSES, LoopParams, LoopRun, RealTimeLoop, timing_summary
    from sulpes.hw.sim import SimDrive
    from sulpes.hw.udpbus import UdpBus


def __getattr__(name: str) -> Any:
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module 'sulpes.hw' has no attribute {name!r}")
    return getattr(importlib.import_module(module), name)
