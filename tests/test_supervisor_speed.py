"""The compiled supervisor behaves exactly as the plain-Python one it replaced.

The supervisor's per-sample logic (``Supervisor.check`` and ``.command``) runs as numba kernels
that write event codes; Python turns them into :class:`SafetyEvent`s.  These tests keep that
honest without the old code:

* a scripted sensor stream (no plant, no controller) that drives every path of the supervisor
  — spikes, dropouts, non-finite and huge samples, a bias it reacquires, runs of bad samples
  that stop, a frozen encoder, missed cycles and the watchdog, a non-finite command, the
  spring-torque rate, over-speed, the range (also a reset outside it), resets, the ramp-in,
  a first sample without a valid value, the monitors on the controller (its command beyond
  the limit, tracking away from its assist reference, wind-up while clipped), the hold of a
  stop — must give the golden events (every reason string) and the golden log (sha256 of
  every checked sample, command and state) of ``tests/supervisor_golden.json``.  The stream
  part was computed with the plain-Python supervisor before its logic became kernels, and
  regenerated (``python tests/test_supervisor_speed.py --regenerate``) when the stop began to
  hold the arm and the monitors on the controller came in (issue 19): an intended change;
* five campaign rows give the golden event sequences and drive commands (these also depend
  on the controllers and the loop: regenerate them only for an intended change there; they
  were regenerated when the ramp-in came to judge the felt spring torque and the restart
  went through Rejoin, issue 19, and the drive commands are compared to 1e-6 relative, since
  the compiled plant and numba's code for each CPU differ in the last bits);
* ``NUMBA_DISABLE_JIT=1`` (plain Python) and the compiled kernels give the same numbers, bit
  for bit, on the stream and on a short supervised run with faults (except two of UPPAC's
  own diagnostics, see :data:`CONTROLLER_INTERNALS`).
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from sulpes.safety.supervisor import Supervisor, SupervisorParams
from sulpes.signals import Measurement

GOLDEN = json.loads((Path(__file__).with_name("supervisor_golden.json")).read_text())


def _offset(t: float) -> tuple[float, float]:
    """Joint 1's slow excursion [rad, rad/s]: out of its range, held, back in through a reset
    outside the range, and out below."""
    if t < 2.0:
        return 0.0, 0.0
    if t < 2.5:
        return t - 2.0, 1.0
    if t < 2.7:
        return 0.5, 0.0
    if t < 3.5:
        return 0.5 - (t - 2.7), -1.0
    return -0.3, 0.0


def _sample(k: int, dt: float, frozen: dict[str, float], short: bool) -> tuple[Any, ...]:
    """Raw measurement and command of sample ``k`` with the stream's faults."""
    t = k * dt
    w = 2 * math.pi * 0.4
    s, c = math.sin(w * t), math.cos(w * t)
    off, doff = _offset(t)
    theta_l = np.array([0.2 * s, 0.15 * s + off])
    dtheta_l = np.array([0.2 * w * c, 0.15 * w * c + doff])
    theta_m = theta_l + 0.02
    dtheta_m = dtheta_l.copy()
    spring = np.array([5.0 + 2.0 * s, -4.0 + 1.5 * c])
    torque = spring + 0.5 * math.sin(3.0 * t)
    if k == 100:
        theta_m[0] += 0.5  # spike
    if 200 <= k <= 203:
        theta_l[1] = math.nan  # short dropout: held
    if short:
        # A ramp-in (at the start, then after a reset at 0.21 s) against commands beyond the
        # drive's limits, until a run of bad spring-torque samples stops.
        if k >= 250:
            torque[:] = 40.0, -40.0
        if 1050 <= k <= 1057:
            spring[1] = math.nan
        return t, theta_m, dtheta_m, theta_l, dtheta_l, spring, torque
    if k == 300:
        dtheta_m[1] = math.inf
    if k == 301:
        dtheta_l[0] = 1e308
    if k == 302:
        spring[0] = -math.inf
    if k == 303:
        theta_m[1] = 1e308
    if k >= 400:
        theta_m[1] += 0.08  # bias: reacquired
    if k >= 2200:
        theta_m[0] += 0.17  # a larger bias, still reacquired (beyond 3, within 4 thresholds)
    if 600 <= k < 700:
        theta_l[0] = frozen.setdefault("theta_l", float(theta_l[0]))  # frozen encoder
    if 820 <= k <= 827:
        dtheta_m[0] = math.nan  # a run of bad samples while stopping
    if 3000 <= k <= 3007:
        theta_l[0] = math.nan  # a run of bad samples: stop
    if 1100 <= k <= 1104:
        spring[1] += 1.0 * (k - 1099)  # spring-torque rate
    if 1700 <= k <= 1702:
        dtheta_l[0] += 2.5  # over-speed
    if k == 550:
        torque[0] = math.nan
    missed = 500 <= k <= 502 or 1400 <= k < 1425  # missed cycles; the second run: watchdog
    if 1950 <= k < 2300:
        torque[0] = 21.0 + 0.1 * (k - 1950)  # beyond the 20 N·m limit and growing: wind-up
    return t, theta_m, dtheta_m, theta_l, dtheta_l, spring, None if missed else torque


