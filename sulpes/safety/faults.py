"""A seeded, scheduled fault injector on the plant's sensors, timing, drives and patient.

Each :class:`Fault` has a kind, a start time and a duration, and acts on one measured channel
and joint (sensor faults), on the drive (actuator faults), on the controller's schedule (missed
cycles) or on the link (the patient's torque).  The injector draws every random number from its
own seeded generator, so the same schedule and seed give the same log.

Model mismatch and a start-up error are not run-time faults: :func:`perturbed_robot` builds the
plant's robot with scaled masses, spring stiffness and motor inertia (the controllers keep the
nominal numbers), and a scenario's ``initial_offset`` gives a start-up error on SPEC §11's droop
start (the fault campaign's start-up row starts at rest instead, held by the drives:
:func:`sulpes.model.plant.held_start`).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, fields, replace
from typing import Any

import numpy as np
import pinocchio as pin

from sulpes.controllers.layout import Layout
from sulpes.errors import ConfigError
from sulpes.jit import njit
from sulpes.model.robot import Robot
from sulpes.signals import (
    DTHETA_L,
    DTHETA_M,
    IO_ROWS,
    SAMPLE_TIME,
    TAU_S,
    THETA_L,
    THETA_M,
    Measurement,
)

__all__ = ["FAULT_KINDS", "KIND_CODES", "SENSOR_CHANNELS", "Fault", "FaultInjector",
           "draws_short", "fault_actuate", "fault_controller_runs", "fault_corrupt",
           "fault_link_torque", "perturbed_robot"]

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


_SENSOR_KINDS = ("spike", "spike_train", "freeze", "stuck_zero", "dropout", "nonfinite", "bias",
                 "drift", "noise")
_GROUPS = (_SENSOR_KINDS, ("delay",), ("missed_cycles",), ("actuator_loss", "partial_torque"),
           ("link_torque", "resist"))
"""The faults each hook acts on: sensors (:meth:`FaultInjector.corrupt`), the delay (the same
hook), the controller's schedule, the drive, the link."""


def _window(fault: Fault, dt: float) -> tuple[float, float | None]:
    """:meth:`Fault.active`'s bounds at period ``dt``: active iff ``not t < low`` and
    (``high`` is None or ``t < high``), the same comparisons on the same numbers."""
    low = fault.start - 1e-12
    if fault.duration == 0.0:
        return low, (fault.start + dt - 1e-12 if fault.kind == "spike" else None)
    return low, fault.start + fault.duration - 1e-12


KIND_CODES = {kind: code for code, kind in enumerate(FAULT_KINDS)}
"""Each fault kind's number in the compiled table (:data:`TABLE`)."""
_K = KIND_CODES
(_SPIKE, _TRAIN, _FREEZE, _ZERO, _DROPOUT, _NONFINITE, _BIAS, _DRIFT, _NOISE, _DELAY, _MISSED,
 _LOSS, _PARTIAL, _LINK, _RESIST) = (_K[k] for k in FAULT_KINDS)
TABLE = Layout("fault table", "kind", "low", "high", "channel", "joint", "magnitude",
               "probability", "value", "start", "lag")
"""The columns of the injector's compiled fault table, one row per fault: its kind
(:data:`KIND_CODES`), :meth:`Fault.active`'s bounds at the period (active iff ``not t < low``
and ``t < high``; ``high`` is inf for a fault that lasts), its channel (the index in
:data:`SENSOR_CHANNELS`), joint, magnitude, probability, value, start [s] and, for a delay, its
lag in whole periods."""
MEMORY = Layout("fault memory", "frozen", "frozen_value", "locked", "locked_value", "first",
                "last", "calls")
"""The columns of the injector's per-fault memory: a frozen channel's held value, a resisting
joint's anchor [rad] (each with a flag), and its record of when it acted (first and last time
[s], calls)."""
STATE = Layout("injector state", "ring_head", "ring_size", "uniform", "normal", "uniform_need",
               "normal_need")
