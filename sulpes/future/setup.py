"""What the trainer needs from the robot, the task and the patient, computed outside it.

The controller never sees the robot (tests/test_architecture.py).  Everything robot-dependent
that the future-work laws use is therefore computed here, once, and handed to the
:class:`~sulpes.controllers.trainer.Trainer` as numbers or tables:

* :func:`phase_table` — θ_d(s), θ_d′(s), θ_d″(s) on a phase grid, solved once by the task's IK
  (:func:`sulpes.tasks.solve_joint_trajectory` over the grid), and the largest phase rate the
  velocity constraint allows from each s on;
* :func:`error_allowance` — the joint error that keeps the hand within a clinical band;
* :func:`share_bound` — the torque share a fully able patient can supply within that band;
* :class:`CueLoad` — the patient (5) following the trainer's warped cue online;
* :func:`task_torque`, :func:`acting_share_bound`, :func:`run_acting`, :class:`CueStage` — the
  same for a patient who acts (:class:`~sulpes.model.patient.PatientModel`).
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import numpy as np

from sulpes.controllers import AdmittanceParams
from sulpes.controllers.base import per_joint
from sulpes.controllers.future_laws import table_sample
from sulpes.controllers.trainer import (
    AngleFilterParams,
    AssistParams,
    CompiledTrainer,
    LimitParams,
    PhaseTable,
    PredictorParams,
    SpeedParams,
    Trainer,
    TrainerParams,
    build_trainer,
)
from sulpes.errors import ConfigError
from sulpes.jit import njit
from sulpes.model.patient import (
    Patient,
    PatientModel,
    PatientStage,
    half_grid,
    intended_torque,
    patient_law,
    patient_stage,
    schedule_on,
)
from sulpes.model.robot import Robot
from sulpes.safety.faults import FaultInjector
from sulpes.sim.loop import simulate
from sulpes.sim.resume import Resume
from sulpes.sim.setup import droop_start
from sulpes.studies.scenarios import Scenario, make_controller
from sulpes.tasks import JointTrajectory, solve_joint_trajectory

__all__ = ["error_allowance", "share_bound", "phase_table", "make_trainer", "hardware_gains",
           "CueLoad", "CueStage", "task_torque", "acting_share_bound", "need_tables",
           "run_acting", "HW_IMPEDANCE_DAMPING", "HW_C2", "HW_LOOP_GAIN", "link_inertia"]

HW_IMPEDANCE_DAMPING = 20.0
"""B_a of the hardware-timing variant [N·m·s/rad] (the paper's 300; see docs/future-work.md),
with and without a delay; capped per joint by :data:`HW_LOOP_GAIN`."""
HW_C2 = 250.0
"""c_2 of the hardware-timing variant [1/s] (the paper's 500)."""
HW_LOOP_GAIN = 0.8
"""The largest B_a h/M_jj of the hardware-timing variant (:func:`hardware_gains`)."""
HW_START_TIME = 0.5
"""T_0 of the hardware variant's start at the admittance's balance [s] [ASSUMED]."""


def phase_table(robot: Robot, task: Any, horizon: float, *, step: float = 1e-3,
                velocity_bound: Any = (1.5, 1.0), spring_stiffness: Any = 30.0,
                margin: float = 0.85, look_ahead: float = 2.0) -> PhaseTable:
    """θ_d(s) of ``task`` on s ∈ [0, horizon] (s in the task's own seconds), solved once.

    The rate cap: the motor reference moves at θ_m′(s) ṡ with θ_m ≈ θ_d + G(θ_d)/K_s (the
    spring deflection that carries the arm's weight), so ṡ ≤ margin·μ_a/|θ_m′| keeps the motor
    inside the velocity bound μ_a of (~50).  The cap at s is the smallest over the next
    ``look_ahead`` seconds of phase, so the warp can slow down in time.

    Args:
        robot: The plant's robot (for the IK and the gravity torque).
        task: The hand's task; its ``cycle`` is the nominal period T_0.
        horizon: Largest phase needed [s].
        step: Grid step Δs [s].
        velocity_bound: μ_a per joint [rad/s].
        spring_stiffness: K_s per joint [N·m/rad].
        margin: Fraction of μ_a the cap aims for.
        look_ahead: Window of the cap [s of phase].
    """
    if not (math.isfinite(horizon) and horizon > step > 0):
        raise ConfigError("phase_table.horizon", horizon, f"must exceed the step {step:g} s")
    s = step * np.arange(math.ceil(horizon / step) + 2)
    traj = solve_joint_trajectory(robot, task, s)
    n = robot.nq
    k_s = per_joint("spring_stiffness", spring_stiffness, n, positive=True)
    mu_a = per_joint("velocity_bound", velocity_bound, n, positive=True)
    gravity = np.array([robot.gravity_torque(q) for q in traj.theta])
    motor_rate = traj.dtheta + np.gradient(gravity, step, axis=0) / k_s
    with np.errstate(divide="ignore"):
        cap = np.min(margin * mu_a / np.abs(motor_rate), axis=1)
    window = max(round(look_ahead / step), 1)
    span = 1
    while span < window:  # forward running minimum over >= window samples
        cap[:-span] = np.minimum(cap[:-span], cap[span:])
        span *= 2
    return PhaseTable(step=step, theta=traj.theta, dtheta=traj.dtheta, ddtheta=traj.ddtheta,
                      rate_cap=cap)


def _hand_levers(robot: Robot, theta: np.ndarray, plane: np.ndarray) -> np.ndarray:
    """max over the path of ‖∂P/∂θ_i‖ in the task plane, per joint [m/rad]."""
    levers = np.zeros(robot.nq)
    for q in theta[:: max(len(theta) // 400, 1)]:
        jac = plane @ robot.end_effector_jacobian(q)
        levers = np.maximum(levers, np.linalg.norm(jac, axis=0))
    return levers


def error_allowance(robot: Robot, theta: np.ndarray, plane: np.ndarray, band: float, *,
                    fraction: float = 0.7) -> np.ndarray:
    """The joint error e*_max [rad] (n,) that keeps the hand inside ``band`` [m].

    The same error on every joint, e = fraction·band/Σ_i L_i with L_i the joint's largest hand
    lever over the path, so that the worst case Σ_i L_i|e_i| is ``fraction·band``; the rest of
    the band is the margin for the error's peaks about its mean.
    """
    if not (math.isfinite(band) and band > 0):
        raise ConfigError("band", band, "the clinical band must be > 0 m")
    levers = _hand_levers(robot, theta, plane)
    return np.full(robot.nq, fraction * band / float(np.sum(levers)))


def share_bound(robot: Robot, theta: np.ndarray, patient: Patient,
                error: np.ndarray) -> float:
    """The largest share of the assistive torque a fully able patient (k_p = 1) can take over
    while holding the joint error at ``error`` [rad]: Σ_i min(K_p,i e_i, Ḡ_i)/Σ_i Ḡ_i, with Ḡ_i
    the mean |gravity torque| along the path.  Under eq. (5) the patient pulls only through
    their tracking error, so this bounds what any assistance law can hand over."""
    gravity = np.mean(np.abs([robot.gravity_torque(q) for q in theta[:: max(len(theta) // 400,
                                                                             1)]]), axis=0)
    k_p = np.asarray(patient.stiffness, dtype=float)
    return float(np.sum(np.minimum(k_p * error, gravity)) / np.sum(gravity))


def hardware_gains(scenario: Scenario, delay: float = 0.0, *,
                   inertia: Any = None) -> tuple[AdmittanceParams, Any]:
    """The hardware-timing variant's outer loop and UPPAC gains: c_2 = 250 and B_a = 20, with
    a delay B_a,j = min(20, 0.8 M_jj/h) per joint, h the control period and M_jj the link
    inertia ``inertia`` (the diagonal of M; without it B_a = 20).

    B_a = 20 damps the K_a mode (√(K_a/M_jj), up to ≈ 340 rad/s on the elbow) enough that case 2's
    link-encoder noise, which reaches the motor reference as K_a·noise/B_s, does not ring it
    up (B_a = 10 leaves the funnel at 1.85 s on case 2 at 1 ms / 1 ms, with or without a delay).
    B_a h/M_jj is the loop gain per period of the −(B_a/B_s)θ̇_l path (docs/future-work.md §4);
    above ≈ 1 the light elbow diverges once the loop is a period late (2 ms / 2 ms); without a
    delay the cap is not needed and B_a = 10 on the elbow diverges at 2 ms (measured).  The NN
    adaptation holds while the drive reports a clip (``anti_windup``).  α stays the paper's: an
    α centred on a ±35 % motor-inertia spread, α = 1/((1 − 0.35²) J_m), passes the campaign's
    −50 % row at 0.1 ms but makes the elbow diverge at 2 ms and at 1 ms with 1 ms of delay
    (measured before the B_a cap).  With the cap (18 Dec): 1.14 α passes that row (24 of 27)
    but diverges at 2 ms / 2 ms, CANopen's 500 Hz point (funnel ratio 2.6e5 in 10 s); 1.10 α
    does both wrong; 1.05 α holds 2 ms / 2 ms and still fails the row.  No one α does both."""
    h = scenario.control_period if scenario.control_period is not None else scenario.dt
    damping: Any = HW_IMPEDANCE_DAMPING
    if inertia is not None and delay > 0:
        m = per_joint("inertia", inertia, None, positive=True)
        cap = np.minimum(HW_IMPEDANCE_DAMPING, HW_LOOP_GAIN * m / h)
        damping = float(cap[0]) if np.all(cap == cap[0]) else tuple(float(b) for b in cap)
    adm = dataclasses.replace(scenario.admittance, impedance_damping=damping)
    uppac = dataclasses.replace(scenario.uppac, outer=adm, c2=HW_C2, anti_windup=True)
    return adm, uppac


def link_inertia(robot: Robot) -> np.ndarray:
    """The diagonal of the link inertia M(θ) at the robot's zero posture [kg·m²]: the
    hardware-timing variant's nominal link inertia (its predictor's β = 1/M_jj and its B_a cap,
    :func:`hardware_gains`).  For the shipped arm the arm is stretched there, so M_11 is its
    largest and β_1 an underestimate, the safe side."""
    return np.diag(robot.mass_matrix(np.zeros(robot.nq))).astype(float).copy()


class CueLoad(FaultInjector):
    """The patient following the trainer's cue, through the loop's link-torque channel.

    The loop evaluates the patient (5) on the trajectory it was given (the unwarped task); this
    adds, at every RK4 stage, k_p(t)[K_p(θ_cue − θ_grid) + B_p(θ̇_cue − θ̇_grid)], so the total is
    eq. (5) about the trainer's warped θ_d (:meth:`Trainer.cue`).  No fault is scheduled.
    """

    def __init__(self, trainer: Trainer, patient: Patient, trajectory: JointTrajectory,
                 plant_dt: float) -> None:
        super().__init__((), trainer.n, plant_dt)
        self.trainer = trainer
        self.patient = patient
        self.trajectory = trajectory
        self._step = np.array([plant_dt])
        self._k = np.asarray(patient.stiffness, dtype=float)
        self._b = np.asarray(patient.damping, dtype=float)
        self._out = [np.empty(trainer.n) for _ in range(3)]

    @property
    def has_link_torque(self) -> bool:
        return True

    def link_torque(self, t: float, theta: np.ndarray, dtheta: np.ndarray) -> np.ndarray:
        cue, dcue = self.trainer.cue(t)
        grid, dgrid, _ = self._out
        tr = self.trajectory
        table_sample(self._step, tr.theta, tr.dtheta, tr.ddtheta, t, *self._out)
        # (5) with θ_d the cue and θ_l the grid: (5) about the cue less the (5) about the grid
        # that the loop adds (the tremor cancels)
        return np.asarray(patient_law(self.patient.activity(t), self._k, self._b, cue, dcue,
                                      grid, dgrid, 0.0))


def make_trainer(preset: str, scenario: Scenario, n: int, *,
                 assist: AssistParams | None = None, speed: SpeedParams | None = None,
                 table: PhaseTable | None = None, delay: float = 0.0,
                 feedback_delay: float = 0.0,
                 history: tuple[str, ...] = (), robot: Robot | None = None
                 ) -> Trainer | CompiledTrainer:
    """A trainer preset with the scenario's UPPAC gains: a :class:`CompiledTrainer` where the
    preset needs no Python stage (``uppac_kf``, ``uppac_hw`` without a ``history``), else a
    :class:`Trainer` (:func:`~sulpes.controllers.trainer.build_trainer`).

    ``uppac_kf``: angle filters; ``uppac_aan``: + ability-adaptive impedance (``assist``);
    ``uppac_speed``: + adaptive speed (``speed``, ``table``); ``uppac_hw``: delay
    predictor for ``delay`` seconds, the angle filters and the reshaped gains of
    :func:`hardware_gains`; with
    ``robot``, its :func:`link_inertia` sets the predictor's link model (β = 1/M_jj) and caps
    B_a (without it the link acceleration is extrapolated and B_a = 20: enough up to 1 ms of
    period and delay, not at 2 ms / 2 ms), and its :class:`LimitParams` keep the drive's torque
    limit inside the law and start the run at the admittance's balance.
    """
    uppac = scenario.controller_params("uppac")
    if preset == "uppac_kf":
        params = TrainerParams(uppac=uppac, angle_filter=AngleFilterParams(), name=preset,
                               history=history)
    elif preset == "uppac_aan":
        params = TrainerParams(uppac=uppac, angle_filter=AngleFilterParams(),
                               assist=assist or AssistParams(), name=preset, history=history)
    elif preset == "uppac_speed":
        params = TrainerParams(uppac=uppac, angle_filter=AngleFilterParams(),
                               assist=assist or AssistParams(), speed=speed or SpeedParams(),
                               name=preset, history=history)
    elif preset == "uppac_hw":
        inertia = None if robot is None else link_inertia(robot)
        _, hw = hardware_gains(scenario, delay, inertia=inertia)
        # A predictor even at no nominal delay: it follows each sample's own age, so a delay
        # that sets in (a slow bus, a delay fault) is predicted over as it happens.
        predictor = PredictorParams(
            delay=max(delay, 0.0), link_gain=0.0 if inertia is None else tuple(1.0 / inertia),
            feedback_delay=feedback_delay)
        # The angle filters remove case 2's encoder noise before it reaches the motor
        # reference as K_a·noise/B_s (std u 41 -> 0.6 N·m at 2 ms / 2 ms; without them the
        # elbow's motor velocity crosses its lens there).
        limits = None if robot is None else LimitParams(
            torque_limit=np.asarray(robot.torque_limit, dtype=float), start_time=HW_START_TIME)
        predictor.check_period(scenario.control_period if scenario.control_period is not None
                               else scenario.dt)
        params = TrainerParams(uppac=hw, angle_filter=AngleFilterParams(), predictor=predictor,
                               limits=limits, name=preset, history=history)
    else:
        raise ConfigError("preset", preset,
                          "unknown; available: uppac_kf, uppac_aan, uppac_speed, uppac_hw")
    return build_trainer(params, n, phase_table=table)


def task_torque(need: np.ndarray, t: np.ndarray, cycle: float) -> np.ndarray:
    """τ̄_ref per joint [N·m]: the mean |τ_need| over the first whole lap of the task (the
    assistance a patient who does nothing needs; :attr:`AssistParams.reference_torque`)."""
    lap = (t >= t[0]) & (t < t[0] + cycle)
    if np.sum(lap) < 2:
        raise ConfigError("task.cycle", cycle, "the path covers no whole lap")
    return np.mean(np.abs(need[lap]), axis=0)


def acting_share_bound(robot: Robot, theta: np.ndarray, model: PatientModel,
                       error: np.ndarray) -> float:
    """The largest share of the arm's torque a fully able patient (ability 1, k_p = 1) of
    ``model`` supplies while the error is held at ``error`` [rad]:
    Σ_i min(ε_i Ḡ_i + K_p,i e_i, Ḡ_i)/Σ_i Ḡ_i with ε_i = min(e_i/e_full,i, 1) the effort that
    a slacking patient keeps at that error (1 without slacking), Ḡ_i the mean |G| along the
    path.  Without a voluntary law it is :func:`share_bound`."""
    if model.voluntary is None:
        return share_bound(robot, theta, model.base, error)
    gravity = np.mean(np.abs([robot.gravity_torque(q) for q in theta[:: max(len(theta) // 400,
                                                                             1)]]), axis=0)
    effort = np.ones(robot.nq)
    if model.slacking is not None:
        e_full = np.broadcast_to(np.asarray(model.slacking.full_effort_error, float),
                                 (robot.nq,))
        effort = np.minimum(error / e_full, 1.0)
    k_p = np.asarray(model.base.stiffness, dtype=float)
    return float(np.sum(np.minimum(effort * gravity + k_p * error, gravity)) / np.sum(gravity))


def need_tables(robot: Robot, table: PhaseTable) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """τ_need along the phase table as A(s) ṡ² + B(s) s̈ + G(s): A = M θ_d″ + C(θ_d, θ_d′)θ_d′,
    B = M θ_d′, G the gravity torque (C is quadratic in the velocity), each (N, n) [N·m]."""
    gravity = intended_torque(robot, table.theta, np.zeros_like(table.theta),
                              np.zeros_like(table.theta))
    a = intended_torque(robot, table.theta, table.dtheta, table.ddtheta) - gravity
    b = np.array([robot.mass_matrix(q) @ d for q, d in zip(table.theta, table.dtheta,
                                                           strict=True)])
    return a, b, gravity


@njit
def cue_intent(step, theta, dtheta, ddtheta, a, b, g, s, rate, accel, activity, stiffness,  # type: ignore[no-untyped-def]
               damping, grid, dgrid, out_theta, out_need, out_extra, scratch):
    # The cue's θ_d(s) (cubic Hermite, table_sample), τ_need = A ṡ² + B s̈ + G (linear in s)
    # and the correction k_p[K_p(θ_cue − θ_grid) + B_p(θ_cue′ṡ − θ̇_grid)] that re-aims (5).
    table_sample(step, theta, dtheta, ddtheta, s, out_theta, scratch[0], scratch[1])
    last = theta.shape[0] - 1
    x = s / step[0]
    if x < 0.0:
        x = 0.0
    if x > last - 1e-9:
        x = last - 1e-9
    j = int(x)
    u = x - j
    for i in range(out_theta.shape[0]):
        out_need[i] = ((1 - u) * a[j, i] + u * a[j + 1, i]) * rate * rate \
            + ((1 - u) * b[j, i] + u * b[j + 1, i]) * accel \
            + (1 - u) * g[j, i] + u * g[j + 1, i]
        out_extra[i] = patient_law(activity, stiffness[i], damping[i], out_theta[i],
                                   scratch[0, i] * rate, grid[i], dgrid[i], 0.0)


class CueStage(PatientStage):
    """An acting patient who follows the trainer's warped cue (the acting form of
    :class:`CueLoad`): the intended path is θ_d(s(t)) of the trainer's cue
    (:meth:`Trainer.cue_phase`) with τ_need = A ṡ² + B s̈ + G (:func:`need_tables`), and (5),
    which the loop evaluates about the unwarped grid, is re-aimed at the cue by adding
    k_p[K_p(θ_cue − θ_grid) + B_p(θ̇_cue − θ̇_grid)] (:func:`cue_intent`, compiled)."""

    def __init__(self, model: PatientModel, plant_dt: float, trainer: Trainer,
                 table: PhaseTable, needs: tuple[np.ndarray, np.ndarray, np.ndarray],
                 trajectory: JointTrajectory, ability: np.ndarray, record_every: int = 10
                 ) -> None:
        theta_mid, dtheta_mid = trajectory.midpoints()
        half = 2 * len(trajectory) - 1
        n = trajectory.theta.shape[1]
        grid = half_grid(trajectory.theta, theta_mid)
        dgrid = half_grid(trajectory.dtheta, dtheta_mid)
        super().__init__(model, plant_dt, theta=grid, need=np.zeros((half, n)), ability=ability,
                         record_every=record_every)
        self.trainer = trainer
        self.table = table
        self._tab_theta, self._tab_dtheta, self._tab_ddtheta, self._tab_a, self._tab_b, \
            self._tab_g = (np.ascontiguousarray(x, dtype=float) for x in (
                table.theta, table.dtheta, table.ddtheta, *needs))
        self._grid, self._dgrid = grid, dgrid
        times = 0.5 * plant_dt * np.arange(half)
        self._kp = schedule_on(model.base.activity, times)
        self._k = np.asarray(model.base.stiffness, dtype=float)
        self._bp = np.asarray(model.base.damping, dtype=float)
        self._step = np.array([table.step])
        self._cue_theta, self._need_now, self._extra = np.empty(n), np.empty(n), np.empty(n)
        self._scratch = np.empty((2, n))

    def intent(self, t: float, k: int) -> tuple[np.ndarray, np.ndarray]:
        s, rate, accel = self.trainer.cue_phase(t)
        cue_intent(self._step, self._tab_theta, self._tab_dtheta, self._tab_ddtheta, self._tab_a,
                   self._tab_b, self._tab_g, s, rate, accel, self._kp[k], self._k, self._bp,
                   self._grid[k], self._dgrid[k], self._cue_theta, self._need_now, self._extra,
                   self._scratch)
        return self._cue_theta, self._need_now

    def extra(self, t: float, theta: np.ndarray, dtheta: np.ndarray) -> np.ndarray | None:
        return self._extra


def run_acting(robot: Robot, scenario: Scenario, controller: Any, trajectory: JointTrajectory,
               model: PatientModel, *, need: np.ndarray | None = None,
               stage: PatientStage | None = None,
               resume: Resume | None = None) -> tuple[Any, PatientStage]:
    """``controller`` through ``scenario`` with the acting patient ``model`` in the loop (its
    stage through the link-torque channel), from SPEC §11's droop-equilibrium start
    (:func:`~sulpes.sim.setup.droop_start`) with the patient's start torque as ``relief``.
    The scenario's own patient (5) is replaced by ``model.base``.  Returns the result and the
    stage (the patient's true state: :attr:`PatientStage.history`).

    Args:
        robot: The plant's robot.
        scenario: The run (its ``duration`` is this run's, or this chunk's, length).
        controller: A controller object or a registered name.
        trajectory: The joint reference on the plant grid from the run's start.
        model: The acting patient.
        need: τ_need on ``trajectory``'s grid, if already computed.
        stage: The patient's stage; default :func:`~sulpes.model.patient.patient_stage` on
            ``trajectory``.  A stage indexes its tables by the time since 0, so a run in
            chunks builds it once on the whole run's reference and passes it to every chunk.
        resume: Continue an earlier chunk (:meth:`Resume.of` its result) with the same
            controller and ``stage`` on the reference from the chunk's end time: the end state
            replaces the droop start.  (A fresh run starts at 0: the stage's tables and its
            start torque are those of t = 0.)

    Raises:
        ConfigError: ``resume`` without the earlier chunk's ``stage`` (a fresh stage would
            restart the patient's true state).
    """
    if resume is not None and stage is None:
        raise ConfigError("stage", None, "a continued acting run needs the earlier chunk's "
                          "stage (the patient's true state goes on)",
                          "Pass stage= the stage that run_acting returned for that chunk.")
    sc = dataclasses.replace(scenario, patient=model.base)
    if stage is None:
        stage = patient_stage(model, robot, trajectory, sc.dt, need=need)
    start = None
    if resume is None:
        first = trajectory.reference(0)
        start = droop_start(robot, sc, trajectory,
                            relief=stage.initial_torque(np.asarray(first.theta, dtype=float),
                                                        np.asarray(first.dtheta, dtype=float)))
    if isinstance(controller, str):
        controller = make_controller(sc, controller, robot.nq, robot=robot)
    # simulate, not run_scenario: run_scenario gives an adaptive-speed trainer the paper's
    # patient through CueLoad, and this patient (CueStage) follows the cue itself
    result = simulate(robot, controller, task=sc.task, patient=sc.patient,
                      duration=sc.duration, plant_dt=sc.dt, control_period=sc.control_period,
                      measurement_delay=sc.measurement_delay, initial_state=start,
                      resume=resume,
                      noise=sc.noise, seed=sc.seed, trajectory=trajectory, faults=stage,
                      metadata={"scenario": {"case": sc.case, "description": sc.description,
                                             "initial_offset": np.asarray(
                                                 sc.initial_offset).tolist()},
                                "patient_model": model.parameters()})
    return result, stage
