"""The ``sim`` backend: the SEA plant as a :class:`~sulpes.hw.drive.Drive`, in this process.

The plant is the simulator's own :class:`~sulpes.model.plant.SeaPlant` with the patient and the
start that :func:`sulpes.studies.scenarios.run_scenario` uses: a
:class:`~sulpes.sim.setup.PlantSetup` (patient torque on the links, sensor noise and seed, the
droop-equilibrium start), built by the one recipe :func:`sulpes.sim.setup.plant_setup`. It is
stepped to wall-clock time in whole plant steps h: a read at clock time t sees the plant at step
⌊(t − t0)/h⌋, and a command written at clock time t acts from that step on (zero-order hold), so
a late read or a slow controller shows up in the physics exactly as it would on a robot,
quantised to h. The integration itself runs in :meth:`SimDrive.idle` (the time the loop would
sleep), in the loop's own thread, so it is not counted as latency and nothing competes with the
loop for the interpreter. Having stepped to the next deadline, ``idle`` also takes the sample a
read at that deadline will see, as a drive samples its sensors at the SYNC and the master reads
the buffered frame; a read at a later plant step (the loop woke late) takes a fresh one.

The drive firmware is :class:`~sulpes.hw.cia402.DriveLogic`, the same as the CANopen emulator's:
CiA 402 states, the torque limit, the quick-stop ramp and the drive watchdog (a command older
than ``watchdog_periods`` periods raises a fault and ramps the torque to zero), all evaluated on
the plant's clock at every plant step.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from sulpes.errors import ConfigError
from sulpes.hw.cia402 import (
    CW_DISABLE_VOLTAGE,
    CW_ENABLE_OPERATION,
    CW_SHUTDOWN,
    DriveEvent,
    DriveLogic,
    DriveParams,
    State,
)
from sulpes.hw.drive import Drive
from sulpes.model.patient import Patient
from sulpes.model.plant import PlantState, SeaPlant
from sulpes.model.robot import Robot
from sulpes.signals import Measurement
from sulpes.sim.loop_setup import half_steps
from sulpes.sim.setup import PlantSetup
from sulpes.tasks import JointTrajectory

__all__ = ["SimDrive", "describe_fault", "no_measurement_delay", "require_setup",
           "sim_plant"]


class _PatientLoad:
    """The patient torque (SPEC eq. 5) on the links, with θ_d at every RK4 stage.

    The reference on the half-step grid is the simulator loop's own
    (:func:`~sulpes.sim.loop_setup.half_steps`), so that the two give the same plant to the
    last bit; past the trajectory's end the last sample is held.
    """

    def __init__(self, patient: Patient, trajectory: JointTrajectory, plant_dt: float) -> None:
        self._theta, self._dtheta = half_steps(trajectory)
        self._t0 = float(trajectory.t[0])
        self._half = 0.5 * plant_dt
        self._last = self._theta.shape[0] - 1
        self.patient = patient

    def __call__(self, t: float, theta: np.ndarray, dtheta: np.ndarray) -> np.ndarray:
        i = min(round((t - self._t0) / self._half), self._last)
        return self.patient.torque(t, theta, dtheta, self._theta[i], self._dtheta[i])


def require_setup(setup: Any, taker: str) -> None:
    """Refuse anything but a :class:`~sulpes.sim.setup.PlantSetup` where ``taker`` (the sim
    backend, the drive emulator) builds its plant.

    Raises:
        ConfigError: ``setup`` is something else (a whole scenario, say).
    """
    if not isinstance(setup, PlantSetup):
        raise ConfigError("setup", type(setup).__name__, f"{taker} takes a PlantSetup "
                          "(patient, noise, seed, start state), not a whole scenario",
                          "Build one with sulpes.sim.setup.plant_setup(robot, scenario, "
                          "trajectory).")


def sim_plant(robot: Robot, setup: PlantSetup, trajectory: JointTrajectory,
              plant_dt: float) -> SeaPlant:
    """The sim backend's plant: ``setup``'s start, patient load, noise and seed
    (:func:`sulpes.sim.setup.plant_setup`), on the reference ``trajectory``.

    Raises:
        ConfigError: ``setup`` is not a :class:`~sulpes.sim.setup.PlantSetup`, or the
            trajectory is not on a grid of step ``plant_dt``.
    """
    require_setup(setup, "the sim backend's plant")
    steps = np.diff(trajectory.t[:2])
    if len(trajectory) < 2 or abs(float(steps[0]) - plant_dt) > 1e-12 * max(plant_dt, 1.0):
        raise ConfigError("trajectory", len(trajectory),
                          f"must be sampled on the plant grid of step {plant_dt:g} s")
    load = _PatientLoad(setup.patient, trajectory, plant_dt)
    return SeaPlant(robot, setup.initial_state, plant_dt, link_torque=load, noise=setup.noise,
                    seed=setup.seed)


def no_measurement_delay(scenario: Any) -> None:
    """Refuse a run definition that asks for a simulated measurement delay.

    Raises:
        ConfigError: It does: the hardware backends have their own, real delays.
    """
    delay = getattr(scenario, "measurement_delay", 0.0)
    if delay:
        raise ConfigError("scenario.measurement_delay", delay,
                          "the hardware backends have their own, real delays",
                          "Set it to 0 for hw runs.")


def describe_fault(events: Sequence[DriveEvent]) -> str | None:
    """The firmware's first fault (an axis going to FAULT_REACTION_ACTIVE or FAULT: its
    watchdog, a fault), in words, or None if there was none."""
    faults = (State.FAULT_REACTION_ACTIVE.name, State.FAULT.name)
    for event in events:
        if event.after in faults:
            return (f"axis {event.axis + 1} went from {event.before} to {event.after} at "
                    f"{event.t:.4f} s: {event.reason}")
    return None


class SimDrive(Drive):
    """The SEA plant behind the drive seam, stepped to the loop's clock.

    Args:
        robot: The plant's robot.
        setup: Patient, noise, seed and start state (:func:`sulpes.sim.setup.plant_setup` of
            a scenario).
        trajectory: The joint reference on the plant grid (also the patient's θ_d).
        plant_dt: Plant step h [s]; default the trajectory's grid step.
        params: Drive firmware limits; default the robot's torque limits.
        clock: The loop's clock [s]; tests replace it to replay recorded timing.

    Raises:
        ConfigError: ``setup`` is not a :class:`~sulpes.sim.setup.PlantSetup`.
    """

    name = "sim"

    def __init__(self, robot: Robot, setup: PlantSetup, trajectory: JointTrajectory, *,
                 plant_dt: float | None = None, params: DriveParams | None = None,
                 clock: Callable[[], float] = time.perf_counter) -> None:
        require_setup(setup, "SimDrive")
        self.robot = robot
        self.setup = setup
        self.trajectory = trajectory
        self.n = robot.nq
        self.plant_dt = float(trajectory.t[1] - trajectory.t[0]) if plant_dt is None \
            else float(plant_dt)
        self.params = params if params is not None else DriveParams(
            torque_limit=tuple(robot.torque_limit.tolist()))
        self._clock = clock
        self.logic = DriveLogic(self.params, self.n)
        self.plant: SeaPlant | None = None
        self.period = math.nan
        self._t0 = math.nan
        self._steps = 0
        self._tau = np.zeros(self.n)
        self._stops: list[float] = []
        self._sample: tuple[int, Measurement] | None = None
        self.read_steps: list[int] = []
        """Plant step of each read (the sample's instant is step · h)."""
        self.write_steps: list[int] = []
        """Plant step from which each written command acts."""

    # ----------------------------------------------------------------- life cycle
    def open(self, period: float) -> None:
        # A throwaway plant takes the first (compiling) steps, so that no cycle pays for them.
        warm = sim_plant(self.robot, self.setup, self.trajectory, self.plant_dt)
        for _ in range(3):
            warm.step(np.zeros(self.n))
            warm.measure()
        self.plant = sim_plant(self.robot, self.setup, self.trajectory, self.plant_dt)
        self.period = float(period)
        self.logic.period = self.period
        self._steps = 0

    def enable(self, t0: float) -> None:
        self._t0 = float(t0)
        for axis in range(self.n):
            self.logic.controlword(axis, CW_SHUTDOWN, 0.0)
            self.logic.controlword(axis, CW_ENABLE_OPERATION, 0.0)
        self.logic.arm_watchdog(0.0)

    def _plant(self) -> SeaPlant:
        if self.plant is None:
            raise ConfigError("drive", "closed", "call open() before using the drive")
        return self.plant

    def _advance(self, now: float) -> None:
        """Step the plant to clock time ``now`` with the firmware's torque at each step."""
        self._step_to(math.floor((now - self._t0) / self.plant_dt + 1e-6))

    def _step_to(self, target: int) -> None:
        """Step the plant until it has taken ``target`` steps."""
        plant = self._plant()
        h = self.plant_dt
        logic, tau = self.logic, self._tau
        while self._steps < target:
            t = self._steps * h
            while self._stops and self._stops[0] <= t:
                logic.quick_stop(max(self._stops.pop(0), 0.0), "quick stop requested")
            logic.watchdog(t)
            logic.torque(t, tau)
            plant.step(tau)
            self._steps += 1

    # ----------------------------------------------------------------- cyclic exchange
    def read(self) -> Measurement:
        self._advance(self._clock())
        self.read_steps.append(self._steps)
        sample, self._sample = self._sample, None
        if sample is not None and sample[0] == self._steps:
            return sample[1]
        return self._plant().measure()

    def write(self, motor_torque: np.ndarray) -> None:
        self._advance(self._clock())
        t = self._steps * self.plant_dt
        for axis in range(self.n):
            self.logic.set_target(axis, float(motor_torque[axis]), t, actuate=True)
        self.write_steps.append(self._steps)

    def idle(self, until: float) -> None:
        self._advance(until)
        # The sample at the step just reached: what a read at ``until`` sees (the same draws of
        # the sensor noise, in the same order, as a read that measures it then).
        self._sample = (self._steps, self._plant().measure())

    @property
    def sample_times(self) -> bool:
        """True: a read's time is the plant step its sample was taken at."""
        return True

    # ----------------------------------------------------------------- safety
    @property
    def time(self) -> float:
        """The plant's clock [s] (steps taken × h)."""
        return self._steps * self.plant_dt

    def quick_stop(self) -> None:
        """Queue a quick stop at the clock's present time: the physics applies it when it
        reaches that instant (at once if it is already past it), so that it keeps its order
        with the drive watchdog even when the loop's thread is late or hung."""
        now = self._clock() - self._t0 if math.isfinite(self._t0) else 0.0
        if now <= self.time:
            self.logic.quick_stop(self.time, "quick stop requested")
        else:
            self._stops.append(now)

    @property
    def operating(self) -> bool:
        # The firmware is evaluated at every plant step; finishing a ramp only moves an axis
        # between states that are not OPERATION_ENABLED, so the states say it as they are.
        return self.logic.operating

    @property
    def safe(self) -> bool:
        self.logic.torque(self.time)
        return self.logic.safe

    def close(self) -> None:
        if self.plant is None:
            return
        # Bring the physics to the present (pending stops and the watchdog act in order) ...
        self._advance(max(self._clock(), self._t0 + self.time))
        if not self.safe:
            self.quick_stop()
            # ... and run it through the ramp: the drive is left with its power stage off.
            ramp_end = self.time + self.params.worst_stop_time() + self.plant_dt
            while not self.safe and self.time < ramp_end:
                self._step_to(self._steps + 1)
        for axis in range(self.n):
            self.logic.controlword(axis, CW_DISABLE_VOLTAGE, self.time)

    def fault_reason(self) -> str | None:
        """Why the drive left OPERATION_ENABLED by itself (its watchdog, a fault), or None."""
        return describe_fault(self.logic.events)

    def true_state(self) -> PlantState:
        """Ground truth, for logging only (a robot has none)."""
        return self._plant().true_state()

    def describe(self) -> dict[str, Any]:
        return {"name": self.name, "joints": self.n, "plant_dt_s": self.plant_dt,
                "torque_slope_Nm_per_s": self.params.torque_slope,
                "watchdog_periods": self.params.watchdog_periods}
