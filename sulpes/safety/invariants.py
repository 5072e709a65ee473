"""The safety invariants of FAULTS.md, checked on a run's log at every sample.

* I1: every motor command is finite;
* I2: |τ_m| ≤ the drive's torque limit (from the URDF);
* I3: |dτ_s/dt| of the true spring (assistive) torque stays within its configured bound, from
  the first sample on;
* I4: link angles stay within the range of motion plus a margin;
* I5: no silent reset or jump of the simulation state (every step is explained by the speeds).

I1 and I2 are checked on two layers, *before* the drive saturates anything (the applied torque
``motor_torque`` is saturated and cleaned by the plant, so a check on it could never fail):

* ``command``: the controller's own command ``motor_torque_cmd``, on the samples where it was
  in use: the controller ran (a missed cycle logs no command) and the supervisor, if any, was
  not in a protective stop (then the command is ignored, and the restart resets the
  controller);
* ``drive``: what was sent to the drive, ``diagnostics["drive_command"]`` (after the
  supervisor, before fault actuation and saturation).

``I1`` holds when both layers hold, and so does ``I2``; the layers are reported separately
(``I1.command``, ``I1.drive``, ``I2.command``, ``I2.drive``), because a controller that asks
for more than the drive can give (a patient resisting beyond the limit) is caught by the
supervisor: the campaign's saturation row protects ``I2.drive`` and reports ``I2.command``.

I6 (no memory growth) holds by construction: a run preallocates its log, and the per-step
objects are freed; the soak (:mod:`sulpes.studies.soak`) runs in chunks of fixed size.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from sulpes.controllers.base import per_joint
from sulpes.errors import ConfigError
from sulpes.safety.supervisor import unbounded_per_joint

if TYPE_CHECKING:
    from sulpes import SimulationResult

__all__ = ["INVARIANTS", "LAYERS", "InvariantReport", "check_invariants", "controller_ran",
           "spring_torque_rate"]

INVARIANTS = ("I1", "I2", "I3", "I4", "I5")
LAYERS = ("I1.command", "I1.drive", "I2.command", "I2.drive")
"""I1 and I2 on the controller's command and on the supervisor's output."""


@dataclass(frozen=True)
class InvariantReport:
    """Which invariants held, and the worst value of each.

    Keys are :data:`INVARIANTS` and :data:`LAYERS`.  Worst values: I1 the number of non-finite
    samples; I2 max |τ_m|/limit (dimensionless, ≤ 1 holds); I3 max |dτ_s/dt| [N·m/s]; I4 the
    largest excursion beyond the range of motion [rad] (negative: inside); I5 the number of
    unexplained samples.
    """

    held: dict[str, bool]
    worst: dict[str, float]
    first_violation: dict[str, float | None]
    """Time of the first violation of each invariant [s], or None."""
    violations: dict[str, np.ndarray] = field(default_factory=dict, repr=False, compare=False)
    """The samples that violate each invariant, shape (N,) (any joint); not in
    :meth:`as_dict`."""

    @property
    def all_held(self) -> bool:
        return all(self.held[k] for k in INVARIANTS)

    def as_dict(self) -> dict[str, Any]:
        return {"held": self.held, "worst": self.worst,
                "first_violation": self.first_violation}


def _first(t: np.ndarray, bad: np.ndarray) -> float | None:
    rows = np.flatnonzero(bad.any(axis=1) if bad.ndim > 1 else bad)
    return float(t[rows[0]]) if len(rows) else None


def controller_ran(result: SimulationResult) -> np.ndarray:
    """Whether the controller was called at each sample, shape (N,).

    From ``diagnostics["controller_ran"]`` when the loop logs it, else from the run's fault
    schedule in its metadata (a ``missed_cycles`` fault is the only way a cycle is skipped).
    """
    if "controller_ran" in result.diagnostics:
        return np.asarray(result.diagnostics["controller_ran"], dtype=bool).reshape(-1)
    from sulpes.safety.faults import Fault

    t = result.t
    ran = np.ones(len(t), dtype=bool)
    for entry in result.metadata.get("faults", []):
        if entry.get("kind") != "missed_cycles":
            continue
        fault = Fault(**entry)
        ran &= _window(t, fault)
    return ran


def _window(t: np.ndarray, fault: Any) -> np.ndarray:
    """``not fault.active`` on every sample, vectorised (same rule as :meth:`Fault.active`)."""
    after = t >= fault.start - 1e-12
    if fault.duration == 0.0:
        return ~after
    return ~(after & (t < fault.start + fault.duration - 1e-12))


def _layer(values: np.ndarray, rows: np.ndarray, limit: np.ndarray
           ) -> tuple[np.ndarray, np.ndarray, float, float]:
    values = np.where(rows[:, None], values, 0.0)
    nonfinite = ~np.isfinite(values)
    clean = np.where(nonfinite, 0.0, values)
    over = np.abs(clean) > limit * (1 + 1e-12)
    ratio = float(np.max(np.abs(clean) / limit)) if clean.size else 0.0
    return nonfinite, over, float(np.count_nonzero(nonfinite.any(axis=1))), ratio


def spring_torque_rate(spring: np.ndarray, dt: float) -> np.ndarray:
    """|dτ_s/dt| between consecutive samples [N·m/s], shape (N − 1, n): what I3 bounds."""
    return np.abs(np.diff(np.asarray(spring, dtype=float), axis=0)) / dt


def check_invariants(result: SimulationResult, *, torque_limit: Any,
                     spring_torque_rate_limit: Any, position_lower: Any, position_upper: Any,
                     range_margin: float = 0.05) -> InvariantReport:
    """Check I1–I5 on ``result`` against the given limits (per joint, SI units).

    Raises:
        ConfigError: The log lacks ``diagnostics["drive_command"]`` (a log from before the
            loop recorded it cannot show what the drive was sent).
    """
    n = result.theta_link.shape[1]
    limit = per_joint("torque_limit", torque_limit, n, positive=True)
    rate_limit = per_joint("spring_torque_rate_limit", spring_torque_rate_limit, n)
    lower = unbounded_per_joint("position_lower", position_lower, n, allow=-np.inf)
    upper = unbounded_per_joint("position_upper", position_upper, n, allow=np.inf)
    if "drive_command" not in result.diagnostics:
        raise ConfigError("result.diagnostics.drive_command", sorted(result.diagnostics),
                          "the log does not record what was sent to the drive",
                          "Rerun it with this version of sulpes.")
    t = result.t
    dt = float(np.diff(t[:2])[0]) if len(t) > 1 else 1.0
    # The controller's command counts where it was in use: the controller ran and the
    # supervisor was not stopping (during a stop the command is ignored, and the operator's
    # reset restarts the controller).
    ran = controller_ran(result)
    if "supervisor_state" in result.diagnostics:
        ran = ran & (np.asarray(result.diagnostics["supervisor_state"]).reshape(-1) == 0)
    every = np.ones(len(t), dtype=bool)
    c1, c2, c1_worst, c2_worst = _layer(np.asarray(result.motor_torque_cmd, dtype=float), ran,
                                        limit)
    d1, d2, d1_worst, d2_worst = _layer(np.asarray(result.diagnostics["drive_command"],
                                                   dtype=float), every, limit)
    rate = spring_torque_rate(result.spring_torque, dt)
    i3 = np.vstack([np.zeros((1, n), dtype=bool), ~(rate <= rate_limit)])
    theta = result.theta_link
    i4 = ~((theta >= lower - range_margin) & (theta <= upper + range_margin))
    states = np.hstack([result.theta_link, result.dtheta_link, result.theta_motor,
                        result.dtheta_motor])
    finite = np.isfinite(states).all(axis=1)
    step = np.abs(np.diff(theta, axis=0))
    speed = np.maximum(np.abs(result.dtheta_link[:-1]), np.abs(result.dtheta_link[1:]))
    jump = ~(step <= dt * speed * 1.5 + 1e-9)
    i5 = np.concatenate([[False], jump.any(axis=1)]) | ~finite | np.concatenate(
        [[False], ~(np.diff(t) > 0)])
    flags = {"I1": c1 | d1, "I2": c2 | d2, "I3": i3, "I4": i4, "I5": i5,
             "I1.command": c1, "I1.drive": d1, "I2.command": c2, "I2.drive": d2}
    excursion = np.maximum(lower - theta, theta - upper)  # -inf for a continuous joint
    worst = {
        "I1": c1_worst + d1_worst,
        "I2": max(c2_worst, d2_worst),
        "I3": float(np.nanmax(rate)) if rate.size and np.isfinite(rate).any() else
        (0.0 if not rate.size else float("inf")),
        "I4": float(np.max(excursion[~np.isnan(excursion)])) if np.any(~np.isnan(excursion))
        else float("nan"),
        "I5": float(np.count_nonzero(i5)),
        "I1.command": c1_worst, "I1.drive": d1_worst,
        "I2.command": c2_worst, "I2.drive": d2_worst,
    }
    return InvariantReport(held={k: not bool(v.any()) for k, v in flags.items()}, worst=worst,
                           first_violation={k: _first(t, v) for k, v in flags.items()},
                           violations={k: v.any(axis=1) if v.ndim > 1 else v
                                       for k, v in flags.items()})
