"""URDF loading: the shipped arm matches SPEC §2, and bad descriptions raise typed errors."""

from __future__ import annotations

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
from sulpes.robot import load_robot, shipped_urdf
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
        ('<mass value="3.0"/>', '<mass value="-3.0"/>', UrdfError, r"mass must be > 0 .*'-3.0'"),
        ('<mass value="3.0"/>', '<mass value="0"/>', UrdfError, r"mass must be > 0"),
        ('<mass value="1.2"/>', '<mass value="heavy"/>', UrdfError,
         r"link\[forearm\]/inertial/mass/@value: not a number \(got 'heavy'\)"),
        ('iyy="0.0225"', 'iyy="-0.0225"', UrdfError,
         r"link\[upper_arm\]/inertial/inertia: not a physically valid inertia"),
        ('izz="0.009"', 'izz="0.05"', UrdfError, r"triangle inequality"),
        ('lower="0.0" upper="2.7"', 'lower="2.7" upper="0.0"', UrdfError,
         r"joint\[elbow\]/limit: the limits are inverted"),
        ('effort="150" velocity="3.0"', 'effort="150" velocity="0"', UrdfError,
         r"joint\[elbow\]/limit/@velocity: the speed limit must be > 0"),
        ('type="revolute">\n    <parent link="upper_arm"/>', 'type="continuous">\n    <parent link="upper_arm"/>',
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
