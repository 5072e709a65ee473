"""Patients who act (docs/patients.md): their compiled laws and their parameters.

:class:`PatientModel` adds to the paper's (5) (:mod:`sulpes.model.patient_paper`), which stays the
default, the laws of a patient who moves the arm themself — :class:`Voluntary` effort (a
fraction ``ability`` of the torque their intended motion needs), :class:`Slacking` (effort
that falls while the robot carries the arm), :class:`Fatigue` (the three-compartment model of
Xia & Frey Law 2008) and :class:`Spasticity` (a velocity-dependent stretch reflex with a
catch).  Each law is one compiled function over plain arrays (:func:`voluntary_law`,
:func:`slacking_step`, :func:`fatigue_step`, :func:`spasticity_law` / :func:`spasticity_step`),
all stepped by :func:`patient_stage_kernel`; :mod:`sulpes.model.patient_stage` runs them in the
loop.
Everything here is also importable from :mod:`sulpes.model.patient`.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from sulpes.errors import ConfigError
from sulpes.jit import njit
from sulpes.model.patient_paper import ConstantActivity, Patient

__all__ = ["PATIENT_MODELS", "Fatigue", "PatientModel", "Slacking", "Spasticity", "Voluntary",
           "fatigue_step", "patient_stage_kernel", "slacking_step", "spasticity_law",
           "spasticity_step", "voluntary_law"]


@njit
def voluntary_law(ability, effort, capacity, mvc, need, out, demand):  # type: ignore[no-untyped-def]
    """Voluntary torque: d_i = a ε_i τ_need,i, limited to the unfatigued capacity,
    τ_v,i = sign(d_i) min(|d_i|, c_i MVC_i); writes τ_v into ``out`` and |d_i|/MVC_i (the
    target load of the fatigue model) into ``demand``.  ``mvc`` = inf means no limit."""
    for i in range(need.shape[0]):
        d = ability * effort[i] * need[i]
        limit = capacity[i] * mvc[i]
        if d > limit:
            d = limit
        elif d < -limit:
            d = -limit
        out[i] = d
        demand[i] = min(abs(ability * effort[i] * need[i]) / mvc[i], 1.0)


@njit
def slacking_step(effort, error, time_constant, full_error, dt):  # type: ignore[no-untyped-def]
    """Effort ε_i over one step dt, exactly for a constant error (a first-order lag):
    ε ← ε* + (ε − ε*) e^{−dt/τ},  ε* = min(|e_i|/e_full,i, 1).  Effort falls while the robot
    keeps the error small (it carries the arm) and recovers when it does not."""
    for i in range(effort.shape[0]):
        target = min(abs(error[i]) / full_error[i], 1.0)
        value = target + (effort[i] - target) * math.exp(-dt / time_constant[i])
        effort[i] = min(max(value, 0.0), 1.0)


@njit
def fatigue_step(active, fatigued, resting, target, fatigue_rate, recovery_rate, develop,  # type: ignore[no-untyped-def]
                 relax, dt):
    """Three-compartment fatigue (Xia & Frey Law 2008), one explicit Euler step per joint::

        dM_A/dt = C − F M_A,   dM_F/dt = F M_A − R M_F,   dM_R/dt = −C + R M_F
        C = L_D (TL − M_A)  if M_A < TL and M_R > TL − M_A
            L_D M_R         if M_A < TL and M_R ≤ TL − M_A
            L_R (TL − M_A)  if M_A ≥ TL

    (fractions of the maximal voluntary torque; M_A + M_F + M_R = 1 is kept exactly)."""
    for i in range(active.shape[0]):
        ma, mf, mr, tl = active[i], fatigued[i], resting[i], target[i]
        if ma < tl:
            c = develop[i] * (tl - ma) if mr > tl - ma else develop[i] * mr
        else:
            c = relax[i] * (tl - ma)
        to_fatigue = fatigue_rate[i] * ma
        to_rest = recovery_rate[i] * mf
        ma = ma + dt * (c - to_fatigue)
        mf = mf + dt * (to_fatigue - to_rest)
        mr = 1.0 - ma - mf
        active[i], fatigued[i], resting[i] = ma, mf, mr


@njit
def spasticity_law(dtheta, slow, threshold, gain, catch_gain, out):  # type: ignore[no-untyped-def]
    """Stretch-reflex torque: ρ_i = max(|θ̇_i| − v_th,i, 0) and
    τ_sp,i = −sign(θ̇_i) [B_sp,i ρ_i + B_c,i max(ρ_i − ρ̄_i, 0)], with ρ̄ the slow (released)
    reflex state of :func:`spasticity_step`: a sudden fast stretch meets the catch
    (B_sp + B_c)ρ, which releases to B_sp ρ as ρ̄ follows ρ."""
    for i in range(dtheta.shape[0]):
        rho = max(abs(dtheta[i]) - threshold[i], 0.0)
        torque = gain[i] * rho + catch_gain[i] * max(rho - slow[i], 0.0)
        out[i] = -torque if dtheta[i] > 0 else (torque if dtheta[i] < 0 else 0.0)


@njit
def spasticity_step(slow, dtheta, threshold, catch_time, dt):  # type: ignore[no-untyped-def]
    """ρ̄_i over one step dt: ρ̄ ← ρ + (ρ̄ − ρ) e^{−dt/T_c} (exact for a constant ρ)."""
    for i in range(slow.shape[0]):
        rho = max(abs(dtheta[i]) - threshold[i], 0.0)
        slow[i] = rho + (slow[i] - rho) * math.exp(-dt / catch_time[i])


# rows of a stage's parameter table P (n columns) and state table S
_P_ROWS = ("voluntary", "slacking", "slack_time", "full_error", "fatigue", "fatigue_rate",
           "recovery_rate", "develop", "relax", "mvc", "spasticity", "threshold", "gain",
           "catch_gain", "catch_time")

_S_ROWS = ("effort", "active", "fatigued", "resting", "reflex", "error", "demand", "dtheta",
           "voluntary", "spastic", "capacity", "scratch")


@njit
def patient_stage_kernel(p, s, start, advance, ability, theta_d, need, theta, dtheta, dt, out):  # type: ignore[no-untyped-def]
    """One RK4 stage of an acting patient: the torque of :func:`voluntary_law` plus
    :func:`spasticity_law` into ``out``.  At a plant step's start (``start``) the slow states
    first take one step from the previous start's inputs (``advance``: ε, the three
    compartments, ρ̄), and this start's inputs (θ_d − θ, the target load, θ̇) are kept for
    the next step: the slow states are held over each plant step (explicit Euler)."""
    if advance:
        if p[1, 0] != 0.0:
            slacking_step(s[0], s[5], p[2], p[3], dt)
        if p[4, 0] != 0.0:
            fatigue_step(s[1], s[2], s[3], s[6], p[5], p[6], p[7], p[8], dt)
        if p[10, 0] != 0.0:
            spasticity_step(s[4], s[7], p[11], p[14], dt)
    n = need.shape[0]
    for i in range(n):
        s[10, i] = 1.0 - s[2, i]
        s[8, i] = 0.0
        s[9, i] = 0.0
    if p[0, 0] != 0.0:
        voluntary_law(ability, s[0], s[10], p[9], need, s[8], s[11])
    if p[10, 0] != 0.0:
        spasticity_law(dtheta, s[4], p[11], p[12], p[13], s[9])
    for i in range(n):
        out[i] = s[8, i] + s[9, i]
        if start:
            s[5, i] = theta_d[i] - theta[i]
            s[6, i] = s[11, i]
            s[7, i] = dtheta[i]


def _joint_values(key: str, value: Any, n: int, *, positive: bool = True,
                  allow_inf: bool = False) -> np.ndarray:
    """``value`` (a number or one per joint) as an (n,) array; a typed error otherwise."""
    arr = np.asarray(value, dtype=float).reshape(-1)
    if arr.size == 1:
        arr = np.full(n, float(arr[0]))
    if arr.shape != (n,):
        raise ConfigError(key, np.asarray(value).tolist(),
                          f"needs one number or one per joint ({n})",
                          "Give a number for every joint, or a single number for all.")
    bad = np.isnan(arr) | (np.isinf(arr) if not allow_inf else np.zeros(n, bool))
    if np.any(bad) or (np.any(arr <= 0) if positive else np.any(arr < 0)):
        raise ConfigError(key, arr.tolist(), "must be finite and > 0" if positive
                          else "must be finite and >= 0")
    return arr


def _check_schedule(key: str, schedule: Callable[[float], float]) -> None:
    if not callable(schedule):
        raise ConfigError(key, repr(schedule), "must be a number in [0, 1] or a schedule t -> "
                          "value (ConstantActivity, PiecewiseLinearActivity)")


@dataclass(frozen=True)
class Voluntary:
    """Voluntary effort: the patient carries a fraction ``ability`` of the torque their own
    intended motion needs, τ_need = M(θ_d)θ̈_d + C(θ_d, θ̇_d)θ̇_d + G(θ_d) (the robot's model,
    along the patient's intended path), on top of the paper's impedance (5) toward that path.
    ``ability`` 0 is the paper's passive patient."""

    ability: Callable[[float], float] = field(default_factory=lambda: ConstantActivity(1.0))
    """a(t) ∈ [0, 1]: any callable; :class:`ConstantActivity`, :class:`PiecewiseLinearActivity`
    (``case2_activity()`` is the paper's recovery-then-fatigue schedule)."""

    def __post_init__(self) -> None:
        if isinstance(self.ability, (int, float)):
            object.__setattr__(self, "ability", ConstantActivity(float(self.ability)))
        _check_schedule("patient.voluntary.ability", self.ability)


@dataclass(frozen=True)
class Slacking:
    """Slacking: the effort ε ∈ [0, 1] that scales the voluntary torque falls while the robot
    carries the arm (the error it leaves is small) and recovers when it does not::

        τ_s dε/dt = ε* − ε,   ε* = min(|θ_d − θ_l| / e_full, 1)

    the continuous-time form of the error-based learning with forgetting of Emken et al. 2007
    (u_{k+1} = f u_k + g e_k, τ_s = T_trial/(1 − f)), which Reinkensmeyer et al. 2009 show
    slacks when a robot removes the error, and which Wolbrecht et al. 2008 counter with a
    forgetting term.  Sources and values: docs/patients.md."""

    time_constant: float = 5.0
    """τ_s [s]: T_trial/(1 − f) with f = 0.8 per step of T_trial = 1 s."""
    full_effort_error: Any = 0.035
    """e_full [rad], per joint or one for all: the error at which the patient gives full effort
    (2°, the order of the joint-position sense of the upper limb)."""
    initial_effort: float = 1.0
    """ε(0): the patient starts the session willing."""

    def __post_init__(self) -> None:
        _joint_values("patient.slacking.full_effort_error", self.full_effort_error, 1
                      if np.ndim(self.full_effort_error) == 0 else len(self.full_effort_error))
        if not (math.isfinite(self.time_constant) and self.time_constant > 0):
            raise ConfigError("patient.slacking.time_constant", self.time_constant,
                              "must be > 0 s")
        if not (math.isfinite(self.initial_effort) and 0 <= self.initial_effort <= 1):
            raise ConfigError("patient.slacking.initial_effort", self.initial_effort,
                              "must lie in [0, 1]")


@dataclass(frozen=True)
class Fatigue:
    """Three-compartment muscle fatigue (Xia & Frey Law 2008, :func:`fatigue_step`) that limits
    the voluntary torque to the unfatigued capacity (1 − M_F)·MVC.  F and R per joint are Frey-Law
    et al. 2012's shoulder and elbow values; L_D = L_R = 10."""

    fatigue_rate: Any = (0.01820, 0.00912)
    """F [1/s] per joint (shoulder, elbow)."""
    recovery_rate: Any = (0.00168, 0.00094)
    """R [1/s] per joint (shoulder, elbow)."""
    develop_gain: float = 10.0
    """L_D [1/s]."""
    relax_gain: float = 10.0
    """L_R [1/s]."""
    mvc: Any = (20.0, 15.0)
    """Maximal voluntary torque per joint [N·m] (a paretic shoulder and elbow)."""


@dataclass(frozen=True)
class Spasticity:
    """A velocity-dependent stretch reflex above a threshold velocity, with a catch
    (:func:`spasticity_law`, :func:`spasticity_step`; Lance 1980's definition of spasticity,
    the Tardieu catch)."""

    threshold: Any = 0.5
    """v_th [rad/s]: the stretch velocity above which the reflex acts."""
    gain: Any = 0.5
    """B_sp [N·m·s/rad]: the tonic, velocity-dependent resistance above v_th."""
    catch_gain: Any = 2.0
    """B_c [N·m·s/rad]: the extra resistance of a sudden stretch (the catch)."""
    catch_time: Any = 0.1
    """T_c [s]: how fast the catch releases."""


PATIENT_MODELS = ("paper", "voluntary", "slacking", "fatigue", "spasticity", "tremor")
"""The patient family: the paper's (5) (with its activity k_p(t)), and what
:class:`PatientModel` adds to it; tremor is :attr:`Patient.tremor`."""


@dataclass(frozen=True)
class PatientModel:
    """A patient of the family: the paper's (5) (``base``, evaluated inside the plant as
    always) plus the laws that act.  Without any, it is the paper's patient."""

    base: Patient = field(default_factory=Patient)
    voluntary: Voluntary | None = None
    slacking: Slacking | None = None
    fatigue: Fatigue | None = None
    spasticity: Spasticity | None = None

    def __post_init__(self) -> None:
        for key in ("slacking", "fatigue"):
            if getattr(self, key) is not None and self.voluntary is None:
                raise ConfigError(f"patient.{key}", repr(getattr(self, key)),
                                  f"{key} acts on the voluntary effort; add patient.voluntary")
        n = self.base.n
        if self.slacking is not None:
            _joint_values("patient.slacking.full_effort_error",
                          self.slacking.full_effort_error, n)
        if self.fatigue is not None:
            f = self.fatigue
            for key in ("fatigue_rate", "recovery_rate", "develop_gain", "relax_gain", "mvc"):
                _joint_values(f"patient.fatigue.{key}", getattr(f, key), n)
        if self.spasticity is not None:
            sp = self.spasticity
            _joint_values("patient.spasticity.threshold", sp.threshold, n, positive=False)
            _joint_values("patient.spasticity.gain", sp.gain, n, positive=False)
            _joint_values("patient.spasticity.catch_gain", sp.catch_gain, n, positive=False)
            _joint_values("patient.spasticity.catch_time", sp.catch_time, n)

    @property
    def acts(self) -> bool:
        """Whether anything beyond (5) acts (then a :class:`PatientStage` must be in the loop)."""
        return self.voluntary is not None or self.spasticity is not None

    @property
    def name(self) -> str:
        """``paper``, or the laws that act joined by ``+`` (``voluntary+slacking+fatigue``)."""
        parts = [k for k in ("voluntary", "slacking", "fatigue", "spasticity")
                 if getattr(self, k) is not None]
        if self.base.tremor is not None:
            parts.append("tremor")
        return "+".join(parts) if self.acts else ("paper+tremor" if self.base.tremor is not None
                                                  else "paper")

    def parameters(self) -> dict[str, Any]:
        """The model's name and parameters, as plain data."""
        def plain(value: Any) -> Any:
            if dataclasses.is_dataclass(value) and not isinstance(value, type):
                return {f.name: plain(getattr(value, f.name)) for f in dataclasses.fields(value)
                        if not f.name.startswith("_")}
            if isinstance(value, (tuple, list, np.ndarray)):
                return [plain(v) for v in value]
            if isinstance(value, (int, float, str, bool)) or value is None:
                return value
            return repr(value)
        out: dict[str, Any] = {"name": self.name,
                               "stiffness": plain(self.base.stiffness),
                               "damping": plain(self.base.damping),
                               "activity": plain(self.base.activity),
                               "tremor": plain(self.base.tremor)}
        for key in ("voluntary", "slacking", "fatigue", "spasticity"):
            out[key] = plain(getattr(self, key))
        return out

    def stage_tables(self) -> tuple[np.ndarray, np.ndarray]:
        """The compiled stage's parameter table P and initial state S (rows of
        ``_P_ROWS``/``_S_ROWS``, one column per joint)."""
        n = self.base.n
        p = np.zeros((len(_P_ROWS), n))
        p[9] = np.inf
        p[2] = p[3] = p[14] = 1.0  # harmless divisors where a law is off
        if self.voluntary is not None:
            p[0] = 1.0
        if self.slacking is not None:
            p[1] = 1.0
            p[2] = self.slacking.time_constant
            p[3] = _joint_values("patient.slacking.full_effort_error",
                                 self.slacking.full_effort_error, n)
        if self.fatigue is not None:
            f = self.fatigue
            p[4] = 1.0
            for row, key in ((5, "fatigue_rate"), (6, "recovery_rate"), (7, "develop_gain"),
                             (8, "relax_gain"), (9, "mvc")):
                p[row] = _joint_values(f"patient.fatigue.{key}", getattr(f, key), n)
        if self.spasticity is not None:
            sp = self.spasticity
            p[10] = 1.0
            p[11] = _joint_values("", sp.threshold, n, positive=False)
            p[12] = _joint_values("", sp.gain, n, positive=False)
            p[13] = _joint_values("", sp.catch_gain, n, positive=False)
            p[14] = _joint_values("", sp.catch_time, n)
        s = np.zeros((len(_S_ROWS), n))
        s[0] = self.slacking.initial_effort if self.slacking is not None else 1.0
        s[3] = 1.0  # all muscle rests at the start
        s[10] = 1.0
        return p, s
