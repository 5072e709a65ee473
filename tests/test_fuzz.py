"""Fuzzing the loaders with Hypothesis: mutated URDFs, SEA sidecars, run configs and sweep files.

Every mutation (a value replaced by a wrong type, NaN, ±inf or a huge number; a key or an
element removed or added; the file truncated; random bytes written into it) must end in a
typed :class:`~sulpes.errors.SulpesError` whose message names the file, or in a valid load
(for run configs: parse and build the robot, the scenario and the controller; for sweep files:
load and expand).  Any other exception, or a call that takes longer than ``HANG_S``, fails.

Profiles (``SULPES_FUZZ_PROFILE``): ``ci`` (default, ~40 cases per target, well under a minute
in all), ``long`` (2000 cases per target, for a nightly or a pre-release run), ``dev`` (10).
For example::

    SULPES_FUZZ_PROFILE=long .venv/bin/python -m pytest -q tests/test_fuzz.py
"""

from __future__ import annotations

import contextlib
import os
import re
import signal
import tempfile
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from sulpes.errors import SulpesError
from tests.conftest import ROOT

settings.register_profile("dev", max_examples=10, deadline=None,
                          suppress_health_check=[HealthCheck.too_slow])
settings.register_profile("ci", max_examples=40, deadline=None, derandomize=True, database=None,
                          suppress_health_check=[HealthCheck.too_slow])
settings.register_profile("long", max_examples=2000, deadline=None,
                          suppress_health_check=[HealthCheck.too_slow])
PROFILE = os.environ.get("SULPES_FUZZ_PROFILE", "ci")
settings.load_profile(PROFILE)

HANG_S = 30.0
"""A single load that takes longer than this is a hang [s]."""


class HangError(Exception):
    pass


@contextlib.contextmanager
def no_hang(seconds: float = HANG_S) -> Iterator[None]:
    """Fail with :class:`HangError` if the block runs longer than ``seconds`` (POSIX timer)."""
    if not hasattr(signal, "setitimer"):
        yield
        return

    def alarm(signum: int, frame: Any) -> None:
        raise HangError(f"no answer within {seconds:g} s")

    previous = signal.signal(signal.SIGALRM, alarm)
    signal.setitimer(signal.ITIMER_REAL, seconds)
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, previous)


def outcome(path: Path, call: Callable[[], Any], also: str | None = None) -> str:
    """``"ok"`` or ``"error"`` (a SulpesError naming the file, or ``also``: the URDF whose own
    value a sidecar no longer replaces); anything else propagates."""
    try:
        with no_hang():
            call()
    except SulpesError as err:
        assert path.name in str(err) or (also is not None and also in str(err)), \
            f"the error does not name {path.name}: {err}"
        return "error"
    return "ok"


# ------------------------------------------------------------------ mutations
BAD_VALUES = ["nan", "inf", "-inf", "1e308", "-1e308", "1e400", "-1", "0", "", "abc", "1 2 3",
              "0x10", "NaN", "+inf", "1e-320", "99999999999999999999"]
BAD_TOML = ["nan", "inf", "-inf", "1e308", "-1e308", "-1", "0", '"abc"', "true", "[]",
            "[1.0, nan]", '["a", "b"]', "{}", "{ x = 1 }", "99999999999999999999",
            "1979-05-27", "[[1.0], [2.0]]", '""', "0.0", "1e-320"]


def _write(data: bytes, name: str) -> Path:
    folder = Path(tempfile.mkdtemp(prefix="sulpes-fuzz-"))
    path = folder / name
    path.write_bytes(data)
    return path


@st.composite
def raw_mutation(draw: Any, text: str) -> bytes:
    """Truncation or random bytes: the file as a broken disk or transfer leaves it."""
    data = text.encode()
    kind = draw(st.sampled_from(["truncate", "bytes", "insert"]))
    pos = draw(st.integers(0, len(data)))
    if kind == "truncate":
        return data[:pos]
    junk = draw(st.binary(min_size=1, max_size=16))
    if kind == "bytes":
        return data[:pos] + junk + data[pos + len(junk):]
    return data[:pos] + junk + data[pos:]


