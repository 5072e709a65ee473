"""The ÿ_d feed-forward variants of the baselines (SPEC §9): none, raw or low-passed."""

from __future__ import annotations

import math
from typing import Literal

import numpy as np

from sulpes.errors import ConfigError
from sulpes.jit import njit

__all__ = ["FEEDFORWARD_MODES", "FeedforwardMode", "AccelerationFeedforward", "feedforward"]

FeedforwardMode = Literal["none", "raw", "lowpass"]
FEEDFORWARD_MODES: tuple[str, ...] = ("none", "raw", "lowpass")




@njit(counted=False)
def feedforward(mode, time_constant, state, i, ddyd, dt):  # type: ignore[no-untyped-def]
    """ÿ_d as joint ``i`` of a baseline uses it [rad/s²]: mode 0 none, 1 raw, 2 low-passed with
    time constant τ_f [s] (exact discretisation at ``dt``; ``state`` holds the filter)."""
    if mode == 0.0:
        return 0.0
    if mode == 1.0:
        return ddyd
    state[i] = state[i] + (1.0 - math.exp(-dt / time_constant)) * (ddyd - state[i])
    return state[i]


class AccelerationFeedforward:
    """ÿ_d as a baseline uses it: zero, the backward difference itself, or a first-order
    low-pass of it with time constant τ_f (exact discretisation at the control period)."""

    def __init__(self, key: str, mode: str, time_constant: float) -> None:
        if mode not in FEEDFORWARD_MODES:
            raise ConfigError(key, mode, f"must be one of {FEEDFORWARD_MODES}")
        if not (math.isfinite(time_constant) and time_constant > 0):
            raise ConfigError(f"{key}_time_constant", time_constant, "must be finite and > 0")
        self.mode = mode
        self.time_constant = time_constant
        self.code = float(FEEDFORWARD_MODES.index(mode))
        """The mode as :func:`feedforward` takes it."""
        self.reset()

    def reset(self) -> None:
        """Start the filter from zero."""
        self._state: np.ndarray | None = None

    def __call__(self, ddyd: np.ndarray, dt: float) -> np.ndarray:
        ddyd = np.asarray(ddyd, dtype=float)
        if self._state is None:
            self._state = np.zeros_like(ddyd)
        return np.array([feedforward(self.code, self.time_constant, self._state, i,
                                     float(ddyd[i]), dt) for i in range(ddyd.shape[0])])