def _assist(k: int, spring: np.ndarray) -> np.ndarray | None:
    """The controller's assist reference: none, except 12 N·m away from the felt spring torque
    on joint 1 over samples 2800–2949 of the long stream (the tracking monitor)."""
    if 2800 <= k < 2950:
        return spring + np.array([0.0, 12.0])
    return None


STREAMS = {"long": {"samples": 4500, "ramp_in_at_start": False, "first_nan": False,
                    "resets": (1000, 1300, 1600, 1900, 2750, 4000)},
           "short": {"samples": 1100, "ramp_in_at_start": True, "first_nan": True,
                     "resets": (210,)}}


def run_stream(name: str) -> tuple[np.ndarray, list[list[Any]]]:
    """The stream ``name`` through a supervisor (1 ms period): the log, one row per sample
    (checked θ_m, θ̇_m, θ_l, θ̇_l, τ_s, the drive command, state, stopped), and the events."""
    spec = STREAMS[name]
    dt = 1e-3
    params = SupervisorParams(torque_limit=(20.0, 15.0), position_lower=(-0.3, -0.3),
                              position_upper=(0.3, 0.3), velocity_limit=(1.5, math.inf),
                              ramp_in_at_start=spec["ramp_in_at_start"])
    sup = Supervisor(params, 2)
    frozen: dict[str, float] = {}
    rows = []
    for k in range(spec["samples"]):
        t, theta_m, dtheta_m, theta_l, dtheta_l, spring, torque = _sample(
            k, dt, frozen, spec["first_nan"])
        if spec["first_nan"] and k == 0:
            theta_m[0], spring[1] = math.nan, math.nan
        if k in spec["resets"]:
            sup.reset(t)
        m = Measurement(t=t, theta_motor=theta_m, dtheta_motor=dtheta_m, theta_link=theta_l,
                        dtheta_link=dtheta_l, spring_torque=spring, applied_torque=None)
        seen = sup.check(m, dt)
        out = sup.command(t, dt, torque, seen, _assist(k, spring) if name == "long" else None)
        rows.append(np.concatenate([seen.theta_motor, seen.dtheta_motor, seen.theta_link,
                                    seen.dtheta_link, seen.spring_torque, out,
                                    [sup.state, float(sup.stopped)]]))
    return np.array(rows), [[e.t, e.kind, e.joint, e.reason] for e in sup.events]


@pytest.mark.parametrize("name", list(STREAMS))
def test_stream_gives_the_golden_events_and_log(name: str) -> None:
    log, events = run_stream(name)
    golden = GOLDEN["stream"][name]
    assert events == golden["events"]
    for k, row in golden["rows"].items():
        assert log[int(k)].tolist() == row, f"sample {k}"
    assert hashlib.sha256(log.tobytes()).hexdigest() == golden["sha256"]


def test_stream_covers_every_event_kind_and_reason() -> None:
    """The golden stream is worth its name: every kind of event, and each stop path."""
    kinds = {e[1] for name in STREAMS for e in GOLDEN["stream"][name]["events"]}
    assert kinds == {"spike", "dropout", "reacquire", "frozen", "range", "overspeed",
                     "spring_rate", "nonfinite_command", "missed_cycle", "watchdog", "stop",
                     "stopped", "standstill", "reset", "command_limit", "tracking", "windup"}
    reasons = " ".join(e[3] for name in STREAMS for e in GOLDEN["stream"][name]["events"])
    for text in ("has no valid first sample", "bad samples in a row", "rejected; held",
                 "settled at a new level", "spring_torque sample"):
        assert text in reasons


