"""``sulpes study future-work``: the paper's future work, measured (issue 12).

Four studies, each against the paper's UPPAC under the same conditions:

1. **noise** — case 2: UPPAC against ``uppac_kf`` (lag-free angle filters);
2. **adaptive_admittance** — case 2's k_p schedule: ``uppac_aan`` (ability-adaptive impedance);
3. **adaptive_speed** — case 2: ``uppac_speed`` (the task period follows the ability);
4. **timing** — case 1, short runs: where UPPAC holds its constraints over control periods ×
   measurement delays, and where ``uppac_hw`` does.

:func:`run_future_work` writes ``report.md`` (figures and a plain verdict per target),
``future.json`` (exactly :data:`FUTURE_KEYS`) and ``details.json`` (everything else measured).

This module runs the studies and writes the outputs; the parts live beside it:

* :mod:`sulpes.future.options` — :class:`StudyOptions`, :data:`FUTURE_KEYS`, :data:`OUTPUT_FILES`;
* :mod:`sulpes.future.measures` — what a run measures (true z₁, ratios, laps, shares, efforts);
* :mod:`sulpes.future.studies` — the four studies and the study's patients;
* :mod:`sulpes.future.verdicts` — the targets and their verdicts;
* :mod:`sulpes.future.study_report` and :mod:`sulpes.future.study_figures` — ``report.md`` and
  its figures.

Their public names are importable from here as well.
"""

from __future__ import annotations

import dataclasses
import json
import math
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from sulpes.atomic import staging_folder
from sulpes.errors import SulpesError
from sulpes.future.measures import (
    constraint_ratios,
    guard_total,
    hand_error,
    holds,
    lap_metrics,
    lap_windows,
    patient_effort,
    patient_record,
    robot_share,
    spring_rate_max,
    true_motor_error,
)
from sulpes.future.options import FUTURE_KEYS, OUTPUT_FILES, StudyOptions
from sulpes.future.studies import (
    SPEED_HISTORY,
    SWEEP_ABILITIES,
    TARGET_ABILITY,
    acting_patient,
    assist_for,
    period_limit,
    scaled_case2,
    session_patient,
    study_assist,
    study_noise,
    study_speed,
    study_timing,
    sweep_patient,
)
from sulpes.future.study_figures import study_figures
from sulpes.future.study_report import report_text
from sulpes.future.verdicts import (
    baseline_checks,
    beyond_verdict,
    share_verdict,
    speed_verdict,
    target_verdicts,
)
from sulpes.model.robot import Robot, load_robot, shipped_urdf
from sulpes.studies.scenarios import plant_times
from sulpes.tasks import solve_joint_trajectory

__all__ = ["FUTURE_KEYS", "StudyOptions", "run_future_work", "OUTPUT_FILES",
           # re-exported from the modules the study is split into
           "SPEED_HISTORY", "SWEEP_ABILITIES", "TARGET_ABILITY", "acting_patient", "assist_for",
           "baseline_checks", "beyond_verdict", "constraint_ratios", "guard_total",
           "hand_error", "holds", "lap_metrics", "lap_windows", "patient_effort",
           "patient_record", "period_limit", "robot_share", "scaled_case2", "session_patient",
           "share_verdict", "speed_verdict", "spring_rate_max", "study_assist", "study_noise",
           "study_speed", "study_timing", "sweep_patient", "true_motor_error"]


# ---------------------------------------------------------------------------------- helpers
def _plain(value: Any) -> Any:
    if isinstance(value, dict):
        return {k: _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    if isinstance(value, np.ndarray):
        return _plain(value.tolist())
    if isinstance(value, (np.floating, float)):
        return float(value) if math.isfinite(value) else None
    if isinstance(value, (np.integer,)):
        return int(value)
    if isinstance(value, np.bool_):
        return bool(value)
    return value


def run_future_work(out: str | Path, options: StudyOptions | None = None, *,
                    robot: Robot | None = None, force: bool = False,
                    progress: Callable[[str], None] | None = None) -> dict[str, Any]:
    """Run the four studies and write ``report.md``, ``future.json`` and ``details.json``.

    Raises:
        SulpesError: An output exists and ``force`` is False.
    """
    options = options or StudyOptions()
    folder = Path(out)
    if not force:
        for name in OUTPUT_FILES:
            if (folder / name).exists():
                raise SulpesError(f"{folder / name} exists; choose another --out or pass "
                                  "--force.")
    say = progress or (lambda message: None)
    start = time.perf_counter()
    robot = robot if robot is not None else load_robot(shipped_urdf("sulpes_arm.urdf"))
    sc2 = scaled_case2(options.duration_scale)
    traj = solve_joint_trajectory(robot, sc2.task, plant_times(sc2))
    say("noise: UPPAC and uppac_kf on case 2")
    noise, noise_d = study_noise(robot, sc2, traj)
    say("assist as needed: UPPAC and uppac_aan on a patient who acts (session, ability sweep)")
    sweep_duration = options.sweep_laps * sc2.task.cycle * min(options.duration_scale, 1.0)
    assist, assist_d = study_assist(robot, sc2, traj, options.band, sweep_duration,
                                    options.sweep_abilities)
    say("adaptive speed: uppac_speed on the session's patient")
    speed, speed_d = study_speed(robot, sc2, traj, assist_d["_assist"])
    say("timing: UPPAC and uppac_hw over periods x delays")
    timing, timing_d = study_timing(robot, options, say)
    future = {"noise": noise, "adaptive_admittance": assist, "adaptive_speed": speed,
              "timing": timing}
    details = {"noise": noise_d, "adaptive_admittance": assist_d, "adaptive_speed": speed_d,
               "timing": timing_d}
    wall = time.perf_counter() - start
    document = _plain(future)
    public: dict[str, Any] = {k: {kk: vv for kk, vv in v.items() if not kk.startswith("_")}
                              for k, v in details.items()}
    public["options"] = dataclasses.asdict(options)
    public["wall_time_s"] = wall
    public["verdicts"] = [{"target": name, "met": bool(ok), "measured": text}
                          for name, ok, text in target_verdicts(future, details, options)]
    public["baseline_fails"] = baseline_checks(future, details)
    # Everything is written into a staging folder and renamed into place at the end (report.md
    # last), so an interrupted study leaves no partial output that reads as a result.
    with staging_folder(folder, order=("future.json", "report.md")) as stage:
        figures = study_figures(stage, details, future, sc2) if options.figures else []
        (stage / "future.json").write_text(json.dumps(document, indent=2) + "\n")
        (stage / "details.json").write_text(json.dumps(_plain(public), indent=2) + "\n")
        (stage / "report.md").write_text(report_text(future, details, options, figures, wall))
    return document