@st.composite
def xml_mutation(draw: Any, text: str) -> bytes:
    """An attribute's value replaced, an element removed or added, or a raw mutation."""
    attributes = list(re.finditer(r'(\w+)="([^"]*)"', text))
    elements = list(re.finditer(r"<(\w+)\b[^<>]*/>", text))
    kind = draw(st.sampled_from(["attr", "attr", "attr", "drop", "extra", "raw"]))
    if kind == "attr":
        m = draw(st.sampled_from(attributes))
        value = draw(st.one_of(st.sampled_from(BAD_VALUES),
                               st.text(alphabet=st.characters(blacklist_characters='"<&',
                                                              blacklist_categories=("Cs",)),
                                       max_size=8)))
        return (text[:m.start(2)] + value + text[m.end(2):]).encode()
    if kind == "drop":
        m = draw(st.sampled_from(elements))
        return (text[:m.start()] + text[m.end():]).encode()
    if kind == "extra":
        m = draw(st.sampled_from(elements))
        extra = draw(st.sampled_from(['<mass value="1"/>', '<limit lower="0" upper="1"/>',
                                      '<bogus x="1"/>', '<origin xyz="0 0"/>']))
        return (text[:m.end()] + extra + text[m.end():]).encode()
    return draw(raw_mutation(text))


@st.composite
def toml_mutation(draw: Any, text: str) -> bytes:
    """A value replaced by a wrong one, a key removed or added, or a raw mutation."""
    lines = text.splitlines()
    keyed = [i for i, line in enumerate(lines) if re.match(r"\s*[\w\"'.-]+\s*=", line)]
    headers = [i for i, line in enumerate(lines) if line.lstrip().startswith("[")]
    kind = draw(st.sampled_from(["value", "value", "value", "drop", "extra", "raw"]))
    if kind == "value" and keyed:
        i = draw(st.sampled_from(keyed))
        key = lines[i].split("=", 1)[0]
        lines[i] = f"{key}= {draw(st.sampled_from(BAD_TOML))}"
    elif kind == "drop" and keyed:
        del lines[draw(st.sampled_from(keyed))]
    elif kind == "extra" and headers:
        i = draw(st.sampled_from(headers))
        lines.insert(i + 1, f"{draw(st.sampled_from(['bogus', 'Duration', 'seed', 'x.y']))} = "
                            f"{draw(st.sampled_from(BAD_TOML))}")
    else:
        return draw(raw_mutation(text))
    return ("\n".join(lines) + "\n").encode()


# ------------------------------------------------------------------ targets
ARM = (ROOT / "urdf" / "sulpes_arm.urdf").read_text()


@given(data=xml_mutation(ARM))
def test_mutated_urdf(data):
    from sulpes.model.robot import load_robot

    path = _write(data, "arm.urdf")
    outcome(path, lambda: load_robot(path))


def _pendulum() -> str:
    example_robot_data = pytest.importorskip("example_robot_data")
    sub = "double_pendulum_description/urdf/double_pendulum.urdf"
    return f"{example_robot_data.getModelPath(sub)}/{sub}"


SIDECAR = (ROOT / "urdf" / "double_pendulum.sea.toml").read_text()


@given(data=toml_mutation(SIDECAR))
def test_mutated_sidecar(data):
    from sulpes.model.robot import load_robot

    urdf = _pendulum()
    path = _write(data, "pendulum.sea.toml")
    outcome(path, lambda: load_robot(urdf, sea=path), also=urdf)


RUN_CONFIG = (ROOT / "configs" / "sulpes_arm_3dof.toml").read_text().replace(
    '"../urdf/', f'"{ROOT / "urdf"}/')


def _build(path: Path) -> None:
    from sulpes.studies.config import load_config
    from sulpes.studies.scenarios import make_controller

    config = load_config(path)
    robot = config.load_robot()
    scenario = config.scenario_for(robot)
    make_controller(scenario, config.controller, robot.nq)


@given(data=toml_mutation(RUN_CONFIG))
def test_mutated_run_config(data):
    path = _write(data, "run.toml")
    outcome(path, lambda: _build(path))


SWEEPS = [
    """[sweep]
mode = "grid"
duration = 0.02
seed = 1
[sweep.parameters]
"uppac.c1" = [100.0, 200.0]
"patient.activity" = [0.1, 0.5]
"mismatch.mass_scale" = [1.0, 1.5]
""",
    """[sweep]
mode = "random"
samples = 3
seed = 2
[sweep.parameters]
"uppac.c2" = {low = 200.0, high = 1000.0, log = true}
"mismatch.stiffness_scale" = {low = 0.7, high = 1.3}
""",
]


def _sweep(path: Path) -> None:
    from sulpes.sweep import expand, load_sweep

    expand(load_sweep(path))


