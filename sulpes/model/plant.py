"""The SEA arm as a plant: link dynamics by Pinocchio's ABA, motor side, RK4, sensors.

SPEC eqs. (1)–(3)::

    (1)  M(θ_l) θ̈_l + C(θ_l, θ̇_l) θ̇_l + G(θ_l) = τ_s + τ_p (+ τ_ext)
    (2)  J_m θ̈_m + B_m θ̇_m + τ_s = τ_m ,   |τ_m| ≤ torque limit (saturated)
    (3)  τ_s = K_s (θ_m − θ_l) + B_s (θ̇_m − θ̇_l)

The plant is the only object that holds the true state.  Controllers get :meth:`SeaPlant.measure`
(optionally noisy, seeded); :meth:`SeaPlant.true_state` exists for logging and ground-truth
metrics only.  The compiled core it shares with the loop (the work array, the RK4 stage, the end
stops, :func:`spring_torque`) is :mod:`sulpes.model.plant_kernel`, whose names this module exports
too.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
import pinocchio as pin

from sulpes.errors import ConfigError, SulpesError, TimeStepError
from sulpes.model.dynamics import compiled_dynamics, forward
from sulpes.model.plant_kernel import (
    C_BM,
    C_BP,
    C_BS,
    C_JM,
    C_KP,
    C_KS,
    C_LIMIT,
    C_STOP_B,
    C_STOP_HIGH,
    C_STOP_K,
    C_STOP_LOW,
    END_STOP_DAMPING,
    END_STOP_STIFFNESS,
    K_ROW,
    PATIENT_ROWS,
    TAU_LINK,
    TAU_M,
    WORK_ROWS,
    X_QL,
    X_QM,
    X_VL,
    X_VM,
    XS_ROW,
    EndStops,
    PlantState,
    end_stop_torque,
    plant_work,
    rk4_stage,
    spring_torque,
    spring_torques,
)
from sulpes.model.robot import Robot
from sulpes.signals import Measurement, Reference

__all__ = [
    "WORK_ROWS",
    "rk4_stage",
    "NonFiniteCommandError",
    "PlantState",
    "SeaPlant",
    "SensorNoise",
    "droop_equilibrium",
    "held_start",
    "EndStops",
    "END_STOP_DAMPING",
    "END_STOP_STIFFNESS",
    "end_stop_torque",
    "max_stable_step",
    "spring_torque",
    "spring_torques",
    # the rest of the compiled core (sulpes.model.plant_kernel), importable from here as before
    "ABA_CONVENTION", "C_BM", "C_BP", "C_BS", "C_JM", "C_KP", "C_KS", "C_LIMIT", "C_STOP_B",
    "C_STOP_HIGH", "C_STOP_K", "C_STOP_LOW", "K_ROW", "PATIENT_ROWS", "TAU_LINK", "TAU_M",
    "XS_ROW", "X_QL", "X_QM", "X_VL", "X_VM", "plant_work",
]


LinkTorque = Callable[[float, np.ndarray, np.ndarray], np.ndarray]
"""``(t, θ_l, θ̇_l) -> τ`` [N·m]: torque on the links besides the spring (patient, disturbances)."""

_RK4_STABILITY = 2.5
"""Largest h·|λ| allowed for RK4; its stability region reaches 2.78 on the real axis."""

ABA_CONVENTION = pin.Convention.WORLD
"""The convention of every ``pin.aba`` call: the one ``pin.abaInParallel`` uses, so a run alone
and in a batch give the same numbers."""


class NonFiniteCommandError(SulpesError, ValueError):
    """A motor torque command was NaN or infinite; the plant refuses to apply it.

    Raised by :func:`sulpes.simulate`, it carries the run's log up to and including the
    refused sample in ``result`` (a :class:`~sulpes.sim.result.SimulationResult`, or ``None``
    when nothing was logged), so the refusal itself is evidence (invariant I1).
    """

    logged: int | None = None
    """Log rows up to and including the refused sample (set by the loop)."""
    logs: Any = None
    """The loop's raw log up to that row (set by the loop)."""
    result: Any = None
    """The log as a result (set by :func:`sulpes.simulate`)."""
    drive: Any = None
    """The refused command [N·m] (set by :func:`sulpes.safety.cycle.non_finite_command`)."""
    sent: Any = None
    """What the supervisor (or the controller) sent, before a fault injector [N·m]."""


