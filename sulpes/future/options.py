"""What ``sulpes study future-work`` runs (:class:`StudyOptions`) and the schema of what it
writes (:data:`FUTURE_KEYS`, :data:`OUTPUT_FILES`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from sulpes.errors import ConfigError

__all__ = ["FUTURE_KEYS", "OUTPUT_FILES", "StudyOptions"]


FUTURE_KEYS: dict[str, tuple[str, ...]] = {
    "noise": ("baseline_input_std", "robust_input_std", "robust_motor_error_mae",
              "baseline_motor_error_mae", "robust_max_funnel_ratio",
              "robust_max_velocity_ratio", "robust_guard_events"),
    "adaptive_admittance": ("assist_weak", "assist_strong", "assist_ratio", "max_hand_error_m",
                            "max_funnel_ratio", "max_velocity_ratio", "guard_events",
                            "patient", "baseline_share", "trainer_share", "share_ratio",
                            "beyond_baseline"),
    "adaptive_speed": ("period_limit_s", "period_min_s", "period_max_s",
                       "reached_by_adaptation", "max_hand_error_m", "max_funnel_ratio",
                       "guard_events"),
    "timing": ("control_period_s", "delay_s", "paper_holds", "variant_holds"),
}
"""The schema of ``future.json`` (issue 12), section by section."""

OUTPUT_FILES = ("report.md", "future.json", "details.json", "fig_noise.png", "fig_assist.png",
                "fig_speed.png", "fig_timing.png")


@dataclass(frozen=True)
class StudyOptions:
    """What the study runs."""

    duration_scale: float = 1.0
    """Scales case 2 (25 s) and its k_p schedule in time; 1 is the paper's."""
    timing_duration: float = 2.0
    """Length of each timing run [s] (short runs show divergence, which takes < 1 s)."""
    band: float = 0.02
    """Clinical band of the hand about its path [m]."""
    control_periods: tuple[float, ...] = (1e-4, 2e-4, 5e-4, 1e-3, 2e-3)
    """[s]."""
    delays: tuple[float, ...] = (0.0, 5e-4, 1e-3, 2e-3)
    """[s]; realised as a whole number of control periods, rounded up."""
    sweep_laps: int = 3
    """Laps of each run of the ability sweep (the first calibrates the trainer), scaled by
    ``duration_scale`` when that is below 1."""
    sweep_abilities: tuple[float, ...] = (0.2, 0.4, 0.6, 0.8, 1.0)
    """The constant abilities of the share sweep; it must hold the target's, 0.8."""
    figures: bool = True

    def __post_init__(self) -> None:
        if not (math.isfinite(self.duration_scale) and 0 < self.duration_scale <= 10):
            raise ConfigError("duration_scale", self.duration_scale, "must lie in (0, 10]")
        if not (math.isfinite(self.timing_duration) and self.timing_duration > 0):
            raise ConfigError("timing_duration", self.timing_duration, "must be > 0 s")
        if self.sweep_laps < 1:
            raise ConfigError("sweep_laps", self.sweep_laps, "must be >= 1")
        if 0.8 not in self.sweep_abilities or any(not 0 <= a <= 1
                                                  for a in self.sweep_abilities):
            raise ConfigError("sweep_abilities", self.sweep_abilities,
                              "must lie in [0, 1] and hold the target's ability 0.8")

    @classmethod
    def short(cls) -> StudyOptions:
        """CI's version: 1.5 s of case 2 (schedule compressed), 50 ms timing runs, the sweep at
        the target's ability only (no run is long enough for a whole lap: the lap-based
        numbers read n/a)."""
        return cls(duration_scale=0.06, timing_duration=0.05, sweep_abilities=(0.8,))
