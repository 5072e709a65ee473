"""The cycle's stages compiled (``sulpes.sim.staged``) against the Python cycle, sample for
sample: the same logs bit for bit and the same events, for every fault kind, with and without a
supervisor, through an operator's restart with the rejoin, across the injector's blocks of
random draws, and at the guard."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from sulpes.controllers.uppac import Uppac
from sulpes.errors import ConfigError
from sulpes.model.plant import NonFiniteCommandError
from sulpes.safety import Fault, FaultInjector, Operator, Rejoin, Supervisor, SupervisorParams
from sulpes.safety.faults import FAULT_KINDS
from sulpes.sim.result import SimulationResult
from sulpes.studies.scenarios import case1, make_controller, plant_times, run_scenario
from sulpes.tasks import solve_joint_trajectory

DURATION = 0.5


@pytest.fixture(scope="module")
def reference(arm):
    scenario = case1(duration=DURATION)
    return scenario, solve_joint_trajectory(arm, scenario.task, plant_times(scenario))


def _fault(kind: str) -> Fault:
    magnitude = {"spike": 0.05, "spike_train": 0.02, "bias": 0.01, "drift": 0.05, "noise": 0.002,
                 "delay": 1e-3, "partial_torque": 0.5, "link_torque": 3.0,
                 "resist": 200.0}.get(kind, 0.0)
    duration = 0.0 if kind in ("spike", "delay") else 0.05
    return Fault(kind, 0.2, duration, "theta_motor", 0, magnitude,
                 probability=0.3, value=float("nan"))


def _run(monkeypatch, cycle: str, arm, reference, faults, *, supervisor: bool = True,
         resets=(), controller: str = "uppac", seed: int = 3, operator: float | None = None):
    monkeypatch.setenv("SULPES_CYCLE", cycle)
    scenario, trajectory = reference
    sup = Supervisor(SupervisorParams.for_robot(arm), arm.nq) if supervisor else None
    injector = FaultInjector(faults, arm.nq, scenario.dt, seed=seed) if faults else None
    law = Rejoin(make_controller(scenario, controller, arm.nq, robot=arm))
    if operator is not None:
        sup = Operator(sup, law, operator)
    result = run_scenario(arm, scenario, law, trajectory=trajectory, supervisor=sup,
                          faults=injector, supervisor_resets=resets)
    return result, sup, injector


def _arrays(result: SimulationResult) -> dict[str, np.ndarray]:
    out = {}
    for f in dataclasses.fields(result):
        value = getattr(result, f.name)
        if isinstance(value, np.ndarray):
            out[f.name] = value
        elif isinstance(value, dict):
            out.update({f"{f.name}.{k}": v for k, v in value.items()
                        if isinstance(v, np.ndarray)})
    return out


def _same(a, b) -> None:
    (ra, sa, fa), (rb, sb, fb) = a, b
    assert ra.metadata["cycle"] == "compiled" and rb.metadata["cycle"] == "python"
    xa, xb = _arrays(ra), _arrays(rb)
    assert xa.keys() == xb.keys()
    for key in xa:
        assert np.array_equal(xa[key], xb[key], equal_nan=True), key
    if sa is not None:
        sa, sb = getattr(sa, "supervisor", sa), getattr(sb, "supervisor", sb)
        ea = [(e.t, e.kind, e.joint, e.reason) for e in sa.events]
        eb = [(e.t, e.kind, e.joint, e.reason) for e in sb.events]
        assert ea == eb
        assert sa.state == sb.state
    if fa is not None:
        assert fa.acted == fb.acted


@pytest.mark.parametrize("kind", list(FAULT_KINDS))
def test_every_fault_kind_runs_the_same_compiled_and_in_python(monkeypatch, arm, reference,
                                                               kind):
    faults = (_fault(kind),)
    compiled = _run(monkeypatch, "compiled", arm, reference, faults)
    python = _run(monkeypatch, "python", arm, reference, faults)
    _same(compiled, python)
    assert compiled[2].acted, f"the {kind} fault never acted"


def test_a_restart_with_the_rejoin_and_many_draws_run_the_same(monkeypatch, arm, reference):
    # a dropout stops the run; the operator resets at 0.35 s and the rejoin takes over; a
    # spike train draws past the injector's first block of random numbers
    faults = (Fault("dropout", 0.1, 2e-3, "theta_motor", 0),
              Fault("spike_train", 0.0, 0.0, "dtheta_link", 1, 1e-4, probability=0.4),
              Fault("noise", 0.0, 0.0, "spring_torque", 1, 1e-4))
    compiled = _run(monkeypatch, "compiled", arm, reference, faults, resets=(0.35,))
    python = _run(monkeypatch, "python", arm, reference, faults, resets=(0.35,))
    _same(compiled, python)
    kinds = [e.kind for e in compiled[1].events]
    assert "stop" in kinds and "reset" in kinds
    assert compiled[2].acted[1][2] == round(DURATION / 1e-4)   # every sample, > 4096 draws


def test_an_operator_restarts_at_the_same_sample(monkeypatch, arm, reference):
    # a dropout stops the run; the operator resets 50 ms after the stop has come to rest
    faults = (Fault("dropout", 0.1, 2e-3, "theta_motor", 0),)
    compiled = _run(monkeypatch, "compiled", arm, reference, faults, operator=0.05)
    python = _run(monkeypatch, "python", arm, reference, faults, operator=0.05)
    _same(compiled, python)
    rest = next(e.t for e in compiled[1].events if e.kind == "stopped")
    assert compiled[1].resets == python[1].resets
    assert compiled[1].resets[0] == pytest.approx(rest + 0.05, abs=1e-4)
    assert [e.t for e in compiled[1].events if e.kind == "reset"] == compiled[1].resets


@pytest.mark.parametrize("controller", ["nnsmc", "blftc"])
def test_the_other_paper_controllers_run_the_same(monkeypatch, arm, reference, controller):
    faults = (Fault("missed_cycles", 0.2, 2e-3), Fault("bias", 0.3, 0.0, "theta_link", 1, 0.01))
    compiled = _run(monkeypatch, "compiled", arm, reference, faults, controller=controller)
    python = _run(monkeypatch, "python", arm, reference, faults, controller=controller)
    _same(compiled, python)


def test_faults_without_a_supervisor_and_a_supervisor_without_faults(monkeypatch, arm,
                                                                   reference):
    faults = (Fault("missed_cycles", 0.2, 1e-3), Fault("partial_torque", 0.25, 0.05,
                                                       magnitude=0.5))
    _same(_run(monkeypatch, "compiled", arm, reference, faults, supervisor=False),
          _run(monkeypatch, "python", arm, reference, faults, supervisor=False))
    _same(_run(monkeypatch, "compiled", arm, reference, ()),
          _run(monkeypatch, "python", arm, reference, ()))


def test_the_guard_ends_both_at_the_same_sample_with_the_same_log(monkeypatch, arm, reference):
    # no supervisor: a NaN encoder makes the law's command NaN, and the guard refuses it
    faults = (Fault("nonfinite", 0.2, 0.01, "theta_motor", 0, value=float("nan")),)
    errors = []
    for cycle in ("compiled", "python"):
        with pytest.raises(NonFiniteCommandError) as caught:
            _run(monkeypatch, cycle, arm, reference, faults, supervisor=False)
        errors.append(caught.value)
    a, b = errors
    assert str(a) == str(b)
    assert np.array_equal(a.logs.log, b.logs.log, equal_nan=True)
    assert a.logs.cycle == "compiled" and b.logs.cycle == "python"


def test_a_supervisor_of_its_own_runs_the_python_cycle(monkeypatch, arm, reference):
    class Loud(Supervisor):
        calls = 0

        def check(self, m, dt):
            Loud.calls += 1
            return super().check(m, dt)

    monkeypatch.setenv("SULPES_CYCLE", "compiled")
    scenario, trajectory = reference
    law = make_controller(scenario, "uppac", arm.nq, robot=arm)
    result = run_scenario(arm, scenario, law, trajectory=trajectory,
                          supervisor=Loud(SupervisorParams.for_robot(arm), arm.nq))
    assert result.metadata["cycle"] == "python"
    assert Loud.calls == round(DURATION / scenario.dt)


def test_an_unknown_cycle_choice_is_refused(monkeypatch, arm, reference):
    with pytest.raises(ConfigError, match="SULPES_CYCLE"):
        _run(monkeypatch, "fast", arm, reference, (_fault("bias"),))


def test_an_injector_with_more_spike_trains_than_a_block_of_draws_runs(monkeypatch, arm):
    # 2,049 spike trains may take 4,098 draws in one sample: the block holds that many
    scenario = case1(duration=0.02)
    trajectory = solve_joint_trajectory(arm, scenario.task, plant_times(scenario))
    faults = [Fault("spike_train", 0.005, 0.01, "theta_motor", 0, 1e-6, probability=0.5)
              for _ in range(2049)]
    results = []
    for cycle in ("compiled", "python"):
        monkeypatch.setenv("SULPES_CYCLE", cycle)
        injector = FaultInjector(faults, arm.nq, scenario.dt, seed=1)
        results.append(run_scenario(arm, scenario, make_controller(scenario, "uppac", arm.nq),
                                    trajectory=trajectory, faults=injector))
    assert results[0].metadata["cycle"] == "compiled"
    assert np.array_equal(results[0].meas_theta_motor, results[1].meas_theta_motor)


class _Rebinding(Uppac):
    """A controller whose reset gives it new arrays rather than clearing its own."""

    def reset(self) -> None:
        self.memory = np.zeros_like(self.memory)
        self.weights = np.zeros_like(self.weights)
        self.kernel_args = (self.gains, self.memory, self.weights, *self.kernel_args[3:])


def test_a_restart_runs_on_the_arrays_the_controller_has_after_its_reset(monkeypatch, arm,
                                                                         reference):
    scenario, trajectory = reference
    faults = (Fault("dropout", 0.1, 2e-3, "theta_motor", 0),)
    runs = []
    for cycle in ("compiled", "python"):
        monkeypatch.setenv("SULPES_CYCLE", cycle)
        law = Rejoin(_Rebinding(scenario.uppac, arm.nq))
        operator = Operator(Supervisor(SupervisorParams.for_robot(arm), arm.nq), law, 0.02)
        runs.append((run_scenario(arm, scenario, law, trajectory=trajectory,
                                  supervisor=operator,
                                  faults=FaultInjector(faults, arm.nq, scenario.dt)),
                     operator, None))
    _same(*runs)
    assert runs[0][1].resets


def test_the_guard_keeps_the_log_up_to_a_refused_sample_that_is_not_logged(monkeypatch, arm,
                                                                           reference):
    scenario, trajectory = reference
    faults = (Fault("nonfinite", 0.2003, 0.01, "theta_motor", 0, value=float("nan")),)
    for cycle in ("compiled", "python"):
        monkeypatch.setenv("SULPES_CYCLE", cycle)
        with pytest.raises(NonFiniteCommandError) as caught:
            run_scenario(arm, scenario, make_controller(scenario, "uppac", arm.nq),
                         trajectory=trajectory, log_every=7,
                         faults=FaultInjector(faults, arm.nq, scenario.dt))
        refused = round(float(str(caught.value).split("t = ")[1].split(" s")[0]) / 1e-4)
        assert refused % 7 != 0   # not a logged sample
        logs = caught.value.logs
        assert logs.log.shape[1] == -(-refused // 7)   # every row logged before it
        assert np.isfinite(logs.log[0]).all()
