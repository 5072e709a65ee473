"""The paper's future work, built and measured (issue 12; docs/future-work.md).

* :mod:`sulpes.future.setup` — what the trainer needs from the robot and the task: the phase
  table θ_d(s), the joint error allowance of a clinical band, the warped patient reference,
  the presets;
* :mod:`sulpes.future.study` — ``sulpes study future-work``: the four studies, ``report.md``
  and ``future.json``;
* :mod:`sulpes.future.controllers` — the trainers as named controllers (``uppac_kf``,
  ``uppac_aan``, ``uppac_speed``, ``uppac_hw``), registered in
  :mod:`sulpes.controllers.registry` when this package is imported.
"""

from sulpes.future.controllers import FUTURE_CONTROLLERS, speed_trainer
from sulpes.future.setup import (
    CueLoad,
    error_allowance,
    make_trainer,
    phase_table,
    share_bound,
)
from sulpes.future.study import FUTURE_KEYS, StudyOptions, run_future_work

__all__ = ["FUTURE_CONTROLLERS", "speed_trainer", "CueLoad", "error_allowance", "make_trainer",
           "phase_table", "share_bound", "FUTURE_KEYS", "StudyOptions", "run_future_work"]
