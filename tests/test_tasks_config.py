"""[task] kinds in run configs: parsing, errors that name the key, the round trip, a short run."""

from __future__ import annotations

import json

import numpy as np
import pytest
import tomllib

from sulpes.errors import ConfigError
from sulpes.studies.config import load_config, parse_config, resolved_config, to_toml
from sulpes.tasks import CircleTask, FigureEightTask, ReachTask, SampledPathTask


def write_csv(path, count: int = 21, duration: float = 2.0):
    t = np.linspace(0.0, duration, count)
    s = t / duration
    x = 0.3 + 0.15 * s**3 * (10 - 15 * s + 6 * s**2)
    rows = [f"{a:.6f},{b:.6f},0.0,{0.1 * b - 0.04:.6f}" for a, b in zip(t, x, strict=True)]
    path.write_text("t,x,y,z\n" + "\n".join(rows) + "\n")
    return path


def test_existing_task_tables_still_give_a_circle(tmp_path):
    config = parse_config(tomllib.loads("[task]\nradius = 0.1\nperiod = 4.0\n"))
    assert config.scenario.task == CircleTask(radius=0.1, period=4.0)
    assert parse_config({}).scenario.task == CircleTask()


def test_every_kind_parses(tmp_path):
    eight = parse_config(tomllib.loads(
        '[task]\nkind = "figure_eight"\nwidth = 0.2\nnormal = [0.0, -1.0, 0.0]\n')).scenario.task
    assert eight == FigureEightTask(width=0.2)
    circle = parse_config(tomllib.loads(
        "[task]\ncenter = [0.5, 0.0, 0.45]\nnormal = [1.0, 0.5, 1.0]\nradius = 0.1\n")).scenario.task
    np.testing.assert_allclose(circle.normal, np.array([1.0, 0.5, 1.0]) / 1.5)
    reach = parse_config(tomllib.loads(
        '[task]\nkind = "reach"\nstart = [0.3, 0.0, 0.0]\ngoal = [0.45, 0.0, 0.1]\n'
        "dwell_goal = 1.0\n")).scenario.task
    assert reach == ReachTask(start=(0.3, 0.0, 0.0), goal=(0.45, 0.0, 0.1), dwell_goal=1.0)
    write_csv(tmp_path / "hand.csv")
    (tmp_path / "run.toml").write_text('[task]\nkind = "path"\ncsv = "hand.csv"\n')
    path = load_config(tmp_path / "run.toml").scenario.task
    assert isinstance(path, SampledPathTask) and path.csv == str(tmp_path / "hand.csv")
    assert len(path.sample_times) == 21
    inline = parse_config(tomllib.loads(
        '[task]\nkind = "path"\ntimes = [0.0, 1.0]\npoints = [[0.3, 0, 0], [0.4, 0, 0.1]]\n'))
    np.testing.assert_allclose(inline.scenario.task.position(1.0), [0.4, 0, 0.1])


@pytest.mark.parametrize(("text", "message"), [
    ('kind = "spiral"', r"run\.toml: task\.kind: unknown task kind.*Known: circle, figure_eight, "
                        r"reach, path"),
    ("normal = [0, 0, 1]\naxis_v = [1, 0, 0]", r"run\.toml: task\.normal: give either normal"),
    ("normal = [0, 0, 0]", r"run\.toml: task\.normal: must not be the zero vector"),
    ('kind = "reach"\nnormal = [0, 0, 1]', r"task\.normal: not a key of a reach task"),
    ('kind = "reach"\nradius = 0.1', r"run\.toml: task\.radius: unknown key"),
    ('kind = "reach"\nmove_time = -1.0', r"run\.toml: task\.move_time: .*must be finite and > 0"),
    ('kind = "path"\ncsv = "missing.csv"', r"missing\.csv.*cannot be read"),
    ('kind = "path"\ncsv = 3', r"run\.toml: task\.csv: must be a path string"),
    ('kind = "path"\ntimes = [0, 1]\npoints = [0.3, 0.4]', r"task\.points: must be a list of"),
    ('kind = "path"', r"run\.toml: task.*needs samples"),
    ('kind = "figure_eight"\nheight = "tall"', r"run\.toml: task\.height: must be a number"),
])
def test_bad_task_tables_name_the_file_and_key(tmp_path, text, message):
    (tmp_path / "run.toml").write_text(f"[task]\n{text}\n")
    with pytest.raises(ConfigError, match=message):
        load_config(tmp_path / "run.toml")


@pytest.mark.parametrize("table", [
    '[task]\nkind = "figure_eight"\nperiod = 6.0\n',
    '[task]\nkind = "reach"\ngoal = [0.45, 0.0, 0.12]\n',
    '[task]\nkind = "path"\ncsv = "hand.csv"\n',
    '[task]\nkind = "path"\ntimes = [0.0, 1.0]\npoints = [[0.3, 0, 0], [0.4, 0, 0.1]]\n',
])
def test_resolved_config_round_trip(arm, tmp_path, table):
    write_csv(tmp_path / "hand.csv")
    (tmp_path / "run.toml").write_text(table)
    config = load_config(tmp_path / "run.toml")
    text = to_toml(resolved_config(config, arm))
    again = parse_config(tomllib.loads(text))
    assert again.scenario.task == config.scenario.task
    assert to_toml(resolved_config(again, arm)) == text


def test_a_short_run_of_each_new_kind_writes_its_task(tmp_path):
    from sulpes.studies.runs import execute

    write_csv(tmp_path / "hand.csv")
    for name, table in (("eight", '[task]\nkind = "figure_eight"\n'),
                        ("csv", '[task]\nkind = "path"\ncsv = "hand.csv"\n')):
        (tmp_path / f"{name}.toml").write_text(
            f'[run]\ncontroller = "pd"\nduration = 0.05\n{table}')
        output = execute(load_config(tmp_path / f"{name}.toml"), tmp_path / name)
        written = tomllib.loads((output.folder / "config.toml").read_text())["task"]
        assert written["kind"] == ("figure_eight" if name == "eight" else "path")
        metrics = json.loads((output.folder / "metrics.json").read_text())
        assert metrics  # the run went through the metrics


def test_fuzzed_task_tables_end_in_a_config_error_or_a_task(tmp_path):
    from hypothesis import HealthCheck, given, settings
    from hypothesis import strategies as st

    from sulpes.tasks import Task

    write_csv(tmp_path / "hand.csv")
    scalars = st.one_of(st.none(), st.booleans(), st.integers(-10**6, 10**6),
                        st.floats(allow_nan=True, allow_infinity=True), st.text(max_size=8))
    values = st.recursive(scalars, lambda inner: st.lists(inner, max_size=4), max_leaves=12)
    keys = st.sampled_from(["kind", "center", "radius", "period", "normal", "axis_u", "axis_v",
                            "width", "height", "start", "goal", "move_time", "dwell_start",
                            "dwell_goal", "csv", "times", "points", "counter_clockwise",
                            "start_angle", "bogus"])
    kinds = st.sampled_from(["circle", "figure_eight", "reach", "path", "spiral", 3])

    @settings(max_examples=300, deadline=None, suppress_health_check=list(HealthCheck))
    @given(kind=kinds, table=st.dictionaries(keys, values, max_size=5))
    def check(kind, table):
        table = {k: v for k, v in table.items() if v is not None}
        table["kind"] = kind
        try:
            config = parse_config({"task": table}, base=tmp_path)
        except ConfigError:
            return
        assert isinstance(config.scenario.task, Task)

    check()
