"""The ÿ_d feed-forward variants of the baselines (SPEC §9): none, raw or low-passed."""

from __future__ import annotations

import math
from typing import Literal

import numpy as np

from sulpes.errors import ConfigError

__all__ = ["FEEDFORWARD_MODES", "FeedforwardMode", "AccelerationFeedforward"]

FeedforwardMode = Literal["none", "raw", "lowpass"]
FEEDFORWARD_MODES: tuple[str, ...] = ("none", "raw", "lowpass")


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
        self.reset()

    def reset(self) -> None:
        """Start the filter from zero."""
        self._state: np.ndarray | None = None

    def __call__(self, ddyd: np.ndarray, dt: float) -> np.ndarray:
        if self.mode == "none":
            return np.zeros_like(ddyd)
        if self.mode == "raw":
            return ddyd
        if self._state is None:
            self._state = np.zeros_like(ddyd)
        gain = 1.0 - math.exp(-dt / self.time_constant)
        self._state = self._state + gain * (ddyd - self._state)
        return self._state
