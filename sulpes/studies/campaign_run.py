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
from collections.abc import Callable, Sequence
from typing import TYPE_CHECKING

import numpy as np

from sulpes.model.robot import Robot
from sulpes.safety.faults import Fault, FaultInjector, perturbed_robot
from sulpes.safety.invariants import check_invariants
from sulpes.safety.supervisor import Rejoin, Supervisor, SupervisorParams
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

__all__ = ["simulate_case", "run_case", "reference_band", "critical_duration", "delay_margin",
           "run_campaign"]


def _scenario(case: FaultCase, base: Scenario) -> Scenario:
    return dataclasses.replace(base, duration=case.duration, noise=case.noise or base.noise,
                               initial_offset=case.initial_offset)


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
    # The device starts holding the real (possibly mismatched) arm in its droop equilibrium;
    # an operator's reset restarts the controller bumplessly (Rejoin).
    law = Rejoin(make_controller(scenario, controller, robot.nq, robot=robot),
                 at_start=case.ramp_in_at_start)
    result = run_scenario(plant_robot, scenario, law, supervisor=supervisor,
                          faults=injector, supervisor_resets=case.resets)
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
                 done: Callable[[CaseOutcome], None] | None = None) -> list[CaseOutcome]:
    """Every case × controller; ``progress`` is told each row's name as it starts, ``done``
    each row's outcome as it ends."""
    outcomes = []
    for controller in controllers:
        band = reference_band(robot, controller, seed)
        for case in cases if cases is not None else fault_cases():
            if progress is not None:
                progress(f"{controller} {case.name}")
            outcomes.append(run_case(robot, case, controller, band, seed=seed))
            if done is not None:
                done(outcomes[-1])
    return outcomes
