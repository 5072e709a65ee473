"""A wheel (not an editable install) carries the shipped robots and configs and finds them.

The bug this guards against: a wheel install found no shipped URDF because the code took
``str()`` of an ``importlib.resources`` ``MultiplexedPath``.  The wheel is built from a copy of
the project's files (so the checkout gets no ``build/``), installed without dependencies into a
folder outside the checkout, and run from another folder with the dependencies of this venv.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

from tests.conftest import ROOT

_SOURCES = ("pyproject.toml", "README.md", "sulpes", "urdf", "configs", "viz")


@pytest.fixture(scope="module")
def wheel(tmp_path_factory) -> Path:
    source = tmp_path_factory.mktemp("source")
    ignore = shutil.ignore_patterns("__pycache__", "*.pyc")
    for name in _SOURCES:
        if (ROOT / name).is_dir():
            shutil.copytree(ROOT / name, source / name, ignore=ignore)
        else:
            shutil.copy2(ROOT / name, source / name)
    dist = tmp_path_factory.mktemp("dist")
    subprocess.run([sys.executable, "-m", "pip", "wheel", "--quiet", "--no-deps",
                    "--wheel-dir", str(dist), str(source)],
                   check=True, capture_output=True, text=True)
    (built,) = dist.glob("sulpes-*.whl")
    return built


@pytest.fixture(scope="module")
def installed(wheel, tmp_path_factory) -> Path:
    target = tmp_path_factory.mktemp("site")
    subprocess.run([sys.executable, "-m", "pip", "install", "--quiet", "--no-deps",
                    "--target", str(target), str(wheel)],
                   check=True, capture_output=True, text=True)
    return target


def test_wheel_carries_every_package_and_the_shipped_data(wheel):
    names = set(zipfile.ZipFile(wheel).namelist())
    for path in sorted((ROOT / "urdf").glob("*.urdf")) + sorted((ROOT / "urdf").glob("*.toml")):
        assert f"sulpes/urdf/{path.name}" in names
    for path in sorted((ROOT / "configs").glob("*.toml")):
        assert f"sulpes/configs/{path.name}" in names
    packages = [p.parent.relative_to(ROOT / "sulpes") for p in (ROOT / "sulpes").rglob(
        "__init__.py") if "__pycache__" not in p.parts]
    missing = [str(p) for p in packages if "/".join(("sulpes", *p.parts, "__init__.py"))
               not in names]
    assert not missing, f"packages missing from the wheel (add them to pyproject): {missing}"


def _run(installed: Path, cwd: Path, code: str) -> str:
    env = {**os.environ, "PYTHONPATH": str(installed)}
    done = subprocess.run([sys.executable, "-c", code], cwd=cwd, env=env, capture_output=True,
                          text=True, timeout=600)
    assert done.returncode == 0, done.stderr
    return done.stdout


def test_installed_wheel_finds_its_robots_and_configs_from_any_folder(installed, tmp_path):
    out = _run(installed, tmp_path, (
        "import sulpes, sulpes.model.robot as r, sulpes.model.resources as s\n"
        "print(sulpes.__file__)\n"
        "print(s.shipped_urdf())\n"
        "print(s.shipped_config('double_pendulum.toml'))\n"
        "robot = r.load_robot(s.shipped_urdf())\n"
        "print(robot.joint_names)\n"))
    package, urdf, config, joints = out.splitlines()
    assert Path(package).is_relative_to(installed)
    assert Path(urdf) == installed / "sulpes" / "urdf" / "sulpes_arm.urdf"
    assert Path(config) == installed / "sulpes" / "configs" / "double_pendulum.toml"
    assert joints == "('shoulder', 'elbow')"


def test_installed_wheel_runs_the_cli_outside_the_checkout(installed, tmp_path):
    code = ("import sys\nfrom sulpes.commands.launch import main\n"  # the console script's
            "sys.exit(main(sys.argv[1:]))\n")
    env = {**os.environ, "PYTHONPATH": str(installed)}
    for args in (["run", "--duration", "0.2", "--out", "run", "--quiet"],
                 ["run", "--config", "double_pendulum.toml", "--duration", "0.2", "--out",
                  "pendulum", "--quiet"]):
        done = subprocess.run([sys.executable, "-c", code, *args], cwd=tmp_path, env=env,
                              capture_output=True, text=True, timeout=600)
        assert done.returncode == 0, done.stderr
    assert (tmp_path / "run" / "config.toml").is_file()
    assert str(installed) in (tmp_path / "pendulum" / "config.toml").read_text()
