"""The fault campaign of FAULTS.md: every run-time fault × every controller, with verdicts.

Each :class:`FaultCase` is one row of FAULTS.md's run-time table (some rows have several
cases: the three delays, the six mismatches).  A case runs the paper's case 1 for a few
seconds with the supervisor in the loop and the fault at ``start``.  Every case carries its
criterion, the numbers that "safe" means for that fault:

* the invariants it protects (:mod:`sulpes.safety.invariants`; I1 and I2 on the controller's
  command and on the supervisor's output);
* whether a protective stop must or must not happen; if it must, how soon after the fault it
  starts (``detect_within``) and how soon after that the drive holds the motor at standstill
  (``stop_time``), and that the arm is then held, inside its range, until an operator's reset;
* a bound on tracking while the assist is active (the supervisor in NORMAL, up to the first
  stop): UPPAC's funnel (13)–(14) on z₁ with no guard event, or an absolute bound on |z₁|
  where the fault itself moves z₁ (a bias, a drift);
* a bound on the spring-torque rate, |dτ_s/dt| ≤ the supervisor's I3 limit;
* the row's own check (back in band within 0.2 s, no torque step on resume, the ramp-in
  envelope, no wind-up burst, finite adaptive weights).

A verdict is ``pass`` when every check holds, and each check says its number and its bound, so
that ``faults.md`` explains each verdict in one line.  The checks run on the log alone
(:func:`judge`), so a planted failure in a fake log is caught the same way as a real one.

:func:`critical_duration` searches the longest freeze or dropout the loop rides through, and
:func:`delay_margin` the longest measurement delay that stays stable without a stop.

z₁ is the true motor error of :func:`sulpes.studies.metrics.true_motor_error`, the recipe the
metrics use too.

The campaign lives in four modules, all re-exported here:

* :mod:`sulpes.studies.campaign_cases`: the rows and their criteria (:class:`FaultCase`,
  :func:`fault_cases`) and the verdict (:class:`CaseOutcome`, :class:`Check`);
* :mod:`sulpes.studies.campaign_run`: running a row (:func:`simulate_case`, :func:`run_case`,
  :func:`reference_band`), the campaign (:func:`run_campaign`) and the searches;
* :mod:`sulpes.studies.campaign_judge`: judging a row on its log (:func:`judge`);
* :mod:`sulpes.studies.campaign_report`: the table, ``faults.md`` and ``faults.json``.
"""

from __future__ import annotations

from sulpes.studies.campaign_cases import (
    ALL,
    STOP_TIME,
    CaseOutcome,
    Check,
    FaultCase,
    H,
    fault_cases,
)

# ``_z1`` (|z₁| of metrics.true_motor_error) stays importable for tests/test_planted.py.
from sulpes.studies.campaign_judge import _z1 as _z1
from sulpes.studies.campaign_judge import judge
from sulpes.studies.campaign_report import campaign_markdown, campaign_table, write_campaign
from sulpes.studies.campaign_run import (
    critical_duration,
    delay_margin,
    reference_band,
    run_campaign,
    run_case,
    run_margins,
    simulate_case,
)

__all__ = ["FaultCase", "CaseOutcome", "Check", "fault_cases", "run_case", "judge",
           "run_campaign", "run_margins", "critical_duration", "delay_margin", "campaign_table",
           "write_campaign", "campaign_markdown", "simulate_case", "reference_band", "H", "ALL",
           "STOP_TIME"]
