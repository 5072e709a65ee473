"""The generated C ABA (sulpes.model.native) against pin.aba, its cache, and its fallbacks."""

from __future__ import annotations

import dataclasses
import math
import os
import subprocess
import sys
import warnings

import numpy as np
import pinocchio as pin
import pytest

from sulpes.model import dynamics, native
from sulpes.model.dynamics import AGREEMENT, CompiledDynamics, CompiledDynamicsWarning
from sulpes.model.robot import load_robot
from tests.test_dynamics import _case1_run, _panda_with_fingers, _shipped_robots, _tree_model


@pytest.fixture
def cache(tmp_path, monkeypatch):
    """A cache folder of this test's own, and no model's dynamics remembered."""
    monkeypatch.setenv("SULPES_CACHE_DIR", str(tmp_path))
    monkeypatch.setattr(dynamics, "_BUILT", type(dynamics._BUILT)())
    return tmp_path / "aba"


def _native(model):
    numba_path = CompiledDynamics.from_model(model)
    return dataclasses.replace(numba_path, native=native.build(numba_path.const))


@pytest.mark.parametrize("model", [r.model for _, r in _shipped_robots()]
                         + [_panda_with_fingers(), _tree_model(1), _tree_model(2)],
                         ids=[n for n, _ in _shipped_robots()] + ["panda_fingers", "tree1",
                                                                  "tree2"])
def test_generated_aba_agrees_with_pinocchio(model):
    compiled = _native(model)
    assert compiled.kind == "native" and compiled.entry != 0
    assert compiled.disagreement(model, np.random.default_rng(11), 300) <= AGREEMENT
    q = np.linspace(-0.9, 0.9, model.nq)
    v = np.linspace(2.0, -3.0, model.nv)
    tau = np.linspace(-40.0, 25.0, model.nv)
    expected = pin.aba(model, model.createData(), q, v, tau)
    scale = max(1.0, float(np.abs(expected).max()))
    np.testing.assert_allclose(compiled.forward(q, v, tau), expected, rtol=0, atol=1e-11 * scale)
    # through ctypes too, the same library
    np.testing.assert_allclose(compiled.native.forward(compiled.const, q, v, tau),
                               compiled.forward(q, v, tau), rtol=0, atol=0)


def test_inertias_are_inputs_so_one_library_serves_every_mass(cache):
    robot = load_robot("sulpes_arm")
    model = robot.model
    heavier = model.copy()
    heavier.inertias[2] = pin.Inertia(model.inertias[2].mass * 1.7,
                                      model.inertias[2].lever * 0.8,
                                      model.inertias[2].inertia * 1.3)
    heavier.armature = np.array([0.01, 0.02])
    first, second = _native(model), _native(heavier)
    assert first.native.path == second.native.path  # the same structure: one build
    assert first.native.compiled and not second.native.compiled
    assert second.disagreement(heavier, np.random.default_rng(2), 100) <= AGREEMENT
    # ... and the library reads them: the heavier arm's numbers are not the first arm's
    q, v, tau = np.array([0.3, 0.5]), np.array([0.2, -0.1]), np.array([1.0, 2.0])
    assert np.max(np.abs(first.forward(q, v, tau) - second.forward(q, v, tau))) > 1e-3


def test_the_check_catches_a_library_of_another_structure(cache):
    # the check is evidence only if it can fail: a library built for an elbow placed 1 µm off
    # (a structural constant, baked into the C) differs from pin.aba by more than the tolerance
    model = load_robot("sulpes_arm").model
    compiled = CompiledDynamics.from_model(model)
    tilted = compiled.const.copy()
    tilted[1, dynamics.C_P0] += 1e-6
    wrong = dataclasses.replace(compiled, native=native.build(tilted))
    assert wrong.disagreement(model, np.random.default_rng(0), 32) > AGREEMENT


