"""Closed-loop simulation: plant, patient, task and controller wired together.

:func:`simulate` runs the loop of SPEC §1 and returns a :class:`SimulationResult` holding every
signal as an array, with the run's metadata (versions, parameters, seed).  Each part stays public,
so a user can write the loop by hand.
"""

from __future__ import annotations

import dataclasses
import json
import math
import platform
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from importlib import metadata as importlib_metadata
from pathlib import Path
from typing import Any

import numpy as np

from sulpes.controllers.base import Controller, jsonable
from sulpes.errors import ConfigError, ResultFileError, TimeStepError
from sulpes.patient import Patient
from sulpes.plant import PlantState, SeaPlant, SensorNoise, droop_equilibrium
from sulpes.robot import Robot
from sulpes.task import CircleTask, JointTrajectory, solve_joint_trajectory

__all__ = ["PatientLoad", "SimulationResult", "simulate", "versions"]

_FORMAT = "sulpes-result-1"

_SIGNALS = (
    "theta_link", "dtheta_link", "theta_motor", "dtheta_motor",
    "meas_theta_link", "meas_dtheta_link", "meas_theta_motor", "meas_dtheta_motor",
    "meas_spring_torque", "spring_torque", "theta_d", "dtheta_d", "ddtheta_d",
    "motor_torque_cmd", "motor_torque", "assist_torque_ref", "patient_torque",
    "p_desired", "p_endpoint",
)


@dataclass(eq=False)
class SimulationResult:
    """Every signal of a run, sampled at the control instants ``t`` (N samples).

    Joint signals have shape (N, n); Cartesian ones (N, 3) in the world frame [m].  The motor
    torque of sample k is held over [t_k, t_k + control period).  ``diagnostics`` holds the
    controller's internal signals by name.
    """

    t: np.ndarray
    """Sample times [s], shape (N,)."""
    theta_link: np.ndarray
    """True θ_l [rad]."""
    dtheta_link: np.ndarray
    """True θ̇_l [rad/s]."""
    theta_motor: np.ndarray
    """True θ_m [rad]."""
    dtheta_motor: np.ndarray
    """True θ̇_m [rad/s]."""
    meas_theta_link: np.ndarray
    """Measured θ_l [rad], as the controller received it (after any sensor fault and the
    supervisor's plausibility check)."""
    meas_dtheta_link: np.ndarray
    """Measured θ̇_l [rad/s]."""
    meas_theta_motor: np.ndarray
    """Measured θ_m [rad]."""
    meas_dtheta_motor: np.ndarray
    """Measured θ̇_m [rad/s]."""
    meas_spring_torque: np.ndarray
    """Measured τ_s [N·m]."""
    spring_torque: np.ndarray
    """True τ_s, SPEC eq. (3) [N·m]."""
    theta_d: np.ndarray
    """Desired joint angles θ_d [rad]."""
    dtheta_d: np.ndarray
    """θ̇_d [rad/s]."""
    ddtheta_d: np.ndarray
    """θ̈_d [rad/s²]."""
    motor_torque_cmd: np.ndarray
    """τ_m as commanded by the controller [N·m]."""
    motor_torque: np.ndarray
    """τ_m as applied, after the drive's saturation [N·m]."""
    assist_torque_ref: np.ndarray
    """τ_r, the assistive-torque reference (SPEC eq. 6) [N·m]; NaN if the controller has none."""
    patient_torque: np.ndarray
    """τ_p, SPEC eq. (5), at the sample instants [N·m]."""
    p_desired: np.ndarray
    """P_d, the desired hand position [m], shape (N, 3)."""
    p_endpoint: np.ndarray
    """P_p = FK(true θ_l), the patient's hand position [m], shape (N, 3)."""
    diagnostics: dict[str, np.ndarray] = field(default_factory=dict)
    metadata: dict[str, Any] = field(default_factory=dict)

    @property
    def endpoint_error(self) -> np.ndarray:
        """P_d − P_p in the world frame [m], shape (N, 3)."""
        return self.p_desired - self.p_endpoint

    def save(self, path: str | Path, *, overwrite: bool = False) -> Path:
        """Write the result to one ``.npz`` file (arrays plus JSON metadata).

        Raises:
            ResultFileError: The file exists and ``overwrite`` is False.
        """
        path = Path(path)
        if path.suffix != ".npz":
            path = path.with_suffix(path.suffix + ".npz") if path.suffix else \
                path.with_suffix(".npz")
        if path.exists() and not overwrite:
            raise ResultFileError(f"{path} exists; pass overwrite=True (or --force) to replace it.")
        arrays = {"t": self.t, **{name: getattr(self, name) for name in _SIGNALS}}
        arrays.update({f"diag__{k}": v for k, v in self.diagnostics.items()})
        header = json.dumps({"format": _FORMAT, "metadata": self.metadata}, sort_keys=True)
        path.parent.mkdir(parents=True, exist_ok=True)
        with path.open("wb") as handle:
            np.savez(handle, __header__=np.array(header), **arrays)
        return path

    @classmethod
    def load(cls, path: str | Path) -> SimulationResult:
        """Read a file written by :meth:`save`.

        Raises:
            ResultFileError: The file is missing or is not a sulpes result.
        """
        path = Path(path)
        try:
            with np.load(path, allow_pickle=False) as data:
                header = json.loads(str(data["__header__"]))
                arrays = {k: data[k] for k in data.files if k != "__header__"}
        except (OSError, KeyError, ValueError) as err:
            raise ResultFileError(f"{path}: not a readable sulpes result ({err}).") from err
        if header.get("format") != _FORMAT:
            raise ResultFileError(f"{path}: format {header.get('format')!r}, expected {_FORMAT!r}.")
        missing = [k for k in ("t", *_SIGNALS) if k not in arrays]
        if missing:
            raise ResultFileError(f"{path}: missing signals {missing}.")
        diagnostics = {k[len("diag__"):]: v for k, v in arrays.items() if k.startswith("diag__")}
        return cls(t=arrays["t"], **{k: arrays[k] for k in _SIGNALS},
                   diagnostics=diagnostics, metadata=header["metadata"])


