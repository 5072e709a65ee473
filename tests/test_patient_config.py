"""An acting patient chosen in a run config's [patient] table (docs/patients.md) runs through
`sulpes run`, and its config.toml reproduces the run bit for bit."""

from __future__ import annotations

import numpy as np
import pytest

from sulpes.commands.cli import main
from sulpes.errors import ConfigError
from sulpes.sim.result import SimulationResult
from sulpes.studies.config import parse_config


def _write(path, body: str):
    path.write_text("[run]\ncase = 1\nduration = 0.3\n" + body)
    return path


def test_a_voluntary_slacking_patient_carries_part_of_the_arm(tmp_path):
    config = _write(tmp_path / "acting.toml",
                    "[patient.voluntary]\nability = 0.8\n[patient.slacking]\ntime_constant = 5.0\n")
    assert main(["run", "--config", str(config), "--out", str(tmp_path / "a"), "--quiet"]) == 0
    assert main(["run", "--duration", "0.3", "--out", str(tmp_path / "p"), "--quiet"]) == 0
    acting = SimulationResult.load(tmp_path / "a" / "result.npz")
    paper = SimulationResult.load(tmp_path / "p" / "result.npz")
    # the patient carries part of the arm, so the robot's motor torque falls
    assert np.abs(acting.motor_torque).mean() < 0.8 * np.abs(paper.motor_torque).mean()
    written = (tmp_path / "a" / "config.toml").read_text()
    assert "[patient.voluntary]" in written and "[patient.slacking]" in written
    assert main(["run", "--config", str(tmp_path / "a" / "config.toml"), "--out",
                 str(tmp_path / "again"), "--quiet"]) == 0
    again = SimulationResult.load(tmp_path / "again" / "result.npz")
    for key in ("theta_link", "motor_torque", "spring_torque"):
        assert np.array_equal(getattr(acting, key), getattr(again, key)), key


def test_ability_zero_is_the_papers_patient():
    model = parse_config({"patient": {"voluntary": {"ability": 0.0}}}).scenario.patient_model
    assert model is not None and model.voluntary is not None


def test_the_default_patient_has_no_model():
    assert parse_config({"run": {"case": 2}}).scenario.patient_model is None


@pytest.mark.parametrize(("table", "key"), [
    ({"voluntary": {"abilty": 0.5}}, "patient.voluntary.abilty"),
    ({"voluntary": {"ability": 1.5}}, "patient.voluntary.ability"),
    ({"slacking": {"time_constant": 5.0}}, "patient.slacking"),   # slacking needs voluntary
    ({"volunteer": True}, "patient.volunteer"),
])
def test_bad_patient_tables_name_their_key(table, key):
    with pytest.raises(ConfigError, match=key.replace(".", r"\.")):
        parse_config({"patient": table})
