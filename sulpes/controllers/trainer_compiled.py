"""The compiled trainer: the presets of :class:`~sulpes.controllers.trainer.Trainer` that need
no Python stage (``uppac_kf``, ``uppac_hw``) as one kernel,
:func:`~sulpes.controllers.trainer_stages.trainer_step`, and the packing of the stages' settings
and timing that both trainers share."""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import numpy as np

from sulpes.controllers.base import SCRATCH, KernelController
from sulpes.controllers.future_laws import (
    FILTER_GAINS,
    FILTER_STATE,
    PREDICTED,
    PREDICTOR_GAINS,
    PREDICTOR_STATE,
)
from sulpes.controllers.trainer_params import TrainerParams
from sulpes.controllers.trainer_stages import (
    FILTER_WORK,
    TRAINER_GAINS,
    TRAINER_STATE,
    trainer_diagnostics,
    trainer_step,
)
from sulpes.controllers.uppac import IO as UPPAC_IO
from sulpes.controllers.uppac import Uppac
from sulpes.errors import ConfigError

__all__ = ["CompiledTrainer", "reset_stages", "stage_gains", "stage_state",
           "with_actuation_delay"]

TS = TRAINER_STATE.index


def stage_gains(params: TrainerParams, inner: Uppac, n: int) -> np.ndarray:
    """The rows of :data:`~sulpes.controllers.trainer_stages.TRAINER_GAINS` for ``params``."""
    pr, af, lim = params.predictor, params.angle_filter, params.limits
    limit = None if lim is None else np.broadcast_to(
        np.asarray(lim.torque_limit, dtype=float), (n,)).copy()
    return TRAINER_GAINS.pack({
        "predictor": float(pr is not None),
        "delay": 0.0 if pr is None else pr.delay,
        "feedback_delay": 0.0 if pr is None else pr.feedback_delay,
        "max_steps": 0.0 if pr is None else float(pr.max_steps),
        "filter": float(af is not None),
        "bandwidth": 1.0 if af is None else af.bandwidth,
        "filter_motor": 0.0 if af is None else float(af.motor),
        "start_time": 0.0 if lim is None else lim.start_time,
        "limit": float(lim is not None),
        "torque_limit": math.inf if limit is None else limit,
        "stiffness": inner.outer.k_a, "damping": inner.outer.b_a,
        "spring_stiffness": inner.outer.k_s}, n)


def reset_stages(state: np.ndarray) -> None:
    """Forget the stages' timing since the last sample; the control period and whether the
    trainer has ever stepped are kept (a reset after that is a restart)."""
    for key in ("taken", "filter_time", "filter_dt"):
        state[TRAINER_STATE.row(key)] = math.nan
    state[TS.balancing] = 0.0


def with_actuation_delay(params: TrainerParams) -> TrainerParams:
    """``params`` with the predictor's delay all in the actuation (``feedback_delay`` =
    ``delay``); the same without a predictor."""
    if params.predictor is None:
        return params
    return dataclasses.replace(params, predictor=dataclasses.replace(
        params.predictor, feedback_delay=params.predictor.delay))


def stage_state(n: int) -> np.ndarray:
    state = TRAINER_STATE.zeros(n)
    state[TS.period] = math.nan
    reset_stages(state)
    return state


def _check_dt(params: TrainerParams) -> float:
    """A control period [s] that the predictor's delay and its actuation part are whole
    multiples of, within its history (for the build-time check of the kernel)."""
    pr = params.predictor
    if pr is None or pr.delay <= 0:
        return 1e-3
    for k in range(1, pr.max_steps + 1):
        dt = pr.delay / k
        if abs(round(pr.feedback_delay / dt) * dt - pr.feedback_delay) <= 1e-9:
            return dt
    return pr.delay


class CompiledTrainer(KernelController):
    """A trainer without Python in its law: the delay predictor, the angle filters, the start at
    the admittance's balance and the torque limit around the paper's UPPAC, as one kernel
    (:func:`~sulpes.controllers.trainer_stages.trainer_step`), so that the simulator's
    compiled loop and the hardware loop run it as they run UPPAC.  It computes what
    :class:`Trainer` computes for the same parameters, to the last bit
    (``tests/test_trainer_kernel.py``); the presets without an ability-adaptive impedance or a
    time warp (``uppac_kf``, ``uppac_hw``) are built as this (:func:`build_trainer`).

    Its runs do not share a batch (:attr:`batchable`): the stages' timing is the run's.

    Raises:
        ConfigError: ``params`` has an assist or a speed stage, or asks for a history (those
            are :class:`Trainer`'s).
    """

    kernel = staticmethod(trainer_step)
    joint_axes = (1,) * 10 + (1, 1, 1, None, None, SCRATCH)
    batchable = False

    def __init__(self, params: TrainerParams, n: int, *, diagnostics: bool = True) -> None:
        if params.assist is not None or params.speed is not None or params.history:
            stage = "assist" if params.assist is not None else \
                "speed" if params.speed is not None else "history"
            raise ConfigError(f"trainer.{stage}", getattr(params, stage),
                              "the compiled trainer has no assist, speed or history stage",
                              "Build a Trainer for these (build_trainer chooses).")
        self.params = params
        self.name = params.name
        self.diagnostic_names = trainer_diagnostics(params.limits is not None)
        super().__init__(n, diagnostics=diagnostics)
        self.inner = Uppac(params.uppac, n)
        pr = params.predictor
        predictor_gains = pr.gains(params.uppac, n) if pr is not None \
            else PREDICTOR_GAINS.zeros(n)
        self._stage_gains = stage_gains(params, self.inner, n)
        self._stages = stage_state(n)
        self._predictor_state = PREDICTOR_STATE.zeros(n)
        self._commands = np.zeros(((pr.max_steps if pr is not None else 0) + 1, n))
        """The predictor's command history (row 0 newest)."""
        self._filter_gains = FILTER_GAINS.zeros(2 * n)
        self._filter_state = FILTER_STATE.zeros(2 * n)
        self.kernel_args = (self._stage_gains, self._stages, predictor_gains,
                            self._predictor_state, self._commands, self._filter_gains,
                            self._filter_state, FILTER_WORK.zeros(2 * n),
                            np.zeros((PREDICTED.size, n)),
                            np.zeros((UPPAC_IO.size, n)), *self.inner.kernel_args)
        self.reset()

    def check_kernel(self, dt: float | None = None) -> None:
        super().check_kernel(_check_dt(self.params) if dt is None else dt)

    def reset(self) -> None:
        self.inner.reset()
        reset_stages(self._stages)
        self._predictor_state[:] = 0.0
        self._commands[:] = 0.0
        self._filter_gains[:] = 0.0
        self._filter_state[:] = 0.0

    @property
    def guard_events(self) -> int:
        """The inner UPPAC's guard activations since :meth:`reset`."""
        return self.inner.guard_events

    def with_actuation_delay(self) -> CompiledTrainer:
        """This trainer for an I/O whose delay is the actuation's (see
        :meth:`~sulpes.controllers.trainer.Trainer.with_actuation_delay`): a new, reset one."""
        return CompiledTrainer(with_actuation_delay(self.params), self.n,
                               diagnostics=self.diagnostics)

    def parameters(self) -> dict[str, Any]:
        out = super().parameters()
        out["preset"] = self.name
        return out