def test_cache_is_reused_and_a_damaged_file_is_rebuilt(cache):
    const = CompiledDynamics.from_model(load_robot("sulpes_arm").model).const
    built = native.build(const)
    assert built.compiled and built.path.parent == cache and built.path.with_suffix(".c").exists()
    assert not native.build(const).compiled
    assert [p.name for p in cache.iterdir() if p.name.startswith(".build-")] == []
    damaged = cache / "aba-2-damaged.so"
    damaged.write_bytes(b"not a library")
    with pytest.raises(native.NativeUnavailableError, match="does not load"):
        native._load(damaged, compiled=False)


def test_no_compiler_leaves_the_numba_aba_and_says_so(cache, monkeypatch):
    monkeypatch.setenv("CC", str(cache / "no-such-compiler"))
    robot = load_robot("sulpes_arm")
    with pytest.warns(CompiledDynamicsWarning, match="unavailable.*numba ABA"):
        result = _case1_run(robot, duration=0.1)
    assert result.metadata["dynamics"] == "numba"
    assert math.isfinite(float(result.theta_link[-1, 0]))


def test_a_refused_library_leaves_the_numba_aba(cache, monkeypatch):
    real = native.build

    def tilted(const):
        other = const.copy()
        other[1, dynamics.C_P0] += 1e-3  # the elbow 1 mm off
        return real(other)

    monkeypatch.setattr(dynamics, "build_native", tilted)
    with pytest.warns(CompiledDynamicsWarning, match="generated C forward dynamics refused"):
        chosen = dynamics.compiled_dynamics(load_robot("sulpes_arm").model)
    assert chosen is not None and chosen.kind == "numba"


def test_environment_chooses_the_numba_aba(cache, monkeypatch):
    model = load_robot("sulpes_arm").model
    with warnings.catch_warnings():
        warnings.simplefilter("error", CompiledDynamicsWarning)
        assert dynamics.compiled_dynamics(model).kind == "native"
        monkeypatch.setenv("SULPES_DYNAMICS", "numba")
        assert dynamics.compiled_dynamics(model).kind == "numba"


def test_whole_runs_on_the_three_paths_agree(cache, monkeypatch):
    robot = load_robot("sulpes_arm")
    runs = {}
    for choice in ("compiled", "numba", "pinocchio"):
        monkeypatch.setenv("SULPES_DYNAMICS", choice)
        runs[choice] = _case1_run(robot)
    assert [r.metadata["dynamics"] for r in runs.values()] == ["native", "numba", "pinocchio"]
    for other in ("numba", "pinocchio"):
        np.testing.assert_allclose(runs["compiled"].theta_link, runs[other].theta_link, rtol=0,
                                   atol=1e-12)
        np.testing.assert_allclose(runs["compiled"].motor_torque, runs[other].motor_torque,
                                   rtol=0, atol=1e-7)


def test_a_run_on_the_generated_aba_compiles_no_numba_aba(tmp_path):
    # "compile only what a run needs": the numba ABA (seconds to compile on a first run) is
    # reached only through its C entry, which a run on the generated C ABA never asks for
    script = (
        "import sulpes\n"
        "from sulpes.model import featherstone\n"
        "from sulpes.studies.scenarios import case1, run_scenario\n"
        "result = run_scenario(sulpes.load_robot('sulpes_arm'), case1(0.05), 'uppac')\n"
        "print(result.metadata['dynamics'], len(featherstone.aba.signatures), "
        "len(featherstone._ENTRY))\n")
    env = {**os.environ, "SULPES_CACHE_DIR": str(tmp_path)}
    done = subprocess.run([sys.executable, "-c", script], env=env, capture_output=True,
                          text=True, timeout=600, check=True)
    assert done.stdout.split() == ["native", "0", "0"], done.stderr[-2000:]


def test_no_entry_gives_nan_not_a_crash():
    compiled = CompiledDynamics.from_model(load_robot("sulpes_arm").model)
    out = np.zeros(2)
    native.forward(compiled.const, compiled.work, 0, np.zeros(2), np.zeros(2), np.zeros(2), out)
    assert np.isnan(out).all()
