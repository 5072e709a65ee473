from __future__ import annotations

import pytest

from sulpes.commands.cli import main
from sulpes.sim.result import SimulationResult


def test_run_writes_a_result_and_refuses_to_overwrite(tmp_path, capsys):
    out = tmp_path / "pd"
    assert main(["run", "--controller", "pd", "--duration", "0.02", "--out", str(out)]) == 0
    result = SimulationResult.load(out / "result.npz")
    assert result.t.shape == (20,)  # result.npz keeps every 10th sample by default
    assert result.metadata["log_every"] == 10
    assert main(["run", "--duration", "0.02", "--out", str(out)]) == 2
    assert "--force" in capsys.readouterr().err
    assert main(["run", "--duration", "0.02", "--out", str(out), "--force"]) == 0


def test_unknown_controller_is_an_error(tmp_path, capsys):
    assert main(["run", "--controller", "magic", "--duration", "0.01", "--out", str(tmp_path)]) == 2
    assert "available" in capsys.readouterr().err


@pytest.mark.parametrize("argv", [["run", "--help"], ["hw", "run", "--help"]])
def test_help_lists_every_registered_controller(argv, capsys):
    from sulpes.commands.cli import main
    from sulpes.studies.scenarios import CONTROLLERS

    with pytest.raises(SystemExit):
        main(argv)
    text = " ".join(capsys.readouterr().out.split())
    assert all(name in text for name in CONTROLLERS), text
