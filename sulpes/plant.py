"""The SEA arm as a plant: link dynamics by Pinocchio's ABA, motor side, RK4, sensors.

SPEC eqs. (1)–(3)::

    (1)  M(θ_l) θ̈_l + C(θ_l, θ̇_l) θ̇_l + G(θ_l) = τ_s + τ_p (+ τ_ext)
    (2)  J_m θ̈_m + B_m θ̇_m + τ_s = τ_m ,   |τ_m| ≤ torque limit (saturated)
    (3)  τ_s = K_s (θ_m − θ_l) + B_s (θ̇_m − θ̇_l)

The plant is the only object that holds the true state.  Controllers get :meth:`SeaPlant.measure`
(optionally noisy, seeded); :meth:`SeaPlant.true_state` exists for logging and ground-truth
metrics only.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from sulpes.errors import ConfigError, SulpesError, TimeStepError
from sulpes.robot import Robot
from sulpes.signals import Measurement, Reference

__all__ = [
    "NonFiniteCommandError",
    "PlantState",
    "SeaPlant",
    "SensorNoise",
    "droop_equilibrium",
    "max_stable_step",
]

LinkTorque = Callable[[float, np.ndarray, np.ndarray], np.ndarray]
"""``(t, θ_l, θ̇_l) -> τ`` [N·m]: torque on the links besides the spring (patient, disturbances)."""

_RK4_STABILITY = 2.5
"""Largest h·|λ| allowed for RK4; its stability region reaches 2.78 on the real axis."""


class NonFiniteCommandError(SulpesError, ValueError):
    """A motor torque command was NaN or infinite; the plant refuses to apply it."""


@dataclass(frozen=True)
class PlantState:
    """The true state of the SEA arm; each array shape (n,)."""

    theta_link: np.ndarray
    """θ_l [rad]."""
    dtheta_link: np.ndarray
    """θ̇_l [rad/s]."""
    theta_motor: np.ndarray
    """θ_m, joint side [rad]."""
    dtheta_motor: np.ndarray
    """θ̇_m [rad/s]."""

    def as_vector(self) -> np.ndarray:
        """[θ_l, θ̇_l, θ_m, θ̇_m], shape (4n,)."""
        return np.concatenate([self.theta_link, self.dtheta_link, self.theta_motor,
                               self.dtheta_motor])

    @classmethod
    def from_vector(cls, x: np.ndarray) -> PlantState:
        """Inverse of :meth:`as_vector`."""
        q_l, v_l, q_m, v_m = np.split(np.asarray(x, dtype=float).copy(), 4)
        return cls(q_l, v_l, q_m, v_m)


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

    Raises:
        TimeStepError: ``dt`` is not positive, or too large for RK4 on this SEA (the message
            gives the bound).
    """

    def __init__(self, robot: Robot, initial_state: PlantState, dt: float, *,
                 link_torque: LinkTorque | None = None, noise: SensorNoise | None = None,
                 seed: int = 0, t0: float = 0.0) -> None:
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
        self._k = robot.spring_stiffness
        self._b = robot.spring_damping
        self._jm = robot.motor_inertia
        self._bm = robot.motor_damping
        self._limit = robot.torque_limit
        self._link_torque = link_torque
        self._noise = noise if noise is not None and noise.enabled else None
        self._rng = np.random.default_rng(seed)
        self._n = n
        self._ql, self._vl, self._qm, self._vm = np.split(x0.copy(), 4)
        self._applied = np.zeros(n)

    # ----------------------------------------------------------------- dynamics
    def spring_torque(self) -> np.ndarray:
        """True SEA torque τ_s, SPEC eq. (3), shape (n,) [N·m]."""
        return self._k * (self._qm - self._ql) + self._b * (self._vm - self._vl)

    def saturate(self, motor_torque: np.ndarray) -> np.ndarray:
        """τ_m clipped to the drive's torque limits, shape (n,) [N·m]."""
        return np.clip(motor_torque, -self._limit, self._limit)

    def _derivative(self, t: float, ql: np.ndarray, vl: np.ndarray, qm: np.ndarray,
                    vm: np.ndarray, tau_m: np.ndarray
                    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        tau_s = self._k * (qm - ql) + self._b * (vm - vl)
        tau_link = tau_s if self._link_torque is None else tau_s + self._link_torque(t, ql, vl)
        # pin.aba returns a view of data.ddq, which the next call overwrites.
        al = pin.aba(self._model, self._data, ql, vl, tau_link).copy()
        am = (tau_m - self._bm * vm - tau_s) / self._jm
        return vl, al, vm, am

    def step(self, motor_torque: np.ndarray) -> np.ndarray:
        """Advance one plant step with τ_m held constant (zero-order hold).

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
        tau = self.saturate(tau)
        self._applied = tau
        h, t = self.dt, self.t
        ql, vl, qm, vm = self._ql, self._vl, self._qm, self._vm
        k1 = self._derivative(t, ql, vl, qm, vm, tau)
        k2 = self._derivative(t + 0.5 * h, ql + 0.5 * h * k1[0], vl + 0.5 * h * k1[1],
                              qm + 0.5 * h * k1[2], vm + 0.5 * h * k1[3], tau)
        k3 = self._derivative(t + 0.5 * h, ql + 0.5 * h * k2[0], vl + 0.5 * h * k2[1],
                              qm + 0.5 * h * k2[2], vm + 0.5 * h * k2[3], tau)
        k4 = self._derivative(t + h, ql + h * k3[0], vl + h * k3[1], qm + h * k3[2],
                              vm + h * k3[3], tau)
        w = h / 6.0
        self._ql = ql + w * (k1[0] + 2.0 * k2[0] + 2.0 * k3[0] + k4[0])
        self._vl = vl + w * (k1[1] + 2.0 * k2[1] + 2.0 * k3[1] + k4[1])
        self._qm = qm + w * (k1[2] + 2.0 * k2[2] + 2.0 * k3[2] + k4[2])
        self._vm = vm + w * (k1[3] + 2.0 * k2[3] + 2.0 * k3[3] + k4[3])
        self.t = t + h
        return tau

    def last_applied(self) -> np.ndarray:
        """The torque applied over the last step (zero before the first) [N·m]."""
        return self._applied.copy()

    # ----------------------------------------------------------------- sensors
    def measure(self) -> Measurement:
        """Read the encoders, the spring torque (with noise, if configured) and the drive's
        applied-torque feedback (exact: it is the drive's own setpoint after saturation)."""
        ql, vl, qm, vm = self._ql, self._vl, self._qm, self._vm
        if self._noise is not None:
            ql, qm = ql + self._draw(), qm + self._draw()
            if self._noise.on_velocity:
                vl, vm = vl + self._draw(), vm + self._draw()
        tau_s = self._k * (qm - ql) + self._b * (vm - vl)
        return Measurement(t=self.t, theta_motor=qm.copy(), dtheta_motor=vm.copy(),
                           theta_link=ql.copy(), dtheta_link=vl.copy(), spring_torque=tau_s,
                           applied_torque=self._applied.copy())

    def _draw(self) -> np.ndarray:
        assert self._noise is not None  # internal invariant, not user input
        sample = self._rng.normal(0.0, self._noise.angle_std, self._n)
        return np.clip(sample, -self._noise.clip, self._noise.clip)

    # ----------------------------------------------------------------- ground truth
    def true_state(self) -> PlantState:
        """A copy of the true state, for logging and ground-truth metrics only."""
        return PlantState(self._ql.copy(), self._vl.copy(), self._qm.copy(), self._vm.copy())

    def energy(self) -> float:
        """Link kinetic + gravity potential + motor kinetic + spring potential energy [J]."""
        deflection = self._qm - self._ql
        motor = 0.5 * float(np.sum(self._jm * self._vm**2))
        spring = 0.5 * float(np.sum(self._k * deflection**2))
        return self.robot.link_energy(self._ql, self._vl) + motor + spring


def droop_equilibrium(robot: Robot, reference: Reference,
                      impedance_stiffness: float | np.ndarray = 3000.0,
                      offset: float | np.ndarray = 0.0) -> PlantState:
    """SPEC §11's "droop equilibrium" start, computed from the model.

    ::

        θ_l(0) = θ_d(0) − K_a⁻¹ G(θ_d(0)) + ε_0 ,   θ̇_l(0) = θ̇_d(0)
        θ_m(0) = θ_l(0) + K_s⁻¹ G(θ_d(0)) ,         θ̇_m(0) = θ̇_l(0)

    The springs carry the arm's weight and the impedance law (6) asks for exactly that torque,
    so the admittance (7) starts at rest and z_1(0) = 0.

    Args:
        robot: Gives G(θ) and K_s.
        reference: The desired trajectory at t = 0.
        impedance_stiffness: K_a of eq. (6) [N·m/rad], scalar or shape (n,); SPEC §10: 3000.
        offset: ε_0 [rad], the "perturbed start" variant; SPEC default 0.
    """
    k_a = np.broadcast_to(np.asarray(impedance_stiffness, dtype=float), (robot.nq,))
    if not np.all(np.isfinite(k_a)) or np.any(k_a <= 0):
        raise ConfigError("impedance_stiffness", k_a.tolist(), "must be finite and > 0")
    gravity = robot.gravity_torque(reference.theta)
    theta_link = reference.theta - gravity / k_a + offset
    theta_motor = theta_link + gravity / robot.spring_stiffness
    return PlantState(theta_link=np.array(theta_link, dtype=float),
                      dtheta_link=np.array(reference.dtheta, dtype=float),
                      theta_motor=np.array(theta_motor, dtype=float),
                      dtheta_motor=np.array(reference.dtheta, dtype=float))
