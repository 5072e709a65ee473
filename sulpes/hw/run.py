"""``sulpes hw run``: one controller through the real-time loop, and its run folder.

This module runs the loop on a backend (``sim``: :class:`~sulpes.hw.sim.SimDrive` with the plant
setup of :func:`sulpes.sim.setup.plant_setup`; ``canopen``) and writes the folder with the files
of :mod:`sulpes.hw.run_files`. The folder is like ``sulpes run``'s: ``config.toml`` (the
resolved configuration, with the control rate as ``[run] control_period`` and the run's length
as ``[run] duration``, plus an ``[hw]`` table for the backend), ``metrics.json`` (the paper's
metrics over the cycles that ran, and the timing summary), the log ``result.npz`` (a
:class:`~sulpes.SimulationResult` of what the drive reported, with the timing per cycle in its
diagnostics), ``timing.json`` and ``timing.png``.

On hardware there is no ground truth: the log's "true" signals are the drive's measurements.
"""

from __future__ import annotations

import dataclasses
import json
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from sulpes.controllers.base import Controller
from sulpes.errors import ConfigError, ResultFileError
from sulpes.hw.cia402 import DriveParams
from sulpes.hw.drive import Drive
from sulpes.hw.run_files import (
    loop_result,
    no_histogram,
    run_held,
    run_metrics,
    summary_lines,
    write_timing,
)
from sulpes.hw.runtime import (
    STATUS_MEANINGS,
    STATUSES,
    LoopParams,
    LoopRun,
    RealTimeLoop,
    timing_summary,
)
from sulpes.model.robot import Robot
from sulpes.sim.setup import plant_setup, run_reference
from sulpes.studies.scenarios import Scenario
from sulpes.tasks import JointTrajectory

if TYPE_CHECKING:
    from sulpes.studies.config import RunConfig

__all__ = ["BACKENDS", "HW_FILES", "STATUSES", "STATUS_MEANINGS", "HwRunOutput", "control_rate",
           "hw_run", "hw_run_config", "io_delay", "reference_for",
           # the run's files (sulpes.hw.run_files), also importable from here
           "loop_result", "run_held", "summary_lines", "write_timing"]

BACKENDS = ("sim", "canopen")
HW_FILES = ("config.toml", "metrics.json", "result.npz", "timing.json", "timing.png")
_MARGIN_S = 1.0
"""Reference beyond the run's end [s]: the plant may be stepped past it while stopping."""


@dataclass
class HwRunOutput:
    folder: Path
    run: LoopRun
    timing: dict[str, Any]
    metrics: dict[str, Any]


def reference_for(robot: Robot, scenario: Scenario, duration: float, plant_dt: float
                  ) -> JointTrajectory:
    """The joint reference on the plant grid, from 0 to ``duration`` + 1 s
    (:func:`sulpes.sim.setup.run_reference`)."""
    return run_reference(robot, scenario, duration=duration + _MARGIN_S, plant_dt=plant_dt)


def control_rate(scenario: Scenario, rate_hz: float | None = None,
                 source: Path | None = None) -> float:
    """The control rate of a hardware run [Hz]: ``rate_hz`` when given (``--rate``), else
    ``1 / control_period`` of the scenario (``[run] control_period`` of a config).

    Raises:
        ConfigError: Neither is given (the message says how to give one).
    """
    if rate_hz is not None:
        return float(rate_hz)
    if scenario.control_period is not None:
        return 1.0 / scenario.control_period
    where = f"{source}: " if source is not None else ""
    raise ConfigError(f"{where}run.control_period", None, "no control rate for the hardware "
                      "loop", "Give --rate HZ, or control_period = SECONDS in the config's "
                      "[run] table.")


