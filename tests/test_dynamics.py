"""The compiled ABA (sulpes.model.dynamics) against its oracle, pin.aba, and the runs built on it."""

from __future__ import annotations

import math
import warnings

import numpy as np
import pinocchio as pin
import pytest

from sulpes.errors import ConfigError
from sulpes.model import dynamics
from sulpes.model.dynamics import AGREEMENT, CompiledDynamics, CompiledDynamicsWarning
from sulpes.model.resources import example_robot_data_urdf
from sulpes.model.robot import load_robot
from sulpes.sim.loop import simulate
from sulpes.studies.scenarios import case1, make_controller
from tests.conftest import ROOT


def _shipped_robots():
    yield "sulpes_arm", load_robot("sulpes_arm")
    yield "sulpes_arm_3dof", load_robot(ROOT / "urdf" / "sulpes_arm_3dof.urdf")
    for name, sidecar in (("panda", "panda.sea.toml"), ("ur5", "ur5.sea.toml"),
                          ("double_pendulum", "double_pendulum.sea.toml")):
        yield name, load_robot(example_robot_data_urdf(name), sea=ROOT / "urdf" / sidecar)


def _tree_model(seed: int) -> pin.Model:
    """A branching tree of every supported joint kind, random axes, placements, inertias and
    armature: the parent bookkeeping and the prismatic paths, which the shipped arms do not
    reach."""
    rng = np.random.default_rng(seed)
    model = pin.Model()
    kinds = [pin.JointModelRX, pin.JointModelRY, pin.JointModelRZ, pin.JointModelPX,
             pin.JointModelPY, pin.JointModelPZ]
    for i in range(9):
        parent = 0 if i < 2 else int(rng.integers(0, i + 1))  # two roots, then any earlier joint
        if i % 4 == 3:
            axis = rng.normal(size=3)
            joint = (pin.JointModelRevoluteUnaligned if i % 8 == 3 else
                     pin.JointModelPrismaticUnaligned)(*(axis / np.linalg.norm(axis)))
        else:
            joint = kinds[i % len(kinds)]()
        placement = pin.SE3(pin.exp3(rng.normal(size=3)), rng.normal(scale=0.3, size=3))
        jid = model.addJoint(parent, joint, placement, f"j{i}")
        model.appendBodyToJoint(jid, pin.Inertia.Random(), pin.SE3.Identity())
    model.armature = rng.uniform(0.0, 0.05, model.nv)
    model.lowerPositionLimit = -np.ones(model.nq)
    model.upperPositionLimit = np.ones(model.nq)
    return model


def _panda_with_fingers() -> pin.Model:
    """Franka's Panda as its URDF ships: 7 revolute joints and two prismatic fingers (one of
    them about an unaligned axis in Pinocchio's parse)."""
    return pin.buildModelFromUrdf(str(example_robot_data_urdf("panda")))


@pytest.mark.parametrize("name,robot", list(_shipped_robots()), ids=lambda v: v
                         if isinstance(v, str) else "")
def test_aba_agrees_with_pinocchio_on_every_shipped_robot(name, robot):
    compiled = CompiledDynamics.from_model(robot.model)
    error = compiled.disagreement(robot.model, np.random.default_rng(3), 300)
    assert error <= AGREEMENT, name
    assert dynamics.compiled_dynamics(robot.model) is not None


@pytest.mark.parametrize("model", [_panda_with_fingers(), _tree_model(1), _tree_model(2)],
                         ids=["panda_fingers", "tree1", "tree2"])
def test_aba_agrees_with_pinocchio_on_trees_prismatic_joints_and_armature(model):
    compiled = CompiledDynamics.from_model(model)
    assert compiled.disagreement(model, np.random.default_rng(5), 300) <= AGREEMENT
    # a hand-picked state too: every joint moving, large torques
    q = np.linspace(-0.9, 0.9, model.nq)
    v = np.linspace(2.0, -3.0, model.nv)
    tau = np.linspace(-40.0, 25.0, model.nv)
    expected = pin.aba(model, model.createData(), q, v, tau)
    np.testing.assert_allclose(compiled.forward(q, v, tau), expected, rtol=1e-11,
                               atol=1e-11 * max(1.0, float(np.abs(expected).max())))


