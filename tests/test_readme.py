"""Every Python and shell example in README.md runs, as written, in a scratch folder.

Each ```bash line and each ```python block is one test, run in order in one folder that holds
links to the checkout's ``urdf/``, ``configs/``, ``benchmarks/`` and ``notebooks/`` (so the
examples' relative paths work) with this venv's ``bin`` first on ``PATH``.  Nothing is shortened:

* the install steps (``python3 -m venv .venv``, ``pip install ...``) and the test command
  (``python -m pytest -q``) are what ``.ci/run`` itself runs, so for those the test checks that
  ``.ci/run`` runs them, and runs the rest of the line with this venv's ``.venv/bin``;
* ``sulpes animate RUN`` without ``--html`` serves until Ctrl-C: it passes once it prints the
  viewer's URL, and is then stopped;
* a line whose comment says ``exits N`` must exit with status N (README "Exit statuses"), and
  ``exits N or M`` with one of them, where the outcome depends on the machine's timing;
* examples that take minutes (listed in ``_SLOW``) run only where ``SULPES_README_ALL=1``, as
  ``.ci/run`` sets it.
"""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from tests.conftest import ROOT

README = ROOT / "README.md"
CI = ROOT / ".ci" / "run"
BIN = Path(sys.executable).parent
_SLOW = ("sulpes reproduce --case 1", "sulpes faults --out", "python benchmarks/bench.py",
         "sulpes sweep")
"""Examples that take minutes: run in CI (SULPES_README_ALL=1) only."""
_CI_STEPS = (r"^python3 -m venv \.venv$", r"^\.venv/bin/pip install ", r"pytest -q$")


def _examples() -> list[tuple[str, str]]:
    """(kind, code) for every bash line and python block of the README, in order."""
    text = README.read_text()
    examples = []
    for lang, body in re.findall(r"^```(bash|python)\n(.*?)^```", text, re.S | re.M):
        if lang == "python":
            examples.append(("python", body))
            continue
        for line in body.splitlines():
            line = line.strip()
            if line and not line.startswith("#"):
                examples.append(("bash", line))
    return examples


EXAMPLES = _examples()


def test_the_readme_has_examples():
    kinds = [k for k, _ in EXAMPLES]
    assert kinds.count("python") >= 1 and kinds.count("bash") >= 5


@pytest.fixture(scope="module")
def workdir(tmp_path_factory) -> Path:
    folder = tmp_path_factory.mktemp("readme")
    for name in ("urdf", "configs", "benchmarks", "notebooks"):
        if (ROOT / name).exists():
            (folder / name).symlink_to(ROOT / name)
    return folder


def _env() -> dict[str, str]:
    return {**os.environ, "PATH": f"{BIN}{os.pathsep}{os.environ.get('PATH', '')}",
            "PYTHONUNBUFFERED": "1"}


def _command(line: str) -> str:
    """The line with its CI steps checked against .ci/run and removed, .venv/bin → this venv."""
    code = line.split(" #", 1)[0].strip()
    ci = CI.read_text()
    kept = []
    for step in code.split(" && "):
        step = step.strip()
        if any(re.search(pattern, step) for pattern in _CI_STEPS):
            tail = re.sub(r"^\.venv/bin/", "", step)
            if "pytest" in tail:
                assert "python -m pytest -q" in ci, f".ci/run must run {step!r}"
            elif tail.startswith("pip install"):
                extras = re.findall(r"\[([^\]]*)\]", tail)
                assert "pip install --quiet -e '.[dev,ray,hw]'" in ci, ".ci/run must install"
                assert all(set(e.split(",")) <= {"dev", "ray", "hw"} for e in extras)
            else:
                assert "python3 -m venv .venv" in ci
            continue
        kept.append(re.sub(r"(^|\s)\.venv/bin/", rf"\1{BIN}/", step))
    return " && ".join(kept)


def _serve(command: str, cwd: Path) -> None:
    """Run a command that serves until Ctrl-C: it must print its meshcat URL, then stop it."""
    process = subprocess.Popen(["bash", "-c", f"exec {command}"], cwd=cwd, env=_env(),
                               stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                               start_new_session=True)
    seen = []
    try:
        deadline = time.monotonic() + 300
        assert process.stdout is not None
        while time.monotonic() < deadline:
            line = process.stdout.readline()
            if not line and process.poll() is not None:
                break
            seen.append(line)
            if re.search(r"meshcat: https?://", line):
                return
        pytest.fail(f"{command!r} printed no viewer URL:\n{''.join(seen)}")
    finally:
        if process.poll() is None:
            os.killpg(process.pid, signal.SIGINT)
            try:
                process.wait(timeout=20)
            except subprocess.TimeoutExpired:
                os.killpg(process.pid, signal.SIGKILL)
                process.wait()


@pytest.mark.parametrize(("kind", "code"), EXAMPLES,
                         ids=[f"{i:02d}-{k}" for i, (k, _) in enumerate(EXAMPLES)])
def test_readme_example_runs(workdir, kind, code):
    if kind == "python":
        done = subprocess.run([sys.executable, "-c", code], cwd=workdir, env=_env(),
                              capture_output=True, text=True, timeout=1800)
        assert done.returncode == 0, done.stderr
        return
    command = _command(code)
    if not command:
        return  # only CI steps, checked above
    if any(slow in command for slow in _SLOW) and os.environ.get("SULPES_README_ALL") != "1":
        pytest.skip("takes minutes; runs in CI (SULPES_README_ALL=1)")
    if command.startswith("sulpes animate") and "--html" not in command:
        _serve(command, workdir)
        return
    # A line whose comment says "exits N" (e.g. a campaign with failing rows) must exit N;
    # "exits N or M" where the outcome depends on this machine's timing (the real-time loop).
    said = re.search(r"#.*\bexits (\d+)(?: or (\d+))?\b", code)
    expected = {int(g) for g in said.groups() if g is not None} if said else {0}
    done = subprocess.run(["bash", "-c", command], cwd=workdir, env=_env(),
                          capture_output=True, text=True, timeout=3600)
    assert done.returncode in expected, (f"{command}: exit {done.returncode}, expected "
                                         f"{sorted(expected)}\n{done.stdout[-2000:]}\n"
                                         f"{done.stderr[-4000:]}")


def _layout_block() -> str:
    text = README.read_text()
    section = text[text.index("\n## Layout\n"):]
    return section[section.index("```"):section.index("```", section.index("```") + 3)]


def test_the_layout_section_shows_the_real_tree():
    """Every folder of the package and every module in it is named in the README's layout
    section, under its folder's line."""
    block = _layout_block()
    missing = []
    for folder in [ROOT / "sulpes", ROOT / "viz",
                   *sorted(p for p in (ROOT / "sulpes").iterdir()
                           if p.is_dir() and (p / "__init__.py").exists())]:
        rel = folder.relative_to(ROOT).as_posix()
        name = folder.name + "/"
        if rel != "sulpes" and rel != "viz" and f"  {name}" not in block:
            missing.append(name)
        for module in sorted(folder.glob("*.py")):
            if module.stem == "__init__":
                continue
            if not re.search(rf"(?<![\w/]){re.escape(module.name)}", block):
                missing.append(f"{rel}/{module.name}")
    assert missing == [], f"README layout section does not name: {missing}"
