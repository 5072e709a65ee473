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
