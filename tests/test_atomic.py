"""Outputs are atomic: an interrupted write leaves the old outputs or none, never a half-written
file that reads as a result; an interrupted command exits 130 with one line, no traceback."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from sulpes.commands.cli import main
from sulpes.studies.runs import atomic_write_text, staging_folder
from tests.conftest import ROOT


def leftovers(folder: Path) -> list[str]:
    return sorted(p.name for p in folder.iterdir() if ".partial-" in p.name)


def test_staging_folder_renames_a_new_folder_into_place(tmp_path):
    target = tmp_path / "run"
    with staging_folder(target) as stage:
        (stage / "a.txt").write_text("a")
        assert not target.exists()
    assert (target / "a.txt").read_text() == "a" and not leftovers(tmp_path)


def test_an_interrupted_staging_folder_leaves_nothing(tmp_path):
    target = tmp_path / "run"
    with pytest.raises(KeyboardInterrupt), staging_folder(target) as stage:
        (stage / "result.npz").write_bytes(b"half")
        raise KeyboardInterrupt
    assert not target.exists() and not leftovers(tmp_path)


def test_an_interrupted_overwrite_keeps_the_old_outputs(tmp_path):
    target = tmp_path / "run"
    target.mkdir()
    (target / "config.toml").write_text("old")
    (target / "mine.txt").write_text("the user's")
    with pytest.raises(KeyboardInterrupt), staging_folder(target) as stage:
        (stage / "config.toml").write_text("new, half")
        raise KeyboardInterrupt
    assert (target / "config.toml").read_text() == "old"
    with staging_folder(target, order=("config.toml",)) as stage:
        (stage / "config.toml").write_text("new")
        (stage / "result.npz").write_bytes(b"log")
    assert (target / "config.toml").read_text() == "new"
    assert (target / "mine.txt").read_text() == "the user's" and not leftovers(tmp_path)


def test_atomic_write_keeps_the_old_file_when_interrupted(tmp_path, monkeypatch):
    path = tmp_path / "sweep.json"
    path.write_text("old")

    def interrupted(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(os, "replace", interrupted)
    with pytest.raises(KeyboardInterrupt):
        atomic_write_text(path, "new")
    monkeypatch.undo()
    assert path.read_text() == "old" and not leftovers(tmp_path)
    atomic_write_text(path, "new")
    assert path.read_text() == "new"


def test_an_interrupted_run_exits_130_and_leaves_no_run(tmp_path, monkeypatch, capsys):
    from sulpes import SimulationResult

    def save(self, path, **kwargs):
        Path(path).write_bytes(b"PK\x03\x04 half a file")
        raise KeyboardInterrupt

    monkeypatch.setattr(SimulationResult, "save", save)
    out = tmp_path / "run"
    code = main(["run", "--duration", "0.01", "--out", str(out), "--quiet"])
    err = capsys.readouterr().err
    assert code == 130
    assert err.strip().count("\n") == 0 and "interrupted" in err and "Traceback" not in err
    assert not out.exists() and not leftovers(tmp_path)


DRIVER = """
import sys, time
from pathlib import Path
from sulpes import SimulationResult
original = SimulationResult.save
def slow_save(self, path, **kwargs):
    Path(path).write_bytes(b"PK\\x03\\x04 the first bytes of a long write")
    sys.stderr.write("SAVING\\n"); sys.stderr.flush()
    time.sleep(60)  # a long save: Ctrl-C comes now
    return original(self, path, **kwargs)
SimulationResult.save = slow_save
from sulpes.commands.cli import main
raise SystemExit(main(sys.argv[1:]))
"""


def _default_sigint() -> None:
    signal.signal(signal.SIGINT, signal.SIG_DFL)  # a parent may have set SIGINT to ignore


@pytest.mark.skipif(sys.platform == "win32", reason="POSIX signals")
def test_a_real_ctrl_c_during_the_save(tmp_path):
    out = tmp_path / "run"
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    process = subprocess.Popen(
        [sys.executable, "-c", DRIVER, "run", "--duration", "0.01", "--out", str(out),
         "--quiet"], stderr=subprocess.PIPE, stdout=subprocess.PIPE, text=True, env=env,
        cwd=tmp_path, preexec_fn=_default_sigint)
    assert process.stderr is not None
    deadline = time.monotonic() + 120
    line = ""
    while "SAVING" not in line and time.monotonic() < deadline:
        line = process.stderr.readline()
        if not line and process.poll() is not None:
            break
    assert "SAVING" in line, process.communicate(timeout=10)
    assert leftovers(tmp_path)  # the half-written file is there, in its staging folder
    process.send_signal(signal.SIGINT)
    _, err = process.communicate(timeout=60)
    assert process.returncode == 130, err
    assert "Traceback" not in err and err.strip().splitlines() == [
        "sulpes: interrupted; no partial run output was kept"]
    assert not out.exists() and not leftovers(tmp_path)


def test_an_interrupted_reproduce_leaves_no_case(tmp_path, monkeypatch):
    import sulpes.studies.reproduce as reproduce

    def figures(folder, *args, **kwargs):
        (Path(folder) / "fig.png").write_bytes(b"\x89PNG half")
        raise KeyboardInterrupt

    monkeypatch.setattr(reproduce, "write_figures", figures)
    out = tmp_path / "case1"
    with pytest.raises(KeyboardInterrupt):
        reproduce.reproduce_case(1, out, duration=0.01, controllers=("pd",), workers=1)
    assert not (out / "metrics.json").exists() and not (out / "report.md").exists()
    assert not leftovers(tmp_path)


def test_an_interrupted_sweep_says_how_to_resume(tmp_path, monkeypatch, capsys):
    import sulpes.sweep as sweep

    def interrupted(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(sweep, "run_sweep", interrupted)
    path = tmp_path / "sweep.toml"
    path.write_text('[sweep]\n[sweep.parameters]\n"uppac.c1" = [100.0]\n')
    assert main(["sweep", "--config", str(path), "--out", str(tmp_path / "out"),
                 "--quiet"]) == 130
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "--resume" in err and "Traceback" not in err
