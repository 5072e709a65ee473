"""The paper's two case studies as complete, explicit run definitions (SPEC §§10–12).

A :class:`Scenario` holds everything a run needs besides the robot: the task, the patient, the
sensor noise and seed, the time step, the initial-state offset, and the gains of each controller.
:func:`case1` and :func:`case2` build the paper's; every value SPEC marks [ASSUMED] is a field
with SPEC's default, so a study changes it with :func:`dataclasses.replace`.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from sulpes.controllers import (
    AdmittanceParams,
    Blftc,
    BlftcParams,
    Controller,
    MotorPD,
    MotorPDParams,
    NnSmc,
    NnSmcParams,
    Uppac,
    UppacParams,
)
from sulpes.controllers.registry import (
    ControllerEntry,
    controller_entry,
    controller_names,
    find_controller,
    register_controller,
)
from sulpes.errors import ConfigError
from sulpes.model.patient import (
    ConstantActivity,
    Patient,
    PatientModel,
    case2_activity,
    case2_tremor,
    patient_stage,
)
from sulpes.model.plant import PlantState, SensorNoise
from sulpes.model.robot import Robot
from sulpes.sim.loop import simulate
from sulpes.sim.result import SimulationResult
from sulpes.sim.resume import Resume
from sulpes.sim.setup import plant_grid, plant_setup, run_reference
from sulpes.tasks import CircleTask, JointTrajectory

__all__ = [
    "Scenario",
    "PAPER_CONTROLLERS",
    "GAIN_TABLES",
    "extensions",
    "case1",
    "case2",
    "check_controller_name",
    "scenario",
    "make_controller",
    "plant_times",
    "run_scenario",
]

PAPER_CONTROLLERS = ("uppac", "nnsmc", "blftc")
"""The controllers compared in the paper, UPPAC first."""
GAIN_TABLES = (*PAPER_CONTROLLERS, "pd")
"""The controllers whose gains a scenario (and a run config) holds; the extensions take
UPPAC's."""


def extensions() -> tuple[str, ...]:
    """The registered controllers that hold no gain table of their own: the paper's future
    work built around UPPAC, registered by :mod:`sulpes.future` (noise filters,
    ability-adaptive assistance, adaptive training speed, the 1 kHz hardware-timing variant).
    ``uppac_speed`` needs the robot for its phase table (the task's IK over the phase) and
    ``uppac_hw`` for its link inertia: :func:`make_controller` takes ``robot=`` for them, and
    :func:`run_scenario` passes it."""
    return tuple(name for name in controller_names() if name not in GAIN_TABLES)


def __getattr__(name: str) -> tuple[str, ...]:
    """``CONTROLLERS`` (every controller a scenario can build) and ``EXTENSIONS``
    (:func:`extensions`): the names registered when they are read
    (:mod:`sulpes.controllers.registry`)."""
    if name == "CONTROLLERS":
        return controller_names()
    if name == "EXTENSIONS":
        return extensions()
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


@dataclass(frozen=True)
class Scenario:
    """One complete run definition, minus the robot and the controller choice."""

    case: int
    """1 or 2 for the paper's cases; any other number for a user's own."""
    duration: float
    """Simulated time [s] (SPEC §2: 20 s for case 1, 25 s for case 2) [ASSUMED]."""
    dt: float = 1e-4
    """Plant step h [s] (SPEC §12) [ASSUMED], ``[run] plant_dt`` in a run config; also the
    control period unless ``control_period`` is given."""
    control_period: float | None = None
    """Controller period [s], a whole multiple of ``dt``; ``None`` runs the controller at every
    plant step (the paper's 10 kHz loop, SPEC §12)."""
    measurement_delay: float = 0.0
    """Transport delay of every measurement [s], a whole multiple of ``dt`` (0: none)."""
    task: CircleTask = field(default_factory=CircleTask)
    patient: Patient = field(default_factory=Patient)
    patient_model: PatientModel | None = None
    """The laws of a patient who acts (``[patient.voluntary]``, ``slacking``, ``fatigue``,
    ``spasticity``; docs/patients.md) on top of ``patient``; ``None``: the paper's (5) alone."""
    noise: SensorNoise | None = None
    seed: int = 0
    initial_offset: float | tuple[float, ...] = 0.0
    """ε_0 of the droop-equilibrium start [rad], scalar or per joint (SPEC §11) [ASSUMED]."""
    admittance: AdmittanceParams = field(default_factory=AdmittanceParams)
    """Outer loop shared by every controller: K_a, B_a and the nominal K_s, B_s."""
    uppac: UppacParams = field(default_factory=UppacParams)
    nnsmc: NnSmcParams = field(default_factory=NnSmcParams)
    blftc: BlftcParams = field(default_factory=BlftcParams)
    pd: MotorPDParams = field(default_factory=MotorPDParams)
    description: str = ""

    def with_duration(self, duration: float | None) -> Scenario:
        """The same scenario, run for ``duration`` seconds (``None`` keeps it)."""
        return self if duration is None else dataclasses.replace(self, duration=duration)

    def controller_params(self, name: str) -> Any:
        """The parameter set of controller ``name``, with the scenario's outer loop."""
        if name not in GAIN_TABLES:
            table = controller_entry(name).gains
            raise ConfigError("controller", name, f"an extension of {table}: it takes "
                              f"{table}'s gains", f"Use controller_params(\"{table}\").")
        params = getattr(self, name)
        return dataclasses.replace(params, outer=self.admittance)


