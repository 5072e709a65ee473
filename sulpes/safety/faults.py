"""A seeded, scheduled fault injector on the plant's sensors, timing, drives and patient.

Each :class:`Fault` has a kind, a start time and a duration, and acts on one measured channel
and joint (sensor faults), on the drive (actuator faults), on the controller's schedule (missed
cycles) or on the link (the patient's torque).  The injector draws every random number from its
own seeded generator, so the same schedule and seed give the same log.

Model mismatch and a start-up error are not run-time faults: :func:`perturbed_robot` builds the
plant's robot with scaled masses, spring stiffness and motor inertia (the controllers keep the
nominal numbers), and a scenario's ``initial_offset`` gives the start-up error.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass, fields, replace
from typing import Any

import numpy as np
import pinocchio as pin

from sulpes.errors import ConfigError
from sulpes.model.robot import Robot
from sulpes.signals import Measurement

__all__ = ["FAULT_KINDS", "SENSOR_CHANNELS", "Fault", "FaultInjector", "perturbed_robot"]

SENSOR_CHANNELS = ("theta_motor", "dtheta_motor", "theta_link", "dtheta_link", "spring_torque")
FAULT_KINDS = {
    "spike": "add `magnitude` to the channel for one sample",
    "spike_train": "add ±`magnitude` outliers to a fraction `probability` of samples",
    "freeze": "hold the channel's value from the start of the fault",
    "stuck_zero": "the channel reads zero",
    "dropout": "the channel reads NaN (a missing sample)",
    "nonfinite": "the channel reads `value` (nan, inf, -inf or 1e308)",
    "bias": "add `magnitude` to the channel",
    "drift": "add `magnitude`·(t − start) to the channel",
    "noise": "add normal noise of std `magnitude` to the channel",
    "delay": "deliver the sensors' samples `magnitude` seconds late (each with the time it was "
             "taken; the drive's applied-torque report stays current)",
    "missed_cycles": "the controller is not called",
    "actuator_loss": "the drive applies no torque on the joint",
    "partial_torque": "the drive applies `magnitude` × the torque on the joint",
    "link_torque": "an external torque `magnitude` on the link (a spasm)",
    "resist": "the patient locks the joint where it was: `magnitude` N·m/rad about that angle",
}
"""Every run-time fault kind and what it does."""


@dataclass(frozen=True)
class Fault:
    """One scheduled fault."""

    kind: str
    """A key of :data:`FAULT_KINDS`."""
    start: float = 1.0
    """Start time [s]."""
    duration: float = 0.0
    """Length [s]; zero means one sample (for ``spike``) or until the end of the run."""
    channel: str = "theta_motor"
    """Measured channel for sensor faults (:data:`SENSOR_CHANNELS`)."""
    joint: int = 0
    """Joint index."""
    magnitude: float = 0.0
    """Size, in the channel's unit (rad, rad/s, N·m), or a factor, or seconds for ``delay``."""
    probability: float = 0.01
    """Fraction of samples hit by a ``spike_train``."""
    value: float = math.nan
    """What a ``nonfinite`` sample reads."""

    def __post_init__(self) -> None:
        if self.kind not in FAULT_KINDS:
            raise ConfigError("fault.kind", self.kind,
                              f"unknown fault; known: {', '.join(FAULT_KINDS)}")
        if self.channel not in SENSOR_CHANNELS:
            raise ConfigError("fault.channel", self.channel,
                              f"unknown channel; known: {', '.join(SENSOR_CHANNELS)}")
        for key in ("start", "duration", "magnitude", "probability"):
            value = getattr(self, key)
            if not math.isfinite(value):
                raise ConfigError(f"fault.{key}", value, "must be finite")
        if self.start < 0 or self.duration < 0:
            raise ConfigError("fault.start", (self.start, self.duration), "must be >= 0")
        if not 0 <= self.probability <= 1:
            raise ConfigError("fault.probability", self.probability, "must lie in [0, 1]")
        if self.kind == "delay" and self.magnitude < 0:
            raise ConfigError("fault.magnitude", self.magnitude, "a delay must be >= 0 s")

    def active(self, t: float, dt: float) -> bool:
        """Whether the fault acts at time ``t``."""
        if t < self.start - 1e-12:
            return False
        if self.duration == 0.0:
            return self.kind != "spike" or t < self.start + dt - 1e-12
        return t < self.start + self.duration - 1e-12

    @property
    def end(self) -> float:
        """When the fault stops acting [s] (``inf`` if it lasts to the end)."""
        if self.duration == 0.0:
            return self.start if self.kind == "spike" else math.inf
        return self.start + self.duration

    def as_dict(self) -> dict[str, Any]:
        return {f.name: getattr(self, f.name) for f in fields(self)}


