from __future__ import annotations

from pathlib import Path

import pytest

import sulpes.future  # noqa: F401  (registers the future-work controllers by name)
from sulpes.model.robot import Robot, load_robot

ROOT = Path(__file__).resolve().parents[1]
ARM_URDF = ROOT / "urdf" / "sulpes_arm.urdf"


@pytest.fixture(scope="session")
def arm() -> Robot:
    return load_robot(ARM_URDF)


@pytest.fixture()
def arm_text() -> str:
    return ARM_URDF.read_text()


@pytest.fixture()
def write_urdf(tmp_path: Path):
    """Write a (modified) URDF text to a temporary file and return its path."""

    def write(text: str, name: str = "robot.urdf") -> Path:
        path = tmp_path / name
        path.write_text(text)
        return path

    return write
