"""One test per run-time row of FAULTS.md (UPPAC, short runs), determinism, and bad input."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from sulpes.commands.cli import main
from sulpes.controllers import Uppac, UppacParams
from sulpes.errors import ConfigError, JointNotFoundError
from sulpes.model.robot import load_robot
from sulpes.safety import Fault, FaultInjector
from sulpes.studies.campaign import fault_cases, reference_band, run_case, simulate_case
from sulpes.studies.config import parse_config
from tests.conftest import ROOT

CASES = {c.name: c for c in fault_cases(start=0.3, after=0.7)}

# Rows where this reconstruction of UPPAC does not meet FAULTS.md's expectation in these 1 s
# runs (fault at 0.3 s): measured, not hidden.  Each names the checks that fail and why; the
# test asserts exactly those checks fail (so a row that starts passing, or fails for another
# reason, fails the suite) and then reports the row as an expected failure.
KNOWN_FAILURES: dict[str, tuple[set[str], str]] = {
    "freeze_short": ({"invariants"}, "I2.command: during the 20 ms freeze UPPAC asks for "
                     "1.35× the shoulder's 200 N·m limit (the supervisor clips it); in the 3 s "
                     "row (fault at 1 s) it stays within the limit and passes"),
    "noise_10x": ({"invariants", "stop", "tracking"},
                  "UPPAC amplifies encoder noise by ≈ c₂K_a/B_s (SPEC pitfall 6): at 10× the "
                  "nominal noise it asks for 4.2× the limit, guard events fire and the "
                  "spring-rate monitor stops at 47 ms"),
    "bias": ({"invariants", "stop", "tracking"},
             "a 0.05 rad encoder bias is 50× the funnel's final width: |z₁| reaches 0.12 rad, "
             "the command 3.7× the limit, and the tracking monitor stops"),
    "delay_1ms": ({"invariants", "stop", "tracking"},
                  "UPPAC's loop has a lightly damped ~330 Hz mode (SPEC §12): 1 ms of delay "
                  "leaves the funnel (ratio 28) and the tracking monitor stops"),
    "delay_2ms": ({"invariants", "stop", "tracking"},
                  "as delay_1ms: funnel ratio 6.4, the command at 22× the limit, and the "
                  "command-limit monitor stops"),
    "saturation": ({"tracking"}, "pushing into a locked joint leaves the funnel (ratio 42, "
                   "123 guard events) before the stop"),
    "stiffness_minus_30": ({"invariants", "tracking"},
                           "the admittance (7) uses the nominal K_s: with −30 % the command "
                           "reaches 4.4× the limit and 57 guard events fire"),
    "stiffness_plus_30": ({"invariants"}, "with +30 % K_s the command reaches 2.3× the limit "
                          "(clipped)"),
    "motor_inertia_minus_50": ({"invariants", "spring_rate"},
                               "β = 1/(αJ_m) reaches 2–2.5: the TDE loop rings and dτ_s/dt "
                               "reaches 536 N·m/s (SPEC §6: J_m > 1/(2α))"),
    "overspeed": ({"invariants", "ramp_in", "resumed"},
                  "I2.command: 4.9× the limit in the spasm's sample, before the stop; the reset "
                  "comes 0.35 s after the stop with the link still swinging (0.3–0.4 rad/s): the "
                  "restarted law damps it through B_a, the felt torque leaves the 50 N·m/s "
                  "ramp-in by 0.61 N·m and the ramp-in monitor stops 2 ms after the reset (in "
                  "the 3 s row, reset 1 s after the stop, UPPAC resumes)"),
}


@pytest.fixture(scope="module")
def band(arm):
    return reference_band(arm, "uppac")


ROWS = [name for name, case in CASES.items() if case.expected]


@pytest.mark.parametrize("name", ROWS)
def test_fault_row(arm, band, name):
    outcome = run_case(arm, CASES[name], "uppac", band)
    if name in KNOWN_FAILURES:
        checks, reason = KNOWN_FAILURES[name]
        assert set(outcome.failed) == checks, outcome.line
        pytest.xfail(reason)
    assert outcome.passed, outcome.line


# uppac_hw (the trainer preset for hardware, with its own command limit, angle filters,
# start at the admittance's balance and a delay predictor that follows each sample's age):
# the rows that its design fixed, and those that still fail, measured.  delay_1ms and
# delay_2ms pass since the predictor reads how old each sample is (it has no nominal delay
# here, and a predictor built for one delay diverged under another).  noise_10x
# passes here and in its 3 s row since the supervisor's spring-rate monitor measures its rate
# over its 3-sample window (sample to sample, the noise alone read 858 N·m/s and tipped the
# 3 s row into a stop at 1.767 s; over the window it reads at most 304 N·m/s).
# missed_cycles passes since the controller after skipped cycles is given the time since it
# last ran (the cycle counts the periods): with one period's dt, UPPAC's TDE read twice the motor's
# acceleration on resume and the drive stepped beyond the row's bound.
HW_FIXED = ("bias", "noise_10x", "stiffness_minus_30", "stiffness_plus_30", "delay_1ms",
            "delay_2ms", "missed_cycles", "startup_error")
HW_KNOWN_FAILURES: dict[str, tuple[set[str], str]] = {
    "saturation": ({"tracking"}, "pushing into a locked joint: the admittance's motor reference "
                   "runs away (τ_r grows with the reference, Δθ̇ = (τ_r − K_sΔθ)/B_s), the "
                   "motor cannot follow inside its lens and leaves the funnel before the "
                   "tracking monitor stops; a reference governor that fixed it made "
                   "mass_plus_50, missed_cycles and overspeed fail"),
    "overspeed": ({"ramp_in", "resumed"},
                  "the 3 s row passes (the command limit removed the spasm sample's 2.7× the "
                  "limit); here the reset comes 0.35 s after the stop with the link still "
                  "swinging, the restarted law damps it through B_a, the felt torque leaves "
                  "the 50 N·m/s ramp-in by 0.51 N·m and the ramp-in monitor stops 15 ms after "
                  "the reset (as UPPAC's 1 s row)"),
    "motor_inertia_minus_50": ({"tracking"},
                               "β = 1/(αJ_m) reaches 2–2.5 (SPEC §6: J_m > 1/(2α)): the TDE "
                               "loop rings, 337 guard events, dτ_s/dt 419 N·m/s; an α centred on a ±35 % spread fixes the 3 s row "
                               "but makes the 1 kHz variant diverge at 2 ms and at 1 ms with "
                               "1 ms of delay, so α stays the paper's"),
}


@pytest.fixture(scope="module")
def hw_band(arm):
    return reference_band(arm, "uppac_hw")


@pytest.mark.parametrize("name", HW_FIXED + tuple(HW_KNOWN_FAILURES))
def test_uppac_hw_fault_row(arm, hw_band, name):
    import sulpes.future  # noqa: F401  (registers uppac_hw)

    outcome = run_case(arm, CASES[name], "uppac_hw", hw_band)
    if name in HW_KNOWN_FAILURES:
        checks, reason = HW_KNOWN_FAILURES[name]
        assert set(outcome.failed) == checks, outcome.line
        pytest.xfail(reason)
    assert outcome.passed, outcome.line


def test_mass_mismatch_keeps_uppac_in_its_funnel(arm, band):
    for name in ("mass_minus_50", "mass_plus_50"):
        outcome = run_case(arm, CASES[name], "uppac", band)
        assert outcome.max_funnel_ratio is not None and outcome.max_funnel_ratio < 1
        assert not outcome.stop and outcome.guard_events == 0


def test_same_seed_same_log_different_seed_different(arm):
    case = CASES["spike_train"]
    a, _, _ = simulate_case(arm, case, "uppac", seed=1)
    b, _, _ = simulate_case(arm, case, "uppac", seed=1)
    c, _, _ = simulate_case(arm, case, "uppac", seed=2)
    assert np.array_equal(a.motor_torque, b.motor_torque)
    assert np.array_equal(a.meas_theta_motor, b.meas_theta_motor)
    assert not np.array_equal(a.meas_theta_motor, c.meas_theta_motor)
    assert a.metadata["events"] == b.metadata["events"]


def test_events_are_in_the_run_output(arm):
    result, _, _ = simulate_case(arm, CASES["dropout_ten"], "uppac")
    kinds = [e["kind"] for e in result.metadata["events"]]
    assert "dropout" in kinds and "stop" in kinds
    stop = next(e for e in result.metadata["events"] if e["kind"] == "stop")
    assert stop["t"] >= 0.3 and "dropout" in stop["reason"]
    assert result.metadata["faults"][0]["kind"] == "dropout"


def test_bad_fault_definitions():
    with pytest.raises(ConfigError, match="unknown fault"):
        Fault("gremlin")
    with pytest.raises(ConfigError, match="unknown channel"):
        Fault("spike", channel="theta_elbow")
    with pytest.raises(ConfigError, match="fault.joint"):
        FaultInjector([Fault("spike", joint=5)], 2, 1e-4)


def test_wrong_number_of_joints_for_the_controller():
    with pytest.raises(ConfigError, match=r"needs one entry per joint \(3\)"):
        Uppac(UppacParams(), 3)


def test_misspelt_joint_in_a_sidecar_lists_the_real_ones(tmp_path):
    import example_robot_data

    sub = "double_pendulum_description/urdf/double_pendulum.urdf"
    path = f"{example_robot_data.getModelPath(sub)}/{sub}"
    sidecar = tmp_path / "sea.toml"
    sidecar.write_text((ROOT / "urdf" / "double_pendulum.sea.toml").read_text()
                       .replace("[joints.joint2]", "[joints.joint_2]"))
    with pytest.raises(JointNotFoundError, match=r"'joint_2' does not exist.*joint1, joint2"):
        load_robot(path, sea=sidecar)


def test_config_with_nan_is_rejected():
    with pytest.raises(ConfigError, match=r"run.duration: must be finite"):
        parse_config({"run": {"duration": float("nan")}})


def test_faults_cli_writes_a_table_and_never_overwrites(tmp_path, capsys):
    args = ["faults", "--controller", "uppac", "--only", "dropout_one", "--after", "0.3",
            "--skip-margins", "--out", str(tmp_path), "--quiet"]
    assert main(args) == 0
    text = (tmp_path / "faults.md").read_text()
    assert "| dropout_one | uppac |" in text and "**pass**" in text
    assert main(args) == 2
    assert "--force" in capsys.readouterr().err


def test_faults_md_lists_only_the_rows_that_ran_and_what_was_skipped(tmp_path):
    args = ["faults", "--controller", "uppac", "--only", "dropout_ten,encoder_spike",
            "--after", "0.3", "--skip-margins", "--out", str(tmp_path), "--quiet"]
    assert main(args) == 0
    text = (tmp_path / "faults.md").read_text()
    assert "**dropout_ten / uppac: pass** — " in text and "stop 0.5 ms after the fault" in text
    assert "**encoder_spike**:" in text and "**nominal**" not in text
    assert "freeze_long" not in text
    assert "## Skipped" in text and "--skip-margins" in text and "--only" in text
    import json

    document = json.loads((tmp_path / "faults.json").read_text(),
                          parse_constant=lambda name: pytest.fail(f"non-strict JSON {name}"))
    assert {o["case"] for o in document["outcomes"]} == {"dropout_ten", "encoder_spike"}


def test_faults_only_with_an_unknown_case_names_the_real_ones(tmp_path, capsys):
    assert main(["faults", "--only", "dropout_eleven", "--out", str(tmp_path), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert "dropout_eleven" in err and "dropout_ten" in err
    assert not (tmp_path / "faults.md").exists()


def test_rows_in_workers_give_the_rows_run_one_after_another(arm):
    # rows are seeded one by one, so forked workers give the same outcomes, in the table's
    # order, with progress and done in that order too
    from sulpes.studies.campaign import fault_cases, run_campaign

    cases = [c for c in fault_cases(after=0.3) if c.name in ("dropout_ten", "bias",
                                                              "saturation")]
    seen: dict[int, list[str]] = {1: [], 2: []}
    runs = {}
    for workers in (1, 2):
        runs[workers] = run_campaign(arm, ["pd"], cases=cases, workers=workers,
                                     progress=seen[workers].append,
                                     done=lambda o, w=workers: seen[w].append(o.case))
    assert seen[1] == seen[2] == [x for c in cases for x in (f"pd {c.name}", c.name)]
    import json

    def as_text(outcomes):
        return [json.dumps(dataclasses.asdict(o), default=str, sort_keys=True)
                for o in outcomes]

    assert as_text(runs[1]) == as_text(runs[2])


def test_faults_workers_must_be_positive(tmp_path, capsys):
    assert main(["faults", "--workers", "0", "--out", str(tmp_path), "--quiet"]) == 2
    assert "--workers 0: must be at least 1" in capsys.readouterr().err
    assert not (tmp_path / "faults.md").exists()


@pytest.mark.parametrize("offset", [1.0, -1.0])
def test_the_start_up_row_runs_its_rejoin_and_then_its_own_duration(arm, offset):
    """The row that starts at rest lasts as long as its Rejoin takes from the start (the
    Rejoin's own gap and length, whichever way the task moves from the offset arm) plus the
    case's duration, so its end error is judged with the reference back on the task."""
    from sulpes.safety.rejoin import STATE
    from sulpes.safety.supervisor import Rejoin, Supervisor, SupervisorParams
    from sulpes.studies.campaign_run import _scenario, case_start
    from sulpes.studies.scenarios import case1, make_controller, run_scenario

    case = dataclasses.replace(CASES["startup_error"], initial_offset=(offset, 0.0))
    scenario = _scenario(case, case1())
    law = Rejoin(make_controller(scenario, "uppac", 2), at_start=True,
                 position_range=(arm.position_lower, arm.position_upper))
    scenario, trajectory, start = case_start(arm, case, scenario, law)
    params = dataclasses.replace(SupervisorParams.for_robot(arm), ramp_in_at_start=True)
    run_scenario(arm, scenario, law, supervisor=Supervisor(params, 2), trajectory=trajectory,
                 initial_state=start)
    length = float(law.state[STATE.index.length])
    assert length > 10.0  # about 11.4 s and 13.5 s: 1 rad at 0.15 rad/s, the task moving
    assert case.duration <= scenario.duration - length <= case.duration + 0.1 + 1e-9