class PatientLoad:
    """The patient torque as the plant's link load, with θ_d at every RK4 stage.

    The reference is precomputed on the plant grid; the RK4 midpoints use its cubic Hermite
    interpolation (:meth:`~sulpes.task.JointTrajectory.midpoints`).
    """

    def __init__(self, patient: Patient, trajectory: JointTrajectory, plant_dt: float) -> None:
        theta_mid, dtheta_mid = trajectory.midpoints()
        n = trajectory.theta.shape[1]
        count = 2 * len(trajectory) - 1
        self._theta = np.empty((count, n))
        self._dtheta = np.empty((count, n))
        self._theta[0::2], self._theta[1::2] = trajectory.theta, theta_mid
        self._dtheta[0::2], self._dtheta[1::2] = trajectory.dtheta, dtheta_mid
        self._t0 = float(trajectory.t[0])
        self._half = 0.5 * plant_dt
        self.patient = patient

    def __call__(self, t: float, theta: np.ndarray, dtheta: np.ndarray) -> np.ndarray:
        i = round((t - self._t0) / self._half)
        return self.patient.torque(t, theta, dtheta, self._theta[i], self._dtheta[i])


def versions() -> dict[str, str]:
    """Versions of sulpes and the packages that shape its numbers."""
    out = {"python": platform.python_version()}
    for dist in ("sulpes", "pin", "numpy"):
        try:
            out[dist] = importlib_metadata.version(dist)
        except importlib_metadata.PackageNotFoundError:
            out[dist] = "not installed"
    return out


def _whole_multiple(key: str, value: float, step: float) -> int:
    count = round(value / step)
    if count < 1 or abs(count * step - value) > 1e-9 * max(value, step):
        raise TimeStepError(key, value, f"must be a whole, positive multiple of the plant step "
                                        f"{step:g} s")
    return count