def test_a_wrong_model_fails_the_check():
    # the check is evidence only if it can fail: a planted error in one inertia is caught
    robot = load_robot("sulpes_arm")
    compiled = CompiledDynamics.from_model(robot.model)
    compiled.const[1, dynamics.C_INERTIA] *= 1.0 + 1e-6  # the elbow link's mass, in one entry
    assert compiled.disagreement(robot.model, np.random.default_rng(0), 16) > AGREEMENT


def test_unsupported_joint_is_refused_with_a_warning_and_none():
    model = pin.Model()
    jid = model.addJoint(0, pin.JointModelSpherical(), pin.SE3.Identity(), "ball")
    model.appendBodyToJoint(jid, pin.Inertia.Random(), pin.SE3.Identity())
    with pytest.raises(ValueError, match="one coordinate per joint"):
        CompiledDynamics.from_model(model)
    with pytest.warns(CompiledDynamicsWarning, match="uses pin.aba"):
        assert dynamics.compiled_dynamics(model, label="a ball joint") is None


def test_environment_chooses_pinocchio_and_rejects_nonsense(monkeypatch):
    robot = load_robot("sulpes_arm")
    monkeypatch.setenv("SULPES_DYNAMICS", "pinocchio")
    assert dynamics.compiled_dynamics(robot.model) is None
    monkeypatch.setenv("SULPES_DYNAMICS", "fast")
    with pytest.raises(ConfigError, match="SULPES_DYNAMICS"):
        dynamics.compiled_dynamics(robot.model)


def _case1_run(robot, duration=0.5, **kwargs):
    scenario = case1(duration)
    controller = make_controller(scenario, "uppac", robot.nq)
    return simulate(robot, controller, task=scenario.task, patient=scenario.patient,
                    duration=duration, plant_dt=scenario.dt, **kwargs)


def test_whole_run_matches_the_pin_aba_path(monkeypatch):
    robot = load_robot("sulpes_arm")
    compiled = _case1_run(robot)
    monkeypatch.setenv("SULPES_DYNAMICS", "pinocchio")
    oracle = _case1_run(robot)
    assert compiled.metadata["dynamics"] == "native"
    assert oracle.metadata["dynamics"] == "pinocchio"
    # the same arithmetic but the ABA's rounding (≤ 1e-15 relative): 0.5 s of case 1 stays
    # within round-off of the oracle
    np.testing.assert_allclose(compiled.theta_link, oracle.theta_link, rtol=0, atol=1e-12)
    np.testing.assert_allclose(compiled.motor_torque, oracle.motor_torque, rtol=0, atol=1e-7)


def test_refused_dynamics_fall_back_to_pin_aba_and_say_so(monkeypatch):
    robot = load_robot("sulpes_arm")
    monkeypatch.setattr(dynamics, "AGREEMENT", -1.0)  # nothing can agree: the check refuses
    monkeypatch.setattr(dynamics, "_BUILT", type(dynamics._BUILT)())
    with pytest.warns(CompiledDynamicsWarning, match="differs from pin.aba"):
        result = _case1_run(robot, duration=0.1)
    assert result.metadata["dynamics"] == "pinocchio"
    assert math.isfinite(float(result.theta_link[-1, 0]))


def test_supervised_run_uses_the_compiled_plant_too(monkeypatch):
    from sulpes.safety import Supervisor, SupervisorParams

    robot = load_robot("sulpes_arm")
    supervisor = Supervisor(SupervisorParams.for_robot(robot), robot.nq)
    with warnings.catch_warnings():
        warnings.simplefilter("error", CompiledDynamicsWarning)
        compiled = _case1_run(robot, duration=0.2, supervisor=supervisor)
    monkeypatch.setenv("SULPES_DYNAMICS", "pinocchio")
    supervisor = Supervisor(SupervisorParams.for_robot(robot), robot.nq)
    oracle = _case1_run(robot, duration=0.2, supervisor=supervisor)
    assert compiled.metadata["dynamics"] == "native"
    np.testing.assert_allclose(compiled.theta_link, oracle.theta_link, rtol=0, atol=1e-12)