def case1(duration: float | None = None) -> Scenario:
    """SPEC §10 case 1: k_p = 0.1, no noise, no tremor, c_2 = 500, 20 s."""
    return Scenario(
        case=1, duration=20.0 if duration is None else duration,
        patient=Patient(activity=ConstantActivity(0.1)),
        description="Case 1 (k_p = 0.1): SPEC §10, exact sensors, droop-equilibrium start.",
    )


def case2(duration: float | None = None) -> Scenario:
    """SPEC §10 case 2: k_p(t) schedule (~54), tremor, sensor noise, c_2 = 1000, 25 s."""
    return Scenario(
        case=2, duration=25.0 if duration is None else duration,
        patient=Patient(activity=case2_activity(), tremor=case2_tremor()),
        noise=SensorNoise.case2(),
        uppac=UppacParams(c2=1000.0),
        description="Case 2 (variable k_p): SPEC §10, tremor and measurement noise, c_2 = 1000.",
    )


def scenario(case: int, duration: float | None = None) -> Scenario:
    """The paper's case ``case`` (1 or 2)."""
    builders: dict[int, Callable[[float | None], Scenario]] = {1: case1, 2: case2}
    if case not in builders:
        raise ConfigError("case", case, "the paper has cases 1 and 2")
    return builders[case](duration)


def check_controller_name(name: object, key: str = "controller") -> str:
    """``name`` if it is a registered controller (:data:`CONTROLLERS`).

    Raises:
        ConfigError: It is not; the message lists the controllers and suggests the nearest.
    """
    return controller_entry(name, key).name


def make_controller(scenario: Scenario, name: str, n: int, *,
                    robot: Robot | None = None) -> Controller:
    """Build controller ``name`` (:data:`CONTROLLERS`) with the scenario's gains.

    ``robot`` is needed by a controller whose entry says so (``uppac_speed``: its phase table
    is the task's IK on the robot, :func:`sulpes.future.phase_table`; ``uppac_hw``: the link
    inertia of :func:`sulpes.future.setup.link_inertia`).

    Raises:
        ConfigError: Unknown name, or a controller that needs the robot without ``robot``.
    """
    entry = controller_entry(name)
    if entry.needs_robot:
        if robot is None:
            raise ConfigError("controller", name, "needs the robot (uppac_speed: its phase "
                              "table is the task's inverse kinematics on it; uppac_hw: its link "
                              "inertia sets the predictor's link model and caps B_a)",
                              "Pass robot=... to make_controller, or give the name to "
                              "run_scenario.")
        if robot.nq != n:
            raise ConfigError("controller", name, f"robot has {robot.nq} joints, not {n}")
    return entry.build(scenario, n, robot if entry.needs_robot else None)


def _gain_table_builder(cls: Callable[[Any, int], Controller], name: str
                        ) -> Callable[[Scenario, int, Robot | None], Controller]:
    def build(scenario: Scenario, n: int, robot: Robot | None) -> Controller:
        return cls(scenario.controller_params(name), n)

    build.__qualname__ = f"build_{name}"
    return build


for _name, _cls in (("uppac", Uppac), ("nnsmc", NnSmc), ("blftc", Blftc), ("pd", MotorPD)):
    register_controller(ControllerEntry(_name, _gain_table_builder(_cls, _name), gains=_name))


def plant_times(scenario: Scenario) -> np.ndarray:
    """The plant grid 0, h, …, T on which the joint reference is solved
    (:func:`sulpes.sim.setup.plant_grid`)."""
    return plant_grid(scenario.duration, scenario.dt)


