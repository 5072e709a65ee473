"""A real Ctrl-C stops a study's worker processes at once (sulpes.pools)."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from tests.conftest import ROOT

pytestmark = pytest.mark.skipif(not Path("/proc/self/task").exists(),
                                reason="reads a process's children from /proc")

SWEEP = """[sweep]
mode = "grid"
duration = 5.0

[sweep.parameters]
"uppac.c2" = [300.0, 400.0, 500.0, 600.0, 700.0, 800.0]
"patient.activity" = [0.1, 0.3]
"""


def _children(pid: int) -> list[int]:
    try:
        text = Path(f"/proc/{pid}/task/{pid}/children").read_text()
    except OSError:
        return []
    return [int(word) for word in text.split()]


def _default_sigint() -> None:
    signal.signal(signal.SIGINT, signal.SIG_DFL)  # a parent may have set SIGINT to ignore


@pytest.mark.parametrize("command", ["faults", "sweep"])
def test_ctrl_c_stops_the_workers_at_once_and_exits_130(tmp_path, command):
    if command == "faults":
        args = ["faults", "--skip-margins", "--workers", "2", "--out", str(tmp_path / "f")]
        message = "no partial faults output was kept"
    else:
        spec = tmp_path / "sweep.toml"
        spec.write_text(SWEEP)
        args = ["sweep", "--config", str(spec), "--workers", "2", "--out", str(tmp_path / "s")]
        message = "continue with --resume"
    process = subprocess.Popen([sys.executable, "-m", "sulpes.commands.cli", *args, "--quiet"],
                               stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                               cwd=tmp_path, env=dict(os.environ, PYTHONPATH=str(ROOT)),
                               preexec_fn=_default_sigint)
    deadline = time.monotonic() + 120
    workers: list[int] = []
    while len(workers) < 2 and time.monotonic() < deadline and process.poll() is None:
        time.sleep(0.2)
        workers = _children(process.pid)
    assert len(workers) >= 2, process.communicate(timeout=60)
    time.sleep(1.0)  # the workers are running their first jobs
    process.send_signal(signal.SIGINT)
    started = time.monotonic()
    _, err = process.communicate(timeout=60)
    took = time.monotonic() - started
    assert process.returncode == 130, err
    assert "Traceback" not in err and message in err, err
    # it did not wait for the jobs to finish (a 5 s run, a 3 s row, each several seconds here)
    assert took < 3.0, took
    time.sleep(0.5)
    assert not [pid for pid in workers if Path(f"/proc/{pid}").exists()
                and "zombie" not in Path(f"/proc/{pid}/status").read_text()]