"""The injector's scalars: the delay ring's head and length, the cursors into the blocks of
uniform and normal draws, and the most a sample may take of each."""
DRAWS = 4096
"""Random numbers drawn at a time from the injector's generator, per kind (uniform, normal);
more where one sample may take more (an injector of over 2,048 spike trains)."""
_T, _F, _S = TABLE.index, MEMORY.index, STATE.index
_CHANNEL_ROW = (THETA_M, DTHETA_M, THETA_L, DTHETA_L, TAU_S)
"""The I/O row of each of :data:`SENSOR_CHANNELS`."""
_DELAYED = (THETA_L, DTHETA_L, THETA_M, DTHETA_M, TAU_S, SAMPLE_TIME)
"""The I/O rows a delay holds back: the sensors and the time they were taken."""


@njit(counted=False)
def _acted(mem, f, t):  # type: ignore[no-untyped-def]
    if mem[f, _F.calls] == 0.0:
        mem[f, _F.first] = t
    mem[f, _F.last] = t
    mem[f, _F.calls] += 1.0


@njit(counted=False)
def _active(tab, f, t):  # type: ignore[no-untyped-def]
    return not t < tab[f, _T.low] and t < tab[f, _T.high]


@njit(counted=False)
def draws_short(state, width, row):  # type: ignore[no-untyped-def]
    """Whether the block of draws ``row`` (0 uniform, 1 normal; ``width`` numbers) has fewer
    left than one sample may take (:data:`STATE`): then it is drawn anew before the sample."""
    cursor, need = (_S.uniform, _S.uniform_need) if row == 0 else (_S.normal, _S.normal_need)
    return state[need] != 0.0 and width - state[cursor] < state[need]


@njit(counted=False)
def fault_corrupt(tab, mem, order, bounds, state, draws, ring, t, io):  # type: ignore[no-untyped-def]
    """The sensor faults and the delay at time ``t`` [s] on the measurement rows of the I/O
    array ``io`` (in place): the sample as the faulty sensors deliver it, the time it was taken
    in the ``sample_time`` row.  ``tab``/``mem``/``state``: :data:`TABLE`, :data:`MEMORY`,
    :data:`STATE`; ``order[bounds[g]:bounds[g + 1]]``: the faults of hook group ``g``;
    ``draws``: the blocks of uniform and normal draws (rows 0 and 1; the caller refills a block
    that has less left than a sample may take); ``ring``: the delay's samples, shape
    (capacity, 6, n).  The drive's applied-torque report stays current."""
    for p in range(bounds[0], bounds[1]):
        f = order[p]
        if not _active(tab, f, t):
            mem[f, _F.frozen] = 0.0
            continue
        _acted(mem, f, t)
        kind = tab[f, _T.kind]
        row = _CHANNEL_ROW[int(tab[f, _T.channel])]
        j = int(tab[f, _T.joint])
        magnitude = tab[f, _T.magnitude]
        if kind == _SPIKE or kind == _BIAS:  # noqa: SIM109 (compiled: two comparisons)
            io[row, j] += magnitude
        elif kind == _TRAIN:
            cursor = int(state[_S.uniform])
            state[_S.uniform] += 1.0
            if draws[0, cursor] < tab[f, _T.probability]:
                state[_S.uniform] += 1.0
                io[row, j] += magnitude * (1.0 if draws[0, cursor + 1] < 0.5 else -1.0)
        elif kind == _FREEZE:
            if mem[f, _F.frozen] == 0.0:
                mem[f, _F.frozen] = 1.0
                mem[f, _F.frozen_value] = io[row, j]
            io[row, j] = mem[f, _F.frozen_value]
        elif kind == _ZERO:
            io[row, j] = 0.0
        elif kind == _DROPOUT:
            io[row, j] = math.nan
        elif kind == _NONFINITE:
            io[row, j] = tab[f, _T.value]
        elif kind == _DRIFT:
            io[row, j] += magnitude * (t - tab[f, _T.start])
        elif kind == _NOISE:
            cursor = int(state[_S.normal])
            state[_S.normal] += 1.0
            io[row, j] += magnitude * draws[1, cursor]
    lag = 0
    for p in range(bounds[1], bounds[2]):
        f = order[p]
        if _active(tab, f, t):
            _acted(mem, f, t)
            lag = max(lag, int(tab[f, _T.lag]))
    capacity = ring.shape[0]
    head, size = int(state[_S.ring_head]), int(state[_S.ring_size])
    slot = (head + size) % capacity
    for r in range(len(_DELAYED)):
        for j in range(io.shape[1]):
            ring[slot, r, j] = io[_DELAYED[r], j]
    size += 1
    while size > lag + 1:
        head = (head + 1) % capacity
        size -= 1
    state[_S.ring_head], state[_S.ring_size] = head, size
    if lag:
        for r in range(len(_DELAYED)):
            for j in range(io.shape[1]):
                io[_DELAYED[r], j] = ring[head, r, j]


