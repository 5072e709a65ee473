"""Swap the robot: a 3-DOF arm and a URDF not written for sulpes, through the CLI."""

from __future__ import annotations

import json

import pytest

from sulpes.commands.cli import main
from sulpes.errors import SeaDriveError, UrdfError
from sulpes.model.robot import load_robot
from tests.conftest import ROOT


@pytest.mark.parametrize("config", ["sulpes_arm_3dof.toml", "double_pendulum.toml"])
def test_case1_on_another_robot_stays_inside_the_constraints(tmp_path, config):
    out = tmp_path / "run"
    assert main(["run", "--config", str(ROOT / "configs" / config), "--duration", "1.0",
                 "--out", str(out), "--quiet"]) == 0
    m = json.loads((out / "metrics.json").read_text())["controllers"]["uppac"]
    assert max(m["max_funnel_ratio"]) < 1 and max(m["max_velocity_ratio"]) < 1
    assert m["guard_events"] == 0
    assert len(m["motor_error_mae"]) == (3 if "3dof" in config else 2)


def test_plain_urdf_needs_its_sidecar():
    import example_robot_data

    sub = "double_pendulum_description/urdf/double_pendulum.urdf"
    path = f"{example_robot_data.getModelPath(sub)}/{sub}"
    with pytest.raises(UrdfError, match=r"limits are inverted or empty"):
        load_robot(path)
    robot = load_robot(path, sea=ROOT / "urdf" / "double_pendulum.sea.toml")
    assert robot.nq == 2 and robot.end_effector_frame == "link2"
    assert list(robot.velocity_limit) == [5.0, 5.0]


def test_bad_sidecar(tmp_path):
    import example_robot_data

    sub = "double_pendulum_description/urdf/double_pendulum.urdf"
    path = f"{example_robot_data.getModelPath(sub)}/{sub}"
    sidecar = tmp_path / "sea.toml"
    text = (ROOT / "urdf" / "double_pendulum.sea.toml").read_text()
    sidecar.write_text(text.replace("stiffness = 5.2", "stiffness = -5.2"))
    with pytest.raises(SeaDriveError, match=r"joints.joint2.stiffness: must be > 0"):
        load_robot(path, sea=sidecar)
    sidecar.write_text(text.replace("velocity = 5.0\neffort = 26.0", "effort = 26.0"))
    with pytest.raises(UrdfError, match=r"joint2.*speed limit must be > 0.*sidecar"):
        load_robot(path, sea=sidecar)
    sidecar.write_text(text + "\n[extra]\nx = 1\n")
    with pytest.raises(SeaDriveError, match=r"extra: unknown key"):
        load_robot(path, sea=sidecar)


def test_circle_out_of_reach_is_a_clear_error(tmp_path, capsys):
    config = tmp_path / "far.toml"
    config.write_text(f"[robot]\nurdf = '{ROOT / 'urdf' / 'sulpes_arm.urdf'}'\n"
                      "[task]\ncenter = [0.8, 0.0, 0.0]\nradius = 0.1\n")
    assert main(["run", "--config", str(config), "--duration", "0.1", "--out",
                 str(tmp_path / "x")]) == 2
    err = capsys.readouterr().err
    assert "cannot be reached" in err and "reaches about" in err and "t = 0.0000 s" in err


def test_help_lists_the_commands(capsys):
    with pytest.raises(SystemExit):
        main(["--help"])
    out = capsys.readouterr().out
    for command in ("run", "reproduce", "animate", "compare"):
        assert command in out


def test_ur5_as_shipped_with_locked_joints_and_model_scaled_gains(tmp_path):
    # example-robot-data's UR5 named by its loader, pan and wrist locked by the sidecar, no
    # gains in the config: case 1 with UPPAC stays inside both constraints, no guard event.
    out = tmp_path / "ur5"
    assert main(["run", "--config", str(ROOT / "configs" / "ur5.toml"), "--duration", "1.0",
                 "--out", str(out), "--quiet"]) == 0
    m = json.loads((out / "metrics.json").read_text())["controllers"]["uppac"]
    assert max(m["max_funnel_ratio"]) < 1 and max(m["max_velocity_ratio"]) < 1
    assert m["guard_events"] == 0
    written = (out / "config.toml").read_text()
    assert "ur5_robot.urdf" in written and "impedance_stiffness = [3" in written
