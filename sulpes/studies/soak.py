"""The soak: one long run with random faults, the supervisor active and a scripted operator.

``sulpes soak --duration S --seed N --out DIR`` calls :func:`run_soak`.  The run is the paper's
case 1 (default one hour of simulated time) with the supervisor of :mod:`sulpes.safety` in the
loop.  Faults of the injector (:data:`SOAK_FAULTS`) start at random times (a Poisson process of
``fault_rate``), with random kinds, joints and sizes, all drawn from one generator seeded by
``seed``.  A scripted operator resets the supervisor and the controller ``reset_after`` seconds
after each protective stop has come to rest with the arm held (restart is never automatic).

The run goes in chunks of ``chunk`` seconds, so that memory stays bounded (an hour at 0.1 ms is
36 million samples; I6): each chunk is one :func:`~sulpes.simulate` call whose full-rate log is
checked for I1–I5 (:func:`~sulpes.safety.check_invariants`, every sample) and then dropped.
Across chunks the run is continuous: the plant starts where the last chunk ended (see
:func:`_final_state` for the one redone sample per chunk), the joint
reference is solved at the global times, and the controller, the supervisor and the operator
are the same objects, shown the global time (the loop's reset at a chunk start is not passed
on to the controller: only the operator resets it).

``soak.json`` holds ``simulated_s``, ``faults_injected`` by kind, ``supervisor_events`` by kind,
``stops``, ``resets``, ``invariants`` (I1–I5: held, worst value, first violation time; and
``invariant_layers``: I1 and I2 on the controller's command and on the drive command),
``log_complete`` (every chunk logged every sample; every scheduled fault acted from its start,
by the injector's own record of what it did; the supervisor's events agree with its state as
the log recorded it at every sample: each stop and reset is a change of the logged state at
its time, and each change of state has its event), ``held_after_stops`` (the largest excursion
of a link beyond its range while stopped: the stop holds the arm), ``memory`` (the process's
resident memory after each chunk: I6 measured, not assumed) and timing.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import resource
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
from sulpes.safety.invariants import INVARIANTS, LAYERS, check_invariants
from sulpes.safety.supervisor import NORMAL, STOPPED, Rejoin, Supervisor, SupervisorParams

__all__ = ["SOAK_FAULTS", "SoakParams", "run_soak", "write_soak", "draw_faults"]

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

    def __post_init__(self) -> None:
        for key in ("duration", "chunk", "reset_after"):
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


class _Shifted:
    """The soak's fault injector in one chunk: the loop's chunk time plus ``offset`` is the
    global time the schedule uses."""

    def __init__(self, injector: FaultInjector, offset: float) -> None:
        self.injector = injector
        self.offset = offset
        self.faults = injector.faults

    def corrupt(self, m: Any) -> Any:
        seen = self.injector.corrupt(dataclasses.replace(m, t=m.t + self.offset))
        return dataclasses.replace(seen, t=m.t)

    def controller_runs(self, t: float) -> bool:
        return self.injector.controller_runs(t + self.offset)

    def actuate(self, t: float, torque: np.ndarray) -> np.ndarray:
        return self.injector.actuate(t + self.offset, torque)

    def link_torque(self, t: float, theta: np.ndarray, dtheta: np.ndarray) -> np.ndarray:
        return self.injector.link_torque(t + self.offset, theta, dtheta)

    @property
    def has_link_torque(self) -> bool:
        return self.injector.has_link_torque


class _Continuing:
    """The controller across chunks: shown the global time; the loop's reset at a chunk
    start is not passed on (only the operator's is)."""

    def __init__(self, controller: Any) -> None:
        self._controller = controller
        self.offset = 0.0
        self.started = False

    def __getattr__(self, name: str) -> Any:
        return getattr(self._controller, name)

    def reset(self) -> None:
        if not self.started:
            self._controller.reset()
            self.started = True

    def operator_reset(self) -> None:
        self._controller.reset()

    def compute(self, io: np.ndarray, t: float, dt: float) -> Any:
        return self._controller.compute(io, t + self.offset, dt)


class _Operator:
    """The supervisor across chunks, shown the global time, with the scripted operator: it
    resets the supervisor and the controller ``reset_after`` seconds after a stop has come to
    rest (the motor held at standstill)."""

    def __init__(self, supervisor: Supervisor, controller: _Continuing,
                 reset_after: float) -> None:
        self.supervisor = supervisor
        self.controller = controller
        self.reset_after = reset_after
        self.offset = 0.0
        self.due: float | None = None
        self.resets: list[float] = []

    @property
    def state(self) -> int:
        return self.supervisor.state

    @property
    def events(self) -> list[Any]:
        return self.supervisor.events

    @property
    def params(self) -> SupervisorParams:
        return self.supervisor.params

    def reset(self, t: float) -> None:
        self.supervisor.reset(t + self.offset)

    def check(self, m: Any, dt: float) -> Any:
        t = m.t + self.offset
        if self.due is not None and t >= self.due - 1e-12:
            self.due = None
            self.resets.append(t)
            self.supervisor.reset(t)
            self.controller.operator_reset()
        checked = self.supervisor.check(dataclasses.replace(m, t=t), dt)
        return dataclasses.replace(checked, t=m.t)

    def command(self, t: float, dt: float, torque: np.ndarray | None, m: Any,
                assist: np.ndarray | None = None) -> np.ndarray:
        out = self.supervisor.command(t + self.offset, dt, torque,
                                      dataclasses.replace(m, t=m.t + self.offset), assist)
        if self.supervisor.state == STOPPED and self.due is None:
            self.due = t + self.offset + self.reset_after
        return out


def run_soak(robot: Robot, params: SoakParams = SoakParams(), *,
             progress: Callable[[float, dict[str, Any]], None] | None = None) -> dict[str, Any]:
    """Run the soak and return the ``soak.json`` document.

    Args:
        robot: The plant's (and the supervisor's) robot.
        params: Duration, seed, controller, chunk, fault rate, operator delay.
        progress: Called after each chunk with the fraction done and the running summary.
    """
    from sulpes import solve_joint_trajectory
    from sulpes.studies.scenarios import case1, make_controller, run_scenario

    base = case1()
    dt = base.dt
    chunk = min(params.chunk, params.duration)
    chunks = max(round(params.duration / chunk), 1)
    chunk = params.duration / chunks
    rng = np.random.default_rng(params.seed)
    # An operator's reset restarts the controller bumplessly: its reference rejoins the
    # task's from where the arm is held (Rejoin).
    controller = _Continuing(Rejoin(make_controller(base, params.controller, robot.nq,
                                                    robot=robot)))
    supervisor_params = SupervisorParams.for_robot(robot)
    operator = _Operator(Supervisor(supervisor_params, robot.nq), controller,
                         params.reset_after)
    scheduled: list[Fault] = []
    keys = (*INVARIANTS, *LAYERS)
    worst = {k: -math.inf for k in keys}
    held = dict.fromkeys(keys, True)
    first: dict[str, float | None] = dict.fromkeys(keys, None)
    complete = True
    state = None
    offset = 0.0
    wall = time.perf_counter()
    samples_expected = 0
    samples_logged = 0
    memory: list[float] = []
    cached: list[float] = []
    held_excursion = -math.inf
    for c in range(chunks):
        steps = round(chunk / dt)
        local = dt * np.arange(steps + 1)
        trajectory = solve_joint_trajectory(robot, base.task, local + offset)
        trajectory = dataclasses.replace(trajectory, t=local)
        # Faults start inside this chunk's own time (its last sample may be redone by the next).
        faults = draw_faults(rng, offset, offset + chunk - dt, params.fault_rate, robot.nq, dt)
        scheduled += faults
        injector = _Shifted(FaultInjector(faults, robot.nq, dt, seed=params.seed + c), offset)
        controller.offset = operator.offset = offset
        scenario = dataclasses.replace(base, duration=chunk, seed=params.seed * 100003 + c)
        result = run_scenario(robot, scenario, controller,  # type: ignore[arg-type]
                              trajectory=trajectory,
                              initial_state=state, supervisor=operator, faults=injector)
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
                when = report.first_violation[key]
                if first[key] is None and when is not None:
                    first[key] = offset + when
        samples_expected += steps
        samples_logged += len(result.t)
        complete &= len(result.t) == steps and bool(np.all(np.isfinite(result.t)))
        complete &= _faults_acted(injector.injector, faults, offset + chunk - dt)
        complete &= _events_match_the_log(result, operator.events, offset, chunk, dt)
        state_log = np.asarray(result.diagnostics["supervisor_state"])
        stopped = state_log != NORMAL
        if np.any(stopped):
            theta = result.theta_link[stopped]
            held_excursion = max(held_excursion, float(np.max(np.maximum(
                robot.position_lower - theta, theta - robot.position_upper))))
        state, advance = _final_state(result, chunk, dt)
        offset += advance
        del result, report, state_log, stopped
        memory.append(_resident_mb())
        cached.append(_ik_cache_mb())
        if progress is not None:
            progress((c + 1) / chunks, {"simulated_s": offset, "faults": len(scheduled),
                                        "stops": _count(operator.events, "stop")})
    wall = time.perf_counter() - wall
    events = [e.as_dict() for e in operator.events]
    by_kind = Counter(e["kind"] for e in events)
    recorded_resets = [e["t"] for e in events if e["kind"] == "reset"]
    complete &= recorded_resets == operator.resets and samples_logged == samples_expected
    return {
        "format": "sulpes-soak-1",
        "simulated_s": offset,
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
        "log_complete": bool(complete),
        "held_after_stops": {"worst_excursion_rad": _finite(held_excursion),
                             "within_margin": bool(held_excursion
                                                   <= supervisor_params.range_margin)},
        "memory": _memory_summary(memory, cached),
        "samples": samples_logged,
        "wall_time_s": wall,
        "real_time_factor": offset / wall if wall > 0 else None,
        "faults": [_strict(f.as_dict()) for f in scheduled],
        "events": [_strict(e) for e in events],
    }


def _strict(entry: dict[str, Any]) -> dict[str, Any]:
    """A record for strict JSON: a non-finite number (a fault's ``value = nan``) as its name,
    ``"nan"``, ``"inf"`` or ``"-inf"``."""
    return {k: repr(v) if isinstance(v, float) and not math.isfinite(v) else v
            for k, v in entry.items()}


def _resident_mb() -> float:
    """The process's resident memory now [MB] (``/proc``; the peak where it has none)."""
    try:
        with open("/proc/self/statm") as statm:
            pages = int(statm.read().split()[1])
        return pages * os.sysconf("SC_PAGE_SIZE") / 1e6
    except (OSError, ValueError, IndexError):
        return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1e3


def _ik_cache_mb() -> float:
    """The arrays the joint-reference cache holds now [MB] (each chunk's reference is solved
    at its own times and kept there, up to the cache's bound), or 0 without such a cache."""
    try:
        from sulpes.tasks import cache
    except ImportError:
        return 0.0
    return float(cache.info().bytes) / 1e6


def _memory_summary(resident: list[float], cached: list[float]) -> dict[str, Any]:
    """I6 as measured: the resident memory after each chunk, the joint-reference cache's share
    of it (bounded by that cache's limit), and the largest growth of the rest from the end of
    the second chunk on (the first two include the loop's warm-up)."""
    rest = [r - c for r, c in zip(resident, cached, strict=True)]
    return {"resident_mb_after_chunk": resident, "ik_cache_mb_after_chunk": cached,
            "first_mb": resident[0] if resident else None,
            "last_mb": resident[-1] if resident else None,
            "growth_without_ik_cache_mb": (max(rest[2:]) - rest[1]) if len(rest) > 2
            else None}


def _faults_acted(injector: FaultInjector, faults: list[Fault], end: float) -> bool:
    """Every fault of ``faults`` (those of one chunk, ending by ``end``) acted from its start
    sample on, by the injector's own record (:attr:`FaultInjector.acted`)."""
    for index, fault in enumerate(faults):
        if fault.start > end + 1e-9:
            continue
        record = injector.acted.get(index)
        if record is None or abs(record[0] - fault.start) > injector.dt * 0.5 + 1e-9:
            return False
    return True


def _events_match_the_log(result: Any, events: list[Any], offset: float, chunk: float,
                          dt: float) -> bool:
    """The supervisor's events agree with its state as the log recorded it at every sample
    of one chunk: the logged state is stopped at each stop's sample and assisting at each
    reset's (unless a stop at the same instant follows it), and every change of the logged
    state has its event (a stop where it begins, a reset where it ends)."""
    state = np.asarray(result.diagnostics["supervisor_state"]) != NORMAL
    inside = [e for e in events if offset - 1e-9 <= e.t < offset + chunk - 1e-9]
    stops = {round((e.t - offset) / dt) for e in inside if e.kind == "stop"}
    resets = {round((e.t - offset) / dt) for e in inside if e.kind == "reset"}
    began = {int(k) for k in np.flatnonzero(state[1:] & ~state[:-1]) + 1}
    ended = {int(k) for k in np.flatnonzero(~state[1:] & state[:-1]) + 1}
    ok = began <= stops and ended <= resets
    ok &= all(k < len(state) and state[k] for k in stops)
    ok &= all(k < len(state) and (not state[k] or k in stops) for k in resets)
    return bool(ok)


def _count(events: list[Any], kind: str) -> int:
    return sum(1 for e in events if e.kind == kind)


def _finite(value: float) -> float | None:
    return float(value) if math.isfinite(value) else None


def _final_state(result: Any, chunk: float, dt: float) -> tuple[Any, float]:
    """Where the next chunk starts: the plant state and how far the global time advanced [s].

    The loop's record of the state at the end (``metadata["final_state"]``) if it keeps one:
    the chunk advanced by ``chunk``.  Else the last logged sample (the state at the start of
    the last control sample): the chunk advanced by ``chunk − dt``, and the next chunk redoes
    that last sample (the controller is called twice for that instant, once per chunk).
    """
    from sulpes import PlantState

    final = result.metadata.get("final_state")
    if final is not None:
        return PlantState(**{k: np.asarray(v, dtype=float) for k, v in final.items()}), chunk
    return PlantState(theta_link=result.theta_link[-1].copy(),
                      dtheta_link=result.dtheta_link[-1].copy(),
                      theta_motor=result.theta_motor[-1].copy(),
                      dtheta_motor=result.dtheta_motor[-1].copy()), chunk - dt


def write_soak(out: str | Path, document: dict[str, Any], *, force: bool = False) -> Path:
    """Write ``soak.json`` into ``out`` (atomically; never over an old one without force)."""
    from sulpes.atomic import atomic_write_text

    path = Path(out) / "soak.json"
    if path.exists() and not force:
        raise ResultFileError(f"{path} exists; choose another --out or pass --force.")
    return atomic_write_text(path, json.dumps(document, indent=2, allow_nan=False) + "\n")
