"""The soak: one long run with random faults, the supervisor active and a scripted operator.

``sulpes soak --duration S --seed N --out DIR`` calls :func:`run_soak`.  The run is the paper's
case 1 (default one hour of simulated time) with the supervisor of :mod:`sulpes.safety` in the
loop.  Faults of the injector (:data:`SOAK_FAULTS`) start at random times (a Poisson process of
``fault_rate``), with random kinds, joints and sizes, all drawn from one generator seeded by
``seed``.  A scripted operator resets the supervisor and the controller ``reset_after`` seconds
after each protective stop has come to rest with the arm held (restart is never automatic).

The run goes in chunks of ``chunk`` seconds, so that memory stays bounded (an hour at 0.1 ms is
36 million samples; I6): each chunk is one :func:`~sulpes.studies.scenarios.run_scenario` call
whose full-rate log is checked for I1–I5 (:func:`~sulpes.safety.check_invariants`, every sample)
and then dropped.  Across chunks the run is one run: each chunk continues the last
(``resume=``, :class:`~sulpes.sim.resume.Resume`: its end time and state, the drive's last
torque, the noise stream), so the joint reference, the controller, the supervisor and the
operator see the global time, no instant is simulated twice, and the controller is reset only
by the operator.  The chunk's fault injector is its own, drawn for that chunk's window.

``soak.json`` holds ``simulated_s``, ``faults_injected`` by kind, ``supervisor_events`` by kind,
``stops``, ``resets``, ``invariants`` (I1–I5: held, worst value, first violation time; and
``invariant_layers``: I1 and I2 on the controller's command and on the drive command),
``i3_attribution`` (the samples where I3 broke, counted apart where a fault of the patient's own
was acting or had ended less than ``patient_settle`` before: a spasm or a resisting joint moves
the spring the patient feels, whatever the controller does; the worst rate and the first time
of the others), ``log_complete`` (every chunk logged every sample; every scheduled fault acted
from its start, by the injector's own record of what it did; the supervisor's events agree
with its state as the log recorded it at every sample: each stop and reset is a change of the
logged state at its time, and each change of state has its event), ``held_after_stops`` (the
largest excursion of a link beyond its range while stopped: the stop holds the arm),
``memory`` (the process's resident memory after each chunk: I6 measured, not assumed) and
timing.
"""

from __future__ import annotations

import dataclasses
import json
import math
import time
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from sulpes.errors import ConfigError, ResultFileError
from sulpes.model.robot import Robot
from sulpes.safety.faults import Fault, FaultInjector
from sulpes.safety.invariants import INVARIANTS, LAYERS, check_invariants, spring_torque_rate
from sulpes.safety.operator import Operator
from sulpes.safety.supervisor import NORMAL, Rejoin, Supervisor, SupervisorParams
from sulpes.sim.resume import Resume
from sulpes.sim.setup import run_reference
from sulpes.studies.soak_checks import (
    events_match_the_log,
    faults_acted,
    ik_cache_mb,
    memory_summary,
    resident_mb,
    strict,
)

__all__ = ["PATIENT_FAULTS", "SOAK_FAULTS", "SoakParams", "run_soak", "write_soak", "draw_faults"]

PATIENT_FAULTS = ("link_torque", "resist")
"""The faults that are the patient's own doing: a torque on the link (a spasm) and a joint
locked against the arm.  The spring torque the patient feels follows the link, so its rate
during and after them is the patient's (``i3_attribution`` in ``soak.json``)."""

