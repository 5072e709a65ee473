"""Sweeps on the process pool and on a local Ray instance; failures, resume, bad files."""

from __future__ import annotations

import csv
from dataclasses import replace

import pytest

from sulpes.errors import ConfigError, ResultFileError
from sulpes.sweep import expand, load_sweep, run_sweep

SWEEP = """
[sweep]
mode = "grid"
duration = 0.02
[sweep.parameters]
"uppac.c1" = [100.0, -1.0]
"mismatch.mass_scale" = [1.0, 1.5]
"""


def rows(path):
    with path.open() as handle:
        return list(csv.DictReader(handle))


@pytest.fixture()
def spec(tmp_path):
    path = tmp_path / "sweep.toml"
    path.write_text(SWEEP)
    return load_sweep(path)


def test_grid_on_the_pool_records_failures_and_resumes(spec, tmp_path):
    out = tmp_path / "pool"
    result = run_sweep(spec, out, workers=2)
    assert len(result) == 4
    table = rows(out / "sweep.csv")
    assert [r["status"] for r in sorted(table, key=lambda r: int(r["run"]))] == \
        ["ok", "ok", "error", "error"]
    failed = next(r for r in table if r["status"] == "error")
    assert "uppac.c1" in failed["error"] and "must be > 0" in failed["error"]
    ok = next(r for r in table if r["status"] == "ok")
    assert float(ok["sum_motor_error_mae"]) > 0 and float(ok["max_funnel_ratio"]) < 1
    assert (out / "sweep.png").exists() and (out / "sweep.json").exists()
    with pytest.raises(ResultFileError, match="--resume"):
        run_sweep(spec, out)
    # Drop the last row, as an interrupted sweep would have it: resume runs only that one.
    text = (out / "sweep.csv").read_text().splitlines()
    (out / "sweep.csv").write_text("\n".join(text[:-1]) + "\n")
    calls = []
    run_sweep(spec, out, workers=1, resume=True, progress=lambda done, total: calls.append(done))
    assert len(rows(out / "sweep.csv")) == 4 and calls == [4]


def test_ray_backend_gives_the_same_summaries(spec, tmp_path):
    pytest.importorskip("ray")
    a = run_sweep(spec, tmp_path / "pool", workers=2)
    b = run_sweep(spec, tmp_path / "ray", backend="ray", workers=2)
    for x, y in zip(a, b, strict=True):
        assert x["status"] == y["status"]
        if x["status"] == "ok":
            assert float(x["sum_motor_error_mae"]) == float(y["sum_motor_error_mae"])


def test_random_search_is_seeded(tmp_path):
    path = tmp_path / "random.toml"
    path.write_text('[sweep]\nmode = "random"\nsamples = 5\nseed = 3\n'
                    '[sweep.parameters]\n"uppac.c2" = {low = 200.0, high = 1000.0, log = true}\n')
    first, second = expand(load_sweep(path)), expand(load_sweep(path))
    assert first == second and len(first) == 5
    assert all(200.0 <= p["uppac.c2"] <= 1000.0 for p in first)


@pytest.mark.parametrize(("text", "match"), [
    ("[sweep]\nmode = 'grid'\n", "needs at least one key"),
    ("[sweep]\nmodes = 'grid'\n[sweep.parameters]\nx = [1]\n", "sweep.modes: unknown key"),
    ("[sweep]\n[sweep.parameters]\n'uppac.c1' = []\n", "non-empty list"),
    ("[sweep]\nmode = 'random'\nsamples = 2\n[sweep.parameters]\n'a.b' = {low = 2.0, high = 1.0}\n",
     "low < high"),
    ("[sweep]\n[sweep.parameters]\n'mismatch.colour' = [1.0]\n", "mismatch keys"),
])
def test_bad_sweep_files(tmp_path, text, match):
    path = tmp_path / "bad.toml"
    path.write_text(text)
    with pytest.raises(ConfigError, match=match):
        load_sweep(path)


