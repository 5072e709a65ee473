"""Closed-loop regressions of the paper's controllers, and their guards."""

from __future__ import annotations

import numpy as np
import pytest

from sulpes.controllers import (
    Blftc,
    BlftcParams,
    LensParams,
    NnSmc,
    NnSmcParams,
    Uppac,
    UppacParams,
)
from sulpes.errors import ConfigError
from sulpes.signals import Measurement, Reference
from sulpes.studies.metrics import compute_metrics
from sulpes.studies.scenarios import case1, plant_times, run_scenario
from sulpes.tasks import solve_joint_trajectory


@pytest.fixture(scope="module")
def one_second(arm):
    scenario = case1(duration=1.0)
    trajectory = solve_joint_trajectory(arm, scenario.task, plant_times(scenario))
    return {name: (run_scenario(arm, scenario, name, trajectory=trajectory), scenario)
            for name in ("uppac", "nnsmc", "blftc")}


# Regression values of this implementation (case 1, first second, droop-equilibrium start).
EXPECTED_MAE_Z1 = {"uppac": [1.08e-5, 1.05e-5], "nnsmc": [2.80e-4, 6.09e-5],
                   "blftc": [4.51e-8, 5.52e-8]}  # BLFTC saturates the elbow for 2 samples at start


@pytest.mark.parametrize("name", ["uppac", "nnsmc", "blftc"])
def test_one_second_regression(one_second, name):
    result, scenario = one_second[name]
    m = compute_metrics(result, scenario)
    np.testing.assert_allclose(m["motor_error_mae"], EXPECTED_MAE_Z1[name], rtol=0.05)
    assert all(np.isfinite(result.motor_torque).ravel())
    # The motors carry the arm: the spring torque tracks the assistive torque.
    assert max(m["torque_error_mae"]) < 0.02
    assert max(m["endpoint_error_mae"]) < 2e-3


def test_uppac_stays_inside_its_constraints(one_second):
    result, scenario = one_second["uppac"]
    m = compute_metrics(result, scenario)
    assert max(m["max_funnel_ratio"]) < 0.05
    assert max(m["max_velocity_ratio"]) < 1.0
    assert m["guard_events"] == 0
    assert m["funnel_violations"] == [0, 0] and m["velocity_violations"] == [0, 0]


def test_nnsmc_tracks_worse_than_uppac(one_second):
    up = compute_metrics(*one_second["uppac"])["motor_error_mae"]
    nn = compute_metrics(*one_second["nnsmc"])["motor_error_mae"]
    assert sum(nn) > 2 * sum(up)


def measurement(theta_motor, dtheta_motor=(0.0, 0.0), t=0.0):
    z = np.zeros(2)
    return Measurement(t, np.array(theta_motor, dtype=float), np.array(dtheta_motor, dtype=float),
                       z.copy(), z.copy(), z.copy())


REFERENCE = Reference(0.0, np.zeros(2), np.zeros(2), np.zeros(2))


def test_uppac_counts_every_guard():
    c = Uppac(UppacParams(), 2)
    c.step(measurement([0.0, 0.0]), REFERENCE, 1e-4)
    assert c.guard_events == 0
    # z_1 = 0.05 rad is far outside the 0.01 rad funnel: funnel and lens guards fire,
    # and the motor speed 3 rad/s is beyond the 1.5 / 1.0 rad/s lens.
    cmd = c.step(measurement([0.05, 0.0], [3.0, -3.0], t=1e-4), REFERENCE, 1e-4)
    assert c.guard_counts["funnel"] == 1
    assert c.guard_counts["lens"] == 1
    assert c.guard_counts["velocity"] == 2
    assert c.guard_events >= 4
    assert np.all(np.isfinite(cmd.motor_torque))
    assert float(cmd.diagnostics["guard_events"].sum()) == c.guard_events
    c.reset()
    assert c.guard_events == 0