@dataclass(frozen=True)
class SensorNoise:
    """Measurement noise (SPEC §10, case 2): i.i.d. normal, clipped, per sample and channel.

    The noise is added to the measured link and motor angles [rad] and, if ``on_velocity``, the
    same distribution to the measured velocities [rad/s].  The spring torque is computed from the
    noisy deflection.
    """

    angle_std: float = 0.0
    """σ [rad]; zero disables noise."""
    clip: float = math.inf
    """Noise magnitude bound [rad]."""
    on_velocity: bool = True
    """Also add noise (in rad/s) to the velocities; SPEC §10 flag."""

    def __post_init__(self) -> None:
        if not (math.isfinite(self.angle_std) and self.angle_std >= 0):
            raise ConfigError("noise.angle_std", self.angle_std, "must be finite and >= 0")
        if math.isnan(self.clip) or self.clip <= 0:
            raise ConfigError("noise.clip", self.clip, "must be > 0 (use inf for no clipping)")

    @classmethod
    def case2(cls) -> SensorNoise:
        """SPEC §10: σ = 1e-4/3, clipped to ±1e-4, on angles and velocities."""
        return cls(angle_std=1e-4 / 3, clip=1e-4, on_velocity=True)

    @property
    def enabled(self) -> bool:
        """Whether any noise is added."""
        return self.angle_std > 0


def max_stable_step(robot: Robot, theta_link: np.ndarray) -> float:
    """Largest plant step [s] for which RK4 stays stable on the linearised SEA arm at a posture.

    The fastest mode couples the spring (K_s, B_s) with the link inertia M(θ) and the motor
    inertia J_m; gravity's slow stiffness is neglected.  Returns 2.5 / ρ(A).
    """
    n = robot.nq
    m_inv = np.linalg.inv(robot.mass_matrix(theta_link))
    k = np.diag(robot.spring_stiffness)
    b = np.diag(robot.spring_damping)
    j_inv = np.diag(1.0 / robot.motor_inertia)
    bm = np.diag(robot.motor_damping)
    zero, eye = np.zeros((n, n)), np.eye(n)
    a = np.block([
        [zero, eye, zero, zero],
        [-m_inv @ k, -m_inv @ b, m_inv @ k, m_inv @ b],
        [zero, zero, zero, eye],
        [j_inv @ k, j_inv @ b, -j_inv @ k, -j_inv @ (b + bm)],
    ])
    rho = float(np.max(np.abs(np.linalg.eigvals(a))))
    return _RK4_STABILITY / rho if rho > 0 else math.inf