SOAK_FAULTS: dict[str, Callable[[np.random.Generator, int], dict[str, Any]]] = {
    "spike": lambda g, n: {"channel": "theta_motor", "magnitude": float(g.choice([-1, 1]) * 0.5)},
    "spike_train": lambda g, n: {"channel": "theta_motor", "duration": 1.0, "magnitude": 0.2,
                                 "probability": 0.01},
    "freeze": lambda g, n: {"channel": str(g.choice(["theta_motor", "theta_link"])),
                            "duration": float(g.choice([0.02, 1.0]))},
    "dropout": lambda g, n: {"channel": "theta_motor",
                             "duration": float(g.choice([1, 10])) * 1e-4},
    "nonfinite": lambda g, n: {"channel": str(g.choice(["theta_motor", "theta_link",
                                                        "dtheta_motor", "spring_torque"])),
                               "duration": 1e-4,
                               "value": float(g.choice([math.nan, math.inf, -math.inf, 1e308]))},
    "bias": lambda g, n: {"channel": "theta_motor", "duration": 2.0, "magnitude": 0.05},
    "drift": lambda g, n: {"channel": "theta_motor", "duration": 2.0, "magnitude": 0.01},
    "noise": lambda g, n: {"channel": "theta_motor", "duration": 2.0, "magnitude": 1e-3},
    "missed_cycles": lambda g, n: {"duration": 3e-4},
    "actuator_loss": lambda g, n: {"duration": 0.05},
    "partial_torque": lambda g, n: {"duration": 0.5, "magnitude": 0.5},
    "link_torque": lambda g, n: {"duration": 0.1, "magnitude": float(g.choice([-1, 1]) * 40.0)},
    "resist": lambda g, n: {"duration": 1.0, "magnitude": 5000.0},
}
"""The run-time faults a soak draws from, each with the size FAULTS.md gives it: kind → a
function of (generator, joints) giving the fault's other fields."""


@dataclass(frozen=True)
class SoakParams:
    """A soak's settings."""

    duration: float = 3600.0
    """Simulated time [s]."""
    seed: int = 0
    """Seed of the fault schedule (kinds, times, joints, sizes) and of the sensor noise."""
    controller: str = "uppac"
    """Controller name (:data:`~sulpes.studies.scenarios.CONTROLLERS`)."""
    chunk: float = 10.0
    """Simulated time per chunk [s]; the full-rate log of one chunk is held at a time
    (about 6 MB per simulated second for the paper's arm)."""
    fault_rate: float = 1.0 / 20.0
    """Mean number of faults per simulated second [1/s]."""
    reset_after: float = 1.0
    """The operator resets this long after a stop has come to rest, the arm held [s]."""
    patient_settle: float = 1.0
    """How long after a fault of the patient's own (:data:`PATIENT_FAULTS`: a spasm, a
    resisting joint) the spring's rate is still counted as the patient's doing in
    ``i3_attribution`` [s] (the arm swings, is stopped and held, or released, in that time);
    I3 itself is judged on every sample regardless."""

    def __post_init__(self) -> None:
        for key in ("duration", "chunk", "reset_after", "patient_settle"):
            value = getattr(self, key)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise ConfigError(f"soak.{key}", value, "must be a finite number > 0")
        if not (isinstance(self.fault_rate, (int, float)) and math.isfinite(self.fault_rate)
                and self.fault_rate >= 0):
            raise ConfigError("soak.fault_rate", self.fault_rate, "must be finite and >= 0")
        if isinstance(self.seed, bool) or not isinstance(self.seed, int) or self.seed < 0:
            raise ConfigError("soak.seed", self.seed, "must be a whole number >= 0")


def draw_faults(rng: np.random.Generator, start: float, end: float, rate: float, n: int,
                dt: float) -> list[Fault]:
    """Faults starting in [start, end) at the times of a Poisson process of ``rate``, with
    random kinds and joints; each is cut to end before ``end`` (times global [s])."""
    faults = []
    t = start
    kinds = sorted(SOAK_FAULTS)
    while rate > 0:
        t += float(rng.exponential(1.0 / rate))
        if t >= end - 2 * dt:
            break
        kind = str(rng.choice(kinds))
        fields = SOAK_FAULTS[kind](rng, n)
        joint = int(rng.integers(n))
        duration = min(float(fields.pop("duration", 0.0)), end - dt - t)
        # Whole samples, so a fault is never shorter than one.
        t = round(t / dt) * dt
        duration = max(round(duration / dt), 1) * dt if kind != "spike" else 0.0
        faults.append(Fault(kind, t, duration, joint=joint, **fields))
    return faults