def run_scenario(
    robot: Robot,
    scenario: Scenario,
    controller: str | Controller,
    *,
    trajectory: JointTrajectory | None = None,
    progress: Callable[[float], None] | None = None,
    observer: Callable[[int, PlantState], None] | None = None,
    initial_state: PlantState | None = None,
    t0: float = 0.0,
    resume: Resume | None = None,
    **safety: Any,
) -> SimulationResult:
    """Run one controller through the scenario, from the droop-equilibrium start of SPEC §11.

    Unless the caller gives another start (``initial_state``), the start is the one recipe of
    :mod:`sulpes.sim.setup`: the reference on the plant grid
    (:func:`~sulpes.sim.setup.run_reference`), the droop equilibrium at its first sample with
    the outer loop's K_a and the scenario's ε_0 (:func:`~sulpes.sim.setup.plant_setup`).

    Args:
        robot: The plant's robot.
        scenario: The run definition.
        controller: A controller name of :data:`CONTROLLERS`, or a controller object.
        trajectory: The scenario's joint reference, if already solved (reuse it across
            controllers: the IK is the same for all); on the plant grid from the start time.
        progress: Progress callback, see :func:`~sulpes.simulate`.
        observer: Sample observer (a live viewer), see :func:`~sulpes.simulate`.
        initial_state: The true start; default the droop equilibrium of ``robot``.
        t0: Start time [s] (see :func:`~sulpes.simulate`); the scenario's duration runs from
            it.
        resume: Continue an earlier run of the same controller object (see
            :func:`~sulpes.simulate`): its end time and state replace ``t0`` and the start.
        **safety: ``supervisor``, ``faults``, ``supervisor_resets`` and ``log_every`` for
            :func:`~sulpes.simulate`.
    """
    name = controller if isinstance(controller, str) else getattr(controller, "name", None)
    entry = find_controller(name)
    cue_load = None if entry is None else entry.cue_load
    if isinstance(controller, str):
        controller = make_controller(scenario, controller, robot.nq, robot=robot)
    start_time = t0 if resume is None else resume.t
    if trajectory is None:
        trajectory = run_reference(robot, scenario, t0=start_time)
    if cue_load is not None:
        # The patient follows the trainer's warped cue (the registered stage, the study's
        # CueLoad), through the loop's link-torque channel.
        if safety.get("faults") is not None:
            raise ConfigError("faults", safety["faults"], f"{name}'s patient follows its "
                              "cue through the fault channel, so it runs without faults",
                              "Run another controller for a fault study.")
        safety["faults"] = cue_load(controller, scenario.patient, trajectory, scenario.dt)
    model = scenario.patient_model
    stage = None
    if model is not None and model.acts:
        # The acting patient's true state lives in its stage, which adds its torque at every
        # RK4 stage through the loop's link-torque channel (the controller never sees it).
        if safety.get("faults") is not None:
            raise ConfigError("patient", model.name, "an acting patient uses the link-torque "
                              "channel, so it runs without faults and without a controller "
                              "whose patient follows its cue (uppac_speed)",
                              "For uppac_speed with an acting patient use sulpes study "
                              "future-work.")
        stage = patient_stage(dataclasses.replace(model, base=scenario.patient), robot,
                              trajectory, scenario.dt)
        safety["faults"] = stage
    relief: float | np.ndarray = 0.0
    if stage is not None and initial_state is None and resume is None:
        first = trajectory.reference(0)
        relief = stage.initial_torque(np.asarray(first.theta, dtype=float),
                                      np.asarray(first.dtheta, dtype=float))
    setup = plant_setup(robot, scenario, trajectory, relief=relief,
                        initial_state=initial_state if resume is None else resume.state)
    result = simulate(robot, controller, task=scenario.task, patient=setup.patient,
                      duration=scenario.duration, plant_dt=scenario.dt,
                      control_period=scenario.control_period,
                      measurement_delay=scenario.measurement_delay,
                      initial_state=None if resume is not None else setup.initial_state,
                      t0=0.0 if resume is not None else t0, resume=resume,
                      noise=setup.noise, seed=setup.seed, trajectory=trajectory,
                      progress=progress, observer=observer, **safety,
                      metadata={"scenario": {"case": scenario.case,
                                             "description": scenario.description,
                                             "initial_offset": np.asarray(
                                                 scenario.initial_offset).tolist()}})
    if entry is not None and entry.keeps_history:
        # the controller's own record of every control sample, on the logged grid
        every = int(result.metadata.get("log_every", safety.get("log_every", 1)))
        for key, values in controller.history.items():  # type: ignore[attr-defined]
            kept = np.asarray(values)[::every][:len(result.t)]
            # one count per sample, as the loop logs a plain controller's guard events
            result.diagnostics[key] = kept.sum(axis=1) if key == "guard_events" \
                and kept.ndim == 2 else kept
    return result
