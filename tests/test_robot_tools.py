"""sulpes.robot_tools: inspecting a URDF and writing a sidecar skeleton for a new robot."""

from __future__ import annotations

import itertools
import re
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest
import tomllib

from sulpes.errors import ConfigError, FrameNotFoundError, JointNotFoundError, ResultFileError
from sulpes.model.resources import example_robot_data_urdf
from sulpes.model.robot import load_robot
from sulpes.robot_tools import (
    find_urdf,
    frame_positions,
    inspect_text,
    plan_sidecar,
    sidecar_skeleton,
    write_sidecar,
)

ROOT = Path(__file__).resolve().parents[1]
PANDA_MOVING = ("panda_joint1", "panda_joint2", "panda_joint4")


def _range(text: str) -> tuple[float, float]:
    match = re.search(r"(\d+\.\d+) to (\d+\.\d+) m from the origin of", text)
    assert match, text
    return float(match.group(1)), float(match.group(2))


def _run_config(text: str) -> dict:
    """The run config a skeleton ends with, uncommented."""
    block = text[text.index("# [robot]"):].splitlines()
    assert all(line.startswith("#") for line in block)
    return tomllib.loads("\n".join(line[2:] for line in block))


@pytest.fixture(scope="module")
def panda_sidecar(tmp_path_factory) -> Path:
    return write_sidecar("panda", PANDA_MOVING, tmp_path_factory.mktemp("panda") / "panda.sea.toml")


# ============================================================================ inspect


def test_inspect_names_every_joint_limit_mass_and_reach_of_the_panda():
    text = inspect_text("panda")
    path = example_robot_data_urdf("panda")
    model = pin.buildModelFromUrdf(str(path))
    for name in model.names[1:]:
        row = next(line for line in text.splitlines() if line.strip().startswith(name + " "))
        assert " yes " in row
    assert re.search(r"panda_joint4 +revolute +yes +-3\.072 +-0\.0698 +2\.175 +87 ", text)
    assert re.search(r"panda_hand_joint +fixed +no ", text)
    total = sum(inertia.mass for inertia in model.inertias)
    assert f"total mass: {total:.4g} kg" in text
    assert "panda_hand_tcp (the end of the main chain)" in text
    # No drives and no sidecar: say which sidecar is needed, and how to write one.
    assert "no <sulpes:sea> drive" in text
    assert "sulpes robot sidecar panda --joints panda_joint1,panda_joint2,panda_joint4" in text
    low, high = _range(text)
    # The tip can come no closer to joint 1's origin than the tool's own length, and no
    # farther than the sum of the distances between successive joint origins and the tip.
    data = model.createData()
    pin.forwardKinematics(model, data, pin.neutral(model))
    tcp = model.getFrameId("panda_hand_tcp")
    pin.updateFramePlacements(model, data)
    chain = [data.oMi[j].translation for j in range(1, 8)] + [data.oMf[tcp].translation]
    bound = sum(np.linalg.norm(b - a) for a, b in itertools.pairwise(chain))
    assert 0.0 < low < 0.2 and 0.8 < high <= bound


def test_inspect_of_the_shipped_arm_gives_its_analytic_reach():
    text = inspect_text("sulpes_arm")
    arm = load_robot(ROOT / "urdf" / "sulpes_arm.urdf")
    for name in arm.joint_names:
        assert re.search(rf"^  {name} +revolute +yes ", text, re.MULTILINE)
    assert "Loads in sulpes:\n  yes: 2 actuated joints (shoulder, elbow)" in text
    # Two links of lengths a and b: the hand is a + b away when straight (elbow 0, a corner of
    # the limits) and sqrt(a² + b² + 2ab cos q_max) at the elbow's upper limit.
    a = np.linalg.norm(arm.model.jointPlacements[2].translation)
    b = np.linalg.norm(arm.model.frames[arm.model.getFrameId("hand")].placement.translation)
    q_max = arm.position_upper[1]
    low, high = _range(text)
    assert high == pytest.approx(a + b, abs=1e-3)
    assert low == pytest.approx(np.sqrt(a * a + b * b + 2 * a * b * np.cos(q_max)), abs=2e-3)
    assert "planar: the point moves in the plane" in text


def test_inspect_with_a_sidecar_shows_locks_drives_and_the_offset_point():
    text = inspect_text("ur5", "ur5.sea.toml")
    assert re.search(r"wrist_1_joint +revolute +locked at -1\.571 ", text)
    assert "shoulder_lift_joint: motor_inertia 10.3" in text
    assert "Reach of ee_link's origin, moved by 2 joints (shoulder_lift_joint, elbow_joint)" in text
    assert "Loads in sulpes:\n  yes: 2 actuated joints" in text
    pendulum = inspect_text("double_pendulum", "double_pendulum.sea.toml")
    assert "Reach of the point [0, 0, 0.2] m of link2" in pendulum
    assert re.search(r"joint2 +revolute +yes +0\.05\* +3\* +5\* +26\* +sidecar", pendulum)
    bare = inspect_text("double_pendulum")
    assert "empty range 0..0; speed limit 0" in bare


def test_vectorised_forward_kinematics_is_pinocchios():
    model = pin.buildModelFromUrdf(str(example_robot_data_urdf("panda")))  # RZ, PY, unaligned P
    data = model.createData()
    q = np.random.default_rng(4).uniform(model.lowerPositionLimit, model.upperPositionLimit,
                                         size=(50, model.nq))
    offset = np.array([0.01, -0.02, 0.1])
    for frame in ("panda_hand_tcp", "panda_rightfinger"):
        frame_id = model.getFrameId(frame)
        fast = frame_positions(model, frame_id, q, offset)
        for row, point in zip(q, fast, strict=True):
            pin.forwardKinematics(model, data, row)
            expected = pin.updateFramePlacement(model, data, frame_id).act(offset)
            np.testing.assert_allclose(point, expected, atol=1e-12)