def run_soak(robot: Robot, params: SoakParams = SoakParams(), *,
             progress: Callable[[float, dict[str, Any]], None] | None = None) -> dict[str, Any]:
    """Run the soak and return the ``soak.json`` document.

    Args:
        robot: The plant's (and the supervisor's) robot.
        params: Duration, seed, controller, chunk, fault rate, operator delay.
        progress: Called after each chunk with the fraction done and the running summary.
    """
    from sulpes.studies.scenarios import case1, make_controller, run_scenario

    base = case1()
    dt = base.dt
    chunk = min(params.chunk, params.duration)
    chunks = max(round(params.duration / chunk), 1)
    chunk = params.duration / chunks
    rng = np.random.default_rng(params.seed)
    # An operator's reset restarts the controller bumplessly: its reference rejoins the
    # task's from where the arm is held (Rejoin).
    controller = Rejoin(make_controller(base, params.controller, robot.nq, robot=robot),
                        position_range=(robot.position_lower, robot.position_upper))
    supervisor_params = SupervisorParams.for_robot(robot)
    operator = Operator(Supervisor(supervisor_params, robot.nq), controller,
                        params.reset_after)
    scheduled: list[Fault] = []
    keys = (*INVARIANTS, *LAYERS)
    worst = {k: -math.inf for k in keys}
    held = dict.fromkeys(keys, True)
    first: dict[str, float | None] = dict.fromkeys(keys, None)
    complete = True
    start: Resume | None = None
    t0 = 0.0
    wall = time.perf_counter()
    samples_expected = 0
    samples_logged = 0
    memory: list[float] = []
    cached: list[float] = []
    held_excursion = -math.inf
    attribution = _I3Attribution(params.patient_settle)
    scenario = dataclasses.replace(base, duration=chunk, seed=params.seed * 100003)
    for c in range(chunks):
        steps = round(chunk / dt)
        trajectory = run_reference(robot, scenario, t0=t0, repeat=True)
        # Faults start and end inside this chunk (its injector is its own).
        faults = draw_faults(rng, t0, t0 + chunk - dt, params.fault_rate, robot.nq, dt)
        scheduled += faults
        injector = FaultInjector(faults, robot.nq, dt, seed=params.seed + c)
        result = run_scenario(robot, scenario, controller, trajectory=trajectory, resume=start,
                              supervisor=operator, faults=injector)
        report = check_invariants(result, torque_limit=robot.torque_limit,
                                  spring_torque_rate_limit=supervisor_params
                                  .spring_torque_rate_limit,
                                  position_lower=robot.position_lower,
                                  position_upper=robot.position_upper,
                                  range_margin=supervisor_params.range_margin)
        for key in keys:
            counted = key in ("I1", "I5", "I1.command", "I1.drive")  # counts of bad samples
            worst[key] = max(worst[key], report.worst[key]) if not counted \
                else (0.0 if worst[key] == -math.inf else worst[key]) + report.worst[key]
            if not report.held[key]:
                held[key] = False
                if first[key] is None:
                    first[key] = report.first_violation[key]  # global: the log's time
        attribution.add(result, report, faults, dt)
        samples_expected += steps
        samples_logged += len(result.t)
        complete &= len(result.t) == steps and bool(np.all(np.isfinite(result.t)))
        complete &= faults_acted(injector, faults, t0 + chunk - dt)
        complete &= events_match_the_log(result, operator.events, t0, chunk, dt)
        state_log = np.asarray(result.diagnostics["supervisor_state"])
        stopped = state_log != NORMAL
        if np.any(stopped):
            theta = result.theta_link[stopped]
            held_excursion = max(held_excursion, float(np.max(np.maximum(
                robot.position_lower - theta, theta - robot.position_upper))))
        start = Resume.of(result)
        t0 = start.t
        del result, report, state_log, stopped
        memory.append(resident_mb())
        cached.append(ik_cache_mb())
        if progress is not None:
            progress((c + 1) / chunks, {"simulated_s": t0, "faults": len(scheduled),
                                        "stops": _count(operator.events, "stop")})
    wall = time.perf_counter() - wall
    events = [e.as_dict() for e in operator.events]
    by_kind = Counter(e["kind"] for e in events)
    recorded_resets = [e["t"] for e in events if e["kind"] == "reset"]
    complete &= recorded_resets == operator.resets and samples_logged == samples_expected
    return {
        "format": "sulpes-soak-1",
        "simulated_s": t0,
        "seed": params.seed,
        "controller": params.controller,
        "chunk_s": chunk,
        "fault_rate_per_s": params.fault_rate,
        "faults_injected": dict(sorted(Counter(f.kind for f in scheduled).items())),
        "supervisor_events": dict(sorted(by_kind.items())),
        "stops": by_kind.get("stop", 0),
        "resets": len(operator.resets),
        "invariants": {k: {"held": held[k], "worst": _finite(worst[k]),
                           "first_violation_s": first[k]} for k in INVARIANTS},
        "invariant_layers": {k: {"held": held[k], "worst": _finite(worst[k]),
                                 "first_violation_s": first[k]} for k in LAYERS},
        "i3_attribution": attribution.summary(),
        "log_complete": bool(complete),
        "held_after_stops": {"worst_excursion_rad": _finite(held_excursion),
                             "within_margin": bool(held_excursion
                                                   <= supervisor_params.range_margin)},
        "memory": memory_summary(memory, cached),
        "samples": samples_logged,
        "wall_time_s": wall,
        "real_time_factor": t0 / wall if wall > 0 else None,
        "faults": [strict(f.as_dict()) for f in scheduled],
        "events": [strict(e) for e in events],
    }


