"""Run configs: strict validation, and the bit-for-bit round trip."""

from __future__ import annotations

import numpy as np
import pytest

from sulpes.errors import ConfigError
from sulpes.sim.result import SimulationResult
from sulpes.studies.config import load_config, parse_config, resolved_config, to_toml
from sulpes.studies.runs import execute
from tests.conftest import ROOT

CONFIGS = ROOT / "configs"


@pytest.mark.parametrize(("text", "match"), [
    ("[run]\ncontrolr = 'uppac'\n", r"run.controlr: unknown key"),
    ("[bogus]\nx = 1\n", r"bogus: unknown table or key"),
    ("[task]\nradius = nan\n", r"task.radius: must be finite"),
    ("[task]\nradius = 'big'\n", r"task.radius: must be a number"),
    ("[task]\nradius = 15.0\n", r"task.radius: implausible.*cm"),
    ("[run]\nplant_dt = 0.1\n", r"run.plant_dt: implausible.*milliseconds"),
    ("[run]\ndt = 1e-4\n", r"run.dt: renamed.*Write plant_dt = 0.0001 in \[run\]"),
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


# ----------------------------------------------------------------------------- robots by name
def test_example_robot_data_names_come_from_the_loaders():
    from example_robot_data.robots_loader import ROBOTS

    for name in ("ur5", "panda", "kinova", "iiwa" if "iiwa" in ROBOTS else "ur10"):
        config = parse_config({"robot": {"example_robot_data": name}})
        loader = ROBOTS[name]
        assert config.urdf.name == loader.urdf_filename and config.urdf.is_file()


def test_unknown_robot_name_lists_the_known_ones(tmp_path):
    path = tmp_path / "run.toml"
    path.write_text("[robot]\nexample_robot_data = 'ur6'\n")
    with pytest.raises(ConfigError, match=r"robot.example_robot_data: no such robot") as info:
        load_config(path)
    message = str(info.value)
    assert str(path) in message
    for name in ("ur5", "panda", "kinova", "double_pendulum"):
        assert f" {name}," in message or f" {name}." in message


def test_shipped_config_by_bare_name(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    config = load_config("double_pendulum.toml")
    assert config.source is not None and config.source.parent.name == "configs"
    with pytest.raises(ConfigError, match=r"no shipped config.*double_pendulum.toml"):
        load_config("double_pendulm.toml")


# ----------------------------------------------------------------------------- gains
def _ur5_config(**run):
    return parse_config({"robot": {"example_robot_data": "ur5",
                                   "sea": str(ROOT / "urdf" / "ur5.sea.toml")},
                         "run": {"case": 1, **run},
                         "task": {"center": [0.45, 0.19145, 0.35], "radius": 0.15}})


def test_gains_for_a_new_robot_follow_the_documented_rule():
    from sulpes.studies import gains
    from sulpes.studies.scenarios import case1

    config = _ur5_config()
    robot = config.load_robot()
    sc = config.scenario_for(robot)
    paper = case1()
    q0 = gains.start_posture(robot, config.scenario)
    scaling = gains.joint_inertia_ratio(robot, q0)
    m = np.diag(robot.mass_matrix(q0))
    np.testing.assert_allclose(scaling.ratio, m / scaling.reference_inertia)
    assert scaling.reference_joint == (0, 1) and np.all(scaling.ratio > 5)
    r = scaling.ratio
    np.testing.assert_allclose(sc.admittance.impedance_stiffness, 3000.0 * r)
    np.testing.assert_allclose(sc.admittance.impedance_damping, 300.0 * r)
    np.testing.assert_allclose(sc.patient.stiffness, np.asarray(paper.patient.stiffness) * r)
    np.testing.assert_allclose(sc.pd.stiffness, 400.0 * r)
    # β = 1/(α J_m) is the arm's (1 and 1.25); gains in 1/s, funnel and lens are the paper's.
    for name in ("uppac", "nnsmc", "blftc"):
        alpha = np.asarray(getattr(sc, name).alpha)
        np.testing.assert_allclose(1.0 / (alpha * robot.motor_inertia), [1.0, 1.25])
    assert sc.uppac.c1 == paper.uppac.c1 and sc.uppac.c2 == paper.uppac.c2
    assert sc.uppac.funnel == paper.uppac.funnel and sc.uppac.lens == paper.uppac.lens
    assert sc.nnsmc.r1 == paper.nnsmc.r1 and sc.blftc.k2 == paper.blftc.k2
    np.testing.assert_allclose(sc.admittance.spring_stiffness, robot.spring_stiffness)


def test_given_gains_win_and_paper_mode_keeps_the_paper(arm):
    config = parse_config({"robot": {"example_robot_data": "ur5",
                                     "sea": str(ROOT / "urdf" / "ur5.sea.toml")},
                           "task": {"center": [0.45, 0.19145, 0.35], "radius": 0.15},
                           "admittance": {"impedance_stiffness": [1.0e4, 2.0e4]},
                           "uppac": {"alpha": 0.5}})
    robot = config.load_robot()
    sc = config.scenario_for(robot)
    assert sc.admittance.impedance_stiffness == (1.0e4, 2.0e4) and sc.uppac.alpha == 0.5
    assert sc.admittance.impedance_damping != 300.0  # not given: scaled
    paper = _ur5_config(gains="paper")
    assert paper.scenario_for(robot).admittance.impedance_stiffness == 3000.0
    # The shipped arm keeps the paper's gains under "auto".
    shipped = parse_config({}).scenario_for(arm)
    assert shipped.admittance.impedance_stiffness == 3000.0 and shipped.uppac.alpha == 1.0
    with pytest.raises(ConfigError, match=r"run.gains: must be one of auto, scaled, paper"):
        _ur5_config(gains="tuned")


def test_scaled_gains_for_three_joints_match_the_hand_tuned_wrist():
    # configs/sulpes_arm_3dof.toml was tuned by hand with this rule (wrist ≈ elbow × 0.11).
    config = parse_config({"robot": {"urdf": str(ROOT / "urdf" / "sulpes_arm_3dof.urdf")},
                           "ik": {"posture": [-0.25, 1.35, 0.0]}})
    robot = config.load_robot()
    sc = config.scenario_for(robot)
    hand = load_config(CONFIGS / "sulpes_arm_3dof.toml").scenario
    assert len(sc.patient.stiffness) == 3 and len(sc.uppac.funnel.upper_final) == 3
    assert sc.uppac.funnel.upper_final == hand.uppac.funnel.upper_final
    assert sc.uppac.lens == hand.uppac.lens
    np.testing.assert_allclose(sc.admittance.impedance_stiffness[2],
                               hand.admittance.impedance_stiffness[2], rtol=0.25)
    np.testing.assert_allclose(sc.uppac.alpha[2], hand.uppac.alpha[2], rtol=0.25)


def test_run_folder_records_the_chosen_gains(tmp_path):
    import dataclasses

    import tomllib

    config = _ur5_config()
    config = dataclasses.replace(config, scenario=dataclasses.replace(config.scenario,
                                                                      duration=0.02))
    out = execute(config, tmp_path / "ur5")
    written = tomllib.loads((tmp_path / "ur5" / "config.toml").read_text())
    sc = config.scenario_for(out.robot)
    assert written["admittance"]["impedance_stiffness"] == list(
        sc.admittance.impedance_stiffness)
    assert written["uppac"]["alpha"] == list(sc.uppac.alpha)
    again = load_config(tmp_path / "ur5" / "config.toml")
    assert again.scenario_for(out.robot) == sc
