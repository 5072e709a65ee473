"""Running the fault campaign: one case in the loop, its verdict, the whole table, the searches.

:func:`simulate_case` runs the paper's case 1 with the supervisor, the fault injector and the
case's plant mismatch in the loop; :func:`run_case` judges it
(:func:`sulpes.studies.campaign_judge.judge`) against the controller's fault-free band
(:func:`reference_band`); :func:`run_campaign` does every case × controller.
:func:`critical_duration` searches the longest freeze or dropout the loop rides through, and
:func:`delay_margin` the longest measurement delay that stays stable without a stop.
"""

from __future__ import annotations

import dataclasses
import math
import multiprocessing
import os
from collections.abc import Callable, Generator, Sequence
from concurrent.futures import ProcessPoolExecutor
from typing import TYPE_CHECKING, Any

import numpy as np

from sulpes.model.plant import PlantState, held_start, spring_torques
from sulpes.model.robot import Robot
from sulpes.pools import ignore_sigint, stop
from sulpes.safety.faults import Fault, FaultInjector, perturbed_robot
from sulpes.safety.invariants import check_invariants
from sulpes.safety.rejoin import impedance_gains, rejoin_gap, rejoin_length
from sulpes.safety.supervisor import Rejoin, Supervisor, SupervisorParams
from sulpes.sim.setup import run_reference
from sulpes.studies.campaign_cases import CaseOutcome, FaultCase, H, fault_cases
from sulpes.studies.campaign_judge import judge
from sulpes.studies.metrics import true_motor_error
from sulpes.studies.scenarios import (
    PAPER_CONTROLLERS,
    Scenario,
    case1,
    make_controller,
    run_scenario,
)

if TYPE_CHECKING:
    from sulpes import SimulationResult
    from sulpes.tasks import JointTrajectory

__all__ = ["case_start", "simulate_case", "run_case", "reference_band", "critical_duration",
           "delay_margin", "run_campaign", "run_margins"]


def _scenario(case: FaultCase, base: Scenario) -> Scenario:
    return dataclasses.replace(base, duration=case.duration, noise=case.noise or base.noise,
                               initial_offset=case.initial_offset)


def case_start(robot: Robot, case: FaultCase, scenario: Scenario, law: Rejoin
               ) -> tuple[Scenario, JointTrajectory | None, PlantState | None]:
    """The scenario, joint reference and true start of a run of ``case`` on the plant
    ``robot`` with the controller ``law`` (behind its Rejoin).

    For a row that starts at rest (:attr:`FaultCase.start_at_rest`): the
    :func:`~sulpes.model.plant.held_start` at θ_d(0) + the case's offset, against the weight
    there and the patient's pull at the start, and a run as long as ``law``'s Rejoin takes
    from there (its own gap and length: :func:`~sulpes.safety.rejoin.rejoin_gap`,
    :func:`~sulpes.safety.rejoin.rejoin_length`, with the arm offset by τ_s/K_a as the
    Rejoin measures it, at rest against the moving task), rounded up to 0.1 s, plus the case's
    ``duration``; else the scenario as it is, and (None, None): its own start (SPEC §11's
    droop equilibrium, with the scenario's ε_0)."""
    if not case.start_at_rest:
        return scenario, None, None
    first = run_reference(robot, scenario, duration=scenario.dt).reference(0)
    theta_d = np.asarray(first.theta, dtype=float)
    dtheta_d = np.asarray(first.dtheta, dtype=float)
    theta = theta_d + np.asarray(case.initial_offset, dtype=float)
    still = np.zeros_like(theta)
    start = held_start(robot, theta, scenario.patient.torque(0.0, theta, still, theta_d,
                                                             dtheta_d))
    k_a = impedance_gains(law.inner, robot.nq)[0]
    tau_s = spring_torques(robot.spring_stiffness, robot.spring_damping, start.theta_motor,
                           start.theta_link, start.dtheta_motor, start.dtheta_link)
    relief = np.divide(tau_s, k_a, out=np.zeros_like(tau_s), where=k_a > 0)
    gap = max(float(rejoin_gap(o, r, law.match_time))
              for o, r in zip(theta + relief - theta_d, still - dtheta_d, strict=True))
    length = float(rejoin_length(law.rejoin_time, law.rejoin_speed, gap))
    scenario = dataclasses.replace(scenario,
                                   duration=math.ceil(length * 10.0) / 10.0 + case.duration)
    return scenario, run_reference(robot, scenario), start