@pytest.fixture(scope="module")
def arm() -> Any:
    from sulpes.model.robot import load_robot, shipped_urdf

    return load_robot(shipped_urdf("sulpes_arm.urdf"))


@pytest.mark.parametrize("row", GOLDEN["campaign"], ids=lambda r: f"{r['controller']}-{r['case']}")
def test_campaign_row_gives_the_golden_events(arm: Any, row: dict[str, Any]) -> None:
    from sulpes.studies.campaign import fault_cases, simulate_case

    # The events are compared exactly, the drive commands to 1e-6 relative: numba compiles for
    # the CPU it runs on, and the compiled ABA agrees with pin.aba to 1e-10
    # (tests/test_dynamics.py), so the commands differ in their last bits from one machine to
    # another, which the closed loop amplifies to about 1e-8 in a second.  Where a row's loop
    # is chaotic (BLFTC's chattering transient under missed cycles), no sample is golden:
    # regenerate() keeps only the samples where every forward-dynamics path agrees.

    case = {c.name: c for c in fault_cases(start=0.3, after=0.7)}[row["case"]]
    result, _, _ = simulate_case(arm, case, row["controller"])
    assert [[e["t"], e["kind"], e["joint"]] for e in result.metadata["events"]] == row["events"]
    for k, value in row["drive_command"].items():
        np.testing.assert_allclose(result.diagnostics["drive_command"][int(k)], value,
                                   rtol=1e-6, atol=1e-9, err_msg=f"sample {k}")
    for k, value in row["supervisor_state"].items():
        assert float(result.diagnostics["supervisor_state"][int(k)]) == value, f"sample {k}"


def _short_faulted_run(arm: Any) -> tuple[dict[str, np.ndarray], list[dict[str, Any]]]:
    """0.06 s of case 1 with UPPAC, the supervisor and faults (a spike, missed cycles, a
    dropout run that stops): every logged array by name, and the events."""
    from sulpes.safety.faults import Fault, FaultInjector
    from sulpes.studies.scenarios import case1, run_scenario

    scenario = case1(duration=0.06)
    faults = (Fault("spike", 0.01, 0.0, "theta_motor", 0, 0.5),
              Fault("missed_cycles", 0.015, 3e-4),
              Fault("dropout", 0.02, 8e-4, "theta_link", 1))
    result = run_scenario(arm, scenario, "uppac",
                          supervisor=Supervisor(SupervisorParams.for_robot(arm), arm.nq),
                          faults=FaultInjector(faults, arm.nq, scenario.dt, seed=0))
    arrays = {k: v for k, v in vars(result).items() if isinstance(v, np.ndarray)}
    arrays.update({f"diagnostics.{k}": np.asarray(v) for k, v in result.diagnostics.items()})
    return arrays, result.metadata["events"]


_PLAIN = """
import json, sys
import numpy as np
sys.path.insert(0, {tests!r})
import test_supervisor_speed as t
from sulpes.model.robot import load_robot, shipped_urdf
out = {{}}
for name in t.STREAMS:
    log, events = t.run_stream(name)
    out["stream." + name] = log
    out["events." + name] = np.array(json.dumps(events))
arrays, events = t._short_faulted_run(load_robot(shipped_urdf("sulpes_arm.urdf")))
out.update({{"run." + k: v for k, v in arrays.items()}})
out["events.run"] = np.array(json.dumps(events))
np.savez({path!r}, **out)
"""

CONTROLLER_INTERNALS = ("diagnostics.K1", "diagnostics.K2", "diagnostics.zeta1_sum",
                        "diagnostics.zeta2_sum")
"""UPPAC's adaptive-gain diagnostics and the NN weights they drive: plain Python and numba
round K₁, K₂ differently in the last bit on a few samples (2.2e-16 on 1 of 2400 values, the
same without a supervisor: the controller's kernel, not the supervisor's), and the weights'
adaptation (42)–(43) carries that into ζ̂₂'s sum (5e-15 relative on 6 values), so they are
compared to 1e-12 relative; every other array is compared bit for bit."""


