"""URDF loading: the shipped arm matches SPEC §2, and bad descriptions raise typed errors."""

from __future__ import annotations

import re

import numpy as np
import pinocchio as pin
import pytest
import yourdfpy

from sulpes.errors import (
    FrameNotFoundError,
    JointNotFoundError,
    SeaDriveError,
    UrdfError,
    UrdfParseError,
)
from sulpes.model.robot import load_robot, shipped_urdf
from tests.conftest import ARM_URDF

# SPEC §2 numbers, used only to check the URDF against the closed form.
L1, LC1, LC2, M1, M2, I1, I2, G = 0.30, 0.15, 0.12, 3.0, 1.2, 0.0225, 0.009, 9.81


def closed_form(q: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    p1 = M1 * LC1**2 + I1 + M2 * L1**2
    p2 = M2 * LC2**2 + I2
    p3 = M2 * L1 * LC2
    c2, s2 = np.cos(q[1]), np.sin(q[1])
    mass = np.array([[p1 + p2 + 2 * p3 * c2, p2 + p3 * c2], [p2 + p3 * c2, p2]])
    coriolis = np.array([-p3 * s2 * (2 * v[0] * v[1] + v[1] ** 2), p3 * s2 * v[0] ** 2])
    gravity = np.array([(M1 * LC1 + M2 * L1) * G * np.cos(q[0]) + M2 * LC2 * G * np.cos(q[0] + q[1]),
                        M2 * LC2 * G * np.cos(q[0] + q[1])])
    return mass, coriolis, gravity


def test_aba_matches_spec_closed_form(arm):
    rng = np.random.default_rng(1)
    for _ in range(200):
        q = rng.uniform(-np.pi, np.pi, 2)
        v = rng.uniform(-3, 3, 2)
        tau = rng.uniform(-20, 20, 2)
        mass, coriolis, gravity = closed_form(q, v)
        expected = np.linalg.solve(mass, tau - coriolis - gravity)
        np.testing.assert_allclose(arm.forward_dynamics(q, v, tau), expected, rtol=0, atol=1e-9)
        np.testing.assert_allclose(arm.mass_matrix(q), mass, rtol=0, atol=1e-12)
        np.testing.assert_allclose(arm.gravity_torque(q), gravity, rtol=0, atol=1e-12)


def test_joint_convention_positive_is_up_and_elbow_flexes_positive(arm):
    # Shoulder at +pi/2 points the arm straight up; elbow flexion folds the hand back.
    np.testing.assert_allclose(arm.end_effector_position([np.pi / 2, 0.0]), [0, 0, 0.6], atol=1e-12)
    np.testing.assert_allclose(arm.end_effector_position([0.0, np.pi / 2]), [0.3, 0, 0.3], atol=1e-12)
    np.testing.assert_allclose(arm.model.gravity.linear, [0, 0, -9.81])


def test_sea_drives_come_from_the_file(arm, arm_text, write_urdf):
    assert arm.joint_names == ("shoulder", "elbow")
    np.testing.assert_array_equal(arm.motor_inertia, [1.0, 0.8])
    np.testing.assert_array_equal(arm.motor_damping, [0.5, 0.3])
    np.testing.assert_array_equal(arm.spring_stiffness, [30.0, 30.0])
    np.testing.assert_array_equal(arm.spring_damping, [2.0, 2.0])
    np.testing.assert_array_equal(arm.torque_limit, [200.0, 150.0])
    changed = arm_text.replace('motor_inertia="0.8"', 'motor_inertia="0.65"')
    assert load_robot(write_urdf(changed)).motor_inertia[1] == 0.65


def test_other_parsers_ignore_the_sulpes_elements():
    model = pin.buildModelFromUrdf(str(ARM_URDF))
    assert model.nq == 2
    urdf = yourdfpy.URDF.load(str(ARM_URDF), load_meshes=False, build_scene_graph=False)
    assert urdf.actuated_joint_names == ["shoulder", "elbow"]


def test_limits_and_end_effector(arm):
    np.testing.assert_array_equal(arm.position_lower, [-2.0, 0.0])
    np.testing.assert_array_equal(arm.position_upper, [1.5, 2.7])
    assert np.all(arm.velocity_limit > 0)
    assert arm.end_effector_frame == "hand"
    assert shipped_urdf() == ARM_URDF


def test_end_effector_offset_moves_the_task_point():
    robot = load_robot(ARM_URDF, end_effector="forearm", end_effector_offset=(0.25, 0, 0))
    np.testing.assert_allclose(robot.end_effector_position([0.0, 0.0]), [0.55, 0, 0], atol=1e-12)


def test_jacobian_and_its_derivative_match_finite_differences(arm):
    rng = np.random.default_rng(2)
    q, v = rng.uniform(-1, 1, 2), rng.uniform(-1, 1, 2)
    eps = 1e-6
    jac_fd = np.column_stack([(arm.end_effector_position(q + eps * e) -
                               arm.end_effector_position(q - eps * e)) / (2 * eps)
                              for e in np.eye(2)])
    np.testing.assert_allclose(arm.end_effector_jacobian(q), jac_fd, atol=1e-8)
    jdot_fd = (arm.end_effector_jacobian(q + eps * v) - arm.end_effector_jacobian(q - eps * v)) / (2 * eps)
    np.testing.assert_allclose(arm.end_effector_jacobian_dot(q, v), jdot_fd, atol=1e-8)


# ----------------------------------------------------------------------------- bad input
@pytest.mark.parametrize(
    ("old", "new", "error", "match"),
    [
        ('<mass value="3.0"/>', '<mass value="nan"/>', UrdfError,
         r"link\[upper_arm\]/inertial/mass/@value: must be finite \(got 'nan'\)"),
        ('<mass value="3.0"/>', '<mass value="-3.0"/>', UrdfError, r"mass must be >= 0 .*'-3.0'"),
        ('<mass value="3.0"/>', '<mass value="0"/>', UrdfError,
         r"joint\[shoulder\]: the body this joint moves \(links upper_arm.*not physical: zero mass"),
        ('<mass value="1.2"/>', '<mass value="heavy"/>', UrdfError,
         r"link\[forearm\]/inertial/mass/@value: not a number \(got 'heavy'\)"),
        ('iyy="0.0225"', 'iyy="-0.0225"', UrdfError,
         r"joint\[shoulder\]: the body .*not positive semi-definite"),
        ('izz="0.009"', 'izz="0.05"', UrdfError, r"triangle inequality"),
        ('lower="0.0" upper="2.7"', 'lower="2.7" upper="0.0"', UrdfError,
         r"joint\[elbow\]/limit: the limits are inverted"),
        ('effort="150" velocity="3.0"', 'effort="150" velocity="0"', UrdfError,
         r"joint\[elbow\]/limit/@velocity: the speed limit must be > 0"),
        ('type="revolute">\n    <parent link="upper_arm"/>', 'type="floating">\n    <parent link="upper_arm"/>',
         UrdfError, r"joint\[elbow\]/@type: unsupported joint type"),
        ('stiffness="30" damping="2" torque_limit="150"', 'stiffness="0" damping="2" torque_limit="150"',
         SeaDriveError, r"sulpes:sea\[elbow\]/@stiffness: must be > 0 \(got '0'\)"),
        ('stiffness="30" damping="2" torque_limit="150"', 'stiffness="30" damping="-2" torque_limit="150"',
         SeaDriveError, r"sulpes:sea\[elbow\]/@damping: must be >= 0"),
        ('stiffness="30" damping="2" torque_limit="150"', 'stiffness="nan" damping="2" torque_limit="150"',
         SeaDriveError, r"@stiffness: must be finite"),
        ('motor_inertia="0.8"', 'motor_inertia="0.8" gear="3"', SeaDriveError,
         r"@gear: unknown attribute.*Allowed attributes"),
        ('<sulpes:sea joint="elbow"', '<sulpes:sea joint="elbw"', JointNotFoundError,
         r"joint 'elbw' does not exist.*shoulder, elbow"),
        ('frame="hand"', 'frame="palm"', FrameNotFoundError,
         r"frame 'palm' does not exist.*forearm.*hand"),
    ],
)
def test_bad_description_raises_typed_error(arm_text, write_urdf, old, new, error, match):
    assert old in arm_text
    path = write_urdf(arm_text.replace(old, new, 1))
    with pytest.raises(error, match=match) as info:
        load_robot(path)
    assert str(path) in str(info.value)


def test_actuated_joint_without_sea_is_rejected(arm_text, write_urdf):
    start = arm_text.index('<sulpes:sea joint="elbow"')
    end = arm_text.index("/>", start) + 2
    path = write_urdf(arm_text[:start] + arm_text[end:])
    with pytest.raises(SeaDriveError, match=r"joint\[elbow\]: this actuated joint has no SEA drive"):
        load_robot(path)


def test_malformed_xml_reports_the_parser_reason(arm_text, write_urdf):
    path = write_urdf(arm_text[: len(arm_text) // 2])
    with pytest.raises(UrdfParseError, match=r"line \d+, column \d+: not well-formed XML"):
        load_robot(path)


def test_wrong_root_is_rejected(write_urdf):
    with pytest.raises(UrdfParseError, match=r"root element must be <robot>"):
        load_robot(write_urdf("<sdf version='1.6'><model name='x'/></sdf>"))


def test_missing_file_is_a_parse_error(tmp_path):
    with pytest.raises(UrdfParseError, match=r"cannot be read"):
        load_robot(tmp_path / "nope.urdf")


def test_drives_can_be_supplied_for_a_plain_urdf(arm, arm_text, write_urdf):
    start = arm_text.index("<sulpes:sea")
    end = arm_text.index("<sulpes:end_effector")
    path = write_urdf(arm_text[:start] + arm_text[end:])
    robot = load_robot(path, drives={d.joint: d for d in arm.drives})
    np.testing.assert_array_equal(robot.spring_stiffness, arm.spring_stiffness)


# ----------------------------------------------------------------------------- foreign URDFs
def _drives(names, **values):
    from sulpes.model.robot import SeaDrive

    numbers = {"motor_inertia": 1.0, "motor_damping": 0.5, "stiffness": 30.0, "damping": 2.0,
               "torque_limit": 200.0, **values}
    return {n: SeaDrive(joint=n, **numbers) for n in names}


def _erd(name):
    from sulpes.model.resources import example_robot_data_urdf

    return example_robot_data_urdf(name)


UR5_JOINTS = ("shoulder_pan_joint", "shoulder_lift_joint", "elbow_joint", "wrist_1_joint",
              "wrist_2_joint", "wrist_3_joint")
PANDA_ARM = tuple(f"panda_joint{i}" for i in range(1, 8))


def test_zero_mass_links_load_as_pinocchio_loads_them():
    # UR5's ee_link and world frames have mass 0: accepted, and the bodies are Pinocchio's.
    path = _erd("ur5")
    assert 'name="ee_link"' in path.read_text()
    robot = load_robot(path, drives=_drives(UR5_JOINTS), end_effector="ee_link")
    reference = pin.buildModelFromUrdf(str(path))
    assert robot.joint_names == UR5_JOINTS
    for j in range(1, reference.njoints):
        assert robot.model.inertias[j].isApprox(reference.inertias[j])


def test_massless_tip_on_the_arm_is_accepted(arm_text, write_urdf):
    tip = ('<link name="tip"><inertial><mass value="0"/><inertia ixx="0" iyy="0" izz="0" ixy="0"'
           ' ixz="0" iyz="0"/></inertial></link><joint name="tip_joint" type="fixed"><parent '
           'link="forearm"/><child link="tip"/></joint></robot>')
    robot = load_robot(write_urdf(arm_text.replace("</robot>", tip)))
    assert robot.nq == 2 and "tip" in robot.frame_names()


def test_doubtful_welded_link_is_a_warning_that_names_it(arm_text, write_urdf):
    from sulpes.errors import UrdfWarning

    # A sensor welded to the forearm whose own inertia breaks the triangle inequality; the
    # forearm body it is merged into stays physical.
    sensor = ('<link name="depth_camera"><inertial><mass value="0.01"/><inertia ixx="1e-7" '
              'iyy="1e-7" izz="1e-5" ixy="0" ixz="0" iyz="0"/></inertial></link><joint '
              'name="camera_joint" type="fixed"><parent link="forearm"/><child '
              'link="depth_camera"/></joint></robot>')
    with pytest.warns(UrdfWarning, match=r"link\[depth_camera\]/inertial: .*triangle inequality"):
        robot = load_robot(write_urdf(arm_text.replace("</robot>", sensor)))
    assert robot.nq == 2


def test_joint_that_moves_no_mass_is_named(arm_text, write_urdf):
    text = arm_text.replace('<mass value="1.2"/>', '<mass value="0"/>')
    start = text.index("<inertia", text.index('<mass value="0"/>'))
    end = text.index("/>", start) + 2
    text = text[:start] + text[end:]
    with pytest.raises(UrdfError, match=r"singular at every posture tried: joints elbow move no mass"):
        load_robot(write_urdf(text))


def test_continuous_joint_becomes_an_unbounded_revolute_joint(arm_text, write_urdf):
    old = 'type="revolute">\n    <parent link="upper_arm"/>'
    text = arm_text.replace(old, 'type="continuous">\n    <parent link="upper_arm"/>')
    robot = load_robot(write_urdf(text))
    assert robot.model.nq == robot.model.nv == 2
    assert robot.position_lower[1] == -np.inf and robot.position_upper[1] == np.inf
    assert robot.model.lowerPositionLimit[1] == -np.inf
    assert robot.velocity_limit[1] == 3.0  # the continuous joint's <limit velocity>
    q = np.array([0.3, 4.0])  # beyond 2π/2: one angle, any value
    np.testing.assert_allclose(robot.end_effector_position(q),
                               robot.end_effector_position(q - [0, 2 * np.pi]), atol=1e-12)


def test_kinova_with_continuous_joints_loads():
    path = _erd("kinova")
    names = [f"j2s6s200_joint_{i}" for i in range(1, 7)]
    robot = load_robot(path, drives=_drives(names), end_effector="j2s6s200_end_effector")
    assert robot.model.nq == robot.model.nv == 6
    assert np.isinf(robot.position_lower[0])


# ----------------------------------------------------------------------------- package:// URIs
def test_package_uris_search_user_dirs_then_example_robot_data_then_ros(tmp_path, monkeypatch):
    from sulpes.model.resources import example_robot_data_root, resolve_uri

    uri = "package://ur_description/meshes/ur5/visual/base.dae"
    shipped = resolve_uri(uri)
    assert shipped == example_robot_data_root() / "ur_description/meshes/ur5/visual/base.dae"
    mine = tmp_path / "mine" / "ur_description" / "meshes" / "ur5" / "visual" / "base.dae"
    mine.parent.mkdir(parents=True)
    mine.write_text("mesh")
    assert resolve_uri(uri, package_dirs=[tmp_path / "mine"]) == mine
    ros = tmp_path / "ros" / "my_robot"
    (ros / "meshes").mkdir(parents=True)
    (ros / "meshes" / "arm.stl").write_text("mesh")
    assert resolve_uri("package://my_robot/meshes/arm.stl") is None
    monkeypatch.setenv("ROS_PACKAGE_PATH", f"/nonexistent:{ros}")
    assert resolve_uri("package://my_robot/meshes/arm.stl") == ros / "meshes" / "arm.stl"
    monkeypatch.setenv("ROS_PACKAGE_PATH", str(tmp_path / "ros"))
    assert resolve_uri("package://my_robot/meshes/arm.stl") == ros / "meshes" / "arm.stl"


def test_robot_resolves_its_meshes_through_the_sidecar_dirs(tmp_path):
    sidecar = tmp_path / "ur5.sea.toml"
    (tmp_path / "pkgs" / "ur_description" / "meshes").mkdir(parents=True)
    (tmp_path / "pkgs" / "ur_description" / "meshes" / "x.stl").write_text("mesh")
    sidecar.write_text('package_dirs = ["pkgs"]\n[end_effector]\nframe = "ee_link"\n')
    robot = load_robot(_erd("ur5"), sea=sidecar, drives=_drives(UR5_JOINTS))
    assert robot.package_dirs == ((tmp_path / "pkgs").resolve(),)
    assert robot.resolve_uri("package://ur_description/meshes/x.stl") == \
        tmp_path / "pkgs" / "ur_description" / "meshes" / "x.stl"
    assert robot.resolve_uri("package://ur_description/meshes/ur5/visual/base.dae") is not None


# ----------------------------------------------------------------------------- [locked]
def test_locked_table_freezes_joints_with_build_reduced_model(tmp_path):
    sidecar = tmp_path / "ur5.sea.toml"
    sidecar.write_text('[end_effector]\nframe = "ee_link"\n[locked]\nshoulder_pan_joint = 0.0\n'
                       'wrist_1_joint = -1.5708\nwrist_2_joint = 0.0\nwrist_3_joint = 0.0\n')
    full = load_robot(_erd("ur5"), drives=_drives(UR5_JOINTS), end_effector="ee_link")
    robot = load_robot(_erd("ur5"), sea=sidecar, drives=_drives(UR5_JOINTS))
    assert robot.joint_names == ("shoulder_lift_joint", "elbow_joint")
    assert robot.locked["wrist_1_joint"] == -1.5708
    q = np.array([-0.7, 1.2])
    np.testing.assert_allclose(robot.end_effector_position(q),
                               full.end_effector_position([0.0, *q, -1.5708, 0.0, 0.0]),
                               atol=1e-12)


@pytest.mark.parametrize("actuated", [2, 3, 4, 5, 6, 7])
def test_seven_joint_arm_with_two_to_seven_actuated(actuated):
    moving = PANDA_ARM[:actuated]
    rest = {"panda_joint4": -1.5, "panda_finger_joint1": 0.02, "panda_finger_joint2": 0.02}
    locked = {name: rest.get(name, 0.0) for name in (*PANDA_ARM[actuated:], *rest)
              if name not in moving}
    robot = load_robot(_erd("panda"), drives=_drives(moving), end_effector="panda_hand",
                       locked=locked)
    assert robot.joint_names == moving and robot.nq == actuated
    assert robot.mass_matrix(np.zeros(actuated)).shape == (actuated, actuated)


def test_missing_drive_points_to_the_sidecar_joint_table_and_locked(tmp_path):
    sidecar = tmp_path / "panda.sea.toml"
    sidecar.write_text('[end_effector]\nframe = "panda_hand"\n[locked]\npanda_joint1 = 0.0\n')
    with pytest.raises(SeaDriveError) as info:
        load_robot(_erd("panda"), sea=sidecar, drives=_drives(PANDA_ARM[1:]))
    message = str(info.value)
    assert "joint[panda_finger_joint1]: this actuated joint has no SEA drive" in message
    assert "[joints.panda_finger_joint1]" in message and "[locked]" in message
    assert str(sidecar) in message


def test_bad_locked_entries(tmp_path):
    sidecar = tmp_path / "bad.sea.toml"
    sidecar.write_text('[end_effector]\nframe = "ee_link"\n[locked]\nwrist_9_joint = 0.0\n')
    with pytest.raises(JointNotFoundError, match=r"locked.wrist_9_joint.*wrist_3_joint"):
        load_robot(_erd("ur5"), sea=sidecar, drives=_drives(UR5_JOINTS))
    sidecar.write_text('[end_effector]\nframe = "ee_link"\n[locked]\nelbow_joint = 4.0\n')
    with pytest.raises(UrdfError, match=r"locked.elbow_joint: outside the joint's range"):
        load_robot(_erd("ur5"), sea=sidecar, drives=_drives(UR5_JOINTS))
    sidecar.write_text('[end_effector]\nframe = "ee_link"\n[locked]\nelbow_joint = "up"\n')
    with pytest.raises(SeaDriveError, match=r"locked.elbow_joint: must be a finite number"):
        load_robot(_erd("ur5"), sea=sidecar, drives=_drives(UR5_JOINTS))


@pytest.mark.parametrize(("name", "welded"), [("b1", "trunk|base|imu"), ("anymal_c", "camera")])
def test_placeholder_and_welded_inertias_load_with_a_warning(name, welded):
    # b1's base (1e-6 entries) and ANYmal's depth cameras (triangle inequality) are welded links:
    # Pinocchio merges them into valid bodies, so they warn and the robot loads.
    from sulpes.errors import UrdfWarning

    path = _erd(name)
    model = pin.buildModelFromUrdf(str(path))
    bodies = [f.name for f in model.frames if f.type == pin.FrameType.BODY]
    with pytest.warns(UrdfWarning) as caught:
        robot = load_robot(path, drives=_drives(model.names[1:]), end_effector=bodies[-1])
    assert robot.nq == model.nv == 12
    assert any(re.search(rf"link\[[^\]]*({welded})[^\]]*\]", str(w.message)) for w in caught)


def test_shipped_panda_sidecar_moves_four_joints():
    from tests.conftest import ROOT

    robot = load_robot(_erd("panda"), sea=ROOT / "urdf" / "panda.sea.toml")
    assert robot.joint_names == ("panda_joint1", "panda_joint2", "panda_joint4", "panda_joint6")
    assert set(robot.locked) == {"panda_joint3", "panda_joint5", "panda_joint7",
                                 "panda_finger_joint1", "panda_finger_joint2"}
    np.testing.assert_array_equal(robot.torque_limit, robot.effort_limit)