@njit(counted=False)
def fault_controller_runs(tab, mem, order, bounds, t):  # type: ignore[no-untyped-def]
    """False while a ``missed_cycles`` fault is active at ``t`` [s]."""
    runs = True
    for p in range(bounds[2], bounds[3]):
        f = order[p]
        if _active(tab, f, t):
            _acted(mem, f, t)
            runs = False
    return runs


@njit(counted=False)
def fault_actuate(tab, mem, order, bounds, t, torque):  # type: ignore[no-untyped-def]
    """What the faulty drive makes of ``torque`` [N·m] at ``t`` [s] (in place)."""
    for p in range(bounds[3], bounds[4]):
        f = order[p]
        if _active(tab, f, t):
            _acted(mem, f, t)
            j = int(tab[f, _T.joint])
            if tab[f, _T.kind] == _LOSS:
                torque[j] = 0.0
            else:
                torque[j] *= tab[f, _T.magnitude]


@njit(counted=False)
def fault_link_torque(tab, mem, order, bounds, t, theta, out):  # type: ignore[no-untyped-def]
    """Add the link torque [N·m] of the active ``link_torque`` and ``resist`` faults at ``t``
    [s], the links at ``theta`` [rad], to ``out`` (one arm's joints)."""
    for p in range(bounds[4], bounds[5]):
        f = order[p]
        if not _active(tab, f, t):
            mem[f, _F.locked] = 0.0
            continue
        _acted(mem, f, t)
        j = int(tab[f, _T.joint])
        if tab[f, _T.kind] == _LINK:
            out[j] += tab[f, _T.magnitude]
        else:
            if mem[f, _F.locked] == 0.0:
                mem[f, _F.locked] = 1.0
                mem[f, _F.locked_value] = theta[j]
            out[j] += tab[f, _T.magnitude] * (mem[f, _F.locked_value] - theta[j])