def test_a_urdf_that_names_nothing_is_a_typed_error_with_the_names():
    with pytest.raises(ConfigError, match=r"Did you mean 'panda'.*example-robot-data robots"):
        find_urdf("pandaa")


# ============================================================================ the skeleton


def test_skeleton_of_the_panda_loads_and_tracks_its_circle_with_uppac(panda_sidecar, tmp_path):
    from sulpes.studies import gains
    from sulpes.studies.config import parse_config
    from sulpes.studies.runs import execute
    from sulpes.tasks import solve_joint_trajectory

    text = panda_sidecar.read_text()
    robot = load_robot(example_robot_data_urdf("panda"), sea=panda_sidecar)
    assert robot.joint_names == PANDA_MOVING
    assert robot.end_effector_frame == "panda_hand_tcp"
    assert set(robot.locked) == {"panda_joint3", "panda_joint5", "panda_joint6", "panda_joint7",
                                 "panda_finger_joint1", "panda_finger_joint2"}
    # Every locked joint of these has 0 inside its range, so it is locked at 0.
    assert all(robot.locked[j] == 0.0 for j in robot.locked)
    # A comment above every number of a drive says where it comes from.
    lines = text.splitlines()
    for i, line in enumerate(lines):
        if re.match(r"(motor_inertia|motor_damping|stiffness|damping|torque_limit) = ", line):
            assert lines[i - 1].startswith("# "), line
    assert robot.torque_limit.tolist() == [87.0, 87.0, 87.0]  # the URDF's effort limits

    document = _run_config(text)
    assert document["robot"] == {"example_robot_data": "panda", "sea": "panda.sea.toml"}
    document["robot"]["sea"] = str(panda_sidecar)
    document["run"]["duration"] = 0.3
    config = parse_config(document)
    # The run's gains are scaled at the same start posture as the drive numbers.
    scenario = config.scenario
    q0 = gains.start_posture(robot, scenario)
    scaling = gains.joint_inertia_ratio(robot, q0)
    arm = load_robot(ROOT / "urdf" / "sulpes_arm.urdf")
    expected = arm.motor_inertia[list(scaling.reference_joint)] * scaling.ratio
    np.testing.assert_allclose(robot.motor_inertia, expected, rtol=1e-3)
    # The suggested circle is reachable over a whole turn (sulpes' own IK says so).
    solve_joint_trajectory(robot, scenario.task, np.linspace(0.0, scenario.task.period, 201))

    out = execute(config, tmp_path / "run")
    result, metrics = out.result, out.metrics["controllers"]["uppac"]
    for name in ("theta_link", "motor_torque", "endpoint_error", "spring_torque"):
        assert np.all(np.isfinite(getattr(result, name))), name
    assert metrics["guard_events"] == 0
    assert metrics["funnel_violations"] == [0, 0, 0]
    assert metrics["endpoint"]["distance_max"] < 2e-3


def test_skeleton_for_a_urdf_without_limits_gives_placeholders_and_a_tip_point():
    text = sidecar_skeleton("double_pendulum", ["joint1", "joint2"])
    assert "placeholder" in text
    document = tomllib.loads(text)
    assert document["joints"]["joint1"]["lower"] < document["joints"]["joint1"]["upper"]
    assert document["joints"]["joint1"]["velocity"] > 0
    # link2's origin is on joint2's axis, so the task point is moved out along the link.
    assert np.linalg.norm(document["end_effector"]["offset"]) > 0.1
    plan = plan_sidecar("double_pendulum", ["joint1", "joint2"])
    assert plan.text == text
    assert plan.task.radius >= 0.02


def test_write_sidecar_never_overwrites_without_force(panda_sidecar):
    before = panda_sidecar.read_text()
    with pytest.raises(ResultFileError, match="exists.*--force"):
        write_sidecar("panda", PANDA_MOVING, panda_sidecar)
    assert panda_sidecar.read_text() == before
    panda_sidecar.write_text("# mine\n")
    write_sidecar("panda", PANDA_MOVING, panda_sidecar, force=True)
    assert panda_sidecar.read_text() == before


def test_bad_joint_names_get_a_did_you_mean_hint():
    with pytest.raises(JointNotFoundError) as err:
        sidecar_skeleton("panda", ["panda_joint1", "panda_joint_2", "panda_joint4"])
    message = str(err.value)
    assert "Did you mean 'panda_joint2'?" in message
    assert "panda_joint7, panda_finger_joint1, panda_finger_joint2" in message
    with pytest.raises(ConfigError, match="a fixed joint cannot move"):
        sidecar_skeleton("panda", ["panda_joint1", "panda_hand_joint"])
    with pytest.raises(ConfigError, match="not on the chain"):
        sidecar_skeleton("panda", ["panda_finger_joint1", "panda_finger_joint2"])
    with pytest.raises(ConfigError, match="two or more"):
        sidecar_skeleton("panda", ["panda_joint2"])
    with pytest.raises(FrameNotFoundError, match="Did you mean 'panda_hand'"):
        sidecar_skeleton("panda", PANDA_MOVING, end_effector="panda_hnd")
    with pytest.raises(ConfigError, match="do not move this frame"):
        sidecar_skeleton("panda", PANDA_MOVING, end_effector="panda_link2")
