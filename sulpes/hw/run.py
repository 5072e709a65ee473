"""``sulpes hw run``: one controller through the real-time loop, and its run folder.

The folder is like ``sulpes run``'s: ``config.toml`` (the resolved configuration, with the
control rate as ``[run] control_period`` and the run's length as ``[run] duration``, plus an
``[hw]`` table for the backend), ``metrics.json`` (the paper's metrics over the cycles that
ran, and the timing summary), the log ``result.npz`` (a :class:`~sulpes.SimulationResult` of
what the drive reported, with the timing per cycle in its diagnostics), ``timing.json`` and
``timing.png``.

On hardware there is no ground truth: the log's "true" signals are the drive's measurements.
"""

from __future__ import annotations

import dataclasses
import json
import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from sulpes.controllers.base import Controller
from sulpes.errors import ConfigError, ResultFileError
from sulpes.hw.cia402 import DriveParams
from sulpes.hw.drive import Drive
from sulpes.hw.runtime import (
    STATUS_MEANINGS,
    STATUSES,
    LoopParams,
    LoopRun,
    RealTimeLoop,
    loop_held,
    timing_summary,
)
from sulpes.model.robot import Robot
from sulpes.studies.scenarios import Scenario
from sulpes.tasks import JointTrajectory, solve_joint_trajectory

if TYPE_CHECKING:
    from sulpes.studies.config import RunConfig

__all__ = ["BACKENDS", "HW_FILES", "STATUSES", "STATUS_MEANINGS", "HwRunOutput", "control_rate",
           "hw_run", "hw_run_config", "loop_result", "run_held", "summary_lines",
           "write_timing"]

BACKENDS = ("sim", "canopen")
HW_FILES = ("config.toml", "metrics.json", "result.npz", "timing.json", "timing.png")
_MARGIN_S = 1.0
"""Reference beyond the run's end [s]: the plant may be stepped past it while stopping."""


def run_held(timing: dict[str, Any]) -> bool:
    """Whether a run held, from its ``timing.json`` document: status ``completed``, every
    planned cycle ran, no protective stop (the supervisor's or the loop's), no drive fault, no
    error, and the assist never held at zero.  An older document without those keys: False.

    This is what an exit code should follow: 0 when it held, 1 otherwise.
    """
    return loop_held(timing)


def summary_lines(timing: dict[str, Any]) -> list[str]:
    """What ``sulpes hw run`` prints about a run, from its ``timing.json`` document: how it
    ended and why, the cycles and the timing, the time without assist, and the controller's
    constraint state where it reports one."""
    def us(value: float | None) -> str:
        return "–" if value is None else f"{value:.0f}"

    controller = timing.get("controller") or {}
    lat = timing["latency_us"]
    lines = [f"{timing.get('backend', 'hw')} at {timing['rate_hz']:g} Hz, "
             f"{controller.get('name', 'controller')}: {timing['status']}: {timing['reason']}",
             f"{timing['cycles']} of {timing['cycles_planned']} cycles, {timing['missed']} "
             f"missed; latency p50/p99/max {us(lat['p50'])}/{us(lat['p99'])}/{us(lat['max'])} "
             f"µs"]
    floor = timing.get("floor")
    if floor:
        jit, versus = floor["jitter_us"], timing.get("versus_floor") or {}
        lines.append(f"floor (an empty loop just before, {floor['duration_s']:g} s): "
                     f"{floor['missed']} of {floor['cycles']} missed, longest run "
                     f"{floor['longest_miss_run']}; jitter p99/max {us(jit['p99'])}/"
                     f"{us(jit['max'])} µs"
                     + (f"; the run missed {versus['extra_missed_per_10k']:+.3g} per 10⁴ "
                        f"against it" if versus else ""))
    planned = timing["cycles_planned"] / timing["rate_hz"]
    if timing["assist_held_s"]:
        lines.append(f"no assist for {timing['assist_held_s']:.3g} s of the planned "
                     f"{planned:g} s (held at zero, or the drive off)")
    funnel = controller.get("funnel")
    if funnel:
        peaks = [r for r in funnel["ratio_max"] if r is not None]
        exit_s = funnel["first_exit_s"]
        lines.append(f"funnel ratio max {max(peaks) if peaks else float('nan'):.3g} (≥ 1: outside"
                     + (f"; first outside at {exit_s:.3f} s)" if exit_s is not None else
                        "; never outside)"))
    if controller.get("ran") and not controller.get("last_command_finite", True):
        lines.append("the controller's last command was not finite")
    return lines


@dataclass
class HwRunOutput:
    folder: Path
    run: LoopRun
    timing: dict[str, Any]
    metrics: dict[str, Any]


