"""The compiled trainer (``uppac_kf``, ``uppac_hw`` as one kernel) computes what the Python
trainer computes for the same parameters, to the last bit, through ``simulate``: with noise,
a measurement delay, a delay that sets in (the sample's own age), missed cycles and a restart."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

import sulpes.future  # noqa: F401  (registers the trainers)
from sulpes.controllers import CompiledTrainer, Trainer, build_trainer
from sulpes.controllers.trainer_stages import TRAINER_GAINS, PeriodError
from sulpes.errors import ConfigError
from sulpes.future.setup import make_trainer
from sulpes.safety import Fault, FaultInjector, Rejoin, Supervisor, SupervisorParams
from sulpes.sim.batch import batch_key
from sulpes.studies.scenarios import make_controller, run_scenario, scenario

DURATION = 0.6


def _timing(case: int, period: float, delay: float):
    return dataclasses.replace(scenario(case, duration=DURATION), control_period=period,
                               measurement_delay=delay)


def _logs(result) -> dict[str, np.ndarray]:
    out = {"motor_torque_cmd": result.motor_torque_cmd, "theta_link": result.theta_link,
           "theta_motor": result.theta_motor, "meas_theta_link": result.meas_theta_link}
    out.update({f"diagnostics/{k}": v for k, v in result.diagnostics.items()
                if isinstance(v, np.ndarray)})
    return out


def _both(arm, preset: str, sc, *, wrap=None, **safety):
    """The same preset run as the Python trainer and as the compiled one."""
    compiled = make_controller(sc, preset, arm.nq, robot=arm)
    assert isinstance(compiled, CompiledTrainer)
    python = Trainer(compiled.params, arm.nq)
    runs = []
    for law in (python, compiled):
        kwargs = {k: (v() if callable(v) else v) for k, v in safety.items()}
        runs.append(run_scenario(arm, sc, law if wrap is None else wrap(law), **kwargs))
    return runs


def _assert_same(a, b, *, ran=None) -> None:
    la, lb = _logs(a), _logs(b)
    assert la.keys() == lb.keys()
    for key in la:
        x, y = la[key], lb[key]
        if key.startswith("diagnostics/") and ran is not None and x.shape[:1] == ran.shape:
            # A controller that was not called: a plain one logs NaN, a compiled one its rows.
            x, y = x[ran], y[ran]
        np.testing.assert_array_equal(x, y, err_msg=key)


@pytest.mark.parametrize(("preset", "case", "period", "delay"), [
    ("uppac_hw", 2, 1e-3, 1e-3),   # case 2's noise, one period of delay
    ("uppac_hw", 1, 2e-3, 2e-3),
    ("uppac_hw", 1, 1e-3, 0.0),
    ("uppac_kf", 2, 1e-4, 0.0),
])
def test_the_compiled_trainer_is_the_python_trainer(arm, preset, case, period, delay):
    python, compiled = _both(arm, preset, _timing(case, period, delay))
    assert python.metadata["cycle"] == "python" and compiled.metadata["cycle"] == "kernel"
    _assert_same(python, compiled)
    assert np.isfinite(compiled.motor_torque_cmd).all()


def test_the_same_under_faults_and_a_restart(arm):
    # A delay that sets in (each sample says its age), missed cycles (dt spans periods, the
    # predictor's history is held), a spike, a dropout that stops, an operator's restart.
    sc = _timing(1, 1e-3, 0.0)
    faults = (Fault("delay", 0.1, 0.0, "theta_motor", 0, 2e-3),
              Fault("missed_cycles", 0.2, 5e-3), Fault("spike", 0.25, 0.0, "theta_link", 1, 0.05),
              Fault("dropout", 0.3, 2e-3, "theta_motor", 0))
    python, compiled = _both(
        arm, "uppac_hw", sc, wrap=Rejoin,
        supervisor=lambda: Supervisor(SupervisorParams.for_robot(arm), arm.nq),
        faults=lambda: FaultInjector(faults, arm.nq, sc.dt, seed=4), supervisor_resets=(0.45,))
    assert compiled.metadata["cycle"] == "compiled"
    ran = python.diagnostics["controller_ran"] == 1.0
    assert (~ran).sum() >= 5  # the missed cycles happened
    _assert_same(python, compiled, ran=ran)


def test_a_changed_stage_shows_in_the_comparison(arm):
    # The comparison can fail: the compiled trainer with another filter bandwidth.
    sc = _timing(2, 1e-3, 1e-3)
    compiled = make_controller(sc, "uppac_hw", arm.nq, robot=arm)
    python = Trainer(compiled.params, arm.nq)
    compiled.kernel_args[0][TRAINER_GAINS.row("bandwidth")] *= 1.01
    a, b = (run_scenario(arm, sc, law) for law in (python, compiled))
    assert not np.array_equal(a.motor_torque_cmd, b.motor_torque_cmd)


def test_a_delay_off_the_period_is_refused(arm):
    sc = _timing(1, 1e-3, 1.5e-3)
    with pytest.raises(ConfigError, match=r"predictor.delay: must be a whole number \(<= 64\) "
                       r"of control periods \(0.001 s\)"):
        make_trainer("uppac_hw", sc, arm.nq, robot=arm, delay=1.5e-3)
    # built for another period: the compiled stage refuses it at the first sample
    law = make_trainer("uppac_hw", _timing(1, 5e-4, 0.0), arm.nq, robot=arm, delay=1.5e-3)
    with pytest.raises(PeriodError, match="predictor.delay: must be a whole number"):
        run_scenario(arm, dataclasses.replace(sc, measurement_delay=0.0), law)
    assert issubclass(PeriodError, ConfigError)


def test_a_sample_taken_now_is_a_sample_that_does_not_say(arm):
    # sample_time == t reads as "no sample time" on both paths (the I/O array cannot tell
    # the two apart): the predictor uses its configured delay, not an age of zero
    import math

    from sulpes.signals import Measurement, Reference

    sc = _timing(1, 1e-3, 2e-3)
    compiled = make_controller(sc, "uppac_hw", arm.nq, robot=arm)
    python = Trainer(compiled.params, arm.nq)
    n = arm.nq
    outs = []
    for law in (python, compiled):
        commands = []
        for k in range(6):
            t = k * 1e-3
            m = Measurement(t=t, theta_motor=np.full(n, 0.2 + 1e-3 * k), dtheta_motor=np.ones(n),
                            theta_link=np.full(n, 0.2 + 1e-3 * k), dtheta_link=np.ones(n),
                            spring_torque=np.zeros(n), applied_torque=np.full(n, 1.0),
                            sample_time=t)
            r = Reference(t, np.full(n, 0.2 + 1e-3 * k), np.ones(n), np.zeros(n))
            commands.append(law.step(m, r, 1e-3).motor_torque)
        outs.append(np.array(commands))
    np.testing.assert_array_equal(outs[0], outs[1])
    assert np.isfinite(outs[0]).all() and not math.isnan(outs[0][0, 0])


def test_which_trainer_a_preset_builds(arm):
    sc = _timing(1, 1e-3, 0.0)
    assert isinstance(make_trainer("uppac_kf", sc, arm.nq), CompiledTrainer)
    assert isinstance(make_trainer("uppac_hw", sc, arm.nq, robot=arm), CompiledTrainer)
    assert type(make_trainer("uppac_aan", sc, arm.nq)) is Trainer
    kept = make_trainer("uppac_hw", sc, arm.nq, robot=arm, history=("z1",))
    assert type(kept) is Trainer and kept.history == {}
    assert type(build_trainer(kept.params, arm.nq)) is Trainer
    with pytest.raises(ConfigError, match="trainer.history"):
        CompiledTrainer(kept.params, arm.nq)


def test_compiled_trainer_runs_do_not_share_a_batch(arm):
    sc = _timing(1, 1e-3, 0.0)
    assert batch_key(arm, make_trainer("uppac_hw", sc, arm.nq, robot=arm), None) is None


def test_actuation_delay_keeps_the_class(arm):
    law = make_trainer("uppac_hw", _timing(1, 2e-3, 2e-3), arm.nq, robot=arm, delay=2e-3)
    moved = law.with_actuation_delay()
    assert isinstance(moved, CompiledTrainer)
    assert moved.params.predictor.feedback_delay == pytest.approx(2e-3)
