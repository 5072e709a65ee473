"""The facade exports a run's start and its continuation (``from sulpes import Resume,
PlantSetup``), and a future-work run with a patient who acts goes in chunks: the trainer on the
therapy session's acting patient (voluntary effort, slacking, fatigue), continued from
t_0 = T > 0 through ``run_acting(..., resume=Resume.of(first_chunk))`` with the same trainer and
patient stage, is the run of 2T bit for bit (plant state, logged signals, the trainer's own
record and the patient's true state)."""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np
import pytest

from sulpes.errors import ConfigError
from sulpes.future.setup import (
    CueStage,
    make_trainer,
    need_tables,
    phase_table,
    run_acting,
)
from sulpes.future.studies import SPEED_HISTORY, assist_for, scaled_case2, session_patient
from sulpes.model.patient import intended_torque, patient_stage, schedule_on
from sulpes.sim.resume import Resume
from sulpes.tasks import JointTrajectory, solve_joint_trajectory

T = 0.1
"""One chunk [s]: 1000 plant steps at case 2's 10 kHz."""
SCALE = 2 * T / 25.0
"""Case 2's k_p(t) schedule (and the session's ability) compressed onto the 2T run, so that the
patient's ability and the trainer's estimate move across the chunks' boundary."""
AAN_HISTORY = ("ability", "assist_scale", "error_filtered", "deflection")
"""What the assist-as-needed trainer keeps of each sample: its ability estimate and impedance
scale (updated once a lap), its filtered tracking error and the spring deflection."""
SIGNALS = ("t", "theta_link", "dtheta_link", "theta_motor", "dtheta_motor", "meas_theta_link",
           "theta_d", "motor_torque_cmd", "motor_torque", "patient_torque")


def test_the_facade_exports_resume_and_plant_setup() -> None:
    import sulpes
    from sulpes import PlantSetup, Resume
    from sulpes.sim import resume, setup

    assert Resume is resume.Resume and PlantSetup is setup.PlantSetup
    assert {"Resume", "PlantSetup"} <= set(sulpes.__all__)


def _window(trajectory: JointTrajectory, start: int, stop: int) -> JointTrajectory:
    """Samples ``start`` … ``stop`` − 1 of ``trajectory`` (their times kept)."""
    return dataclasses.replace(trajectory, t=trajectory.t[start:stop],
                               theta=trajectory.theta[start:stop],
                               dtheta=trajectory.dtheta[start:stop],
                               ddtheta=trajectory.ddtheta[start:stop])


@pytest.fixture(scope="module")
def session(arm: Any) -> dict[str, Any]:
    """The compressed case 2 over 2T, its reference and τ_need, the acting session patient and
    the trainer's assistance settings (as ``sulpes study future-work`` computes them)."""
    sc = scaled_case2(SCALE)
    traj = solve_joint_trajectory(arm, sc.task, sc.dt * np.arange(round(sc.duration / sc.dt) + 1))
    need = intended_torque(arm, traj.theta, traj.dtheta, traj.ddtheta)
    model = session_patient(sc)
    return {"scenario": sc, "trajectory": traj, "need": need, "model": model,
            "assist": assist_for(arm, sc, traj, need, model, band=0.02)}


def _trainer_and_stage(arm: Any, s: dict[str, Any], preset: str) -> tuple[Any, Any]:
    """A fresh trainer and its patient stage on the whole 2T reference: the plain acting stage
    for ``uppac_aan``, the stage that follows the warped cue for ``uppac_speed``."""
    sc, traj, model = s["scenario"], s["trajectory"], s["model"]
    if preset == "uppac_aan":
        trainer = make_trainer(preset, sc, arm.nq, assist=s["assist"], history=AAN_HISTORY)
        return trainer, patient_stage(model, arm, traj, sc.dt, need=s["need"])
    table = phase_table(arm, sc.task, 0.5, look_ahead=0.1)
    trainer = make_trainer(preset, sc, arm.nq, assist=s["assist"], table=table,
                           history=SPEED_HISTORY)
    ability = schedule_on(model.voluntary.ability, 0.5 * sc.dt * np.arange(2 * len(traj) - 1))
    return trainer, CueStage(model, sc.dt, trainer, table, need_tables(arm, table), traj,
                             ability)


@pytest.mark.parametrize("preset", ["uppac_aan", "uppac_speed"])
def test_an_acting_patient_run_in_two_chunks_is_one_run(arm: Any, session: dict[str, Any],
                                                        preset: str) -> None:
    sc, traj, model = session["scenario"], session["trajectory"], session["model"]
    single, one_stage = _trainer_and_stage(arm, session, preset)
    one, _ = run_acting(arm, sc, single, traj, model, stage=one_stage)

    trainer, stage = _trainer_and_stage(arm, session, preset)
    chunk = dataclasses.replace(sc, duration=T)
    k = round(T / sc.dt)
    a, _ = run_acting(arm, chunk, trainer, _window(traj, 0, k + 1), model, stage=stage)
    resume = Resume.of(a)
    assert resume.t == pytest.approx(T, abs=1e-12)
    b, two_stage = run_acting(arm, chunk, trainer, _window(traj, k, 2 * k + 1), model,
                              stage=stage, resume=resume)
    assert two_stage is stage

    # measured: every difference is exactly 0 (the same numbers in the same order)
    assert a.t[0] == 0.0 and b.t[0] == pytest.approx(T, abs=1e-12)
    for name in SIGNALS:
        np.testing.assert_array_equal(np.concatenate([getattr(a, name), getattr(b, name)]),
                                      getattr(one, name), err_msg=name)
    for key, value in one.metadata["final_state"].items():
        np.testing.assert_array_equal(b.metadata["final_state"][key], value, err_msg=key)
    long_history = one_stage.history
    for key, value in stage.history.items():
        np.testing.assert_array_equal(value, long_history[key], err_msg=key)
    # the trainer's own record: the chunked trainer went on where it stopped
    chunked, whole = trainer.history, single.history
    assert chunked.keys() == whole.keys() and "error_filtered" in whole
    for key, value in whole.items():
        np.testing.assert_array_equal(chunked[key], value, err_msg=key)
    # the patient's ability moves across the boundary, and so does the trainer's filtered error
    assert np.ptp(long_history["ability"]) > 0.1
    assert np.ptp(whole["error_filtered"][len(a.t) - 5:len(a.t) + 5]) > 0


def test_a_continued_acting_run_needs_its_stage(arm: Any, session: dict[str, Any]) -> None:
    sc, traj, model = session["scenario"], session["trajectory"], session["model"]
    chunk = dataclasses.replace(sc, duration=T)
    k = round(T / sc.dt)
    trainer, stage = _trainer_and_stage(arm, session, "uppac_aan")
    a, _ = run_acting(arm, chunk, trainer, _window(traj, 0, k + 1), model, stage=stage)
    with pytest.raises(ConfigError, match="stage"):
        run_acting(arm, chunk, trainer, _window(traj, k, 2 * k + 1), model,
                   resume=Resume.of(a))
