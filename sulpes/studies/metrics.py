"""The paper's Table 1 and Table 2 metrics, from a simulation result (SPEC §13).

For a signal e sampled at the control period over the run: MAE = mean |e|, STD = population
standard deviation, and u̇ by first difference.  Each metric is per joint (or per in-plane axis of
the end point) and is computed over the full run and again over the "steady" window t > 2 s.

The end point is reported in full under ``"endpoint"`` (metres): the 3-D distance of the hand
from P_d first (``distance_mae``, ``distance_std``, ``distance_max``), then the error
P_d − p along each world axis (``world_mae``/``world_std``: ``x``, ``y``, ``z``), along the task
plane's axes (``plane_mae``/``plane_std``: ``u``, ``v``, the paper's x and y; ``plane_axes``
gives them in the world frame) and out of that plane (``normal_mae``, ``normal_std``, along
u × v).  The lists ``endpoint_error_mae``/``endpoint_error_std`` are the plane's u, v (the
paper's Tables 1–2 columns), kept for the tables that compare with the paper.

``saturated_samples`` counts the samples where the applied torque differs from the controller's
command: the drive's saturation, or a supervisor's limits.

The constraint ratios measure every controller against UPPAC's own constraint definitions — the
funnel (13)–(14) on z_1 and the lens (~50) on θ̇_m — so the baselines' violations show:

* funnel ratio: z_1/μ_zu where z_1 ≥ 0, −z_1/μ_zl below; ≥ 1 is outside the funnel;
* velocity ratio: |θ̇_m|/μ_x(z_1); ≥ 1 violates, and it is infinite where the lens has closed.

z_1 = θ_m − θ_r is evaluated on the true state: θ_r = θ_l + Δθ with the true link angle and the
controller's admittance deflection Δθ (its θ_r minus the link angle it measured), so that
sensor noise on the link encoder does not pass for tracking error.  Without noise this is the
controller's own z_1.  The torque
error τ_r − τ_s uses the true spring torque and τ_r of eq. (6) evaluated on the true link state
by the controllers' own :func:`~sulpes.controllers.outer.impedance_torques` (with exact sensors
this is the controller's own τ_r).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from sulpes.controllers import Funnel, Lens
from sulpes.controllers.base import per_joint
from sulpes.controllers.outer import impedance_torques
from sulpes.errors import ConfigError
from sulpes.sim.result import SimulationResult
from sulpes.studies.scenarios import Scenario

__all__ = ["STEADY_AFTER_S", "METRIC_KEYS", "compute_metrics", "logged_deflection",
           "signals_for_metrics", "true_motor_error"]

STEADY_AFTER_S = 2.0
"""Start of the steady window [s] (SPEC §13)."""

METRIC_KEYS = (
    "motor_error_mae", "motor_error_std", "torque_error_mae", "torque_error_std",
    "endpoint_error_mae", "endpoint_error_std", "input_std", "input_rate_std",
    "max_funnel_ratio", "max_velocity_ratio", "funnel_violations", "velocity_violations",
    "saturated_samples", "guard_events", "endpoint_distance_mae", "endpoint_distance_max",
)


def logged_deflection(diagnostics: dict[str, np.ndarray],
                      theta_link: np.ndarray) -> np.ndarray | None:
    """The admittance deflection Δθ of (8) a controller logged, shape (N, n): ``deflection``
    where it logs it, else θ_r minus ``theta_link``, the link angle it received; ``None``
    where it logged neither."""
    if "deflection" in diagnostics:
        return np.asarray(diagnostics["deflection"], dtype=float)
    if "theta_r" in diagnostics:
        return np.asarray(diagnostics["theta_r"], dtype=float) - theta_link
    return None


def true_motor_error(result: SimulationResult) -> np.ndarray:
    """z_1 on the true state [rad], shape (N, n): θ_m − (θ_l + Δθ) with the true θ_m, θ_l and
    the controller's admittance deflection Δθ of (8) (``deflection`` when the controller logs
    it, else θ_r minus the link angle it received, ``meas_theta_link``).  A hardware run's
    "true" state is the drive's measurements, each of the instant it was taken; its log holds
    Δθ at those instants (``deflection_at_sample``: :mod:`sulpes.hw.run_files`), which this
    uses where it is there.

    The one recipe of the true z_1: the metrics, the fault campaign and the future-work study
    use it.  With exact sensors it is the controller's own z_1.

    Raises:
        ConfigError: The controller logged neither ``deflection`` nor ``theta_r``.
    """
    d = result.diagnostics
    deflection = np.asarray(d["deflection_at_sample"]) if "deflection_at_sample" in d \
        else logged_deflection(d, result.meas_theta_link)  # at_sample: a hardware run's
    if deflection is None:
        raise ConfigError("result.diagnostics", sorted(d),
                          "the controller logged no motor reference theta_r")
    return np.asarray(result.theta_motor - (result.theta_link + deflection))


def signals_for_metrics(result: SimulationResult, scenario: Scenario) -> dict[str, np.ndarray]:
    """The per-sample signals the metrics summarise: z_1, τ_r − τ_s, the end-point error on
    the task plane's axes u, v (N, 2), in the world frame (N, 3) and along the plane's normal
    (N,), u, the two constraint ratios and the cumulative guard count."""
    n = result.theta_link.shape[1]
    z1 = true_motor_error(result)
    adm = scenario.admittance
    k_a = per_joint("impedance_stiffness", adm.impedance_stiffness, n)
    b_a = per_joint("impedance_damping", adm.impedance_damping, n)
    tau_r_true = impedance_torques(k_a, b_a, result.theta_d, result.dtheta_d,
                                   result.theta_link, result.dtheta_link)
    uppac = scenario.uppac
    funnel = Funnel(uppac.funnel, n)
    lens = Lens(uppac.lens, n)
    plane = scenario.task.plane
    guards = result.diagnostics.get("guard_events")
    return {
        "t": result.t,
        "z1": z1,
        "torque_error": tau_r_true - result.spring_torque,
        "endpoint_error": result.endpoint_error @ plane.T,
        "endpoint_world": result.endpoint_error,
        "endpoint_normal": result.endpoint_error @ np.cross(plane[0], plane[1]),
        "endpoint_distance": np.linalg.norm(result.endpoint_error, axis=1),
        "u": result.motor_torque,
        "saturated": np.isfinite(result.motor_torque_cmd)
        & (result.motor_torque_cmd != result.motor_torque),
        "funnel_ratio": funnel.ratio(result.t, z1),
        "velocity_ratio": lens.ratio(z1, result.dtheta_motor),
        "guard_events": np.zeros(len(result.t)) if guards is None else np.asarray(guards),
    }


def _finite(values: np.ndarray) -> list[float | None]:
    return [float(v) if math.isfinite(v) else None for v in np.atleast_1d(values)]


def _rows(values: np.ndarray, start: int) -> np.ndarray:
    """Samples ``start`` … of a signal with its joints (or axes) as contiguous rows, shape
    (n, N − start), or (N − start,) for a signal of one value per sample.  numpy reduces a
    contiguous row several times as fast as a column of an (N, n) array."""
    window = np.asarray(values)[start:]
    return window if window.ndim == 1 else np.ascontiguousarray(window.T)


def _window(signals: dict[str, np.ndarray], start: int, dt: float) -> dict[str, Any]:
    """The metrics of samples ``start`` … of the run (the whole run, or its steady part)."""
    z1, tau_e, ep = (_rows(signals[key], start)
                     for key in ("z1", "torque_error", "endpoint_error"))
    u = _rows(signals["u"], start)
    du = np.diff(u, axis=-1) / dt
    guards = signals["guard_events"]
    before = guards[start - 1] if start > 0 else 0.0
    world, normal, distance = (_rows(signals[key], start)
                               for key in ("endpoint_world", "endpoint_normal",
                                           "endpoint_distance"))
    funnel, velocity = _rows(signals["funnel_ratio"], start), \
        _rows(signals["velocity_ratio"], start)
    return {
        "motor_error_mae": _finite(np.mean(np.abs(z1), axis=-1)),
        "motor_error_std": _finite(np.std(z1, axis=-1)),
        "torque_error_mae": _finite(np.mean(np.abs(tau_e), axis=-1)),
        "torque_error_std": _finite(np.std(tau_e, axis=-1)),
        "endpoint_error_mae": _finite(np.mean(np.abs(ep), axis=-1)),
        "endpoint_error_std": _finite(np.std(ep, axis=-1)),
        "input_std": _finite(np.std(u, axis=-1)),
        "input_rate_std": (_finite(np.std(du, axis=-1)) if du.shape[-1]
                           else [None] * u.shape[0]),
        "max_funnel_ratio": _finite(np.max(funnel, axis=-1)),
        "max_velocity_ratio": _finite(np.max(velocity, axis=-1)),
        "funnel_violations": [int(v) for v in np.sum(funnel >= 1, axis=-1)],
        "velocity_violations": [int(v) for v in np.sum(velocity >= 1, axis=-1)],
        "saturated_samples": [int(v) for v in
                              np.sum(_rows(signals["saturated"], start), axis=-1)],
        "guard_events": int(guards[-1] - before) if len(guards) > start else 0,
        # The hand's 3-D distance from P_d, out-of-plane error included (3-D tasks) [m].
        "endpoint_distance_mae": _finite(np.mean(distance))[0],
        "endpoint_distance_max": _finite(np.max(distance))[0],
        "endpoint": _endpoint(distance, world, ep, normal),
    }


def _endpoint(distance: np.ndarray, world: np.ndarray, plane: np.ndarray,
              normal: np.ndarray) -> dict[str, Any]:
    """The end-point error with every component named [m]: the 3-D distance first."""
    def named(values: np.ndarray, names: str) -> dict[str, float | None]:
        return dict(zip(names, _finite(values), strict=True))

    return {
        "distance_mae": _finite(np.mean(distance))[0],
        "distance_std": _finite(np.std(distance))[0],
        "distance_max": _finite(np.max(distance))[0],
        "world_mae": named(np.mean(np.abs(world), axis=-1), "xyz"),
        "world_std": named(np.std(world, axis=-1), "xyz"),
        "plane_mae": named(np.mean(np.abs(plane), axis=-1), "uv"),
        "plane_std": named(np.std(plane, axis=-1), "uv"),
        "normal_mae": _finite(np.mean(np.abs(normal)))[0],
        "normal_std": _finite(np.std(normal))[0],
    }


def compute_metrics(result: SimulationResult, scenario: Scenario,
                    steady_after: float = STEADY_AFTER_S) -> dict[str, Any]:
    """Metrics of one run (the ``metrics.json`` entry of one controller).

    Infinite ratios (the lens closed while the motor moved) are reported as ``null``; the
    violation counts say how often any bound was broken.  ``result.t`` increases, as in every
    run's log (invariant I5): the steady window is the samples after ``steady_after``.
    """
    signals = signals_for_metrics(result, scenario)
    dt = float(result.metadata.get("control_period_s", np.diff(result.t[:2])[0]))
    full = _window(signals, 0, dt)
    # the steady part: every sample after steady_after (t increases, so it is a suffix)
    steady = int(np.searchsorted(result.t, steady_after, side="right"))
    full["wall_time_s"] = float(result.metadata.get("wall_time_s", math.nan))
    full["steady"] = _window(signals, steady, dt) if steady < len(result.t) else None
    u, v = scenario.task.plane
    axes = {"u": _finite(u), "v": _finite(v)}
    for window in (full, full["steady"]):
        if window is not None:
            window["endpoint"]["plane_axes"] = axes
    return full