def simulate_case(robot: Robot, case: FaultCase, controller: str, *, seed: int = 0,
                  supervisor_params: SupervisorParams | None = None,
                  base: Scenario | None = None) -> tuple[SimulationResult, Supervisor, Scenario]:
    """Run one case with the supervisor and the fault injector in the loop."""
    base = base if base is not None else case1()
    scenario = dataclasses.replace(_scenario(case, base), seed=seed)
    plant_robot = robot if (case.mass_scale, case.stiffness_scale, case.motor_inertia_scale) \
        == (1.0, 1.0, 1.0) else perturbed_robot(robot, mass_scale=case.mass_scale,
                                                stiffness_scale=case.stiffness_scale,
                                                motor_inertia_scale=case.motor_inertia_scale)
    params = supervisor_params or SupervisorParams.for_robot(robot)
    params = dataclasses.replace(params, ramp_in_at_start=case.ramp_in_at_start)
    supervisor = Supervisor(params, robot.nq)
    injector = FaultInjector(case.faults, robot.nq, scenario.dt, seed=seed)
    # The device starts holding the real (possibly mismatched) arm in its droop equilibrium,
    # or at rest where the row says so (case_start); an operator's reset restarts the
    # controller bumplessly (Rejoin).
    law = Rejoin(make_controller(scenario, controller, robot.nq, robot=robot),
                 at_start=case.ramp_in_at_start,
                 position_range=(robot.position_lower, robot.position_upper))
    scenario, trajectory, initial_state = case_start(plant_robot, case, scenario, law)
    result = run_scenario(plant_robot, scenario, law, supervisor=supervisor,
                          faults=injector, supervisor_resets=case.resets,
                          trajectory=trajectory, initial_state=initial_state)
    return result, supervisor, scenario


def run_case(robot: Robot, case: FaultCase, controller: str, band: float, *, seed: int = 0,
             supervisor_params: SupervisorParams | None = None) -> CaseOutcome:
    """Run and judge one case (``band``: the fault-free |z₁| band [rad])."""
    result, supervisor, scenario = simulate_case(robot, case, controller, seed=seed,
                                                 supervisor_params=supervisor_params)
    outcome = judge(case, result, scenario, params=supervisor.params, band=band)
    outcome.controller = controller
    return outcome


def reference_band(robot: Robot, controller: str, seed: int = 0) -> float:
    """1.5 × the fault-free run's largest |z₁| after 0.5 s (at least 1e-4 rad; z₁ of
    :func:`~sulpes.studies.metrics.true_motor_error`)."""
    nominal = fault_cases(start=0.5, after=1.0)[0]
    result, _, _ = simulate_case(robot, nominal, controller, seed=seed)
    z1 = np.abs(true_motor_error(result))[result.t > 0.5]
    return max(1.5 * float(np.nanmax(z1)), 1e-4)


def critical_duration(robot: Robot, kind: str, controller: str = "uppac", *,
                      upper: float = 1.0, seed: int = 0) -> float:
    """The longest ``freeze`` or ``dropout`` of the shoulder motor encoder [s] that the loop
    rides through without a stop or an invariant violation (bisection on whole samples)."""

    def survives(samples: int) -> bool:
        case = FaultCase(f"{kind}_{samples}", kind,
                         (Fault(kind, 1.0, samples * H, "theta_motor", 0),), duration=2.0)
        result, supervisor, _ = simulate_case(robot, case, controller, seed=seed)
        report = check_invariants(result, torque_limit=robot.torque_limit,
                                  spring_torque_rate_limit=supervisor.params
                                  .spring_torque_rate_limit,
                                  position_lower=robot.position_lower,
                                  position_upper=robot.position_upper)
        return report.all_held and not supervisor.stopped and not any(
            e.kind == "stop" for e in supervisor.events)

    low, high = 0, round(upper / H)
    if survives(high):
        return high * H
    while high - low > 1:
        mid = (low + high) // 2
        if survives(mid):
            low = mid
        else:
            high = mid
    return low * H


def delay_margin(robot: Robot, controller: str = "uppac", *,
                 delays: Sequence[float] = (0.5e-3, 1e-3, 2e-3, 5e-3, 1e-2),
                 seed: int = 0) -> tuple[float, dict[float, bool]]:
    """The largest measurement delay [s] (of ``delays``) that runs without a stop, an invariant
    violation or leaving the funnel; and the verdict of each delay."""
    verdicts: dict[float, bool] = {}
    for delay in delays:
        case = FaultCase(f"delay_{delay}", "delay", (Fault("delay", 1.0, 0.0,
                         magnitude=delay),), duration=2.5)
        outcome = run_case(robot, case, controller, band=1.0, seed=seed)
        verdicts[delay] = outcome.passed
    ok = [d for d in delays if verdicts[d] and all(verdicts[e] for e in delays if e < d)]
    return (max(ok) if ok else 0.0), verdicts


