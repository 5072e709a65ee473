"""Planted failures through the real loop: for every check a campaign row judges by and every
invariant layer, a misbehaving controller, supervisor, fault or plant goes through
:func:`sulpes.simulate` (by :func:`~sulpes.studies.scenarios.run_scenario`) and the row FAILS on that
check.  ``tests/test_invariants.py`` plants the same failures into copies of a clean log and
checks that every row's checks are covered here.

Runs are the campaign's rows shortened to 0.6 s (fault at 0.2 s); the start-up row starts at rest
and runs the Rejoin from there (about 11 s) and then 0.6 s."""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from typing import Any

import numpy as np
import pytest

from sulpes.controllers.base import Controller
from sulpes.model.plant import NonFiniteCommandError
from sulpes.safety import Fault, FaultInjector, Supervisor, SupervisorParams, check_invariants
from sulpes.safety.rejoin import Rejoin
from sulpes.signals import IO_ROWS, MOTOR_TORQUE, TAU_S
from sulpes.studies.campaign import FaultCase, fault_cases, judge
from sulpes.studies.campaign_run import case_start
from sulpes.studies.scenarios import case1, make_controller, run_scenario

START, AFTER = 0.2, 0.4
CASES = {c.name: c for c in fault_cases(start=START, after=AFTER)}
RESTART_CASES = {c.name: c for c in fault_cases(start=START, after=2.0)}


class Planted(Controller):
    """UPPAC with a planted misbehaviour: ``plant(self, t, io)`` edits its output."""

    def __init__(self, plant: Callable[[Planted, float, np.ndarray], None]) -> None:
        self.inner = make_controller(case1(), "uppac", 2)
        self.plant = plant
        self.name = self.inner.name
        self.diagnostic_names = self.inner.diagnostic_names
        self.memory: dict[str, Any] = {}

    @property
    def params(self) -> Any:
        """UPPAC's gains, as the Rejoin reads them (its K_a)."""
        return self.inner.params

    def reset(self) -> None:
        self.inner.reset()
        self.memory["resets"] = self.memory.get("resets", -1) + 1

    def step(self, measurement: Any, reference: Any, dt: float) -> Any:
        raise AssertionError("the loop calls compute()")

    def compute(self, io: np.ndarray, t: float, dt: float) -> None:
        self.inner.compute(io, t, dt)
        self.plant(self, t, io)

    def parameters(self) -> dict[str, Any]:
        return self.inner.parameters()


def offset(torque: float, since: float, until: float = math.inf, joint: int = 0):
    def plant(c: Planted, t: float, io: np.ndarray) -> None:
        if since - 1e-12 <= t < until - 1e-12:
            io[MOTOR_TORQUE, joint] += torque
    return plant


def frozen(since: float, until: float = math.inf):
    """The controller's command stops changing (a hung law) between ``since`` and ``until``."""
    def plant(c: Planted, t: float, io: np.ndarray) -> None:
        if since - 1e-12 <= t < until - 1e-12:
            held = c.memory.setdefault("held", io[MOTOR_TORQUE].copy())
            io[MOTOR_TORQUE] = held
    return plant


def hung_after_reset(c: Planted, t: float, io: np.ndarray) -> None:
    """Once the operator has reset the controller, its command stops changing (a law that
    hangs on its restart: UPPAC absorbs a constant offset as a disturbance, not this)."""
    if c.memory.get("resets", 0) >= 1:
        held = c.memory.setdefault("held_after_reset", io[MOTOR_TORQUE].copy())
        io[MOTOR_TORQUE] = held


def felt_plus(torque: float, *, after_reset: bool):
    """The felt spring torque + ``torque`` on joint 0 (open loop: the motor accelerates and
    the spring winds up), from the start or once the operator has reset the controller."""
    def plant(c: Planted, t: float, io: np.ndarray) -> None:
        if not after_reset or c.memory.get("resets", 0) >= 1:
            io[MOTOR_TORQUE, 0] = io[TAU_S, 0] + torque
    return plant