def test_cache_stamp_covers_what_a_compiled_function_carries():
    # numba checks a cached function against its own file; a kernel carries the code of what it
    # calls, so the stamp of the RK4 stage's module must cover the patient law's (the patient
    # inside the RK4 stage), and a compiled run's the plant, the ticks and the dynamics
    from pathlib import Path

    from sulpes import jit
    from sulpes.model.dynamics import aba
    from sulpes.model.patient import patient_law
    from sulpes.model.plant import rk4_stage
    from sulpes.sim import runner
    from sulpes.sim.ticks import sense

    def home(kernel):
        return Path(kernel.py_func.__code__.co_filename).name

    stage_module = rk4_stage.py_func.__code__.co_filename
    names = {p.name for p in jit.module_closure(stage_module)}
    assert {home(rk4_stage), home(patient_law), "jit.py"} <= names
    assert "uppac.py" not in names  # a change to a controller does not recompile the plant
    run_names = {p.name for p in jit.module_closure(runner.__file__)}
    assert {"runner.py", home(rk4_stage), home(patient_law), home(sense), home(aba)} \
        <= run_names
    assert jit.module_stamp(stage_module) != jit.module_stamp(runner.__file__)
    assert all(Path(p).is_file() for p in jit.module_closure(runner.__file__))


def test_a_users_kernel_that_imports_sulpes_is_stamped_with_what_it_imports(tmp_path):
    # a user's kernel reads sulpes constants (IO_ROWS, the layouts) and numba checks a cached
    # function against its own file only: without sulpes in its stamp, a new sulpes (one more
    # I/O row) left a user's kernel writing its diagnostics into the wrong row
    from sulpes import jit
    from sulpes.jit import _install_locators, _PackageStamp

    _install_locators()
    user = tmp_path / "my_law.py"
    user.write_text("from sulpes.signals import IO_ROWS\n\ndef law(io):\n    io[IO_ROWS] = 1\n")
    plain = tmp_path / "plain.py"
    plain.write_text("def law(io):\n    io[0] = 1\n")
    stamp = jit.imported_stamp(str(user))
    assert stamp and stamp == jit.imported_stamp(str(user))  # over signals.py and its imports
    assert jit.imported_stamp(str(plain)) == ""
    namespace: dict = {}
    exec(compile(user.read_text(), str(user), "exec"), namespace)
    locator = next(loc for loc in (cls.from_function(namespace["law"], str(user))
                                   for cls in __import__("numba").core.caching.CacheImpl
                                   ._locator_classes) if loc is not None)
    assert isinstance(locator, _PackageStamp)
    assert locator.get_source_stamp()[-1] == stamp
    assert _PackageStamp.from_function.__func__(_PackageStamp, namespace["law"],
                                                str(plain)) is None


@pytest.mark.parametrize("name,robot", list(_shipped_robots()), ids=lambda v: v
                         if isinstance(v, str) else "")
def test_forward_kinematics_agrees_with_pinocchio(name, robot):
    # the task point of every logged sample (SimulationResult.p_endpoint) comes from the
    # compiled kinematics: the same as Robot.end_effector_position at random states
    from sulpes.sim.loop_result import endpoint_positions

    compiled = CompiledDynamics.from_model(robot.model)
    assert compiled.kinematics_disagreement(robot.model, np.random.default_rng(9), 40) < 1e-12
    rng = np.random.default_rng(4)
    low, high = robot.model.lowerPositionLimit, robot.model.upperPositionLimit
    theta = rng.uniform(np.maximum(low, -3), np.minimum(high, 3), size=(25, robot.nq))
    expected = np.array([robot.end_effector_position(q) for q in theta])
    np.testing.assert_allclose(endpoint_positions(robot, theta), expected, rtol=0, atol=1e-12)


def test_forward_kinematics_check_can_fail():
    robot = load_robot("sulpes_arm")
    compiled = CompiledDynamics.from_model(robot.model)
    compiled.const[1, dynamics.C_P0] += 1e-6  # the elbow's placement, 1 µm off
    assert compiled.kinematics_disagreement(robot.model, np.random.default_rng(0), 4) > 1e-7