_SENSOR_KINDS = frozenset(("spike", "spike_train", "freeze", "stuck_zero", "dropout", "nonfinite",
                           "bias", "drift", "noise"))


def _window(fault: Fault, dt: float) -> tuple[float, float | None]:
    """:meth:`Fault.active`'s bounds at period ``dt``: active iff ``not t < low`` and
    (``high`` is None or ``t < high``), the same comparisons on the same numbers."""
    low = fault.start - 1e-12
    if fault.duration == 0.0:
        return low, (fault.start + dt - 1e-12 if fault.kind == "spike" else None)
    return low, fault.start + fault.duration - 1e-12


class FaultInjector:
    """Applies a schedule of faults; the simulator calls its hooks each control period."""

    def __init__(self, faults: Sequence[Fault], n: int, dt: float, seed: int = 0) -> None:
        self.faults = tuple(faults)
        for fault in self.faults:
            if not 0 <= fault.joint < n:
                raise ConfigError("fault.joint", fault.joint, f"must lie in 0 … {n - 1}")
        self.n = n
        self.dt = dt
        self.rng = np.random.default_rng(seed)
        self._frozen: dict[int, float] = {}
        self._locked: dict[int, float] = {}
        self._queue: deque[Measurement] = deque()
        self.acted: dict[int, list[float]] = {}
        """The injector's own record of what it did: for each fault (by its index in
        ``faults``) that acted, [first time, last time, calls] of the hooks it acted in."""
        # Each hook walks only the faults of its kinds, with their active windows computed
        # once (Fault.active's bounds for this dt): the per-sample path of the loop.
        windows = [(index, fault, *_window(fault, dt)) for index, fault in enumerate(self.faults)]
        self._sensor = tuple(w for w in windows if w[1].kind in _SENSOR_KINDS)
        self._delays = tuple(w for w in windows if w[1].kind == "delay")
        self._missed = tuple(w for w in windows if w[1].kind == "missed_cycles")
        self._drive = tuple(w for w in windows if w[1].kind in ("actuator_loss", "partial_torque"))
        self._link = tuple(w for w in windows if w[1].kind in ("link_torque", "resist"))

    def _acted(self, index: int, t: float) -> None:
        record = self.acted.get(index)
        if record is None:
            self.acted[index] = [t, t, 1.0]
        else:
            record[1] = t
            record[2] += 1.0

    def corrupt(self, m: Measurement) -> Measurement:
        """The measurement as the faulty sensors deliver it."""
        t = m.t
        values = {name: np.array(getattr(m, name), dtype=float) for name in SENSOR_CHANNELS}
        for index, fault, low, high in self._sensor:
            if t < low or (high is not None and not t < high):
                self._frozen.pop(index, None)
                continue
            self._acted(index, t)
            channel = values[fault.channel]
            j = fault.joint
            kind = fault.kind
            if kind in ("spike", "bias"):
                channel[j] += fault.magnitude
            elif kind == "spike_train":
                if self.rng.random() < fault.probability:
                    channel[j] += fault.magnitude * (1 if self.rng.random() < 0.5 else -1)
            elif kind == "freeze":
                channel[j] = self._frozen.setdefault(index, float(channel[j]))
            elif kind == "stuck_zero":
                channel[j] = 0.0
            elif kind == "dropout":
                channel[j] = math.nan
            elif kind == "nonfinite":
                channel[j] = fault.value
            elif kind == "drift":
                channel[j] += fault.magnitude * (t - fault.start)
            elif kind == "noise":
                channel[j] += self.rng.normal(0.0, fault.magnitude)
        out = Measurement(t=t, applied_torque=m.applied_torque, sample_time=m.sample_time,
                          **values)
        delay = 0.0
        for index, fault, low, high in self._delays:
            if not (t < low or (high is not None and not t < high)):
                self._acted(index, t)
                delay = max(delay, fault.magnitude)
        self._queue.append(out)
        lag = round(delay / self.dt)
        while len(self._queue) > lag + 1:
            self._queue.popleft()
        if not lag:
            return out
        # The sensors' samples come late, with the time they were taken; the drive's report of
        # the torque it applied is its own setpoint and comes now (as with the loop's
        # measurement_delay), so it stays this sample's.
        late = self._queue[0]
        return replace(late, t=t, sample_time=late.taken, applied_torque=m.applied_torque)

    def controller_runs(self, t: float) -> bool:
        """False while a ``missed_cycles`` fault is active."""
        runs = True
        for index, _, low, high in self._missed:
            if not (t < low or (high is not None and not t < high)):
                self._acted(index, t)
                runs = False
        return runs

    def actuate(self, t: float, torque: np.ndarray) -> np.ndarray:
        """The torque the faulty drive produces from ``torque``."""
        out = np.array(torque, dtype=float)
        for index, fault, low, high in self._drive:
            if not (t < low or (high is not None and not t < high)):
                self._acted(index, t)
                if fault.kind == "actuator_loss":
                    out[fault.joint] = 0.0
                else:  # partial_torque
                    out[fault.joint] *= fault.magnitude
        return out

    def link_torque(self, t: float, theta: np.ndarray, dtheta: np.ndarray) -> np.ndarray:
        """External link torque of the active ``link_torque`` and ``resist`` faults [N·m]."""
        out = np.zeros(self.n)
        for index, fault, low, high in self._link:
            if t < low or (high is not None and not t < high):
                self._locked.pop(index, None)
                continue
            self._acted(index, t)
            j = fault.joint
            if fault.kind == "link_torque":
                out[j] += fault.magnitude
            else:  # resist
                anchor = self._locked.setdefault(index, float(theta[j]))
                out[j] += fault.magnitude * (anchor - theta[j])
        return out

    @property
    def has_link_torque(self) -> bool:
        return bool(self._link)


def perturbed_robot(robot: Robot, *, mass_scale: float = 1.0, stiffness_scale: float = 1.0,
                    motor_inertia_scale: float = 1.0) -> Robot:
    """The plant's robot with its masses (and link inertias), spring stiffness and motor
    inertia scaled; a model-mismatch fault when the controllers keep the nominal numbers."""
    for key, value in (("mass_scale", mass_scale), ("stiffness_scale", stiffness_scale),
                       ("motor_inertia_scale", motor_inertia_scale)):
        if not (math.isfinite(value) and value > 0):
            raise ConfigError(key, value, "must be finite and > 0")
    model = robot.model.copy()
    for i in range(1, model.njoints):
        inertia = model.inertias[i]
        model.inertias[i] = pin.Inertia(inertia.mass * mass_scale, inertia.lever,
                                        inertia.inertia * mass_scale)
    perturbed = replace(robot, model=model, data=model.createData())
    return perturbed.with_drives(stiffness=robot.spring_stiffness * stiffness_scale,
                                 motor_inertia=robot.motor_inertia * motor_inertia_scale)
