"""`sulpes reproduce` and `sulpes run`: the output folder, its schema and its report."""

from __future__ import annotations

import json

import pytest

from sulpes.cli import main
from sulpes.errors import ResultFileError
from sulpes.metrics import METRIC_KEYS
from sulpes.reproduce import reproduce_case

SCHEMA_KEYS = {"motor_error_mae", "motor_error_std", "torque_error_mae", "torque_error_std",
               "endpoint_error_mae", "endpoint_error_std", "input_std", "input_rate_std",
               "max_funnel_ratio", "max_velocity_ratio", "guard_events", "wall_time_s", "steady"}


@pytest.fixture(scope="module")
def case1_short(tmp_path_factory, arm):
    out = tmp_path_factory.mktemp("case1")
    return reproduce_case(1, out, duration=2.2, robot=arm)


def test_metrics_json_follows_the_schema(case1_short):
    doc = json.loads((case1_short.folder / "metrics.json").read_text())
    assert doc["case"] == 1 and doc["dt_s"] == 1e-4 and doc["duration_s"] == 2.2
    assert set(doc["controllers"]) == {"uppac", "nnsmc", "blftc"}
    for m in doc["controllers"].values():
        assert set(m) >= SCHEMA_KEYS
        assert len(m["motor_error_mae"]) == 2 and len(m["endpoint_error_mae"]) == 2
        assert set(METRIC_KEYS) <= set(m["steady"])
        assert isinstance(m["guard_events"], int)


def test_report_puts_the_paper_beside_our_numbers(case1_short):
    text = (case1_short.folder / "report.md").read_text()
    assert "| claim | paper | ours | verdict |" in text
    assert "14.1 %" in text and "27.6 %" in text          # the paper's ratios are quoted
    assert "**reproduced**" in text and "**not reproduced**" in text
    for figure in case1_short.figures:
        assert (case1_short.folder / figure).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert [f[:5] for f in case1_short.figures] == ["fig03", "fig04", "fig05", "fig06", "fig07",
                                                     "fig08"]


def test_outputs_are_not_overwritten(case1_short, arm):
    with pytest.raises(ResultFileError, match="exists"):
        reproduce_case(1, case1_short.folder, duration=0.1, robot=arm)


def test_cli_reproduce_case2_and_run(tmp_path, capsys):
    assert main(["reproduce", "--case", "2", "--duration", "0.3", "--out", str(tmp_path)]) == 0
    text = (tmp_path / "case2" / "report.md").read_text()
    assert "UPPAC z₁ shakes within (−0.001, 0.001) rad" in text
    assert "fig09_motor_tracking.png" in text
    assert main(["reproduce", "--case", "2", "--duration", "0.3", "--out", str(tmp_path)]) == 2
    assert "--force" in capsys.readouterr().err
    out = tmp_path / "run"
    assert main(["run", "--case", "1", "--controller", "blftc", "--duration", "0.1",
                 "--out", str(out)]) == 0
    doc = json.loads((out / "metrics.json").read_text())
    assert list(doc["controllers"]) == ["blftc"] and (out / "result.npz").exists()
