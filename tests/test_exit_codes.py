"""Exit statuses have one meaning for every command (sulpes/commands/cli.py, README "Exit statuses"):
0 everything held, 1 a verdict failed / an invariant broke / a stop ended a run, 2 bad input,
3 an internal error, 130 Ctrl-C (tests/test_atomic.py sends a real SIGINT)."""

from __future__ import annotations

import json

import pytest

from sulpes.commands import cli
from sulpes.commands.cli import EXIT_FAILED, EXIT_INTERNAL, EXIT_OK, EXIT_USAGE, main


def test_a_run_that_holds_exits_0(tmp_path):
    assert main(["run", "--controller", "pd", "--duration", "0.05", "--out",
                 str(tmp_path / "r"), "--quiet"]) == EXIT_OK


def test_bad_input_exits_2_with_one_line(tmp_path, capsys):
    assert main(["run", "--controller", "uppac_nope", "--duration", "0.05", "--out",
                 str(tmp_path / "r"), "--quiet"]) == EXIT_USAGE
    err = capsys.readouterr().err
    assert err.startswith("sulpes: error: ") and "Traceback" not in err
    assert main(["run", "--urdf", str(tmp_path / "missing.urdf"), "--duration", "0.05",
                 "--out", str(tmp_path / "r2"), "--quiet"]) == EXIT_USAGE


def test_a_failing_campaign_row_exits_1(tmp_path, capsys):
    # bias fails for UPPAC (docs/FAULTS.md): the table is written and the status says so
    status = main(["faults", "--controller", "uppac", "--only", "bias", "--after", "0.3",
                   "--skip-margins", "--out", str(tmp_path), "--quiet"])
    document = json.loads((tmp_path / "faults.json").read_text())
    verdicts = [o["verdict"] for o in document["outcomes"]]
    assert verdicts == ["FAIL"] and status == EXIT_FAILED
    assert "1 FAIL" in capsys.readouterr().out


def test_a_passing_campaign_row_exits_0(tmp_path):
    assert main(["faults", "--controller", "uppac", "--only", "dropout_one", "--after", "0.3",
                 "--skip-margins", "--out", str(tmp_path), "--quiet"]) == EXIT_OK


def test_a_soak_with_a_broken_invariant_exits_1(tmp_path, capsys):
    status = main(["soak", "--duration", "0.5", "--chunk", "0.25", "--seed", "2",
                   "--fault-rate", "20", "--out", str(tmp_path), "--quiet"])
    document = json.loads((tmp_path / "soak.json").read_text())
    broken = [k for k in ("I1", "I3", "I4", "I5") if not document["invariants"][k]["held"]]
    broken += [k for k in ("I1.drive", "I2.drive")
               if not document["invariant_layers"][k]["held"]]
    assert broken, "this schedule is chosen to break an invariant; the test needs it to"
    assert status == EXIT_FAILED
    assert "soak failed" in capsys.readouterr().err


def test_a_quiet_soak_exits_0(tmp_path):
    status = main(["soak", "--duration", "0.3", "--chunk", "0.3", "--seed", "1",
                   "--fault-rate", "0", "--out", str(tmp_path), "--quiet"])
    document = json.loads((tmp_path / "soak.json").read_text())
    assert all(v["held"] for v in document["invariants"].values())
    assert status == EXIT_OK


def test_a_non_finite_command_is_a_failed_run_not_bad_input(tmp_path, monkeypatch, capsys):
    from sulpes.model.plant import NonFiniteCommandError

    def diverges(*args, **kwargs):
        raise NonFiniteCommandError("Motor torque command [nan, 0.0] at t = 0.1 s is not finite")

    monkeypatch.setattr("sulpes.studies.runs.execute", diverges)
    assert main(["run", "--duration", "0.05", "--out", str(tmp_path / "r"),
                 "--quiet"]) == EXIT_FAILED
    assert "the run failed" in capsys.readouterr().err


def test_a_bug_exits_3_with_its_traceback(tmp_path, monkeypatch, capsys):
    def broken(*args, **kwargs):
        raise ZeroDivisionError("planted")

    monkeypatch.setattr("sulpes.studies.runs.execute", broken)
    assert main(["run", "--duration", "0.05", "--out", str(tmp_path / "r"),
                 "--quiet"]) == EXIT_INTERNAL
    err = capsys.readouterr().err
    assert "Traceback" in err and "ZeroDivisionError: planted" in err and "bug" in err


def test_a_run_that_ends_in_a_stop_exits_1(capsys):
    from types import SimpleNamespace

    import numpy as np

    stopped = SimpleNamespace(
        t=np.arange(10) * 1e-3,
        diagnostics={"supervisor_state": np.array([0, 0, 0, 1, 2, 2, 2, 2, 2, 2.0])},
        metadata={"events": [{"t": 0.003, "kind": "stop", "reason": "overspeed"}],
                  "control_period_s": 1e-3, "log_every": 1})
    assert cli._run_status(stopped, 0.01) == EXIT_FAILED
    assert "protective stop at t = 0.0030 s" in capsys.readouterr().err
    stopped.diagnostics = {"supervisor_state": np.array([0, 0, 1, 2, 0, 0, 0, 0, 0, 0.0])}
    assert cli._run_status(stopped, 0.01) == EXIT_OK  # reset: back in the normal state
    assert cli._run_status(stopped, 0.5) == EXIT_FAILED  # the log ends before its time


@pytest.mark.parametrize("argv", [["--help"], ["run", "--help"], ["export", "--help"]])
def test_help_exits_0(argv):
    with pytest.raises(SystemExit) as stop:
        main(argv)
    assert stop.value.code == 0