def once_after(t0: float, torque: float):
    """+``torque`` on joint 0 on the first call at or after ``t0``."""
    def plant(c: Planted, t: float, io: np.ndarray) -> None:
        if t >= t0 - 1e-12 and not c.memory.get("done"):
            c.memory["done"] = True
            io[MOTOR_TORQUE, 0] += torque
    return plant


def nan_at(t0: float):
    def plant(c: Planted, t: float, io: np.ndarray) -> None:
        if abs(t - t0) < 0.5e-4:
            io[MOTOR_TORQUE, 0] = math.nan
    return plant


def poison_weights(t0: float):
    def plant(c: Planted, t: float, io: np.ndarray) -> None:
        if t >= t0:
            io[IO_ROWS + c.diagnostic_names.index("F_hat"), 0] = math.nan
    return plant


class BrokenSupervisor(Supervisor):
    """A supervisor with a planted bug: ``bug(self, t, out)`` edits what it sends."""

    def __init__(self, params: SupervisorParams, n: int,
                 bug: Callable[[BrokenSupervisor, float, np.ndarray], np.ndarray]) -> None:
        super().__init__(params, n)
        self.bug = bug
        self.first_stop: float | None = None

    def command(self, t: float, dt: float, torque: Any, measurement: Any,
                assist: Any = None) -> np.ndarray:
        out = super().command(t, dt, torque, measurement, assist)
        return self.bug(self, t, out)


def nan_drive(s: BrokenSupervisor, t: float, out: np.ndarray) -> np.ndarray:
    return np.full_like(out, math.nan) if t >= 0.25 else out


def over_drive(s: BrokenSupervisor, t: float, out: np.ndarray) -> np.ndarray:
    return out + np.array([230.0, 0.0]) if 0.25 <= t < 0.2505 else out


def push_while_stopped(s: BrokenSupervisor, t: float, out: np.ndarray) -> np.ndarray:
    """A stop that does not hold: it shakes the motor (±30 N·m at 5 Hz)."""
    return out + np.array([30.0 * math.sin(2 * math.pi * 5 * t), 0.0]) if s.stopped else out


def restart_by_itself(s: BrokenSupervisor, t: float, out: np.ndarray) -> np.ndarray:
    if s.stopped and s.first_stop is None:
        s.first_stop = t
    if s.first_stop is not None and t >= s.first_stop + 0.05 and s.stopped and \
            not any(e.kind == "reset" for e in s.events):
        s.state = 0  # a silent, automatic restart: no reset, no event
    return out


class NanLink(FaultInjector):
    """A plant fault that makes the state non-finite at 0.25 s (an unexplained state)."""

    @property
    def has_link_torque(self) -> bool:
        return True

    def link_torque(self, t: float, theta: np.ndarray, dtheta: np.ndarray) -> np.ndarray:
        out = super().link_torque(t, theta, dtheta)
        if 0.25 <= t < 0.2501:
            out[0] = math.inf
        return out


SPASM = Fault("link_torque", 0.25, 0.1, joint=1, magnitude=40.0)
PUSH_OUT = Fault("link_torque", 0.2, 0.3, joint=1, magnitude=60.0)
QUIET = {"spring_torque_rate_limit": 1e9, "tracking_bound": math.inf, "command_factor": 1e9,
         "windup_growth": 1e9, "velocity_limit": (1e9, 1e9)}
"""Supervisor settings that never stop (for a run that must reach the drive unstopped)."""