# ------------------------------------------------------------------ resume and atomic outputs
@pytest.fixture(scope="module")
def finished(tmp_path_factory):
    """A finished sweep of four runs (two fail), and its sweep file."""
    folder = tmp_path_factory.mktemp("sweep")
    path = folder / "sweep.toml"
    path.write_text(SWEEP)
    out = folder / "out"
    run_sweep(load_sweep(path), out, workers=2)
    return path, out


def clone(finished, tmp_path):
    import shutil

    path, out = finished
    copy = tmp_path / "sweep.toml"
    shutil.copy(path, copy)
    shutil.copytree(out, tmp_path / "out")
    return copy, tmp_path / "out"


def test_the_folder_records_its_sweep_file_hash(finished):
    import hashlib
    import json

    path, out = finished
    record = json.loads((out / "sweep.source.json").read_text())
    assert record["sha256"] == hashlib.sha256(path.read_bytes()).hexdigest()
    assert json.loads((out / "sweep.json").read_text())["sha256"] == record["sha256"]


def test_resume_refuses_a_different_sweep_file(finished, tmp_path):
    path, out = clone(finished, tmp_path)
    path.write_text(SWEEP.replace("[100.0, -1.0]", "[100.0, -2.0]"))
    with pytest.raises(ResultFileError, match=r"was started from .*sha256.*not from"):
        run_sweep(load_sweep(path), out, resume=True)
    path.write_text(SWEEP)
    with pytest.raises(ResultFileError, match="duration"):
        run_sweep(replace(load_sweep(path), duration=0.03), out, resume=True)
    (out / "sweep.source.json").unlink()
    with pytest.raises(ResultFileError, match="sweep.source.json is missing"):
        run_sweep(load_sweep(path), out, resume=True)


def test_resume_drops_a_torn_last_row_and_runs_it_again(finished, tmp_path):
    path, out = clone(finished, tmp_path)
    table = out / "sweep.csv"
    full = rows(table)
    text = table.read_text()
    table.write_text(text[:-25])  # an interrupted write: the last row is cut short
    calls = []
    result = run_sweep(load_sweep(path), out, workers=1, resume=True,
                       progress=lambda done, total: calls.append(done))
    again = rows(table)
    assert calls == [4] and len(again) == 4 and len(result) == 4
    assert table.read_text().endswith("\n")
    by_run = {r["run"]: r for r in again}
    for row in full:  # the rerun row is whole again, the others untouched
        assert by_run[row["run"]]["status"] == row["status"]
        assert by_run[row["run"]]["uppac.c1"] == row["uppac.c1"]


def test_sweep_json_types_are_the_same_fresh_and_resumed(finished, tmp_path):
    import json

    path, out = clone(finished, tmp_path)
    fresh = json.loads((out / "sweep.json").read_text())["rows"]
    lines = (out / "sweep.csv").read_text().splitlines()
    (out / "sweep.csv").write_text("\n".join(lines[:-2]) + "\n")  # two runs to do again
    run_sweep(load_sweep(path), out, workers=1, resume=True)
    resumed = json.loads((out / "sweep.json").read_text())["rows"]

    def kinds(rows_):
        return [{k: type(v).__name__ for k, v in r.items()} for r in rows_]

    assert kinds(resumed) == kinds(fresh)
    ok = next(r for r in resumed if r["status"] == "ok")
    assert isinstance(ok["run"], int) and isinstance(ok["uppac.c1"], float)
    assert isinstance(ok["guard_events"], int) and isinstance(ok["motor_error_mae"], list)
    failed = next(r for r in resumed if r["status"] == "error")
    assert failed["sum_motor_error_mae"] is None and failed["motor_error_mae"] is None


def test_an_interrupted_sweep_leaves_no_summary(tmp_path, monkeypatch):
    import sulpes.sweep as sweep

    path = tmp_path / "sweep.toml"
    path.write_text(SWEEP)

    def interrupted(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(sweep, "_plot_png", interrupted)
    out = tmp_path / "out"
    with pytest.raises(KeyboardInterrupt):
        run_sweep(load_sweep(path), out, workers=1)
    assert len(rows(out / "sweep.csv")) == 4  # kept for --resume
    assert not (out / "sweep.json").exists() and not (out / "sweep.png").exists()
    assert not [p for p in out.iterdir() if ".partial-" in p.name]
