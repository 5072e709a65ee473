"""Sweeps on the process pool and on a local Ray instance; failures, resume, bad files."""

from __future__ import annotations

import csv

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
