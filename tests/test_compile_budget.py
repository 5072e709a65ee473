"""A run compiles each kernel it needs once (issue #17 item 4: a first run within its budget).

numba compiles a function once per argument-type signature, and a constant passed from
compiled code is a signature of its own (``Literal[int](4)``): ``rk4_stage(4, ...)``,
``rk4_stage(0, ...)`` … once compiled six copies of the RK4 stage, each seconds long on a first
run.  Whole-array uses of the scalar laws compiled array copies of them for numpy's work.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap

import numpy as np
import pytest

from sulpes.controllers.outer import impedance_torque, impedance_torques
from sulpes.model.plant_kernel import spring_torque, spring_torques

_PROBE = textwrap.dedent("""
    import json, sys
    from numba.core import types
    from numba.core.registry import CPUDispatcher
    from sulpes.studies.metrics import compute_metrics
    from sulpes.studies.scenarios import case1, run_scenario
    from sulpes.model.robot import load_robot, shipped_urdf

    scenario = case1(duration=0.01)
    compute_metrics(run_scenario(load_robot(shipped_urdf()), scenario, "uppac"), scenario)
    found = {}
    for name, module in list(sys.modules.items()):
        if not name.startswith("sulpes"):
            continue
        for attr, value in vars(module).items():
            if isinstance(value, CPUDispatcher):
                found[f"{value.py_func.__module__}.{value.py_func.__qualname__}"] = [
                    [str(a) for a in sig] for sig in value.signatures]
    print(json.dumps(found))
""")


@pytest.fixture(scope="module")
def compiled(tmp_path_factory) -> dict[str, list[list[str]]]:
    """Every kernel of the package that a short compiled UPPAC run and its metrics compiled,
    with its signatures, in a process of its own with an empty numba cache (a kernel loaded
    from the cache does not compile what it calls, so only a first run shows them all)."""
    env = {k: v for k, v in os.environ.items() if k != "NUMBA_DISABLE_JIT"}
    env["NUMBA_CACHE_DIR"] = str(tmp_path_factory.mktemp("numba"))
    done = subprocess.run([sys.executable, "-c", _PROBE], env=env, capture_output=True,
                          text=True, timeout=900, check=False)
    assert done.returncode == 0, done.stderr
    return json.loads(done.stdout.strip().splitlines()[-1])


def test_a_run_compiles_each_kernel_it_uses_once(compiled):
    assert "sulpes.model.featherstone.aba" in compiled and "sulpes.sim.ticks.sense" in compiled
    twice = {name: sigs for name, sigs in compiled.items() if len(sigs) > 1}
    assert twice == {}


def test_the_rk4_stage_is_compiled_for_an_integer_stage_not_a_literal_one(compiled):
    (signature,) = compiled["sulpes.model.plant_kernel.rk4_stage"]
    assert signature[0] == "int64" and signature[-1] == "int64", signature


def test_the_scalar_laws_are_compiled_for_numbers_only(compiled):
    for name in ("sulpes.model.plant_kernel.spring_torque",
                 "sulpes.controllers.outer.impedance_torque"):
        assert compiled[name] == [["float64"] * 6], name


def test_the_whole_array_laws_give_the_compiled_laws_numbers():
    rng = np.random.default_rng(3)
    k, b = rng.uniform(50, 200, 2), rng.uniform(0.5, 3, 2)
    a, c, d, e = (rng.normal(size=(40, 2)) for _ in range(4))
    np.testing.assert_array_equal(spring_torques(k, b, a, c, d, e),
                                  spring_torque(k, b, a, c, d, e))
    np.testing.assert_array_equal(impedance_torques(k, b, a, c, d, e),
                                  impedance_torque(k, b, a, c, d, e))
    assert spring_torques(1.0, 2.0, 3.0, 1.0, 1.0, 0.5).shape == ()
    assert json.dumps(float(spring_torques(1.0, 2.0, 3.0, 1.0, 1.0, 0.5))) == "3.0"
