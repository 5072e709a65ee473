"""The first run after an install says that it is compiling, once (issue #17 item 4)."""

from __future__ import annotations

import argparse
import os
import subprocess
import sys

from numba.core import config as numba_config

from sulpes import jit
from sulpes.commands.common import announce_compile, mark_compiled

NOTICE = "sulpes: compiling the controllers and the plant"


def test_the_notice_shows_until_marked_and_never_with_quiet(tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(numba_config, "CACHE_DIR", str(tmp_path))
    announce_compile(argparse.Namespace(quiet=True))
    assert capsys.readouterr().err == ""
    announce_compile(argparse.Namespace(quiet=False))
    assert NOTICE in capsys.readouterr().err
    mark_compiled()
    assert jit.compile_notice() is None
    announce_compile(argparse.Namespace(quiet=False))
    assert capsys.readouterr().err == ""
    assert list(tmp_path.glob("sulpes-kernels-*.compiled"))


def test_the_first_run_prints_the_notice_and_the_second_does_not(tmp_path):
    # A fresh numba cache: the first run compiles every kernel it needs (about a minute).
    env = {**os.environ, "NUMBA_CACHE_DIR": str(tmp_path / "numba")}
    env.pop("NUMBA_DISABLE_JIT", None)

    def run(out: str) -> subprocess.CompletedProcess[str]:
        return subprocess.run(
            [sys.executable, "-m", "sulpes.commands.cli", "run", "--controller", "pd", "--duration",
             "0.05", "--out", str(tmp_path / out)],
            env=env, capture_output=True, text=True, timeout=900, check=False)

    first = run("first")
    assert first.returncode == 0, first.stderr
    assert first.stderr.count(NOTICE) == 1, first.stderr
    second = run("second")
    assert second.returncode == 0, second.stderr
    assert NOTICE not in second.stderr, second.stderr


def test_the_second_core_helper_starts_only_where_it_helps(tmp_path, monkeypatch):
    from sulpes.commands import prewarm

    monkeypatch.setattr(numba_config, "CACHE_DIR", str(tmp_path))  # a cold cache
    monkeypatch.setenv("SULPES_PREWARM", "0")
    assert prewarm.start() is None
    monkeypatch.delenv("SULPES_PREWARM")
    monkeypatch.setattr(os, "cpu_count", lambda: 1)
    assert prewarm.start() is None
    monkeypatch.setattr(os, "cpu_count", lambda: 2)
    mark_compiled()  # a warm cache: nothing to compile
    assert prewarm.start() is None


def test_the_helper_compiles_what_a_run_needs_and_stop_ends_one_that_runs(tmp_path):
    """The helper compiles the stages with the types a run calls them with: a run after it,
    on the same cache, compiles none of them again (numba reports each file it saves), and
    the metrics' tables it needs are loaded too."""
    from sulpes.commands import prewarm

    env = {**os.environ, "NUMBA_CACHE_DIR": str(tmp_path / "numba"), "NUMBA_DEBUG_CACHE": "1"}
    env.pop("NUMBA_DISABLE_JIT", None)

    def cache_lines(*args: str) -> tuple[list[str], list[str]]:
        """The cache files that ``python args`` saved and loaded (it must exit 0)."""
        done = subprocess.run([sys.executable, *args], capture_output=True, text=True,
                              timeout=600, check=False, env=env, cwd=tmp_path)
        assert done.returncode == 0, done.stderr
        lines = done.stdout.splitlines()
        return ([line for line in lines if "data saved" in line],
                [line for line in lines if "data loaded" in line])

    shared = ("ticks.sense", "ticks.actuate", "runner.integrate", "runner.aba_columns",
              "plant_kernel.rk4_stage", "native.forward_rows", "featherstone.frame_positions",
              "funnels._funnel_table", "funnels._lens_table")
    saved, _ = cache_lines("-m", "sulpes.commands.prewarm")
    assert all(any(f"{name}-" in line for line in saved) for name in shared), saved
    saved, _ = cache_lines("-c", "from sulpes.model.robot import load_robot, shipped_urdf; "
                                 "from sulpes.studies.scenarios import case1, run_scenario; "
                                 "from sulpes.studies.metrics import compute_metrics; s = "
                                 "case1(0.002); compute_metrics(run_scenario(load_robot("
                                 "shipped_urdf()), s, 'pd'), s)")
    assert any("pd_step" in line for line in saved), saved  # the run compiled its law...
    again = [line for line in saved if any(f"{name}-" in line for name in shared)]
    assert again == [], again  # ... but none of what the helper had compiled

    # For reproduce it also compiles the paper's controllers, laws and compiled runs: the
    # command's warm-up (case 2 here) then compiles none of them.
    cache_lines("-m", "sulpes.commands.prewarm", "reproduce")
    saved, loaded = cache_lines("-c", "from sulpes.model.robot import load_robot, shipped_urdf; "
                                      "from sulpes.studies.scenarios import scenario, "
                                      "PAPER_CONTROLLERS; from sulpes.studies.reproduce import "
                                      "warm_up; warm_up(load_robot(shipped_urdf()), scenario(2, "
                                      "None), PAPER_CONTROLLERS)")
    assert sum("_run_of_" in line for line in loaded) == 3, loaded
    assert saved == [], saved
    sleeper = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
    prewarm.stop(sleeper, timeout=5.0)
    assert sleeper.returncode is not None
    prewarm.stop(None)


def test_the_command_starts_the_helper_first_and_only_once(tmp_path, monkeypatch, capsys):
    """``sulpes run`` starts the helper before the package's heavy imports
    (:mod:`sulpes.commands.launch`); ``cmd_run``'s own start then starts none, nor does a later
    run in the same process; the command ends the helper.  ``--help`` starts none."""
    import pytest

    from sulpes.commands import launch, prewarm
    from sulpes.commands import run as run_command

    started: list[FakeHelper] = []

    class FakeHelper:
        stdout = None
        returncode = None

        def __init__(self, args: list[str], **_: object) -> None:
            assert args[1:3] == ["-m", "sulpes.commands.prewarm"]
            self.command = args[3:]
            started.append(self)

        def poll(self) -> int | None:
            return self.returncode

        def terminate(self) -> None:
            self.returncode = -15

        def wait(self, timeout: float | None = None) -> int | None:
            return self.returncode

    monkeypatch.setattr(numba_config, "CACHE_DIR", str(tmp_path))  # a cold cache
    monkeypatch.delenv("SULPES_PREWARM", raising=False)
    monkeypatch.setattr(os, "cpu_count", lambda: 2)
    monkeypatch.setattr(prewarm, "_running", None)
    monkeypatch.setattr(prewarm.subprocess, "Popen", FakeHelper)
    monkeypatch.setattr(run_command, "_run", lambda args: 0)  # the run itself: not the point
    for help_flag in ("--help", "--hel", "-h"):
        with pytest.raises(SystemExit):
            launch.main(["run", help_flag])
    assert started == []
    capsys.readouterr()
    assert launch.main(["run", "--duration", "0.1", "--out", str(tmp_path / "o")]) == 0
    assert len(started) == 1 and started[0].returncode == -15  # started once, and ended
    assert started[0].command == ["run"]
    assert launch.main(["run", "--duration", "0.1", "--out", str(tmp_path / "o")]) == 0
    assert len(started) == 1  # once per process

    # reproduce starts one for itself (its controllers too), in a process that started none
    from sulpes.commands import cli

    monkeypatch.setattr(prewarm, "_running", None)
    monkeypatch.setattr(cli, "cmd_reproduce", lambda args: 0)
    for help_flag in ("--help", "--h", "-h"):
        with pytest.raises(SystemExit):
            launch.main(["reproduce", help_flag])
    assert len(started) == 1
    assert launch.main(["reproduce", "--case", "1", "--out", str(tmp_path / "r")]) == 0
    assert len(started) == 2 and started[1].command == ["reproduce"]
    assert started[1].returncode == -15


def test_the_real_start_refuses_a_second_helper_while_one_runs(tmp_path, monkeypatch):
    from sulpes.commands import prewarm

    monkeypatch.setattr(numba_config, "CACHE_DIR", str(tmp_path))  # a cold cache
    monkeypatch.delenv("SULPES_PREWARM", raising=False)
    monkeypatch.setattr(os, "cpu_count", lambda: 2)
    sleeper = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
    monkeypatch.setattr(prewarm, "_running", sleeper)
    try:
        assert prewarm.start() is None
    finally:
        prewarm.stop(sleeper, timeout=5.0)


def test_the_cold_check_before_the_helper_imports_nothing_heavy(tmp_path):
    """The command asks whether the cache is cold before it imports numpy, numba or Pinocchio
    (that is what lets the helper start at once); the marker it finds is numba's
    ``NUMBA_CACHE_DIR``, as with numba imported."""
    code = ("import sys; from sulpes import jit_marker; import sulpes.commands.launch, "
            "sulpes.commands.prewarm; print(jit_marker.marker()); "
            "print(sorted(m for m in ('numba', 'numpy', 'pinocchio') if m in sys.modules))")
    env = {**os.environ, "NUMBA_CACHE_DIR": str(tmp_path)}
    done = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True,
                          timeout=120, check=True)
    path, heavy = done.stdout.splitlines()
    assert heavy == "[]"
    assert path.startswith(str(tmp_path)) and path.endswith(".compiled")
    with_numba = subprocess.run([sys.executable, "-c", "import numba; from sulpes import "
                                 "jit_marker; print(jit_marker.marker())"],
                                env=env, capture_output=True, text=True, timeout=120, check=True)
    assert with_numba.stdout.strip() == path