def hw_run_config(config: RunConfig, out: str | Path, *, backend: str,
                  rate_hz: float | None = None, **options: Any) -> HwRunOutput:
    """:func:`hw_run` of a run config (``sulpes hw run``): the config is resolved once on its
    robot (:meth:`~sulpes.studies.config.RunConfig.resolve`: the scenario, the controller built
    once,
    the document for ``config.toml``); the rate is ``rate_hz`` or, when that is ``None``,
    ``[run] control_period`` (:func:`control_rate`); the length is the scenario's duration.

    ``options``: the other keyword arguments of :func:`hw_run`.
    """
    robot = config.load_robot()
    run = config.resolve(robot)
    rate = control_rate(run.scenario, rate_hz, config.source)
    delay = io_delay(backend, rate, options.get("actuation", "sync"))
    # The controller is built for the period the loop runs at (``--rate`` may differ from the
    # config's; uppac_hw caps its impedance damping by it) and told the backend's delay as the
    # scenario's measurement delay (uppac_hw builds its predictor for it); the plant itself has
    # no added delay.  That delay is the actuation's: the drive samples its applied-torque
    # report with its sensors (0x6077 at SYNC k is the torque of the command of SYNC k-2),
    # which a trainer's predictor is told (Trainer.with_actuation_delay; in simulate's
    # measurement delay the report is the command of k-1).
    from sulpes.controllers.trainer import CompiledTrainer, Trainer

    timing = dataclasses.replace(run.scenario, control_period=1.0 / rate,
                                 measurement_delay=delay)
    controller = config.build_controller(timing, robot)
    if isinstance(controller, (Trainer, CompiledTrainer)) and delay > 0:
        controller = controller.with_actuation_delay()
    return hw_run(robot, run.scenario, controller, out, backend=backend, rate_hz=rate,
                  duration=run.scenario.duration, config_document=run.document, **options)


def io_delay(backend: str, rate_hz: float, actuation: str = "sync") -> float:
    """The I/O delay [s] that ``backend`` states at ``rate_hz`` (:attr:`Drive.io_delay
    <sulpes.hw.drive.Drive.io_delay>`): 0 for ``sim``, one SYNC period over ``canopen`` with
    synchronous actuation."""
    if backend == "canopen":
        from sulpes.hw.canopen_drive import CanopenDrive

        return CanopenDrive.delay_for(1.0 / rate_hz, actuation)
    return 0.0


