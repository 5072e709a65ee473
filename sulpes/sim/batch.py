"""Batched studies: many runs of one robot advanced together, in lockstep, by the one loop.

Controllers are per joint, so R runs of an n-joint arm are R·n independent joints: the compiled
laws step all of them in one call (:func:`sulpes.sim.loop.stack_kernel_args`), the plant's RK4
bookkeeping works on R·n columns, and the compiled ABA (:mod:`sulpes.model.dynamics`) takes the
link dynamics of each run in turn, in the same compiled call.  A batched run gives the numbers
of the same run alone (``tests/test_batch.py``).  (``pinocchio.abaInParallel`` on a
``ModelPool``, the batch path before the compiled ABA, is gone: a batch and a run alone take
one path, ``benchmarks/bench.py`` (c) gives its figures.)

Runs can share a batch when they share the robot (the plant's model, so no mass mismatch
between them), the time grid (plant step, control period, delay, duration, log decimation) and
the controller class (its RBF layout included), and need no supervisor, fault injector or
observer.  They may differ in gains, task, patient, noise, seed and start.
:func:`batch_key` says which runs may go together; :func:`sulpes.sweep` sends the rest to its
process pool.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

from sulpes.controllers.base import SCRATCH, Controller, KernelController
from sulpes.errors import ConfigError
from sulpes.model.plant import PlantState, SensorNoise
from sulpes.model.robot import Robot
from sulpes.sim.loop_advance import advance
from sulpes.sim.loop_result import assemble
from sulpes.sim.loop_setup import Run, Timing, prepare_run
from sulpes.sim.result import SimulationResult
from sulpes.tasks import JointTrajectory

__all__ = ["BatchRun", "batch_key", "simulate_batch"]


@dataclass(frozen=True)
class BatchRun:
    """One run of a batch: its controller and whatever differs from the other runs."""

    controller: Controller
    task: Any = None
    patient: Any = None
    initial_state: PlantState | None = None
    noise: SensorNoise | None = None
    seed: int = 0
    trajectory: JointTrajectory | None = None
    metadata: dict[str, Any] | None = None


def batch_key(robot: Robot, controller: Controller, timing: Timing) -> tuple[Any, ...] | None:
    """A key equal for runs that can share a batch, or ``None`` for a run that cannot (a plain
    Python controller, or a compiled one that is not :attr:`~sulpes.controllers.
    KernelController.batchable`)."""
    if not isinstance(controller, KernelController) or not controller.batchable:
        return None
    pairs = zip(controller.kernel_args, controller.joint_axes, strict=True)
    shared = tuple(arg.tobytes() if axis is None else arg.shape for arg, axis in pairs
                   if axis is None or axis == SCRATCH)
    return (id(robot), type(controller), shared, timing)


def simulate_batch(robot: Robot, runs: Sequence[BatchRun], *, duration: float = 20.0,
                   plant_dt: float = 1e-4, control_period: float | None = None,
                   measurement_delay: float = 0.0, log_every: int = 1
                   ) -> list[SimulationResult]:
    """Simulate ``runs`` together, one result per run, in order.

    Args:
        robot: The plant's robot, shared by every run.
        runs: The runs; their controllers must be compiled (``KernelController``) and of one
            class.  Each controller is reset first; the batch steps copies of their state.
        duration, plant_dt, control_period, measurement_delay, log_every: The shared grid, as
            in :func:`sulpes.simulate`.

    Raises:
        ConfigError: No runs, a plain controller, mixed controller classes, or differing
            shared controller arguments.
        TimeStepError, WorkspaceError: As :func:`sulpes.simulate`.
    """
    if not runs:
        raise ConfigError("runs", [], "a batch needs at least one run")
    for spec in runs:
        if not isinstance(spec.controller, KernelController):
            raise ConfigError("controller", spec.controller.name,
                              "a batch needs compiled controllers (KernelController); run "
                              "plain Python controllers with sulpes.simulate")
    timing = Timing.of(duration, plant_dt, control_period, measurement_delay, log_every)
    prepared: list[Run] = [
        prepare_run(robot, r.controller, timing, task=r.task, patient=r.patient,
                    initial_state=r.initial_state, noise=r.noise, seed=r.seed,
                    trajectory=r.trajectory, metadata=r.metadata) for r in runs]
    logs = advance(robot, prepared, timing)
    results = []
    for index, run in enumerate(prepared):
        result = assemble(robot, run, timing, logs, index)
        result.metadata["batch"] = {"runs": len(prepared), "index": index}
        results.append(result)
    return results