class FaultInjector:
    """Applies a schedule of faults; the simulator calls its hooks each control period.

    Each hook is a compiled kernel over the injector's arrays (:data:`TABLE`, :data:`MEMORY`,
    :data:`STATE`): the methods below call them from Python (the real-time loop, the loop's
    Python stages), and the compiled run calls the same kernels for each sample
    (:mod:`sulpes.sim.staged`).  Random draws come from the injector's own seeded generator in
    blocks of :data:`DRAWS` (uniform and normal apart), so that the same schedule and seed give
    the same log on either path.
    """

    def __init__(self, faults: Sequence[Fault], n: int, dt: float, seed: int = 0) -> None:
        self.faults = tuple(faults)
        for fault in self.faults:
            if not 0 <= fault.joint < n:
                raise ConfigError("fault.joint", fault.joint, f"must lie in 0 … {n - 1}")
        self.n = n
        self.dt = dt
        self.rng = np.random.default_rng(seed)
        count = len(self.faults)
        self.table = np.zeros((count, TABLE.size))
        for index, fault in enumerate(self.faults):
            low, high = _window(fault, dt)
            row = self.table[index]
            row[_T.kind], row[_T.low] = KIND_CODES[fault.kind], low
            row[_T.high] = math.inf if high is None else high
            row[_T.channel] = SENSOR_CHANNELS.index(fault.channel)
            row[_T.joint], row[_T.magnitude] = fault.joint, fault.magnitude
            row[_T.probability], row[_T.value] = fault.probability, fault.value
            row[_T.start] = fault.start
            row[_T.lag] = round(fault.magnitude / dt) if fault.kind == "delay" else 0
        groups = [[index for index, fault in enumerate(self.faults) if fault.kind in kinds]
                  for kinds in _GROUPS]
        self.order = np.array([index for group in groups for index in group], dtype=np.int64)
        self.bounds = np.cumsum([0] + [len(group) for group in groups]).astype(np.int64)
        self.memory = np.zeros((count, MEMORY.size))
        self.state = np.zeros(STATE.size)
        need_uniform = 2 * sum(f.kind == "spike_train" for f in self.faults)
        need_normal = sum(f.kind == "noise" for f in self.faults)
        self.state[_S.uniform_need], self.state[_S.normal_need] = need_uniform, need_normal
        # a block holds at least what one sample may take (two per spike train, one per noise)
        width = max(DRAWS, 2 * need_uniform, 2 * need_normal)
        self.draws = np.zeros((2, width))
        self.state[_S.uniform] = self.state[_S.normal] = width  # drawn when first needed
        lags = [round(f.magnitude / dt) for f in self.faults if f.kind == "delay"]
        self.ring = np.zeros((max(lags, default=0) + 2, len(_DELAYED), n))
        self._io = np.zeros((IO_ROWS, n))
        self._torque = np.zeros(n)

    @property
    def acted(self) -> dict[int, list[float]]:
        """The injector's own record of what it did: for each fault (by its index in
        ``faults``) that acted, [first time, last time, calls] of the hooks it acted in."""
        return {index: [float(row[_F.first]), float(row[_F.last]), float(row[_F.calls])]
                for index, row in enumerate(self.memory) if row[_F.calls] > 0}

    def refill(self) -> None:
        """Draw a new block of uniform (normal) numbers where fewer are left than one sample
        may take (the hooks' callers call it before each sample)."""
        state, width = self.state, self.draws.shape[1]
        for row, cursor in ((0, _S.uniform), (1, _S.normal)):
            if draws_short(state, width, row):
                self.draws[row] = (self.rng.random(width) if row == 0
                                   else self.rng.standard_normal(width))
                state[cursor] = 0.0

    def corrupt(self, m: Measurement) -> Measurement:
        """The measurement as the faulty sensors deliver it (:func:`fault_corrupt`)."""
        self.refill()
        io = self._io
        io[THETA_L], io[DTHETA_L] = m.theta_link, m.dtheta_link
        io[THETA_M], io[DTHETA_M] = m.theta_motor, m.dtheta_motor
        io[TAU_S], io[SAMPLE_TIME] = m.spring_torque, m.taken
        fault_corrupt(self.table, self.memory, self.order, self.bounds, self.state, self.draws,
                      self.ring, float(m.t), io)
        taken = float(io[SAMPLE_TIME, 0]) if self.n else m.t
        return Measurement(t=m.t, theta_motor=io[THETA_M].copy(),
                           dtheta_motor=io[DTHETA_M].copy(), theta_link=io[THETA_L].copy(),
                           dtheta_link=io[DTHETA_L].copy(), spring_torque=io[TAU_S].copy(),
                           applied_torque=m.applied_torque,
                           sample_time=m.sample_time if taken == m.taken else taken)

    def controller_runs(self, t: float) -> bool:
        """False while a ``missed_cycles`` fault is active."""
        return bool(fault_controller_runs(self.table, self.memory, self.order, self.bounds,
                                          float(t)))

    def actuate(self, t: float, torque: np.ndarray) -> np.ndarray:
        """The torque the faulty drive produces from ``torque``."""
        out = np.array(torque, dtype=float)
        fault_actuate(self.table, self.memory, self.order, self.bounds, float(t), out)
        return out

    def link_torque(self, t: float, theta: np.ndarray, dtheta: np.ndarray) -> np.ndarray:
        """External link torque of the active ``link_torque`` and ``resist`` faults [N·m]."""
        out = np.zeros(self.n)
        fault_link_torque(self.table, self.memory, self.order, self.bounds, float(t),
                          np.asarray(theta, dtype=float), out)
        return out

    @property
    def has_link_torque(self) -> bool:
        return bool(self.bounds[5] > self.bounds[4])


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
