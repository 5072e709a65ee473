"""The end stops' stiffness and damping per joint, from the SEA sidecar or the URDF's drive."""

from __future__ import annotations

import numpy as np
import pytest

from sulpes.errors import SeaDriveError
from sulpes.model.plant import END_STOP_DAMPING, END_STOP_STIFFNESS, EndStops, end_stop_torque
from sulpes.model.robot import load_robot
from sulpes.model.sea import END_STOP_DAMPING as SEA_DAMPING
from sulpes.model.sea import END_STOP_STIFFNESS as SEA_STIFFNESS
from tests.conftest import ARM_URDF

DRIVE = {"shoulder": "motor_inertia = 1.0\nmotor_damping = 0.5\nstiffness = 30.0\n"
                     "damping = 2.0\ntorque_limit = 200.0\n",
         "elbow": "motor_inertia = 0.8\nmotor_damping = 0.3\nstiffness = 30.0\n"
                  "damping = 2.0\ntorque_limit = 150.0\n"}


def _sidecar(tmp_path, extra):
    """A sidecar with both drives of the shipped arm and ``extra[joint]`` lines added."""
    text = "".join(f"[joints.{joint}]\n{numbers}{extra.get(joint, '')}"
                   for joint, numbers in DRIVE.items())
    path = tmp_path / "arm.sea.toml"
    path.write_text(text)
    return path


def test_the_defaults_are_the_plants():
    assert (SEA_STIFFNESS, SEA_DAMPING) == (END_STOP_STIFFNESS, END_STOP_DAMPING)


def test_sidecar_end_stops_reach_the_plant(tmp_path):
    path = _sidecar(tmp_path, {"shoulder": "end_stop_stiffness = 8000.0\n"
                                           "end_stop_damping = 12.5\n"})
    robot = load_robot(ARM_URDF, sea=path)
    stops = EndStops.for_robot(robot)
    # the shoulder's from the sidecar, the elbow's defaulted
    assert stops.stiffness.tolist() == [8000.0, END_STOP_STIFFNESS]
    assert stops.damping.tolist() == [12.5, END_STOP_DAMPING]
    # and the stop pushes back with them: 0.01 rad past the upper end, moving out at 1 rad/s
    high = robot.position_upper[0]
    torque = end_stop_torque(high + 0.01, 1.0, robot.position_lower[0], high,
                             stops.stiffness[0], stops.damping[0])
    assert torque == pytest.approx(-(8000.0 * 0.01 + 12.5 * 1.0))
    # the shipped arm without a sidecar keeps the defaults
    plain = EndStops.for_robot(load_robot(ARM_URDF))
    assert np.all(plain.stiffness == END_STOP_STIFFNESS)
    assert np.all(plain.damping == END_STOP_DAMPING)


@pytest.mark.parametrize(("line", "problem"), [
    ("end_stop_stiffness = 0.0", "must be > 0"),
    ("end_stop_stiffness = -5.0", "must be > 0"),
    ("end_stop_damping = -1.0", "must be >= 0"),
    ("end_stop_stiffness = nan", "must be a finite number"),
    ("end_stop_damping = inf", "must be a finite number"),
    ('end_stop_stiffness = "stiff"', "must be a finite number"),
    ("end_stop_damping = true", "must be a finite number"),
])
def test_bad_end_stop_values_name_the_file_and_the_key(tmp_path, line, problem):
    path = _sidecar(tmp_path, {"elbow": line + "\n"})
    key = line.split(" = ")[0]
    with pytest.raises(SeaDriveError) as info:
        load_robot(ARM_URDF, sea=path)
    message = str(info.value)
    assert f"joints.elbow.{key}" in message and problem in message and str(path) in message


def test_a_misspelt_end_stop_key_suggests_the_right_one(tmp_path):
    path = _sidecar(tmp_path, {"elbow": "end_stop_stifness = 100.0\n"})
    with pytest.raises(SeaDriveError, match=r"joints\.elbow\.end_stop_stifness.*unknown key.*"
                                            r"end_stop_stiffness"):
        load_robot(ARM_URDF, sea=path)


def test_an_end_stop_without_its_drive_is_refused_not_ignored(tmp_path):
    path = tmp_path / "stops_only.sea.toml"
    path.write_text("[joints.elbow]\nend_stop_stiffness = 100.0\n")
    with pytest.raises(SeaDriveError, match=r"joints\.elbow\.end_stop_stiffness: .*needs the "
                                            r"joint's drive"):
        load_robot(ARM_URDF, sea=path)


def test_the_urdf_drive_may_give_its_end_stops(tmp_path):
    text = ARM_URDF.read_text().replace('<sulpes:sea joint="elbow"',
                                        '<sulpes:sea joint="elbow" end_stop_damping="4.5"')
    path = tmp_path / "arm.urdf"
    path.write_text(text)
    stops = EndStops.for_robot(load_robot(path))
    assert stops.damping.tolist() == [END_STOP_DAMPING, 4.5]
    path.write_text(text.replace('end_stop_damping="4.5"', 'end_stop_damping="-4.5"'))
    with pytest.raises(SeaDriveError, match=r"end_stop_damping.*must be >= 0"):
        load_robot(path)