def simulate(
    robot: Robot,
    controller: Controller,
    *,
    task: CircleTask | None = None,
    patient: Patient | None = None,
    duration: float = 20.0,
    plant_dt: float = 1e-4,
    control_period: float | None = None,
    initial_state: PlantState | None = None,
    noise: SensorNoise | None = None,
    seed: int = 0,
    trajectory: JointTrajectory | None = None,
    progress: Callable[[float], None] | None = None,
    observer: Callable[[int, PlantState], None] | None = None,
    supervisor: Any = None,
    faults: Any = None,
    supervisor_resets: Sequence[float] = (),
    metadata: dict[str, Any] | None = None,
) -> SimulationResult:
    """Simulate the SEA arm with the patient in the loop, tracking the circle.

    Args:
        robot: The plant's robot (the controller never sees it).
        controller: Any :class:`~sulpes.controllers.Controller`; it is reset first.
        task: The hand's circle; SPEC §2 defaults.
        patient: The patient torque (5); SPEC case-1 defaults (k_p = 0.1, no tremor).
        duration: Simulated time T [s], a whole number of control periods.
        plant_dt: RK4 step h [s]; SPEC §12: 1e-4.
        control_period: Controller period [s], a whole multiple of ``plant_dt``; default
            ``plant_dt``.
        initial_state: True state at t = 0; default the droop equilibrium of SPEC §11 with
            K_a = 3000 N·m/rad.
        noise: Sensor noise; default none.
        seed: Seed of the sensor noise.
        trajectory: A precomputed joint reference on the plant grid (from
            :func:`~sulpes.task.solve_joint_trajectory`), to reuse across runs.
        progress: Called with the fraction done, about a hundred times per run.
        observer: Called as ``observer(i, state)`` with each sample's true state (a copy), e.g.
            by a live viewer.  It only watches: nothing it does reaches the loop.
        supervisor: A :class:`~sulpes.safety.Supervisor` between controller and drive: it
            checks each measurement and shapes each command.  Its events go into the result's
            metadata.  ``None`` sends the controller's command straight to the drive.
        faults: A :class:`~sulpes.safety.FaultInjector` acting on sensors, timing, drive and
            links.
        supervisor_resets: Times [s] at which an operator restarts: the supervisor and the
            controller are reset (the only way out of a protective stop).
        metadata: Extra entries for the result's metadata (e.g. the scenario's name).

    Raises:
        TimeStepError: A step, period or duration is invalid.
        ConfigError: The patient or the trajectory does not fit the robot.
        WorkspaceError: The circle leaves the arm's workspace.
    """
    task = task if task is not None else CircleTask()
    patient = patient if patient is not None else Patient()
    if not (math.isfinite(plant_dt) and plant_dt > 0):
        raise TimeStepError("plant_dt", plant_dt, "the plant step must be finite and > 0")
    if not (math.isfinite(duration) and duration > 0):
        raise TimeStepError("duration", duration, "the duration must be finite and > 0")
    period = plant_dt if control_period is None else control_period
    if not (math.isfinite(period) and period > 0):
        raise TimeStepError("control_period", period, "the control period must be finite and > 0")
    substeps = _whole_multiple("control_period", period, plant_dt)
    samples = _whole_multiple("duration", duration, period)
    plant_steps = samples * substeps
    if patient.n != robot.nq:
        raise ConfigError("patient.stiffness", patient.n,
                          f"the patient has {patient.n} joints, the robot {robot.nq}")

    times = plant_dt * np.arange(plant_steps + 1)
    if trajectory is None:
        trajectory = solve_joint_trajectory(robot, task, times)
    elif len(trajectory) != len(times) or not np.allclose(trajectory.t, times, atol=1e-12):
        raise ConfigError("trajectory", len(trajectory),
                          f"must be sampled on the plant grid ({len(times)} points, step "
                          f"{plant_dt:g} s)")
    if initial_state is None:
        initial_state = droop_equilibrium(robot, trajectory.reference(0))
    load = PatientLoad(patient, trajectory, plant_dt)
    link_torque: Callable[[float, np.ndarray, np.ndarray], np.ndarray] = load
    if faults is not None and faults.has_link_torque:
        def link_torque(t: float, theta: np.ndarray, dtheta: np.ndarray) -> np.ndarray:
            return load(t, theta, dtheta) + faults.link_torque(t, theta, dtheta)
    plant = SeaPlant(robot, initial_state, plant_dt, link_torque=link_torque, noise=noise,
                     seed=seed)
    resets = sorted(float(r) for r in supervisor_resets)

    n = robot.nq
    log = {name: np.full((samples, n), np.nan) for name in _SIGNALS
           if name not in ("p_desired", "p_endpoint")}
    diagnostics: dict[str, np.ndarray] = {}
    controller.reset()
    report_every = max(samples // 100, 1)
    wall_start = time.perf_counter()
    for i in range(samples):
        j = i * substeps
        state = plant.true_state()
        measurement = plant.measure()
        reference = trajectory.reference(j)
        seen = measurement if faults is None else faults.corrupt(measurement)
        if supervisor is not None:
            while resets and resets[0] <= seen.t + 1e-12:
                # An operator's restart: the supervisor and the controller start afresh.
                supervisor.reset(resets.pop(0))
                controller.reset()
            seen = supervisor.check(seen, period)
        runs = faults is None or faults.controller_runs(measurement.t)
        command = controller.step(seen, reference, period) if runs else None
        wanted = None if command is None else np.asarray(command.motor_torque, dtype=float)
        if supervisor is not None:
            drive = supervisor.command(measurement.t, period, wanted, seen)
        else:
            drive = wanted if wanted is not None else plant.last_applied()
        if faults is not None:
            drive = faults.actuate(measurement.t, drive)
        applied = plant.saturate(np.asarray(drive, dtype=float))
        for _ in range(substeps):
            plant.step(drive)
        _log_sample(log, i, state, seen, reference, command, wanted, applied,
                    load(measurement.t, state.theta_link, state.dtheta_link))
        if command is not None:
            for key, value in command.diagnostics.items():
                if key not in diagnostics:
                    diagnostics[key] = np.full((samples, *np.shape(value)), np.nan)
                diagnostics[key][i] = value
        if "drive_command" not in diagnostics:
            diagnostics["drive_command"] = np.full((samples, n), np.nan)
        diagnostics["drive_command"][i] = drive
        if supervisor is not None:
            if "supervisor_state" not in diagnostics:
                diagnostics["supervisor_state"] = np.zeros(samples)
            diagnostics["supervisor_state"][i] = supervisor.state
        if observer is not None:
            observer(i, state)
        if progress is not None and (i % report_every == 0 or i == samples - 1):
            progress((i + 1) / samples)
    wall_time = time.perf_counter() - wall_start

    t = times[::substeps][:samples]
    log["spring_torque"] = (
        robot.spring_stiffness * (log["theta_motor"] - log["theta_link"])
        + robot.spring_damping * (log["dtheta_motor"] - log["dtheta_link"]))
    p_endpoint = np.array([robot.end_effector_position(q) for q in log["theta_link"]])
    meta = run_metadata(robot, controller, task=task, patient=patient, noise=noise, seed=seed,
                        duration=duration, plant_dt=plant_dt, control_period=period,
                        initial_state=initial_state, wall_time=wall_time,
                        events=[e.as_dict() for e in supervisor.events]
                        if supervisor is not None else [],
                        faults=[f.as_dict() for f in faults.faults] if faults is not None
                        else [], extra=metadata)
    return SimulationResult(t=t, p_desired=task.position(t), p_endpoint=p_endpoint,
                            diagnostics=diagnostics, metadata=meta, **log)


def run_metadata(robot: Robot, controller: Controller, *, task: CircleTask, patient: Patient,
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
        "task": jsonable(dataclasses.asdict(task)),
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


def _log_sample(log: dict[str, np.ndarray], i: int, state: PlantState, measurement: Any,
                reference: Any, command: Any, wanted: np.ndarray | None, applied: np.ndarray,
                patient_torque: np.ndarray) -> None:
    log["theta_link"][i] = state.theta_link
    log["dtheta_link"][i] = state.dtheta_link
    log["theta_motor"][i] = state.theta_motor
    log["dtheta_motor"][i] = state.dtheta_motor
    log["meas_theta_link"][i] = measurement.theta_link
    log["meas_dtheta_link"][i] = measurement.dtheta_link
    log["meas_theta_motor"][i] = measurement.theta_motor
    log["meas_dtheta_motor"][i] = measurement.dtheta_motor
    log["meas_spring_torque"][i] = measurement.spring_torque
    log["theta_d"][i] = reference.theta
    log["dtheta_d"][i] = reference.dtheta
    log["ddtheta_d"][i] = reference.ddtheta
    if wanted is not None:
        log["motor_torque_cmd"][i] = wanted
    log["motor_torque"][i] = applied
    if command is not None and command.assist_torque_ref is not None:
        log["assist_torque_ref"][i] = command.assist_torque_ref
    log["patient_torque"][i] = patient_torque