def run_campaign(robot: Robot, controllers: Sequence[str] = PAPER_CONTROLLERS, *,
                 cases: Sequence[FaultCase] | None = None, seed: int = 0,
                 progress: Callable[[str], None] | None = None,
                 done: Callable[[CaseOutcome], None] | None = None,
                 workers: int | None = 1) -> list[CaseOutcome]:
    """Every case × controller; ``progress`` is told each row's name as it starts (as the
    table reaches it, with workers), ``done`` each row's outcome as it ends, in the table's
    order.

    ``workers`` > 1 (None: one per core) runs the rows side by side in forked processes (Linux;
    elsewhere one after another).  Every row is seeded on its own, so the outcomes are the
    same however many run at once."""
    names = list(controllers)
    todo = list(cases if cases is not None else fault_cases())
    bands = dict(zip(names, _map(_band_job, [(c, seed) for c in names], robot, workers),
                     strict=True))
    jobs = [(case, controller, bands[controller], seed) for controller in names
            for case in todo]
    outcomes: list[CaseOutcome] = []
    results = _map(_case_job, jobs, robot, workers)
    try:
        for case, controller, _, _ in jobs:
            if progress is not None:
                progress(f"{controller} {case.name}")
            outcomes.append(next(results))
            if done is not None:
                done(outcomes[-1])
    finally:
        results.close()
    return outcomes


def run_margins(robot: Robot, controllers: Sequence[str] = PAPER_CONTROLLERS, *,
                seed: int = 0, done: Callable[[str], None] | None = None,
                workers: int | None = 1) -> dict[str, Any]:
    """Each controller's critical freeze and dropout (:func:`critical_duration`) and delay
    margin (:func:`delay_margin`), as the campaign's report lists them; ``done`` is told each
    search's label as it ends.  ``workers`` as :func:`run_campaign`'s."""
    jobs = [(controller, search, seed) for controller in controllers
            for search in ("critical freeze", "critical dropout", "delay margin")]
    extras: dict[str, Any] = {}
    results = _map(_margin_job, jobs, robot, workers)
    try:
        for (controller, search, _), value in zip(jobs, results, strict=True):
            if search == "delay margin":
                margin, verdicts = value
                extras[f"{controller} delay margin [s]"] = margin
                extras[f"{controller} delays tried"] = {f"{d * 1e3:g} ms": ok
                                                        for d, ok in verdicts.items()}
            else:
                extras[f"{controller} {search} [s]"] = value
            if done is not None:
                done(f"{controller} {search}")
    finally:
        results.close()
    return extras


def _band_job(robot: Robot, job: tuple[str, int]) -> float:
    return reference_band(robot, job[0], job[1])


def _case_job(robot: Robot, job: tuple[FaultCase, str, float, int]) -> CaseOutcome:
    case, controller, band, seed = job
    return run_case(robot, case, controller, band, seed=seed)


def _margin_job(robot: Robot, job: tuple[str, str, int]) -> Any:
    controller, search, seed = job
    if search == "delay margin":
        return delay_margin(robot, controller, seed=seed)
    return critical_duration(robot, search.split()[1], controller, seed=seed)


_SHARED: dict[str, Any] = {}
"""What forked workers inherit (set just before the fork): the robot."""


def _shared_call(call: tuple[Callable[[Robot, Any], Any], Any]) -> Any:
    function, job = call
    return function(_SHARED["robot"], job)


def _map(function: Callable[[Robot, Any], Any], jobs: list[Any], robot: Robot,
         workers: int | None) -> Generator[Any, None, None]:
    """``function(robot, job)`` of every job, in order: in forked workers where ``workers``
    (None: one per core) and the jobs allow more than one and the platform forks, else here.
    A Ctrl-C (or any error) stops the workers at once."""
    count = min(workers if workers is not None else os.cpu_count() or 1, len(jobs))
    if count < 2 or "fork" not in multiprocessing.get_all_start_methods():
        for job in jobs:
            yield function(robot, job)
        return
    _SHARED["robot"] = robot
    pool = ProcessPoolExecutor(max_workers=count, mp_context=multiprocessing.get_context("fork"),
                               initializer=ignore_sigint)
    try:
        yield from pool.map(_shared_call, [(function, job) for job in jobs])
    except BaseException:
        stop(pool)
        raise
    else:
        pool.shutdown()
    finally:
        _SHARED.clear()
