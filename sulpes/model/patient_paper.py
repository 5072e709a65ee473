"""The paper's patient: an impaired arm that pulls (weakly) towards the desired trajectory.

SPEC eq. (5) with the case-2 extras of §10::

    τ_p = k_p(t) [ K_p (θ_d − θ_l) + B_p (θ̇_d − θ̇_l) ] + τ_tremor(t)

The patient torque is physical, so it uses the true link state.  ``k_p(t)`` ∈ [0, 1] is the
patient's activity level: any callable ``t -> float`` works; :class:`ConstantActivity` and
:class:`PiecewiseLinearActivity` (with :func:`case2_activity`) are provided.  :func:`patient_law`
is evaluated inside the plant's RK4 stage.  Everything here is also importable from
:mod:`sulpes.model.patient`.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np

from sulpes.errors import ConfigError
from sulpes.jit import njit

__all__ = ["ConstantActivity", "Patient", "PiecewiseLinearActivity", "SinusoidalTremor",
           "case2_activity", "case2_tremor", "patient_law"]


@njit
def patient_law(activity, stiffness, damping, theta_d, dtheta_d, theta, dtheta, tremor):  # type: ignore[no-untyped-def]
    """Eq. (5): τ_p = k_p [K_p (θ_d − θ_l) + B_p (θ̇_d − θ̇_l)] + τ_tremor [N·m].

    Compiled; the simulation loop calls it per joint at every RK4 stage, :meth:`Patient.torque`
    on whole arrays."""
    return activity * (stiffness * (theta_d - theta) + damping * (dtheta_d - dtheta)) + tremor


@dataclass(frozen=True)
class ConstantActivity:
    """k_p(t) = value; case 1 uses 0.1 (SPEC §10)."""

    value: float = 0.1

    def __post_init__(self) -> None:
        _check_activity("activity.value", self.value)

    def __call__(self, t: float) -> float:
        return self.value

    def at(self, t: np.ndarray) -> np.ndarray:
        """k_p at every time of ``t`` (the same numbers as calling it at each)."""
        return np.full(np.shape(t), float(self.value))


@dataclass(frozen=True)
class PiecewiseLinearActivity:
    """k_p(t) interpolated linearly between ``(times[i], values[i])``, held beyond the ends."""

    times: tuple[float, ...]
    """Breakpoints [s], strictly increasing."""
    values: tuple[float, ...]
    """k_p at each breakpoint, each in [0, 1]."""

    def __post_init__(self) -> None:
        if len(self.times) != len(self.values) or len(self.times) < 1:
            raise ConfigError("activity.times", self.times,
                              "times and values must have the same, non-zero length")
        if any(not math.isfinite(t) for t in self.times) or any(
                b <= a for a, b in zip(self.times, self.times[1:], strict=False)):
            raise ConfigError("activity.times", self.times,
                              "must be finite and strictly increasing")
        for v in self.values:
            _check_activity("activity.values", v)

    def __call__(self, t: float) -> float:
        return float(np.interp(t, self.times, self.values))

    def at(self, t: np.ndarray) -> np.ndarray:
        """k_p at every time of ``t`` (the same numbers as calling it at each)."""
        return np.interp(np.asarray(t, dtype=float), self.times, self.values)


def case2_activity() -> PiecewiseLinearActivity:
    """SPEC (~54): 0.1 until 5 s, up to 1.0 at 15 s (recovery), back to 0.1 at 25 s (fatigue)."""
    return PiecewiseLinearActivity(times=(0.0, 5.0, 15.0, 25.0), values=(0.1, 0.1, 1.0, 0.1))


@dataclass(frozen=True)
class SinusoidalTremor:
    """τ_tremor,i(t) = amplitude_i · sin(ω t + phase_i) [N·m]."""

    amplitude: tuple[float, ...]
    """Per joint [N·m]."""
    angular_frequency: float = 10.0
    """ω [rad/s]."""
    phase: tuple[float, ...] = ()
    """Per joint [rad]; empty means zero."""

    def __post_init__(self) -> None:
        phase = self.phase or (0.0,) * len(self.amplitude)
        if len(phase) != len(self.amplitude):
            raise ConfigError("tremor.phase", self.phase, "needs one phase per joint")
        object.__setattr__(self, "phase", tuple(phase))
        for key, values in (("tremor.amplitude", self.amplitude), ("tremor.phase", phase),
                            ("tremor.angular_frequency", (self.angular_frequency,))):
            if any(not math.isfinite(v) for v in values):
                raise ConfigError(key, values, "must be finite")

    def __call__(self, t: float) -> np.ndarray:
        return np.asarray(self.amplitude) * np.sin(self.angular_frequency * t
                                                   + np.asarray(self.phase))

    def at(self, t: np.ndarray) -> np.ndarray:
        """τ_tremor at every time of ``t``, shape (len(t), n) (the same numbers as calling it
        at each: the simulation loop's patient grid takes it from here, half a million times
        in a 25 s run)."""
        times = np.asarray(t, dtype=float).reshape(-1, 1)
        return np.asarray(self.amplitude) * np.sin(self.angular_frequency * times
                                                   + np.asarray(self.phase))


def case2_tremor() -> SinusoidalTremor:
    """SPEC §10: [0.15 sin(10 t); 0.05 cos(10 t)] N·m."""
    return SinusoidalTremor(amplitude=(0.15, 0.05), angular_frequency=10.0,
                            phase=(0.0, math.pi / 2))


def _check_activity(key: str, value: float) -> None:
    if not (math.isfinite(value) and 0.0 <= value <= 1.0):
        raise ConfigError(key, value, "the activity level k_p must lie in [0, 1]")


@dataclass(frozen=True)
class Patient:
    """SPEC eq. (5): the patient's own joint torque."""

    stiffness: Sequence[float] = (85.0, 85.0)
    """K_p per joint [N·m/rad] (SPEC §2)."""
    damping: Sequence[float] = (15.0, 15.0)
    """B_p per joint [N·m·s/rad] (SPEC §2; the paper's "diag{15.5}" read as 15, 15)."""
    activity: Callable[[float], float] = field(default_factory=ConstantActivity)
    """k_p(t) ∈ [0, 1].  A schedule whose class also defines ``at(t)`` (the same numbers at
    every time of an array, as the classes here do) is evaluated on the simulation's whole
    time grid at once; any other callable is called at each time."""
    tremor: Callable[[float], np.ndarray] | None = None
    """Optional tremor torque τ_tremor(t) [N·m], shape (n,); ``at(t)`` (shape (len(t), n)) as
    for :attr:`activity`."""
    _k: np.ndarray = field(init=False, repr=False, compare=False)
    _b: np.ndarray = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        k = np.asarray(self.stiffness, dtype=float)
        b = np.asarray(self.damping, dtype=float)
        if k.shape != b.shape or k.ndim != 1:
            raise ConfigError("patient.stiffness", self.stiffness,
                              "stiffness and damping need one entry per joint")
        for key, arr in (("patient.stiffness", k), ("patient.damping", b)):
            if not np.all(np.isfinite(arr)) or np.any(arr < 0):
                raise ConfigError(key, arr.tolist(), "must be finite and >= 0")
        object.__setattr__(self, "_k", k)
        object.__setattr__(self, "_b", b)

    @property
    def n(self) -> int:
        """Number of joints."""
        return len(self._k)

    def torque(self, t: float, theta: np.ndarray, dtheta: np.ndarray,
               theta_d: np.ndarray, dtheta_d: np.ndarray) -> np.ndarray:
        """τ_p at time ``t`` from the true link state, shape (n,) [N·m]."""
        tremor = np.zeros(self.n) if self.tremor is None else np.asarray(self.tremor(t), float)
        return patient_law(float(self.activity(t)), self._k, self._b,
                           np.asarray(theta_d, float), np.asarray(dtheta_d, float),
                           np.asarray(theta, float), np.asarray(dtheta, float), tremor)