@given(data=st.sampled_from(SWEEPS).flatmap(toml_mutation))
def test_mutated_sweep_file(data):
    path = _write(data, "sweep.toml")
    outcome(path, lambda: _sweep(path))


def test_the_unmutated_files_load():
    """The fuzzers start from valid files (else every case would be an error)."""
    for name, text, call in [("arm.urdf", ARM, None), ("run.toml", RUN_CONFIG, _build),
                             ("sweep.toml", SWEEPS[0], _sweep), ("sweep.toml", SWEEPS[1], _sweep)]:
        path = _write(text.encode(), name)
        if call is None:
            from sulpes.model.robot import load_robot

            assert outcome(path, lambda p=path: load_robot(p)) == "ok"
        else:
            assert outcome(path, lambda p=path, c=call: c(p)) == "ok"


# ------------------------------------------------------------------ what the fuzzers found
# Each case below is one bug found by the fuzzers above, in a loader this module's authors do
# not own (robot and config loading); each fails until the loader is fixed.
def _sidecar_with(old: str, new: str) -> Path:
    assert old in SIDECAR
    return _write(SIDECAR.replace(old, new, 1).encode(), "pendulum.sea.toml")


def _sulpes_error_naming(path: Path, call: Callable[[], Any], *words: str) -> None:
    with pytest.raises(SulpesError) as info, no_hang():
        call()
    for word in (path.name, *words):
        assert word in str(info.value), f"{word!r} not in: {info.value}"


def test_found_urdf_with_an_unknown_xml_encoding():
    from sulpes.model.robot import load_robot

    path = _write(ARM.replace('encoding="utf-8"', 'encoding="nan"', 1).encode(), "arm.urdf")
    _sulpes_error_naming(path, lambda: load_robot(path))  # today: LookupError from ElementTree


def test_found_urdf_with_a_huge_inertia():
    from sulpes.model.robot import load_robot

    path = _write(ARM.replace('iyy="0.0225"', 'iyy="1e308"', 1).encode(), "arm.urdf")
    # today: numpy LinAlgError "Eigenvalues did not converge" from urdf_checks._inertia_problem
    _sulpes_error_naming(path, lambda: load_robot(path), "upper_arm")


def test_found_sidecar_that_is_not_utf8():
    from sulpes.model.robot import load_robot

    path = _write(SIDECAR.encode() + b"\xda\x00", "pendulum.sea.toml")
    # today: UnicodeDecodeError from sidecar.read_sidecar (path.read_text())
    _sulpes_error_naming(path, lambda: load_robot(_pendulum(), sea=path))


def test_found_sidecar_frame_of_the_wrong_type():
    from sulpes.model.robot import load_robot

    path = _sidecar_with('frame = "link2"', "frame = nan")
    # today: FrameNotFoundError naming the URDF, not the sidecar that set the frame
    _sulpes_error_naming(path, lambda: load_robot(_pendulum(), sea=path), "end_effector.frame")


def test_sidecar_limit_errors_name_the_sidecar():
    from sulpes.model.robot import load_robot

    path = _sidecar_with("velocity = 5.0", "velocity = 0.0")
    _sulpes_error_naming(path, lambda: load_robot(_pendulum(), sea=path),
                         "joints.joint1.velocity")


def test_found_run_config_that_is_not_utf8():
    path = _write(RUN_CONFIG.encode() + b"\xa4", "run.toml")
    _sulpes_error_naming(path, lambda: _build(path))  # today: UnicodeDecodeError (read_toml)


def test_found_run_config_errors_from_building_name_no_file():
    lines = [line for line in RUN_CONFIG.splitlines()
             if not line.startswith(("urdf = ", "posture = "))]
    path = _write(("\n".join(lines) + "\n").encode(), "run.toml")
    # Without [robot] urdf the 2-DOF arm is loaded with the 3-DOF gains: today a ConfigError
    # "impedance_stiffness: needs one entry per joint (2)" that does not name run.toml.
    _sulpes_error_naming(path, lambda: _build(path), "impedance_stiffness")


def test_found_run_config_with_an_empty_posture():
    path = _write(RUN_CONFIG.replace("posture = [-0.25, 1.35, 0.0]", "posture = []").encode(),
                  "run.toml")
    # found by the long profile: a ConfigError "ik.posture: needs 3 finite joint angles
    # (got [])" that does not name run.toml
    _sulpes_error_naming(path, lambda: _build(path), "ik.posture")