def test_plain_python_and_compiled_kernels_agree(arm: Any, tmp_path: Path) -> None:
    """``NUMBA_DISABLE_JIT=1`` runs the kernels as plain Python: the same numbers, bit for
    bit, on both streams and on a short supervised run with faults."""
    path = tmp_path / "plain.npz"
    env = dict(os.environ, NUMBA_DISABLE_JIT="1")
    code = _PLAIN.format(tests=str(Path(__file__).parent), path=str(path))
    done = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True,
                          text=True, timeout=600, check=False)
    assert done.returncode == 0, done.stderr[-2000:]
    with np.load(path) as data:
        plain = {k: data[k] for k in data.files}
    for name in STREAMS:
        log, events = run_stream(name)
        assert np.array_equal(plain["stream." + name], log, equal_nan=True), name
        assert json.loads(str(plain["events." + name])) == json.loads(json.dumps(events))
    arrays, events = _short_faulted_run(arm)
    assert sorted(k[4:] for k in plain if k.startswith("run.")) == sorted(arrays)
    for key, value in arrays.items():
        other = plain["run." + key]
        if key in CONTROLLER_INTERNALS:
            np.testing.assert_allclose(other, value, rtol=1e-12, atol=0, err_msg=key)
        else:
            assert np.array_equal(other, value, equal_nan=True), key
    assert json.loads(str(plain["events.run"])) == json.loads(json.dumps(events))
    assert [e["kind"] for e in events].count("stop") == 1  # the run did reach a stop


def regenerate(path: Path) -> None:
    """Write the golden values of the current supervisor to ``path``: for an intended change
    of behaviour only (say which in the commit)."""
    from sulpes.model.robot import load_robot, shipped_urdf
    from sulpes.studies.campaign import fault_cases, simulate_case

    about = ("Golden values of tests/test_supervisor_speed.py. The stream was computed with the "
             "supervisor as it was before its per-sample logic became numba kernels (commit "
             "1b00156) and the fault injector before commit 05a7f82; all of it was regenerated "
             "for issue 19, an intended change: a protective stop holds the motor where it "
             "began (it no longer ramps to zero), the monitors on the controller "
             "(command_limit, tracking, windup) stop, the mechanical end stops are in the plant "
             "and the long stream has a tracking and a wind-up window. Regenerate only for an "
             "intended change of behaviour.")
    golden: dict[str, Any] = {"about": about, "stream": {}, "campaign": []}
    for name in STREAMS:
        log, events = run_stream(name)
        keys = sorted({*map(int, GOLDEN["stream"][name]["rows"]),
                       *((2060, 2900, 4300) if name == "long" else ())})
        rows = {str(k): log[k].tolist() for k in keys}
        golden["stream"][name] = {"sha256": hashlib.sha256(log.tobytes()).hexdigest(),
                                  "events": json.loads(json.dumps(events)), "rows": rows}
    robot = load_robot(shipped_urdf("sulpes_arm.urdf"))
    cases = {c.name: c for c in fault_cases(start=0.3, after=0.7)}
    for old in GOLDEN["campaign"]:
        result, _, _ = simulate_case(robot, cases[old["case"]], old["controller"])
        # a golden drive command only where the loop is not chaotic: where the runs on the
        # other forward-dynamics paths (each within round-off of pin.aba) agree with it
        others = []
        for choice in ("numba", "pinocchio"):
            os.environ["SULPES_DYNAMICS"] = choice
            try:
                others.append(simulate_case(robot, cases[old["case"]], old["controller"])[0])
            finally:
                os.environ.pop("SULPES_DYNAMICS")
        command = result.diagnostics["drive_command"]
        robust = [k for k in old["drive_command"]
                  if all(np.allclose(o.diagnostics["drive_command"][int(k)], command[int(k)],
                                     rtol=1e-6, atol=1e-9) for o in others)]
        golden["campaign"].append({
            "controller": old["controller"], "case": old["case"],
            "events": [[e["t"], e["kind"], e["joint"]] for e in result.metadata["events"]],
            "drive_command": {k: command[int(k)].tolist() for k in robust},
            "supervisor_state": {k: float(result.diagnostics["supervisor_state"][int(k)])
                                 for k in old["supervisor_state"]}})
    path.write_text(json.dumps(golden, indent=1) + "\n")


if __name__ == "__main__" and "--regenerate" in sys.argv:
    regenerate(Path(__file__).with_name("supervisor_golden.json"))