def hw_run(robot: Robot, scenario: Scenario, controller: Controller, out: str | Path, *,
           backend: str, rate_hz: float | None = None, duration: float | None = None,
           plant_dt: float = 5e-4,
           supervisor: bool = True, realtime: int = 0, interface: str = "virtual",
           channel: str | None = None, actuation: str = "sync", force: bool = False,
           miss_limit: int = 3, watchdog_periods: int = 3, hang_periods: int = 10,
           floor_duration: float = 10.0,
           config_document: dict[str, Any] | None = None) -> HwRunOutput:
    """Run ``controller`` against the backend in real time and write the run folder.

    Args:
        robot, scenario: The plant (sim backend, emulator) and the reference.
        controller: The controller object (built by ``make_controller``).
        out: Output folder.
        backend: ``sim`` or ``canopen``.
        rate_hz: Control rate [Hz]; default ``1 / scenario.control_period``
            (:func:`control_rate`).
        duration: Run length [s]; default the scenario's.
        plant_dt: Plant step of the sim backend and the emulator [s].
        supervisor: Put the safety supervisor between controller and drive.
        realtime: SCHED_FIFO priority of the loop (0: normal scheduler).
        interface: python-can interface of the canopen backend; ``virtual`` starts the drive
            emulator on that bus, anything else talks to real drives.
        channel: Bus channel (default: a fresh virtual channel name).
        actuation: RPDO actuation of the canopen backend (``sync`` or ``receipt``).
        force: Overwrite an existing run folder.
        miss_limit: Missed deadlines in a row that make a protective stop.
        watchdog_periods: The drive watchdog's periods (sim backend and emulator).
        hang_periods: Periods without a completed cycle that the loop's watchdog takes for a
            hung controller (at least 50 ms; :class:`~sulpes.hw.runtime.LoopParams`).
        floor_duration: The empty loop measured just before the run [s] (at most the run's
            length; 0: none), reported as ``timing.json``'s ``floor``.
        config_document: The resolved run configuration for ``config.toml``; its
            ``[run] control_period`` and ``duration`` are written as the ones that ran.

    Raises:
        ResultFileError: The folder holds a run and ``force`` is False (checked before the
            run starts).
        ConfigError: Unknown backend, bad rate or duration, no rate (neither ``rate_hz``
            nor the scenario's control period), or a scenario with a simulated measurement
            delay (the backends have their own).
    """
    rate_hz = control_rate(scenario, rate_hz)
    duration = scenario.duration if duration is None else duration
    if backend not in BACKENDS:
        raise ConfigError("hw.backend", backend, f"unknown; available: {', '.join(BACKENDS)}")
    folder = Path(out)
    taken = [folder / name for name in HW_FILES if (folder / name).exists()]
    if taken and not force:
        raise ResultFileError(f"{taken[0]} exists; choose another --out or pass --force.")
    params = LoopParams(rate_hz=rate_hz, duration=duration, realtime=realtime,
                        miss_limit=miss_limit, hang_periods=hang_periods,
                        floor_duration=floor_duration)
    scenario = dataclasses.replace(scenario, duration=duration)
    trajectory = reference_for(robot, scenario, duration, plant_dt)
    # the plant of the sim backend and of the drive emulator: run_scenario's start
    from sulpes.hw.sim import no_measurement_delay

    no_measurement_delay(scenario)
    setup = plant_setup(robot, scenario, trajectory)
    drive_params = DriveParams(torque_limit=tuple(robot.torque_limit.tolist()),
                               watchdog_periods=watchdog_periods)
    sup = None
    if supervisor:
        from sulpes.safety import Supervisor, SupervisorParams

        sup = Supervisor(SupervisorParams.for_robot(robot), robot.nq)
    emulator: Any = None
    restore: Callable[[], None] = _nothing
    drive: Drive
    if backend == "sim":
        from sulpes.hw.sim import SimDrive

        drive = SimDrive(robot, setup, trajectory, plant_dt=plant_dt, params=drive_params)
    else:
        from sulpes.hw.canopen_drive import CanopenDrive
        from sulpes.hw.emulator_process import start_emulator

        emulator, channel, restore = start_emulator(robot, setup, trajectory, interface,
                                                    channel, plant_dt=plant_dt,
                                                    params=drive_params, realtime=realtime)
        if channel is None:
            raise ConfigError("hw.channel", None, f"the {interface} interface needs --channel "
                              "(e.g. can0); only udp and virtual start the drive emulator")
        drive = CanopenDrive(robot.nq, channel=channel, interface=interface,
                             actuation=actuation)
    fault_reason: Callable[[], str | None] | None = None
    if emulator is not None:
        from sulpes.hw.emulator_process import emulator_events
        from sulpes.hw.sim import describe_fault

        def fault_reason() -> str | None:
            return describe_fault(emulator_events(emulator))
    started = time.perf_counter()
    try:
        run = RealTimeLoop(drive, controller, trajectory, params, supervisor=sup,
                           joint_names=robot.joint_names, fault_reason=fault_reason).run()
    finally:
        if emulator is not None:
            emulator.stop()
        restore()
    wall = time.perf_counter() - started
    drive_events = _drive_events(drive, emulator)
    timing = timing_summary(run)
    timing["backend"] = backend
    timing["io_delay_s"] = drive.io_delay
    timing["load_average"] = _load_average()
    result = loop_result(robot, scenario, controller, run, wall_time=wall, extra={
        "hw": {"backend": backend, "drive": drive.describe(), "timing": no_histogram(timing),
               "loop_events": run.events, "drive_events": drive_events,
               "supervisor_events": run.supervisor_events}})
    metrics = run_metrics(result, scenario, controller, timing)
    folder.mkdir(parents=True, exist_ok=True)
    document = dict(config_document or {})
    # One name for each time: the rate is [run] control_period, the length [run] duration.
    document["run"] = {**document.get("run", {}), "duration": duration,
                       "control_period": 1.0 / rate_hz}
    document["hw"] = {"backend": backend, "plant_dt": plant_dt, "supervisor": supervisor,
                      "io_delay": drive.io_delay,
                      "realtime": realtime, "interface": interface, "actuation": actuation,
                      "miss_limit": params.miss_limit, "hang_periods": params.hang_periods,
                      "floor_duration": params.floor_duration, "spin": params.spin,
                      "sample_tolerance": params.sample_tolerance,
                      "torque_slope": drive_params.torque_slope,
                      "watchdog_periods": drive_params.watchdog_periods}
    from sulpes.studies.config import to_toml

    (folder / "config.toml").write_text(to_toml(document))
    result.save(folder / "result.npz", overwrite=True)
    (folder / "metrics.json").write_text(json.dumps(metrics, indent=2, allow_nan=False) + "\n")
    write_timing(folder, run, timing)
    return HwRunOutput(folder, run, timing, metrics)


def _nothing() -> None:
    pass


def _load_average() -> list[float] | None:
    try:
        return [round(x, 2) for x in __import__("os").getloadavg()]
    except (OSError, AttributeError):
        return None


def _drive_events(drive: Drive, emulator: Any) -> list[dict[str, Any]]:
    if emulator is not None:
        from sulpes.hw.emulator_process import emulator_events

        return [e.as_dict() for e in emulator_events(emulator)]
    logic = getattr(drive, "logic", None)
    return [] if logic is None else [e.as_dict() for e in logic.events]