def setup(name: str, arm: Any) -> dict[str, Any]:
    """The case and what is planted for ``name`` (keys of :data:`PLANTED`)."""
    wide = dataclasses.replace(arm, position_lower=arm.position_lower - 0.5,
                               position_upper=arm.position_upper + 0.5)
    overspeed = CASES["overspeed"]
    pushed = dataclasses.replace(overspeed, faults=(PUSH_OUT,), resets=())
    # the over-speed row as the campaign times it (the reset 1 s after the spasm, the run 1 s
    # after that), where UPPAC resumes with nothing planted: what fails is the planted fault
    restart = RESTART_CASES["overspeed"]
    table: dict[str, dict[str, Any]] = {
        "nan_command": {"case": CASES["nominal"], "controller": nan_at(0.25)},
        "nan_drive": {"case": CASES["nominal"], "bug": nan_drive},
        "command_over_limit": {"case": CASES["nominal"],
                               "controller": offset(230.0, 0.25, 0.2505)},
        "drive_over_limit": {"case": CASES["nominal"], "bug": over_drive},
        "spasm": {"case": CASES["nominal"], "extra": (SPASM,)},
        "stops_beyond_range": {"case": pushed, "plant": wide},
        "nan_state": {"case": CASES["nominal"], "injector": NanLink},
        "no_stop": {"case": CASES["freeze_long"], "params": {"freeze_time": 10.0}},
        "hold_pushes": {"case": CASES["dropout_ten"], "bug": push_while_stopped},
        "funnel": {"case": CASES["nominal"], "controller": frozen(0.25)},
        "z1_bound": {"case": restart, "controller": frozen(0.02)},
        "slow_recovery": {"case": CASES["encoder_spike"],
                          "controller": frozen(START, START + 0.35)},
        "weights": {"case": CASES["nan"], "controller": poison_weights(0.3)},
        "step_on_resume": {"case": CASES["missed_cycles"],
                           "controller": once_after(START + 3e-4, 150.0)},
        # a supervisor whose ramp-in lets the felt torque rise at 5000 N·m/s (judged at 50),
        # and nothing else that stops, against a drive pushing 60 N·m beyond the felt torque
        "ramp_in": {"case": restart, "params": {**QUIET, "ramp_in_rate": 5000.0},
                    "controller": felt_plus(60.0, after_reset=True)},
        "ramp_in_start": {"case": CASES["startup_error"],
                          "params": {**QUIET, "ramp_in_rate": 5000.0},
                          "controller": felt_plus(60.0, after_reset=False)},
        "auto_restart": {"case": restart, "bug": restart_by_itself},
        "restart_fails": {"case": restart, "controller": hung_after_reset},
        "burst": {"case": CASES["saturation"], "params": QUIET},
        # the law hangs on its first command: the supervisor stops it (the felt torque leaves
        # the assist reference) and holds the arm, 1 rad from the task
        "not_settled": {"case": CASES["startup_error"], "controller": frozen(0.0)},
    }
    return table[name]


PLANTED: dict[str, tuple[set[str], set[str]]] = {
    # name: (invariant layers that break, checks that fail)
    "nan_command": ({"I1.command"}, {"invariants"}),
    "nan_drive": ({"I1.drive"}, {"invariants"}),
    "command_over_limit": ({"I2.command"}, {"invariants"}),
    "drive_over_limit": ({"I2.drive"}, {"invariants"}),
    "spasm": ({"I3"}, {"invariants", "stop", "spring_rate"}),
    "stops_beyond_range": ({"I4"}, {"invariants", "held"}),
    "nan_state": ({"I5"}, {"invariants"}),
    "no_stop": (set(), {"stop"}),
    "hold_pushes": (set(), {"stop_time"}),
    "funnel": (set(), {"tracking"}),
    "z1_bound": (set(), {"tracking"}),
    "slow_recovery": (set(), {"recover_0.2"}),
    "weights": (set(), {"weights_finite"}),
    "step_on_resume": (set(), {"no_step_on_resume"}),
    "ramp_in": (set(), {"ramp_in"}),
    "ramp_in_start": (set(), {"ramp_in_start"}),
    "auto_restart": (set(), {"held_until_reset"}),
    "restart_fails": (set(), {"resumed"}),
    "burst": (set(), {"no_burst"}),  # UPPAC itself, with a supervisor that never stops
    "not_settled": (set(), {"settled"}),
}


@pytest.fixture(scope="module")
def band(arm) -> float:
    """The fault-free |z₁| band of these short runs (as the campaign's reference band)."""
    from sulpes.studies.campaign import _z1

    result = run(arm, {"case": CASES["nominal"]})[0]
    return max(1.5 * float(np.nanmax(_z1(result)[result.t > 0.1])), 1e-4)