class _I3Attribution:
    """Where I3 broke: the samples whose spring rate was beyond its bound, split into those
    during a fault of the patient's own (:data:`PATIENT_FAULTS`) or within ``settle`` [s] of
    its end (also counted by that fault's kind: a sample in the windows of two kinds counts
    for each), and the others, with the worst rate and the first time of the others."""

    def __init__(self, settle: float) -> None:
        self.settle = settle
        self.windows: list[tuple[float, float, str]] = []
        self.violating = 0
        self.inside = 0
        self.by_kind = dict.fromkeys(PATIENT_FAULTS, 0)
        self.worst_outside = -math.inf
        self.first_outside: float | None = None

    def add(self, result: Any, report: Any, faults: list[Fault], dt: float) -> None:
        for fault in faults:
            if fault.kind in PATIENT_FAULTS:
                self.windows.append((fault.start - 1e-12,
                                     fault.start + max(fault.duration, dt) + self.settle,
                                     fault.kind))
        bad = np.asarray(report.violations["I3"], dtype=bool)
        t = result.t
        kinds = {kind: np.zeros(len(t), dtype=bool) for kind in PATIENT_FAULTS}
        for low, high, kind in self.windows:
            if high >= t[0] and low <= t[-1]:
                kinds[kind] |= (t >= low) & (t < high)
        self.windows = [w for w in self.windows if w[1] >= t[-1]]  # may reach the next chunk
        if not bad.any():
            return
        patient = np.logical_or.reduce(list(kinds.values()))
        outside = bad & ~patient
        self.violating += int(np.count_nonzero(bad))
        self.inside += int(np.count_nonzero(bad & patient))
        for kind, window in kinds.items():
            self.by_kind[kind] += int(np.count_nonzero(bad & window))
        if outside.any():
            rate = np.concatenate([[0.0], np.max(spring_torque_rate(result.spring_torque, dt),
                                                 axis=1)])
            self.worst_outside = max(self.worst_outside, float(np.max(rate[outside])))
            if self.first_outside is None:
                self.first_outside = float(t[np.flatnonzero(outside)[0]])

    def summary(self) -> dict[str, Any]:
        return {"patient_faults": list(PATIENT_FAULTS), "settle_s": self.settle,
                "violating_samples": self.violating, "in_patient_windows": self.inside,
                "in_windows_by_kind": dict(self.by_kind),
                "outside": self.violating - self.inside,
                "worst_outside": _finite(self.worst_outside),
                "first_outside_s": self.first_outside}


def _count(events: list[Any], kind: str) -> int:
    return sum(1 for e in events if e.kind == kind)


def _finite(value: float) -> float | None:
    return float(value) if math.isfinite(value) else None


def write_soak(out: str | Path, document: dict[str, Any], *, force: bool = False) -> Path:
    """Write ``soak.json`` into ``out`` (atomically; never over an old one without force)."""
    from sulpes.atomic import atomic_write_text

    path = Path(out) / "soak.json"
    if path.exists() and not force:
        raise ResultFileError(f"{path} exists; choose another --out or pass --force.")
    return atomic_write_text(path, json.dumps(document, indent=2, allow_nan=False) + "\n")
