"""Run configs: strict validation, and the bit-for-bit round trip."""

from __future__ import annotations

import numpy as np
import pytest

from sulpes.config import load_config, parse_config, resolved_config, to_toml
from sulpes.errors import ConfigError
from sulpes.runs import execute
from sulpes.result import SimulationResult
from tests.conftest import ROOT

CONFIGS = ROOT / "configs"


@pytest.mark.parametrize(("text", "match"), [
    ("[run]\ncontrolr = 'uppac'\n", r"run.controlr: unknown key"),
    ("[bogus]\nx = 1\n", r"bogus: unknown table or key"),
    ("[task]\nradius = nan\n", r"task.radius: must be finite"),
    ("[task]\nradius = 'big'\n", r"task.radius: must be a number"),
    ("[task]\nradius = 15.0\n", r"task.radius: implausible.*cm"),
    ("[run]\ndt = 0.1\n", r"run.dt: implausible.*milliseconds"),
    ("[run]\nseed = 1.5\n", r"run.seed: must be a whole number"),
    ("[run]\ncontroller = 'lqr'\n", r"run.controller: unknown controller"),
    ("[uppac]\nc1 = [100.0, inf]\n", r"uppac.c1\[1\]: must be finite"),
    ("[uppac.lens]\nshape = 'C'\n", r"uppac.lens.shape: must be one of A, B"),
    ("[uppac]\nyoung_terms = 1\n", r"uppac.young_terms: must be true or false"),
    ("[uppac]\nouter = {}\n", r"uppac.outer: not settable here"),
    ("[patient]\nactivity = 1.5\n", r"patient.activity.*\[0, 1\]"),
    ("[noise]\nangle_std = 2.0\n", r"noise.angle_std: implausible.*degrees"),
    ("[robot]\nurdf = 'missing.urdf'\n", r"robot.urdf: no such file"),
    ("[run]\nduration = -1.0\n", r"run.duration: implausible"),
])
def test_bad_config_names_the_key(tmp_path, text, match):
    path = tmp_path / "run.toml"
    path.write_text(text)
    with pytest.raises(ConfigError, match=match) as info:
        load_config(path)
    assert str(path) in str(info.value)


def test_not_toml_is_an_error(tmp_path):
    path = tmp_path / "run.toml"
    path.write_text("[run\n")
    with pytest.raises(ConfigError, match="not valid TOML"):
        load_config(path)


def test_config_overrides_the_case():
    config = parse_config({"run": {"case": 2, "controller": "blftc", "duration": 3.0},
                           "uppac": {"c2": 700.0, "funnel": {"lower_rate": 3.0}},
                           "patient": {"activity": 0.3, "tremor": False}})
    sc = config.scenario
    assert config.controller == "blftc" and sc.duration == 3.0 and sc.case == 2
    assert sc.uppac.c2 == 700.0 and sc.uppac.funnel.lower_rate == 3.0
    assert sc.noise is not None  # case 2's noise is kept
    assert sc.patient.activity(10.0) == 0.3 and sc.patient.tremor is None


def test_resolved_config_parses_back_to_the_same_scenario(arm):
    config = load_config(CONFIGS / "sulpes_arm_3dof.toml")
    robot = config.load_robot()
    text = to_toml(resolved_config(config, robot))
    import tomllib

    again = parse_config(tomllib.loads(text))
    assert again.scenario_for(robot) == config.scenario_for(robot)
    assert again.posture == config.posture and again.controller == config.controller


def test_rerunning_the_written_config_is_bit_identical(tmp_path):
    config = load_config(CONFIGS / "double_pendulum.toml")
    import dataclasses

    config = dataclasses.replace(config, scenario=dataclasses.replace(config.scenario,
                                                                      duration=0.05))
    first = execute(config, tmp_path / "a")
    second = execute(load_config(tmp_path / "a" / "config.toml"), tmp_path / "b")
    a = SimulationResult.load(first.folder / "result.npz")
    b = SimulationResult.load(second.folder / "result.npz")
    for name in ("theta_link", "theta_motor", "motor_torque", "assist_torque_ref", "p_endpoint"):
        assert np.array_equal(getattr(a, name), getattr(b, name)), name
    assert (tmp_path / "a" / "config.toml").read_text() == \
        (tmp_path / "b" / "config.toml").read_text()