def reference_for(robot: Robot, scenario: Scenario, duration: float, plant_dt: float
                  ) -> JointTrajectory:
    """The joint reference on the plant grid, from 0 to ``duration`` + 1 s."""
    steps = round((duration + _MARGIN_S) / plant_dt)
    return solve_joint_trajectory(robot, scenario.task, plant_dt * np.arange(steps + 1))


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
    controller = run.controller
    if delay > 0:
        # The controller is told the backend's delay as the scenario's measurement delay
        # (uppac_hw builds its predictor for it); the plant itself has no added delay.
        from sulpes.studies.scenarios import make_controller

        controller = make_controller(dataclasses.replace(run.scenario, measurement_delay=delay),
                                     config.controller, robot.nq, robot=robot)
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
        ConfigError: Unknown backend, bad rate or duration, or no rate (neither ``rate_hz``
            nor the scenario's control period).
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

        drive = SimDrive(robot, scenario, trajectory, plant_dt=plant_dt, params=drive_params)
    else:
        from sulpes.hw.canopen_drive import CanopenDrive
        from sulpes.hw.emulator_process import start_emulator

        emulator, channel, restore = start_emulator(robot, scenario, trajectory, interface,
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
        "hw": {"backend": backend, "drive": drive.describe(), "timing": _no_histogram(timing),
               "loop_events": run.events, "drive_events": drive_events,
               "supervisor_events": run.supervisor_events}})
    metrics = _metrics(result, scenario, controller, timing)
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


def _no_histogram(timing: dict[str, Any]) -> dict[str, Any]:
    return {k: v for k, v in timing.items() if k != "histogram"}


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


def _metrics(result: Any, scenario: Scenario, controller: Controller,
             timing: dict[str, Any]) -> dict[str, Any]:
    from sulpes.studies.metrics import compute_metrics

    doc: dict[str, Any] = {"case": scenario.case, "duration_s": scenario.duration,
                           "timing": _no_histogram(timing)}
    try:
        doc["controllers"] = {controller.name: compute_metrics(result, scenario)}
    except (ConfigError, ValueError, IndexError, TypeError) as err:
        doc["controllers"] = {controller.name: None}
        doc["metrics_error"] = str(err)
    return json.loads(json.dumps(doc, default=_json_default), parse_constant=lambda _: None)


def _json_default(value: Any) -> Any:
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return None
    raise TypeError(type(value).__name__)


def loop_result(robot: Robot, scenario: Scenario, controller: Controller, run: LoopRun, *,
                wall_time: float, extra: dict[str, Any] | None = None) -> Any:
    """The run as a :class:`~sulpes.SimulationResult` over the cycles where the controller
    ran: the drive's measurements stand in for the true state; the timing of every cycle is in
    ``diagnostics`` (``latency_us``, ``jitter_us``, ``missed``, ``drive_command``)."""
    from sulpes import SimulationResult
    from sulpes.controllers.base import jsonable

    rows = np.nonzero(run.ran)[0]
    m = run.measurement
    n = robot.nq
    t = run.deadline[rows]
    nan = np.full((len(rows), n), np.nan)
    limit = robot.torque_limit
    p_endpoint = np.array([robot.end_effector_position(q) for q in m["theta_link"][rows]]) \
        if len(rows) else np.zeros((0, 3))
    diagnostics = {k: v[rows] for k, v in run.diagnostics.items()}
    if diagnostics.get("guard_events") is not None and diagnostics["guard_events"].ndim == 2:
        # Per-joint guard counts summed, as the simulator's loop logs them.
        diagnostics["guard_events"] = diagnostics["guard_events"].sum(axis=1)
    diagnostics["drive_command"] = run.drive_command[rows]
    diagnostics["latency_us"] = run.latency[rows] * 1e6
    diagnostics["jitter_us"] = run.jitter[rows] * 1e6
    diagnostics["missed"] = run.missed[rows].astype(float)
    metadata = {
        "controller": {"name": controller.name, "parameters": controller.parameters()},
        "robot": {"path": str(robot.path), "name": robot.name,
                  "joint_names": list(robot.joint_names),
                  "end_effector": {"frame": robot.end_effector_frame,
                                   "offset": robot.end_effector_offset.tolist()}},
        "scenario": {"case": scenario.case, "description": scenario.description},
        "task": jsonable(dataclasses.asdict(scenario.task)),
        "duration_s": scenario.duration,
        "control_period_s": run.params.period,
        "wall_time_s": wall_time,
        "status": run.status,
        "reason": run.reason,
        "loop_status": run.loop_status,
        "stop": run.stop,
        "assist_held_s": run.assist_held_s,
        **(extra or {}),
    }
    return SimulationResult(
        t=t, theta_link=m["theta_link"][rows], dtheta_link=m["dtheta_link"][rows],
        theta_motor=m["theta_motor"][rows], dtheta_motor=m["dtheta_motor"][rows],
        meas_theta_link=m["theta_link"][rows], meas_dtheta_link=m["dtheta_link"][rows],
        meas_theta_motor=m["theta_motor"][rows], meas_dtheta_motor=m["dtheta_motor"][rows],
        meas_spring_torque=m["spring_torque"][rows], spring_torque=m["spring_torque"][rows],
        theta_d=run.reference["theta"][rows], dtheta_d=run.reference["dtheta"][rows],
        ddtheta_d=run.reference["ddtheta"][rows], motor_torque_cmd=run.command[rows],
        motor_torque=np.clip(run.drive_command[rows], -limit, limit),
        assist_torque_ref=nan.copy(), patient_torque=nan.copy(),
        p_desired=scenario.task.position(t), p_endpoint=p_endpoint,
        diagnostics=diagnostics, metadata=json.loads(json.dumps(metadata,
                                                                default=_json_default)))


