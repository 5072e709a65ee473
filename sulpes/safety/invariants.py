"""The safety invariants of FAULTS.md, checked on a run's ground-truth log at every sample.

* I1: every motor command sent to the drive is finite;
* I2: |τ_m| ≤ the drive's torque limit (from the URDF);
* I3: |dτ_s/dt| of the true spring (assistive) torque stays within its configured bound;
* I4: link angles stay within the range of motion plus a margin;
* I5: no silent reset or jump of the simulation state (every step is explained by the speeds).

I6 (no memory growth) holds by construction: a run preallocates its log, and the per-step
objects are freed; it is not checked per run.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from sulpes.controllers.base import per_joint
from sulpes.simulate import SimulationResult

__all__ = ["InvariantReport", "check_invariants"]


@dataclass(frozen=True)
class InvariantReport:
    """Which invariants held, and the worst value of each."""

    held: dict[str, bool]
    worst: dict[str, float]
    first_violation: dict[str, float | None]
    """Time of the first violation of each invariant [s], or None."""

    @property
    def all_held(self) -> bool:
        return all(self.held.values())

    def as_dict(self) -> dict[str, Any]:
        return {"held": self.held, "worst": self.worst,
                "first_violation": self.first_violation}


def _first(t: np.ndarray, bad: np.ndarray) -> float | None:
    rows = np.flatnonzero(bad.any(axis=1) if bad.ndim > 1 else bad)
    return float(t[rows[0]]) if len(rows) else None


def check_invariants(result: SimulationResult, *, torque_limit: Any,
                     spring_torque_rate_limit: Any, position_lower: Any, position_upper: Any,
                     range_margin: float = 0.05) -> InvariantReport:
    """Check I1–I5 on ``result`` against the given limits (per joint, SI units)."""
    n = result.theta_link.shape[1]
    limit = per_joint("torque_limit", torque_limit, n)
    rate_limit = per_joint("spring_torque_rate_limit", spring_torque_rate_limit, n)
    lower = per_joint("position_lower", position_lower, n)
    upper = per_joint("position_upper", position_upper, n)
    t = result.t
    dt = float(np.diff(t[:2])[0]) if len(t) > 1 else 1.0
    applied = result.motor_torque
    i1 = ~np.isfinite(applied)
    i2 = np.abs(np.where(np.isfinite(applied), applied, 0.0)) > limit * (1 + 1e-12)
    spring = result.spring_torque
    rate = np.abs(np.diff(spring, axis=0)) / dt
    i3 = np.vstack([np.zeros((1, n), dtype=bool), rate > rate_limit])
    theta = result.theta_link
    i4 = (theta < lower - range_margin) | (theta > upper + range_margin)
    states = np.hstack([result.theta_link, result.dtheta_link, result.theta_motor,
                        result.dtheta_motor])
    finite = np.isfinite(states).all(axis=1)
    step = np.abs(np.diff(theta, axis=0))
    speed = np.maximum(np.abs(result.dtheta_link[:-1]), np.abs(result.dtheta_link[1:]))
    jump = step > dt * speed * 1.5 + 1e-9
    i5 = np.concatenate([[False], jump.any(axis=1)]) | ~finite | np.concatenate(
        [[False], np.diff(t) <= 0])
    flags = {"I1": i1, "I2": i2, "I3": i3, "I4": i4, "I5": i5}
    worst = {
        "I1": float(np.count_nonzero(i1)),
        "I2": float(np.nanmax(np.abs(applied) / limit)) if applied.size else 0.0,
        "I3": float(np.max(rate)) if rate.size else 0.0,
        "I4": float(np.max(np.maximum(lower - theta, theta - upper))),
        "I5": float(np.count_nonzero(i5)),
    }
    return InvariantReport(held={k: not bool(v.any()) for k, v in flags.items()}, worst=worst,
                           first_violation={k: _first(t, v) for k, v in flags.items()})
