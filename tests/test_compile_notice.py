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


def test_the_helper_compiles_and_stop_ends_one_that_runs():
    from sulpes.commands import prewarm

    done = subprocess.run([sys.executable, "-m", "sulpes.commands.prewarm"], capture_output=True,
                          text=True, timeout=600, check=False)
    assert done.returncode == 0, done.stderr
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
            assert args[1:] == ["-m", "sulpes.commands.prewarm"]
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
    assert launch.main(["run", "--duration", "0.1", "--out", str(tmp_path / "o")]) == 0
    assert len(started) == 1  # once per process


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