class SeaPlant:
    """The coupled link–spring–motor system, integrated by fixed-step RK4.

    Args:
        robot: The robot (model and drives).  The plant keeps its own Pinocchio data.
        initial_state: The true state at ``t0``.
        dt: Plant step h [s].
        link_torque: Extra torque on the links, ``(t, θ_l, θ̇_l) -> τ`` [N·m], evaluated at every
            RK4 stage from the true state (the patient, SPEC eq. 5).  ``None`` for none.
        noise: Sensor noise; ``None`` for exact sensors.
        seed: Seed of the sensor-noise generator.
        t0: Initial time [s].
        end_stops: The mechanical end stops; default :meth:`EndStops.for_robot`.

    Raises:
        TimeStepError: ``dt`` is not positive, or too large for RK4 on this SEA (the message
            gives the bound).
    """

    def __init__(self, robot: Robot, initial_state: PlantState, dt: float, *,
                 link_torque: LinkTorque | None = None, noise: SensorNoise | None = None,
                 seed: int = 0, t0: float = 0.0, end_stops: EndStops | None = None) -> None:
        if not (math.isfinite(dt) and dt > 0):
            raise TimeStepError("plant_dt", dt, "the plant step must be finite and > 0")
        x0 = initial_state.as_vector()
        n = robot.nq
        if x0.shape != (4 * n,) or not np.all(np.isfinite(x0)):
            raise ConfigError("initial_state", x0.tolist(),
                              f"needs four finite arrays of shape ({n},)")
        h_max = max_stable_step(robot, initial_state.theta_link)
        if dt > h_max:
            raise TimeStepError(
                "plant_dt", dt,
                f"too large for RK4 on this SEA (stiffness {robot.spring_stiffness.tolist()} "
                f"N·m/rad, motor inertia {robot.motor_inertia.tolist()} kg·m²)",
                f"Use plant_dt <= {h_max:.3g} s.")
        self.robot = robot
        self.dt = float(dt)
        self.t = float(t0)
        self._model = robot.model
        self._data = robot.model.createData()
        # the simulator's own link dynamics (the compiled ABA where it passed its check against
        # pin.aba), so that this plant and sulpes.simulate integrate the same numbers
        compiled = compiled_dynamics(robot.model, label=robot.name)
        self._dynamics = None if compiled is None else compiled.copy()
        self._accel = np.zeros(robot.nq)
        self._k = robot.spring_stiffness
        self._b = robot.spring_damping
        self._jm = robot.motor_inertia
        self._bm = robot.motor_damping
        self._limit = robot.torque_limit
        self._link_torque = link_torque
        self._noise = noise if noise is not None and noise.enabled else None
        self._rng = np.random.default_rng(seed)
        self._n = n
        self.end_stops = end_stops if end_stops is not None else EndStops.for_robot(robot)
        self._work = plant_work(robot, initial_state, end_stops=self.end_stops)
        self._no_patient = np.zeros((PATIENT_ROWS, 1, n))

    @property
    def _ql(self) -> np.ndarray:
        return self._work[X_QL]

    @property
    def _vl(self) -> np.ndarray:
        return self._work[X_VL]

    @property
    def _qm(self) -> np.ndarray:
        return self._work[X_QM]

    @property
    def _vm(self) -> np.ndarray:
        return self._work[X_VM]

    # ----------------------------------------------------------------- dynamics
    def spring_torque(self) -> np.ndarray:
        """True SEA torque τ_s, SPEC eq. (3), shape (n,) [N·m]."""
        return spring_torques(self._k, self._b, self._qm, self._ql, self._vm, self._vl)

    def saturate(self, motor_torque: np.ndarray) -> np.ndarray:
        """τ_m clipped to the drive's torque limits, shape (n,) [N·m]."""
        return np.clip(motor_torque, -self._limit, self._limit)

    def step(self, motor_torque: np.ndarray) -> np.ndarray:
        """Advance one plant step with τ_m held constant (zero-order hold), by the same
        :func:`rk4_stage` kernel as the simulation loop.

        Args:
            motor_torque: Commanded τ_m, shape (n,) [N·m]; saturated at the torque limit.

        Returns:
            The torque actually applied, shape (n,) [N·m].

        Raises:
            NonFiniteCommandError: The command holds NaN or inf.
        """
        tau = np.asarray(motor_torque, dtype=float)
        if tau.shape != (self._n,):
            raise ConfigError("motor_torque", tau.shape, f"must have shape ({self._n},)")
        if not np.all(np.isfinite(tau)):
            raise NonFiniteCommandError(
                f"Motor torque command {tau.tolist()} at t = {self.t:.6f} s is not finite; the "
                "plant refuses it. Check the controller (or put a supervisor in front of it).")
        w, h, t, pat = self._work, self.dt, self.t, self._no_patient
        w[TAU_M] = self.saturate(tau)
        q, v, tau_link = w[XS_ROW], w[XS_ROW + 1], w[TAU_LINK]
        accel = w[TAU_M]  # unused by stage 0
        for stage, offset in ((0, 0.0), (1, 0.5), (2, 0.5), (3, 1.0)):
            rk4_stage(stage, h, w, accel, pat, 0)
            if self._link_torque is not None:
                tau_link += self._link_torque(t + offset * h, q, v)
            if self._dynamics is not None:
                forward(self._dynamics.const, self._dynamics.work, self._dynamics.entry, q, v,
                        tau_link, self._accel)
                accel = self._accel
            else:
                accel = pin.aba(self._model, self._data, q, v, tau_link, ABA_CONVENTION)
        rk4_stage(4, h, w, accel, pat, 0)
        self.t = t + h
        return w[TAU_M].copy()

    def last_applied(self) -> np.ndarray:
        """The torque applied over the last step (zero before the first) [N·m]."""
        return self._work[TAU_M].copy()

    # ----------------------------------------------------------------- sensors
    def measure(self) -> Measurement:
        """Read the encoders, the spring torque (with noise, if configured) and the drive's
        applied-torque feedback (exact: it is the drive's own setpoint after saturation)."""
        ql, vl, qm, vm = (self._ql.copy(), self._vl.copy(), self._qm.copy(),
                          self._vm.copy())
        if self._noise is not None:
            ql, qm = ql + self._draw(), qm + self._draw()
            if self._noise.on_velocity:
                vl, vm = vl + self._draw(), vm + self._draw()
        tau_s = spring_torques(self._k, self._b, qm, ql, vm, vl)
        return Measurement(t=self.t, theta_motor=qm.copy(), dtheta_motor=vm.copy(),
                           theta_link=ql.copy(), dtheta_link=vl.copy(), spring_torque=tau_s,
                           applied_torque=self.last_applied())

    def _draw(self) -> np.ndarray:
        assert self._noise is not None  # internal invariant, not user input
        sample = self._rng.normal(0.0, self._noise.angle_std, self._n)
        return np.clip(sample, -self._noise.clip, self._noise.clip)

    # ----------------------------------------------------------------- ground truth
    def true_state(self) -> PlantState:
        """A copy of the true state, for logging and ground-truth metrics only."""
        return PlantState(self._ql.copy(), self._vl.copy(), self._qm.copy(), self._vm.copy())

    def energy(self) -> float:
        """Link kinetic + gravity potential + motor kinetic + spring potential energy, plus the
        potential energy of any end stop the links press into [J]."""
        deflection = self._qm - self._ql
        motor = 0.5 * float(np.sum(self._jm * self._vm**2))
        spring = 0.5 * float(np.sum(self._k * deflection**2))
        stops = self.end_stops
        pressed = np.maximum(stops.lower - self._ql, 0.0) + np.maximum(self._ql - stops.upper, 0.0)
        stop = 0.5 * float(np.sum(stops.stiffness * pressed**2))
        return self.robot.link_energy(self._ql, self._vl) + motor + spring + stop


