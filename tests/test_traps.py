"""The first hour's traps (issue 21, item 7): shipped names, complete "known keys" lists,
messages that say where a path was looked for, "did you mean" hints, uppac_speed as a
controller, end-point metrics with every component named, one-line warnings, and reach errors
that state one consistent range."""

from __future__ import annotations

import json
import re
import shutil
import warnings
from pathlib import Path

import numpy as np
import pytest

from sulpes.errors import (
    ConfigError,
    FrameNotFoundError,
    JointNotFoundError,
    UrdfParseError,
    UrdfWarning,
    WorkspaceError,
    did_you_mean,
    format_warning,
    plain_warnings,
)
from sulpes.model.resources import (
    resolve_config,
    resolve_sea,
    resolve_urdf,
    shipped_config,
    shipped_names,
    shipped_urdf,
)
from sulpes.model.robot import load_robot
from sulpes.studies.config import load_config, parse_config

ROOT = Path(__file__).resolve().parents[1]


# ------------------------------------------------------------------ 1. shipped names, any folder
@pytest.mark.parametrize("name", ["urdf/sulpes_arm.urdf", "sulpes_arm.urdf", "sulpes_arm"])
def test_load_robot_takes_a_shipped_name_from_any_folder(name, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    robot = load_robot(name)
    assert robot.path == shipped_urdf("sulpes_arm.urdf") and robot.nq == 2


def test_an_existing_path_wins_over_the_shipped_name(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "urdf").mkdir()
    local = tmp_path / "urdf" / "sulpes_arm.urdf"
    shutil.copy(shipped_urdf("sulpes_arm_3dof.urdf"), local)  # a different robot, same name
    assert load_robot("urdf/sulpes_arm.urdf").nq == 3
    assert resolve_urdf("urdf/sulpes_arm.urdf") == local.resolve()


def test_a_missing_absolute_path_is_not_replaced_by_a_shipped_robot(tmp_path):
    with pytest.raises(UrdfParseError, match="Shipped robots.*sulpes_arm.urdf"):
        load_robot(tmp_path / "sulpes_arm.urdf")
    with pytest.raises(ConfigError, match="no such file"):
        resolve_urdf(tmp_path / "sulpes_arm.urdf")


@pytest.mark.parametrize("name", ["configs/ur5.toml", "ur5.toml", "ur5"])
def test_load_config_takes_a_shipped_name_from_any_folder(name, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    config = load_config(name)
    assert config.source == shipped_config("ur5.toml")
    assert resolve_config(name) == shipped_config("ur5.toml")


def test_shipped_sidecars_and_robots_in_a_users_config(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert resolve_sea("panda.sea.toml") == shipped_urdf("panda.sea.toml")
    path = tmp_path / "mine.toml"
    path.write_text('[robot]\nurdf = "sulpes_arm_3dof.urdf"\n')
    assert load_config(path).urdf == shipped_urdf("sulpes_arm_3dof.urdf")


def test_the_resolver_error_lists_the_shipped_names_and_the_nearest(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    with pytest.raises(ConfigError) as info:
        resolve_urdf("sulpes_arn")
    message = str(info.value)
    assert "Did you mean 'sulpes_arm.urdf'?" in message
    for name in shipped_names("urdf"):
        assert name in message
    with pytest.raises(ConfigError) as info:
        resolve_config("configs/u5.toml")
    assert "Did you mean 'ur5.toml'?" in str(info.value)
    assert all(name in str(info.value) for name in shipped_names("config"))
    assert "sweep_gains.toml" not in shipped_names("config")  # a sweep file is no run config


# ------------------------------------------------------------------ 2. complete "known keys"
def _known(message: str) -> set[str]:
    listed = re.search(r"Known keys of \[[^\]]+\][^:]*: ([^.]+)\.", message)
    assert listed, message
    return {k.strip() for k in listed.group(1).split(",")}


def test_task_known_keys_include_kind_and_normal():
    with pytest.raises(ConfigError) as info:
        parse_config({"task": {"radus": 0.1}})
    known = _known(str(info.value))
    assert {"kind", "normal", "radius", "center", "axis_u", "axis_v"} <= known
    # and every listed key is one the table takes
    sc = parse_config({"task": {"kind": "circle", "normal": [0.0, -1.0, 0.0],
                                "center": [0.3, 0.0, -0.1], "radius": 0.05}}).scenario
    assert sc.task.radius == 0.05


def test_path_task_checks_its_keys_first_and_lists_them_all():
    with pytest.raises(ConfigError) as info:
        parse_config({"task": {"kind": "path", "csvv": "x.csv"}})
    assert "Did you mean 'csv'?" in str(info.value)
    assert _known(str(info.value)) == {"kind", "csv", "times", "points"}


def test_gain_tables_do_not_list_the_key_they_refuse():
    with pytest.raises(ConfigError) as info:
        parse_config({"uppac": {"c22": 1.0}})
    known = _known(str(info.value))
    assert "outer" not in known and "c2" in known
    assert "Did you mean 'c2'?" in str(info.value)
    with pytest.raises(ConfigError, match="not settable here"):
        parse_config({"uppac": {"outer": {}}})


def test_sidecar_joint_table_lists_its_keys(tmp_path):
    sidecar = tmp_path / "arm.sea.toml"
    sidecar.write_text("[joints.elbow]\nlowr = 0.0\n")
    with pytest.raises(Exception, match=r"Did you mean 'lower'\?.*Known keys of \[joints.elbow\]"
                                        r": motor_inertia.*lower, upper, velocity, effort"):
        load_robot("sulpes_arm", sea=sidecar)


# ------------------------------------------------------------------ 3. where a path was looked for
def test_a_missing_urdf_without_a_config_names_the_current_folder(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    for error in (lambda: resolve_urdf("missing.urdf"),
                  lambda: parse_config({"robot": {"urdf": "missing.urdf"}})):
        with pytest.raises(ConfigError) as info:
            error()
        message = str(info.value)
        assert "current folder" in message and "config file" not in message
        assert str(tmp_path.resolve()) in message


def test_a_missing_urdf_in_a_config_names_the_config_files_folder(tmp_path):
    path = tmp_path / "run.toml"
    path.write_text('[robot]\nurdf = "missing.urdf"\n')
    with pytest.raises(ConfigError, match=r"run.toml: robot.urdf: no such file in the config "
                                          r"file's folder"):
        load_config(path)


# ------------------------------------------------------------------ 4. did you mean
def test_did_you_mean_names_the_closest_only():
    joints = [f"joint_{i}" for i in range(1, 8)]
    assert did_you_mean("joint4", joints) == " Did you mean 'joint_4'?"
    assert did_you_mean("elbw", ["shoulder", "elbow"]) == " Did you mean 'elbow'?"
    assert did_you_mean("zzz", joints) == ""
    assert did_you_mean("elbow", ["elbow"]) == ""  # nothing to correct


def test_joint_and_frame_names_get_a_hint(tmp_path):
    sidecar = tmp_path / "arm.sea.toml"
    sidecar.write_text("[locked]\nelbw = 0.0\n")
    with pytest.raises(JointNotFoundError, match=r"joint 'elbw' does not exist\. Did you mean "
                                                 r"'elbow'\?"):
        load_robot("sulpes_arm", sea=sidecar)
    with pytest.raises(FrameNotFoundError, match=r"Did you mean 'forearm'\?"):
        load_robot("sulpes_arm", end_effector="forarm")


def test_controller_names_get_a_hint():
    from sulpes.studies.scenarios import CONTROLLERS, check_controller_name

    assert check_controller_name("uppac_speed") == "uppac_speed"
    with pytest.raises(ConfigError) as info:
        check_controller_name("uppac_sped", "--controller")
    message = str(info.value)
    assert message.startswith("--controller:") and "Did you mean 'uppac_speed'?" in message
    assert all(name in message for name in CONTROLLERS)
    with pytest.raises(ConfigError, match=r"run.controller.*Did you mean 'blftc'\?"):
        parse_config({"run": {"controller": "bltfc"}})
    with pytest.raises(ConfigError, match=r"task.kind.*Did you mean 'circle'\?"):
        parse_config({"task": {"kind": "cirlce"}})
    with pytest.raises(ConfigError, match=r"runn.*Did you mean 'run'\?"):
        parse_config({"runn": {}})


# ------------------------------------------------------------------ 5. uppac_speed
def test_uppac_speed_is_a_controller_that_runs(tmp_path):
    from sulpes.studies.runs import execute
    from sulpes.studies.scenarios import CONTROLLERS, case1, make_controller

    assert "uppac_speed" in CONTROLLERS
    with pytest.raises(ConfigError, match="needs the robot"):
        make_controller(case1(0.1), "uppac_speed", 2)
    config = parse_config({"run": {"controller": "uppac_speed", "duration": 0.3}})
    output = execute(config, tmp_path / "speed")
    m = json.loads((tmp_path / "speed" / "metrics.json").read_text())["controllers"]
    assert list(m) == ["uppac_speed"]
    assert all(v is not None and v < 0.1 for v in m["uppac_speed"]["max_funnel_ratio"])
    period = output.result.diagnostics["period"]
    assert period.shape == output.result.t.shape and np.all(np.isfinite(period))


# ------------------------------------------------------------------ 6. end-point metrics
def test_endpoint_metrics_name_every_component_with_the_distance_first():
    from sulpes.studies.metrics import compute_metrics
    from sulpes.studies.scenarios import case1, run_scenario

    robot = load_robot("sulpes_arm")
    scenario = case1(0.05)
    result = run_scenario(robot, scenario, "pd")
    m = compute_metrics(result, scenario)
    ep = m["endpoint"]
    assert list(ep)[:3] == ["distance_mae", "distance_std", "distance_max"]
    error = result.p_desired - result.p_endpoint
    np.testing.assert_allclose(ep["distance_mae"], np.mean(np.linalg.norm(error, axis=1)))
    np.testing.assert_allclose([ep["world_mae"][k] for k in "xyz"],
                               np.mean(np.abs(error), axis=0))
    np.testing.assert_allclose([ep["world_std"][k] for k in "xyz"], np.std(error, axis=0))
    u, v = (np.array(ep["plane_axes"][k]) for k in "uv")
    np.testing.assert_allclose([ep["plane_mae"]["u"], ep["plane_mae"]["v"]],
                               np.mean(np.abs(error @ np.array([u, v]).T), axis=0))
    np.testing.assert_allclose(ep["normal_mae"], np.mean(np.abs(error @ np.cross(u, v))))
    # the paper's two in-plane columns are kept, as the plane's u, v
    np.testing.assert_allclose(m["endpoint_error_mae"], [ep["plane_mae"]["u"],
                                                         ep["plane_mae"]["v"]])
    assert m["endpoint_distance_mae"] == ep["distance_mae"]
    json.dumps(m, allow_nan=False)


# ------------------------------------------------------------------ 7. warnings, one line
def test_warnings_print_one_line_without_the_source(capsys):
    assert format_warning(UrdfWarning("odd"), UrdfWarning, "/x/robot.py", 3,
                          "warnings.warn(...)") == "sulpes: warning: odd\n"
    with plain_warnings():
        warnings.warn("a doubtful inertia", UrdfWarning, stacklevel=1)
    err = capsys.readouterr().err
    assert err == "sulpes: warning: a doubtful inertia\n"


def _continuous_arm(tmp_path: Path) -> Path:
    text = shipped_urdf("sulpes_arm.urdf").read_text()
    old = 'type="revolute">\n    <parent link="upper_arm"/>'
    assert old in text
    text = text.replace(old, 'type="continuous">\n    <parent link="upper_arm"/>')
    # the elbow's <limit> removed: a continuous joint without limits warns
    start = text.index("<limit", text.index('type="continuous"'))
    text = text[:start] + text[text.index("/>", start) + 2:]
    path = tmp_path / "arm.urdf"
    path.write_text(text)
    return path


def test_the_command_prints_a_urdf_warning_as_one_line(tmp_path, capsys):
    from sulpes.commands.cli import main

    urdf = _continuous_arm(tmp_path)
    with pytest.warns(UrdfWarning):  # the library still warns as Python does
        load_robot(urdf)
    main(["run", "--urdf", str(urdf), "--controller", "pd", "--duration", "0.01",
          "--out", str(tmp_path / "run"), "--quiet"])
    err = capsys.readouterr().err
    lines = [line for line in err.splitlines() if "warning" in line.lower()]
    assert lines and all(line.startswith("sulpes: warning: ") for line in lines), err
    assert "warnings.warn" not in err and ".py:" not in err, err


# ------------------------------------------------------------------ 8. reach errors
def _panda3(tmp_path: Path):  # the Panda with joints 1, 2 and 4 moving
    from sulpes.model.resources import example_robot_data_urdf

    pytest.importorskip("example_robot_data")
    text = shipped_urdf("panda.sea.toml").read_text()
    text = text.replace("panda_joint7 = 0.7853981633974483",
                        "panda_joint7 = 0.7853981633974483\npanda_joint6 = 1.5707963")
    text = re.sub(r"\[joints\.panda_joint6\][^\[]*", "", text)
    sidecar = tmp_path / "panda3.sea.toml"
    sidecar.write_text(text)
    return load_robot(example_robot_data_urdf("panda"), sea=sidecar)


def _numbers(pattern: str, message: str) -> tuple[float, ...]:
    found = re.search(pattern, message)
    assert found, message
    return tuple(float(g) for g in found.groups())


def test_a_reach_error_states_one_consistent_range(tmp_path):
    from sulpes.tasks import CircleTask, solve_joint_trajectory

    robot = _panda3(tmp_path)
    base = robot.model.jointPlacements[1].translation
    task = CircleTask(center=(0.0, 0.0, 0.6), radius=0.05, axis_u=(1, 0, 0), axis_v=(0, 1, 0))
    with pytest.raises(WorkspaceError) as info:
        solve_joint_trajectory(robot, task, np.linspace(0.0, 1.0, 20))
    err, message = info.value, str(info.value)
    (distance,) = _numbers(r"\((\d\.\d+) m from the first joint's origin", message)
    assert distance == pytest.approx(np.linalg.norm(np.array(err.point) - base), abs=1e-4)
    assert err.distance == pytest.approx(distance, abs=1e-4)
    low, high = _numbers(r"reaches about (\d\.\d+)–(\d\.\d+) m from its first joint", message)
    assert (low, high) == pytest.approx(err.reach, abs=1e-3)
    # the point lies within the overall reach, so the message says why it is still out of reach:
    # in its direction the range is another, and the point is outside that one
    assert low <= distance <= high
    near, far = _numbers(r"in its direction \(within 10°\) the joint limits let the arm reach "
                         r"only (\d\.\d+)–(\d\.\d+) m", message)
    assert not near <= distance <= far
    gap = np.linalg.norm(np.array(err.nearest) - np.array(err.point))
    assert gap > 1e-3 and f"{gap:.4f} m away" in message


def test_a_point_beyond_the_reach_says_by_how_much(arm):
    from sulpes.tasks import CircleTask, solve_joint_trajectory

    task = CircleTask(center=(0.9, 0.0, 0.0), radius=0.05)  # the arm reaches about 0.6 m
    with pytest.raises(WorkspaceError) as info:
        solve_joint_trajectory(arm, task, np.linspace(0.0, 1.0, 20))
    message = str(info.value)
    (distance,) = _numbers(r"\((\d\.\d+) m from the first joint's origin", message)
    _, high = _numbers(r"reaches about (\d\.\d+)–(\d\.\d+) m from its first joint in the "
                       r"arm's plane", message)
    (beyond,) = _numbers(r"it lies (\d\.\d+) m beyond the arm's longest reach", message)
    assert distance > high and beyond == pytest.approx(distance - high, abs=2e-4)


# ------------------------------------------------------------------ the command line
def test_the_command_takes_shipped_names_and_says_where_it_looked(tmp_path, monkeypatch, capsys):
    from sulpes.commands.cli import main

    monkeypatch.chdir(tmp_path)
    assert main(["run", "--urdf", "missing.urdf", "--duration", "0.01", "--out", "a"]) == 2
    err = capsys.readouterr().err
    assert "--urdf" in err and "current folder" in err and "config file" not in err
    assert "sulpes_arm_3dof.urdf" in err  # the shipped robots are listed
    assert main(["run", "--urdf", "sulpes_arm_3dof", "--controller", "pd", "--duration",
                 "0.01", "--out", "b", "--quiet"]) == 0
    assert "sulpes_arm_3dof" in (tmp_path / "b" / "config.toml").read_text()
    assert main(["run", "--config", "configs/double_pendulum.toml", "--controller", "pd",
                 "--duration", "0.01", "--out", "c", "--quiet"]) == 0


def test_the_command_hints_at_controller_names_and_runs_uppac_speed(tmp_path, capsys):
    from sulpes.commands.cli import main

    assert main(["run", "--controller", "uppac_sped", "--duration", "0.01",
                 "--out", str(tmp_path / "a")]) == 2
    assert "Did you mean 'uppac_speed'?" in capsys.readouterr().err
    assert main(["run", "--controller", "uppac_speed", "--duration", "0.2",
                 "--out", str(tmp_path / "b"), "--quiet"]) == 0
    metrics = json.loads((tmp_path / "b" / "metrics.json").read_text())
    assert list(metrics["controllers"]) == ["uppac_speed"]
