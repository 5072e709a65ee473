"""What the figures of a reproduced case draw of one run (:class:`FigureData`), taken from its
log once: the decimated curves, the start-up windows at every sample, the peaks of the panels'
titles, and the one full signal that is compared between runs (the end-point error).

A worker of ``sulpes reproduce`` sends this instead of the run's log: about 4 MB for the
paper's runs (the end-point error, kept at every sample, is 16 bytes a sample; the rest does not
grow with the run), against 110–150 MB for a 20 s log, so that the parent holds six easily.
:func:`sulpes.studies.case_figures.write_figures` draws from it, and takes a full
:class:`~sulpes.SimulationResult` through :func:`figure_data` too: the files are the same
either way.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from sulpes.sim.result import SimulationResult
from sulpes.studies.metrics import signals_for_metrics
from sulpes.studies.scenarios import Scenario

__all__ = ["STARTUP_S", "FigureData", "Views", "decimate", "figure_data"]

STARTUP_S = 0.1
"""The start-up transient [s]: the figures show it in panels of its own, so that its spikes do
not squash the rest of the run."""


def decimate(n: int, target: int = 4000) -> slice:
    """Every k-th of ``n`` samples, about ``target`` of them: what a whole-run curve draws."""
    return slice(None, None, max(n // target, 1))


@dataclass(frozen=True)
class Views:
    """One signal of one joint as the time panels draw it."""

    early: np.ndarray
    """The start-up, t ≤ :data:`STARTUP_S`, every sample."""
    late: np.ndarray
    """After the start-up (or the whole run), decimated (:func:`decimate`)."""
    peak: float
    """max |·| after the start-up (or over the whole run), over every sample (NaN: none)."""

    @classmethod
    def of(cls, t: np.ndarray, y: np.ndarray, whole_run: bool = False) -> Views:
        after = y if whole_run else y[t > STARTUP_S]
        peak = float(np.nanmax(np.abs(after))) if after.size else math.nan
        return cls(y[t <= STARTUP_S].copy(), after[decimate(len(after))].copy(), peak)


@dataclass(frozen=True)
class FigureData:
    """What the figures draw of one run (:func:`figure_data`)."""

    n: int
    """Joints."""
    t_whole: np.ndarray
    """The times of the whole-run curves (decimated)."""
    t_early: np.ndarray
    """The times of the start-up panels (every sample)."""
    t_late: np.ndarray
    """The times after the start-up, decimated."""
    whole: dict[str, np.ndarray]
    """Whole-run curves, decimated: ``theta_motor``, ``dtheta_motor``, ``assist_torque_ref``,
    ``spring_torque``, ``z1``, ``p_desired``, ``p_endpoint``, ``endpoint_distance``,
    ``endpoint_error`` and, where the controller logs it, ``theta_r``."""
    views: dict[str, list[Views]]
    """Per joint, after the start-up: ``torque_error`` (τ_r − τ_s), ``u``, ``u_rate`` and,
    where logged, ``zeta1_sum``, ``zeta2_sum``; over the whole run: ``funnel_ratio`` (z₁ over
    its funnel, signed: the edges are ±1)."""
    top_velocity_ratio: np.ndarray
    """max |θ̇_m| / μ_x per joint, over every sample."""
    endpoint_error: np.ndarray
    """The end-point error on the task plane (N, 2), every sample: the figures compare other
    runs' with the lead's."""


def _signed_funnel_ratio(funnel: object, z1: np.ndarray, joint: int) -> np.ndarray:
    upper, lower = funnel.upper[:, joint], funnel.lower[:, joint]  # type: ignore[attr-defined]
    return np.where(z1 >= 0, z1 / upper, z1 / lower)


def figure_data(result: SimulationResult | FigureData, scenario: Scenario) -> FigureData:
    """What the figures draw of ``result`` (a :class:`FigureData` is returned as it is)."""
    if isinstance(result, FigureData):
        return result
    from sulpes.controllers import Funnel

    s = signals_for_metrics(result, scenario)
    t = result.t
    n = result.theta_link.shape[1]
    sl = decimate(len(t))
    late = t > STARTUP_S
    whole = {"theta_motor": result.theta_motor, "dtheta_motor": result.dtheta_motor,
             "assist_torque_ref": result.assist_torque_ref,
             "spring_torque": result.spring_torque, "z1": s["z1"],
             "p_desired": result.p_desired, "p_endpoint": result.p_endpoint,
             "endpoint_distance": s["endpoint_distance"], "endpoint_error": s["endpoint_error"]}
    if "theta_r" in result.diagnostics:
        whole["theta_r"] = result.diagnostics["theta_r"]
    funnel = Funnel(scenario.uppac.funnel, n).at(t)
    dt = float(t[1] - t[0]) if len(t) > 1 else 1.0
    u = result.motor_torque
    rates = np.concatenate([np.zeros((1, n)), np.diff(u, axis=0) / dt]) if len(t) else u
    per_joint = {"torque_error": s["torque_error"], "u": u, "u_rate": rates}
    for key in ("zeta1_sum", "zeta2_sum"):
        if key in result.diagnostics:
            per_joint[key] = result.diagnostics[key]
    views = {key: [Views.of(t, y[:, j]) for j in range(n)] for key, y in per_joint.items()}
    views["funnel_ratio"] = [Views.of(t, _signed_funnel_ratio(funnel, s["z1"][:, j], j),
                                      whole_run=True) for j in range(n)]
    return FigureData(
        n=n, t_whole=t[sl].copy(), t_early=t[t <= STARTUP_S].copy(),
        t_late=t[late][decimate(int(np.count_nonzero(late)))].copy(),
        whole={key: np.ascontiguousarray(value[sl]) for key, value in whole.items()},
        views=views, top_velocity_ratio=np.max(s["velocity_ratio"], axis=0),
        endpoint_error=np.ascontiguousarray(s["endpoint_error"]))