def droop_equilibrium(robot: Robot, reference: Reference,
                      impedance_stiffness: float | np.ndarray = 3000.0,
                      offset: float | np.ndarray = 0.0,
                      relief: float | np.ndarray = 0.0) -> PlantState:
    """SPEC §11's "droop equilibrium" start, computed from the model.

    ::

        θ_l(0) = θ_d(0) − K_a⁻¹ (G(θ_d(0)) − τ_a) + ε_0 ,   θ̇_l(0) = θ̇_d(0)
        θ_m(0) = θ_l(0) + K_s⁻¹ (G(θ_d(0)) − τ_a) ,         θ̇_m(0) = θ̇_l(0)

    The springs carry the arm's weight, less what a patient who acts carries at the start
    (τ_a, ``relief``: :meth:`sulpes.model.patient.PatientStage.initial_torque`; 0 for the paper's
    patient), and the impedance law (6) asks for exactly that torque, so the admittance (7)
    starts at rest and z_1(0) = 0, and no step of the patient's torque at t = 0 starts the run
    out of balance.

    Args:
        robot: Gives G(θ) and K_s.
        reference: The desired trajectory at t = 0.
        impedance_stiffness: K_a of eq. (6) [N·m/rad], scalar or shape (n,); SPEC §10: 3000.
        offset: ε_0 [rad], the "perturbed start" variant; SPEC default 0.
        relief: τ_a [N·m], the torque the patient adds at t = 0, scalar or shape (n,).
    """
    k_a = np.broadcast_to(np.asarray(impedance_stiffness, dtype=float), (robot.nq,))
    if not np.all(np.isfinite(k_a)) or np.any(k_a <= 0):
        raise ConfigError("impedance_stiffness", k_a.tolist(), "must be finite and > 0")
    load = robot.gravity_torque(reference.theta) - relief
    theta_link = reference.theta - load / k_a + offset
    theta_motor = theta_link + load / robot.spring_stiffness
    return PlantState(theta_link=np.array(theta_link, dtype=float),
                      dtheta_link=np.array(reference.dtheta, dtype=float),
                      theta_motor=np.array(theta_motor, dtype=float),
                      dtheta_motor=np.array(reference.dtheta, dtype=float))


def held_start(robot: Robot, theta_link: np.ndarray, pull: float | np.ndarray = 0.0
               ) -> PlantState:
    """A start at rest, the arm held by its drives: the links at ``theta_link`` [rad] and
    still, each motor still where its spring carries the link's whole load there, the weight
    G(θ_l) less the patient's ``pull`` τ_p [N·m] (eq. (5) at the start, scalar or shape (n,)),
    so that eqs. (1)–(3) start with no acceleration.  It is the state a protective stop leaves
    (the motor held, the spring carrying the arm), and that of a device switched on with the
    arm away from where the task begins.

    SPEC §11's :func:`droop_equilibrium` is a state moving along the task, meant for an ε_0 of
    a fraction of a milliradian: with the arm far from the task its spring carries the weight
    at θ_d(0), not at the arm's posture, and the arm starts out of balance (1 rad from the
    shipped arm's task: the elbow at 130 rad/s² from the first sample).
    """
    q = np.array(theta_link, dtype=float)
    force = np.asarray(pull, dtype=float)
    if q.shape != (robot.nq,) or force.shape not in ((), (robot.nq,)):
        raise ConfigError("initial_state", [q.shape, force.shape], f"the held start needs a "
                          f"posture of {robot.nq} angles and a pull of one number or "
                          f"{robot.nq}")
    still = np.zeros(robot.nq)
    load = robot.gravity_torque(q) - force
    motor = q + load / robot.spring_stiffness
    if not (np.all(np.isfinite(q)) and np.all(np.isfinite(motor))):
        raise ConfigError("initial_state", q.tolist(), "the held start needs a finite posture "
                          "and pull")
    return PlantState(theta_link=q, dtheta_link=still, theta_motor=motor,
                      dtheta_motor=still.copy())