def write_timing(folder: Path, run: LoopRun, timing: dict[str, Any]) -> None:
    """``timing.json`` and ``timing.png`` (latency and jitter histograms and time series)."""
    (folder / "timing.json").write_text(json.dumps(timing, indent=2, allow_nan=False) + "\n")
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    count = run.cycles_run
    t = run.deadline[:count]
    latency = run.latency[:count] * 1e6
    jitter = run.jitter[:count] * 1e6
    period_us = run.params.period * 1e6
    floor = run.floor
    fig, axes = plt.subplots(2, 2, figsize=(11, 6.5))
    for col, (name, values) in enumerate((("read→write latency", latency),
                                          ("wake-up jitter", jitter))):
        finite = values[np.isfinite(values)]
        empty = np.zeros(0)
        if floor is not None:
            empty = (floor.latency if col == 0 else floor.jitter) * 1e6
            empty = empty[np.isfinite(empty)]
        both = np.concatenate([finite, empty])
        edges = np.histogram_bin_edges(both, bins=60) if both.size else 60
        ax = axes[0, col]
        if finite.size:
            ax.hist(finite, bins=edges, log=True, color="C0" if col == 0 else "C1",
                    label=f"run ({len(finite)} cycles)")
        if empty.size:
            ax.hist(empty, bins=edges, log=True, histtype="step", color="0.3",
                    label=f"floor: empty loop ({len(empty)} cycles)")
        ax.axvline(period_us, color="k", ls="--", lw=0.8, label="period")
        ax.set_xlabel(f"{name} [µs]")
        ax.set_ylabel("cycles")
        ax.legend(loc="upper right")
        ax = axes[1, col]
        if floor is not None:
            # The floor's cycles before t = 0, on the same axis.
            empty = (floor.latency if col == 0 else floor.jitter) * 1e6
            t_floor = (np.arange(len(empty)) - len(empty)) / floor.rate_hz
            ax.plot(t_floor, empty, ".", ms=1.5, color="0.5")
            if np.any(floor.missed):
                ax.plot(t_floor[floor.missed], np.full(int(np.sum(floor.missed)), period_us),
                        "x", color="0.3", ms=4, label=f"floor missed ({int(np.sum(floor.missed))})")
            ax.axvline(0.0, color="0.5", lw=0.6)
        ax.plot(t, values, ".", ms=1.5, color="C0" if col == 0 else "C1")
        missed = run.missed[:count]
        if np.any(missed):
            ax.plot(t[missed], np.full(int(np.sum(missed)), period_us), "rx", ms=4,
                    label=f"missed ({int(np.sum(missed))})")
        if ax.get_legend_handles_labels()[0]:
            ax.legend(loc="upper right")
        ax.set_xlabel("t [s] (the floor before 0)" if floor is not None else "t [s]")
        ax.set_ylabel(f"{name} [µs]")
    lat, jit = timing["latency_us"], timing["jitter_us"]

    def fmt(v: float | None) -> str:
        return "–" if v is None else f"{v:.0f}"

    floor_doc = timing.get("floor")
    floor_line = "" if not floor_doc else (
        f"\nfloor (empty loop just before): {floor_doc['missed']} of {floor_doc['cycles']} "
        f"missed; jitter p99/max {fmt(floor_doc['jitter_us']['p99'])}/"
        f"{fmt(floor_doc['jitter_us']['max'])} µs")
    fig.suptitle(f"{timing.get('backend', '')} at {run.params.rate_hz:g} Hz, {run.status}: "
                 f"{count} of {run.params.cycles} cycles, "
                 f"{timing['missed']} missed; latency p50/p99/max {fmt(lat['p50'])}/"
                 f"{fmt(lat['p99'])}/{fmt(lat['max'])} µs; jitter p99 {fmt(jit['p99'])} µs "
                 f"({run.scheduler}, load {timing.get('load_average')}){floor_line}",
                 fontsize=9)
    fig.tight_layout()
    fig.savefig(folder / "timing.png", dpi=110)
    plt.close(fig)
