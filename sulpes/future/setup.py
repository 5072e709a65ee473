"""What the trainer needs from the robot, the task and the patient, computed outside it.

The controller never sees the robot (tests/test_architecture.py).  Everything robot-dependent
that the future-work laws use is therefore computed here, once, and handed to the
:class:`~sulpes.controllers.trainer.Trainer` as numbers or tables:

* :func:`phase_table` — θ_d(s), θ_d′(s), θ_d″(s) on a phase grid, solved once by the task's IK
  (:func:`sulpes.task.solve_joint_trajectory` over the grid), and the largest phase rate the
  velocity constraint allows from each s on;
* :func:`error_allowance` — the joint error that keeps the hand within a clinical band;
* :func:`share_bound` — the torque share a fully able patient can supply within that band;
* :class:`CueLoad` — the patient following the trainer's warped cue online.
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
    PhaseTable,
    PredictorParams,
    SpeedParams,
    Trainer,
    TrainerParams,
)
from sulpes.errors import ConfigError
from sulpes.patient import Patient
from sulpes.robot import Robot
from sulpes.safety.faults import FaultInjector
from sulpes.scenarios import Scenario
from sulpes.task import JointTrajectory, solve_joint_trajectory

__all__ = ["error_allowance", "share_bound", "phase_table", "make_trainer", "hardware_gains",
           "CueLoad",
           "HW_IMPEDANCE_DAMPING", "HW_C2"]

HW_IMPEDANCE_DAMPING = 10.0
"""B_a of the hardware-timing variant [N·m·s/rad] (the paper's 300; see docs/future-work.md)."""
HW_C2 = 250.0
"""c_2 of the hardware-timing variant [1/s] (the paper's 500)."""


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


def hardware_gains(scenario: Scenario, delay: float = 0.0) -> tuple[AdmittanceParams, Any]:
    """The hardware-timing variant's outer loop and UPPAC gains: c_2 = 250 and B_a = 20 without
    a delay, 10 with one (the predictor's extrapolated link velocity doubles the gain of the
    −(B_a/B_s)θ̇_l path at the Nyquist frequency, so B_a halves)."""
    damping = HW_IMPEDANCE_DAMPING if delay > 0 else 2 * HW_IMPEDANCE_DAMPING
    adm = dataclasses.replace(scenario.admittance, impedance_damping=damping)
    uppac = dataclasses.replace(scenario.uppac, outer=adm, c2=HW_C2)
    return adm, uppac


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
        k_p = self.patient.activity(t)
        return np.asarray(k_p * (self._k * (cue - grid) + self._b * (dcue - dgrid)))


def make_trainer(preset: str, scenario: Scenario, n: int, *,
                 assist: AssistParams | None = None, speed: SpeedParams | None = None,
                 table: PhaseTable | None = None, delay: float = 0.0,
                 history: tuple[str, ...] = ()) -> Trainer:
    """A :class:`Trainer` preset with the scenario's UPPAC gains.

    ``uppac_kf``: angle filters; ``uppac_aan``: + ability-adaptive impedance (``assist``);
    ``uppac_speed``: + adaptive speed (``speed``, ``table``); ``uppac_hw``: delay
    predictor for ``delay`` seconds and the reshaped gains of :func:`hardware_gains`.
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
        _, hw = hardware_gains(scenario, delay)
        params = TrainerParams(uppac=hw, predictor=PredictorParams(delay=delay)
                               if delay > 0 else None, name=preset, history=history)
    else:
        raise ConfigError("preset", preset,
                          "unknown; available: uppac_kf, uppac_aan, uppac_speed, uppac_hw")
    return Trainer(params, n, phase_table=table)