def test_blftc_counts_barrier_clamps():
    c = Blftc(BlftcParams(), 2)
    c.step(measurement([0.0, 0.0]), REFERENCE, 1e-4)
    cmd = c.step(measurement([0.003, -0.001], t=1e-4), REFERENCE, 1e-4)  # k_e = 0.002
    assert c.guard_events == 1
    assert np.all(np.isfinite(cmd.motor_torque))


def test_variants_change_the_command():
    m0, m1 = measurement([0.0, 0.0]), measurement([1e-4, 0.0], [0.01, 0.02], t=1e-4)
    ref1 = Reference(1e-4, np.array([0.001, 0.0]), np.array([0.1, 0.0]), np.zeros(2))

    def second_command(controller):
        controller.step(m0, REFERENCE, 1e-4)
        return controller.step(m1, ref1, 1e-4).motor_torque

    raw = second_command(NnSmc(NnSmcParams(feedforward="raw"), 2))
    none = second_command(NnSmc(NnSmcParams(feedforward="none"), 2))
    low = second_command(NnSmc(NnSmcParams(feedforward="lowpass"), 2))
    assert not np.allclose(raw, none) and not np.allclose(low, none) and not np.allclose(low, raw)
    on = second_command(Blftc(BlftcParams(alpha1_dot=True), 2))
    off = second_command(Blftc(BlftcParams(alpha1_dot=False), 2))
    assert not np.allclose(on, off)
    with pytest.raises(ConfigError, match="nnsmc.feedforward"):
        NnSmc(NnSmcParams(feedforward="maybe"), 2)  # type: ignore[arg-type]


def test_lens_b_is_available():
    c = Uppac(UppacParams(lens=LensParams(shape="B")), 2)
    assert c.lens.params.shape == "B"
    with pytest.raises(ConfigError, match="lens.shape"):
        Uppac(UppacParams(lens=LensParams(shape="C")), 2)  # type: ignore[arg-type]


def test_gains_are_checked():
    with pytest.raises(ConfigError, match="uppac.c1"):
        Uppac(UppacParams(c1=-1.0), 2)
    with pytest.raises(ConfigError, match="needs one entry per joint"):
        Uppac(UppacParams(c2=(1.0, 2.0, 3.0)), 2)
    with pytest.raises(ConfigError, match="μ_b must not exceed"):
        Uppac(UppacParams(lens=LensParams(width=0.02)), 2)


def test_case1_uppac_agrees_with_the_reference_implementation(arm):
    """Issue acceptance: the full 20 s of case 1 within ×2 of SPEC §15's independent code."""
    from sulpes.studies.report import REFERENCE_IMPLEMENTATION

    scenario = case1()
    m = compute_metrics(run_scenario(arm, scenario, "uppac"), scenario)
    for key, reference in REFERENCE_IMPLEMENTATION[1]["uppac"].items():
        for ours, ref in zip(m[key], reference, strict=True):
            assert ref / 2 <= ours <= 2 * ref, (key, ours, ref)
    assert max(m["max_funnel_ratio"]) < 1 and max(m["max_velocity_ratio"]) < 1
    assert m["guard_events"] == 0


@pytest.mark.parametrize("make", [lambda: Uppac(UppacParams(), 2),
                                  lambda: NnSmc(NnSmcParams(), 2)], ids=["uppac", "nnsmc"])
def test_a_scratch_too_short_for_the_features_is_refused(make):
    """The laws keep their RBF inputs and features in the scratch they are given (no
    allocation per call); one too short would be written past its end, so the kernel refuses
    it."""
    from sulpes.controllers.layout import StaleKernelError

    controller = make()
    args = list(controller.kernel_args)
    args[-1] = np.zeros(len(args[-1]) - 1)
    io = np.zeros_like(controller._io)
    with pytest.raises(StaleKernelError, match="scratch"):
        controller.kernel(*args, io, 0.0, 1e-3)
    controller.kernel(*controller.kernel_args, io, 0.0, 1e-3)  # the controller's own: fine
