"""A loop's raw log as a result: signals, diagnostics and the run's metadata
(:mod:`sulpes.sim.loop`).

:func:`assemble` turns one run of :class:`~sulpes.sim.loop_advance.Logs` into a
:class:`~sulpes.sim.result.SimulationResult`: the spring torque (3) from the true state, the end
point by forward kinematics (:func:`endpoint_positions`), and :func:`run_metadata` (versions,
robot, controller, task, patient, noise, timing).  Everything here is also importable from
:mod:`sulpes.sim.loop`.
"""

from __future__ import annotations

import dataclasses
import functools
import platform
from importlib import metadata as importlib_metadata
from typing import Any

import numpy as np
import pinocchio as pin

from sulpes.controllers.base import Controller, jsonable
from sulpes.model.dynamics import compiled_dynamics
from sulpes.model.patient import Patient
from sulpes.model.plant import PlantState, SensorNoise, spring_torques
from sulpes.model.robot import Robot
from sulpes.sim.loop_advance import Logs
from sulpes.sim.loop_setup import LOG_SIGNALS, Run, Timing
from sulpes.sim.result import SimulationResult

__all__ = ["assemble", "endpoint_positions", "run_metadata", "versions"]


def versions() -> dict[str, str]:
    """Versions of sulpes and the packages that shape its numbers."""
    return dict(_versions())


@functools.lru_cache(maxsize=1)
def _versions() -> dict[str, str]:
    # read once per process: the installed distributions' metadata cost ~10 ms a run
    out = {"python": platform.python_version()}
    for dist in ("sulpes", "pin", "numpy", "numba"):
        try:
            out[dist] = importlib_metadata.version(dist)
        except importlib_metadata.PackageNotFoundError:
            out[dist] = "not installed"
    return out


def assemble(robot: Robot, run: Run, timing: Timing, logs: Logs, index: int, *,
             supervisor: Any = None, faults: Any = None) -> SimulationResult:
    """Run ``index`` of ``logs`` as a :class:`~sulpes.sim.result.SimulationResult`."""
    n = robot.nq
    columns = slice(index * n, (index + 1) * n)
    log = logs.log[:, :, columns]
    # A single run's log is its own (allocated for this call): its signals are views of it,
    # each contiguous.  A batch's run is copied out, so that it keeps only its own columns.
    own = logs.log.shape[2] == n
    signals = {name: log[r] if own else log[r].copy() for r, name in enumerate(LOG_SIGNALS)}
    diagnostics = {name: log[len(LOG_SIGNALS) + r] if own else log[len(LOG_SIGNALS) + r].copy()
                   for r, name in enumerate(logs.diagnostic_names)}
    diagnostics.update(logs.extra)
    diagnostics["drive_command"] = signals.pop("drive_command")
    if "guard_events" in diagnostics and diagnostics["guard_events"].ndim == 2:
        diagnostics["guard_events"] = diagnostics["guard_events"].sum(axis=1)
    if logs.supervisor_state is not None:
        diagnostics["supervisor_state"] = logs.supervisor_state
    t_log = timing.log_times
    signals["spring_torque"] = spring_torques(robot.spring_stiffness, robot.spring_damping,
                                             signals["theta_motor"], signals["theta_link"],
                                             signals["dtheta_motor"], signals["dtheta_link"])
    p_endpoint = endpoint_positions(robot, signals["theta_link"])
    meta = run_metadata(robot, run.controller, task=run.task, patient=run.patient,
                        noise=run.noise, seed=run.seed, duration=timing.duration,
                        plant_dt=timing.plant_dt, control_period=timing.period,
                        initial_state=run.initial_state, wall_time=logs.wall_time,
                        events=[e.as_dict() for e in supervisor.events]
                        if supervisor is not None else [],
                        faults=[f.as_dict() for f in faults.faults] if faults is not None
                        else [],
                        extra={"measurement_delay_s": timing.measurement_delay,
                               "t0_s": timing.t0,
                               "log_every": timing.log_every, "dynamics": logs.dynamics,
                               "cycle": logs.cycle,
                               "final_state": jsonable(dataclasses.asdict(PlantState(
                                   *logs.final_state[:, columns].copy()))),
                               **(run.metadata or {})})
    return SimulationResult(t=t_log, p_desired=run.task.position(t_log), p_endpoint=p_endpoint,
                            diagnostics=diagnostics, metadata=meta, **signals)


def endpoint_positions(robot: Robot, theta_link: np.ndarray) -> np.ndarray:
    """FK of the task point for every row of ``theta_link`` (N, n), shape (N, 3) [m] in the
    world frame: compiled (:func:`sulpes.model.dynamics.frame_positions`, checked against
    Pinocchio's kinematics with the robot's dynamics), or
    :meth:`~sulpes.model.robot.Robot.end_effector_position` in a tight loop."""
    model = robot.model
    frame = robot.end_effector_frame_id
    dynamics = compiled_dynamics(model, label=robot.name)
    if dynamics is not None:
        placement = model.frames[frame].placement
        return dynamics.copy().positions(theta_link, model.frames[frame].parentJoint,
                                         np.asarray(placement.translation, dtype=float))
    data = model.createData()
    forward, update = pin.forwardKinematics, pin.updateFramePlacement
    out = np.empty((theta_link.shape[0], 3))
    for k, q in enumerate(np.ascontiguousarray(theta_link, dtype=float)):
        forward(model, data, q)
        out[k] = update(model, data, frame).translation
    return out


def run_metadata(robot: Robot, controller: Controller, *, task: Any, patient: Patient,
                 noise: SensorNoise | None, seed: int, duration: float, plant_dt: float,
                 control_period: float, initial_state: PlantState, wall_time: float,
                 events: list[dict[str, Any]] | None = None,
                 faults: list[dict[str, Any]] | None = None,
                 extra: dict[str, Any] | None = None) -> dict[str, Any]:
    """The metadata of a run: versions, robot, controller and its parameters, task, patient,
    noise, seed, timing, initial state, wall time, safety events and faults."""
    return {
        "versions": versions(),
        "robot": {"path": str(robot.path), "name": robot.name,
                  "joint_names": list(robot.joint_names),
                  "drives": [dataclasses.asdict(d) for d in robot.drives],
                  "end_effector": {"frame": robot.end_effector_frame,
                                   "offset": robot.end_effector_offset.tolist()}},
        "controller": {"name": controller.name, "parameters": controller.parameters()},
        "task": jsonable(dataclasses.asdict(task))
        if dataclasses.is_dataclass(task) and not isinstance(task, type) else repr(task),
        "patient": {"stiffness": list(patient.stiffness), "damping": list(patient.damping),
                    "activity": repr(patient.activity), "tremor": repr(patient.tremor)},
        "noise": jsonable(dataclasses.asdict(noise)) if noise is not None else None,
        "seed": seed,
        "duration_s": duration,
        "plant_dt_s": plant_dt,
        "control_period_s": control_period,
        "initial_state": jsonable(dataclasses.asdict(initial_state)),
        "wall_time_s": wall_time,
        "events": events or [],
        "faults": faults or [],
        **(extra or {}),
    }