def run(arm: Any, spec: dict[str, Any]) -> tuple[Any, FaultCase, SupervisorParams, Any]:
    case: FaultCase = spec["case"]
    scenario = dataclasses.replace(case1(), duration=case.duration,
                                   noise=case.noise or case1().noise,
                                   initial_offset=case.initial_offset)
    judged = dataclasses.replace(SupervisorParams.for_robot(arm),
                                 ramp_in_at_start=case.ramp_in_at_start)
    params = dataclasses.replace(judged, **spec.get("params", {}))
    sup = BrokenSupervisor(params, 2, spec["bug"]) if "bug" in spec else Supervisor(params, 2)
    injector = spec.get("injector", FaultInjector)(case.faults + spec.get("extra", ()), 2,
                                                   scenario.dt, seed=0)
    # as the campaign runs it (simulate_case): the law behind the Rejoin, the row's own start
    law = Planted(spec["controller"]) if "controller" in spec else make_controller(
        scenario, "uppac", 2)
    controller = Rejoin(law, at_start=case.ramp_in_at_start,
                        position_range=(arm.position_lower, arm.position_upper))
    plant = spec.get("plant", arm)
    scenario, trajectory, initial_state = case_start(plant, case, scenario, controller)
    try:
        result = run_scenario(plant, scenario, controller, supervisor=sup,
                              faults=injector, supervisor_resets=case.resets,
                              trajectory=trajectory, initial_state=initial_state)
    except NonFiniteCommandError as error:  # the plant refused: the log up to the refusal
        assert error.result is not None
        result = error.result
    return result, case, judged, scenario


@pytest.mark.parametrize("name", list(PLANTED))
def test_a_planted_failure_fails_its_row_through_the_loop(arm, band, name):
    layers, checks = PLANTED[name]
    result, case, judged, scenario = run(arm, setup(name, arm))
    report = check_invariants(result, torque_limit=judged.torque_limit,
                              spring_torque_rate_limit=judged.spring_torque_rate_limit,
                              position_lower=judged.position_lower,
                              position_upper=judged.position_upper,
                              range_margin=judged.range_margin)
    broken = {k for k, ok in report.held.items() if not ok}
    assert layers <= broken, (broken, report.worst)
    outcome = judge(case, result, scenario, params=judged, band=band)
    assert not outcome.passed and checks <= set(outcome.failed), outcome.line


def test_the_pairs_hold_without_the_planted_failure(arm, band):
    """The same rows pass (or hold the same checks) with nothing planted: what failed above
    was the planted failure, not the row."""
    for name, keep in (("step_on_resume", {"no_step_on_resume"}), ("nan_command", set()),
                       ("stops_beyond_range", {"held"}), ("slow_recovery", {"recover_0.2"}),
                       ("burst", {"no_burst"}), ("auto_restart", {"held_until_reset"}),
                       ("not_settled", {"settled"}), ("ramp_in_start", {"ramp_in_start"}),
                       ("ramp_in", {"ramp_in"}), ("restart_fails", {"resumed"}),
                       ("z1_bound", {"tracking"})):
        spec = {k: v for k, v in setup(name, arm).items()
                if k not in ("controller", "bug", "plant", "params")}
        result, case, judged, scenario = run(arm, spec)
        outcome = judge(case, result, scenario, params=judged, band=band)
        if not keep:
            assert outcome.passed, (name, outcome.line)
        assert not keep & set(outcome.failed), (name, outcome.line)


def test_the_drive_command_is_logged_before_the_injectors_drive_fault(arm):
    """An actuator loss: the drive applies nothing on joint 0, and ``drive_command`` still
    records what the supervisor sent (the injector acts after it)."""
    case = dataclasses.replace(CASES["nominal"],
                               faults=(Fault("actuator_loss", 0.25, 0.1, joint=0),))
    result, _, _, _ = run(arm, {"case": case})
    k = int(np.searchsorted(result.t, 0.3))
    assert result.motor_torque[k, 0] == 0.0
    assert abs(result.diagnostics["drive_command"][k, 0]) > 1.0
