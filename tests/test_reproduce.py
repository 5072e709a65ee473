"""`sulpes reproduce` and `sulpes run`: the output folder, its schema and its report."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from sulpes.commands.cli import main
from sulpes.errors import ResultFileError
from sulpes.studies.metrics import METRIC_KEYS
from sulpes.studies.reproduce import reproduce_case

SCHEMA_KEYS = {"motor_error_mae", "motor_error_std", "torque_error_mae", "torque_error_std",
               "endpoint_error_mae", "endpoint_error_std", "input_std", "input_rate_std",
               "max_funnel_ratio", "max_velocity_ratio", "guard_events", "wall_time_s", "steady"}


@pytest.fixture(scope="module")
def case1_short(tmp_path_factory, arm):
    out = tmp_path_factory.mktemp("case1")
    return reproduce_case(1, out, duration=2.2, robot=arm)


def test_metrics_json_follows_the_schema(case1_short):
    doc = json.loads((case1_short.folder / "metrics.json").read_text())
    assert doc["case"] == 1 and doc["dt_s"] == 1e-4 and doc["duration_s"] == 2.2
    assert set(doc["controllers"]) == {"uppac", "nnsmc", "blftc"}
    for m in doc["controllers"].values():
        assert set(m) >= SCHEMA_KEYS
        assert len(m["motor_error_mae"]) == 2 and len(m["endpoint_error_mae"]) == 2
        assert set(METRIC_KEYS) <= set(m["steady"])
        assert isinstance(m["guard_events"], int)


def test_report_puts_the_paper_beside_our_numbers(case1_short):
    text = (case1_short.folder / "report.md").read_text()
    assert "| claim | paper | ours | verdict |" in text
    assert "14.1 %" in text and "27.6 %" in text          # the paper's ratios are quoted
    assert "**reproduced**" in text and "**not reproduced**" in text
    for figure in case1_short.figures:
        assert (case1_short.folder / figure).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert [f[:5] for f in case1_short.figures] == ["fig03", "fig04", "fig05", "fig06", "fig07",
                                                     "fig08"]


def test_outputs_are_not_overwritten(case1_short, arm):
    with pytest.raises(ResultFileError, match="exists"):
        reproduce_case(1, case1_short.folder, duration=0.1, robot=arm)


def test_cli_reproduce_case2_and_run(tmp_path, capsys):
    assert main(["reproduce", "--case", "2", "--duration", "0.3", "--out", str(tmp_path)]) == 0
    text = (tmp_path / "case2" / "report.md").read_text()
    assert "UPPAC z₁ shakes within (−0.001, 0.001) rad" in text
    assert "fig09_motor_tracking.png" in text
    assert main(["reproduce", "--case", "2", "--duration", "0.3", "--out", str(tmp_path)]) == 2
    assert "--force" in capsys.readouterr().err
    out = tmp_path / "run"
    assert main(["run", "--case", "1", "--controller", "blftc", "--duration", "0.1",
                 "--out", str(out)]) == 0
    doc = json.loads((out / "metrics.json").read_text())
    assert list(doc["controllers"]) == ["blftc"] and (out / "result.npz").exists()


def test_report_opens_with_the_independent_implementation(case1_short):
    text = (case1_short.folder / "report.md").read_text()
    bold = [line for line in text.splitlines() if line.startswith("**")]
    assert bold[0].startswith("**Same equations, independent code:")
    assert bold[1].startswith("**The paper's claims:")
    assert text.index("independent code") < text.index("## What \"not reproduced\" means") \
        < text.index("## The paper's claims")
    assert any(line.startswith("Compiled in") for line in text.splitlines()[:8])


def test_misses_are_grouped_by_their_cause(case1_short):
    from sulpes.studies.report import REASONS, case_claims

    text = (case1_short.folder / "report.md").read_text()
    claims = case_claims(1, case1_short.metrics)
    missed = [c for c in claims if c.reproduced is False]
    assert missed
    headings = [line for line in text.splitlines() if line.startswith("### Not reproduced")]
    assert [h.split(": ", 1)[1].rsplit(" (", 1)[0] for h in headings] == [
        label for key, (_, label) in REASONS.items() if any(c.reason == key for c in missed)]
    sections = text.split("### ")
    for claim in missed:
        (section,) = [s for s in sections if f"| {claim.text} |" in s]
        assert section.startswith(f"Not reproduced: {REASONS[claim.reason][1]}")
    by_text = {c.text: c for c in claims}
    # SPEC's causes: the end point is the droop (§15), BLFTC's law is assumed (§9).
    assert by_text["MAE of end-point error: UPPAC / NN-SMC (summed)"].why == "self_contradiction"
    assert by_text["MAE of z₁: UPPAC / BLFTC (summed)"].why == "assumed"
    assert by_text["UPPAC needs no domain guard (the barrier never fails)"].reason == \
        "disagreement"


def test_explaining_a_claim_never_changes_its_verdict():
    from sulpes.studies.report import Claim, explain

    raw = [Claim("MAE of end-point error: UPPAC / BLFTC (summed)", "28.3 %", "100 %", False),
           Claim("Assistive torque decreases over 5–15 s", "x", "y", True),
           Claim("something SPEC does not explain", "1", "2", False)]
    out = explain(raw)
    assert [c.reproduced for c in out] == [False, True, False]
    assert [c.reason for c in out] == ["self_contradiction", "self_contradiction",
                                       "disagreement"]
    assert out[0].note and not out[2].note


def test_every_figure_draws_a_controller_in_its_one_style(case1_short, tmp_path, monkeypatch):
    import matplotlib.figure

    from sulpes.studies.report import CONTROLLER_STYLES, write_figures
    from sulpes.studies.scenarios import scenario

    seen: dict[str, set[tuple[str, str, object]]] = {}
    save = matplotlib.figure.Figure.savefig

    def record(fig, path, *args, **kwargs):
        for ax in fig.axes:
            for line in ax.lines:
                gid = line.get_gid() or ""
                if gid.startswith("controller:"):
                    name = gid.split(":", 1)[1]
                    seen.setdefault(str(path), set()).add(
                        (name, matplotlib.colors.to_hex(line.get_color()),
                         line.get_linestyle()))
        return save(fig, path, *args, **kwargs)

    monkeypatch.setattr(matplotlib.figure.Figure, "savefig", record)
    names = write_figures(tmp_path, 1, case1_short.results, scenario(1, 2.2))
    assert len(seen) == len(names) == 6
    for path, styles in seen.items():
        drawn = {name for name, *_ in styles}
        assert drawn == ({"uppac"} if "adaptive" in path else {"uppac", "nnsmc", "blftc"})
        for name, colour, dash in styles:
            expected = CONTROLLER_STYLES[name]
            reference = matplotlib.lines.Line2D([], [], linestyle=expected.linestyle)
            assert colour == matplotlib.colors.to_hex(expected.color), (path, name)
            assert dash == reference.get_linestyle(), (path, name)


def test_compile_time_is_reported_apart_from_simulation(case1_short):
    doc = json.loads((case1_short.folder / "metrics.json").read_text())
    assert isinstance(doc["compile_time_s"], float) and doc["compile_time_s"] >= 0
    assert all(m["wall_time_s"] > 0 for m in doc["controllers"].values())
    text = (case1_short.folder / "report.md").read_text()
    assert f"Compiled in {doc['compile_time_s']:.1f} s, simulated in" in text


def test_the_warm_up_changes_no_number(arm):
    from sulpes.studies.reproduce import warm_up
    from sulpes.studies.scenarios import run_scenario, scenario

    short = scenario(1, 0.05)
    before = run_scenario(arm, short, "uppac")
    assert warm_up(arm, short, ["uppac", "nnsmc"]) > 0
    after = run_scenario(arm, short, "uppac")
    assert np.array_equal(before.motor_torque, after.motor_torque)
    assert np.array_equal(before.theta_link, after.theta_link)


def test_figures_drawn_side_by_side_are_the_serial_ones(case1_short, tmp_path):
    """Forked workers draw byte-identical files, named and ordered as the serial ones."""
    from sulpes.studies.report import write_figures
    from sulpes.studies.scenarios import scenario

    (tmp_path / "serial").mkdir()
    (tmp_path / "forked").mkdir()
    serial = write_figures(tmp_path / "serial", 1, case1_short.results, scenario(1, 2.2))
    forked = write_figures(tmp_path / "forked", 1, case1_short.results, scenario(1, 2.2),
                           workers=2)
    assert forked == serial == case1_short.figures
    for name in serial:
        assert (tmp_path / "forked" / name).read_bytes() == (tmp_path / "serial" / name
                                                            ).read_bytes(), name


def test_reproduce_without_figures_writes_none_and_links_none(arm, tmp_path, case1_short):
    out = reproduce_case(1, tmp_path / "case1", duration=2.2, robot=arm, figures=False,
                         results=case1_short.results)
    assert out.figures == []
    assert sorted(p.name for p in out.folder.iterdir()) == ["metrics.json", "report.md"]
    assert "![" not in (out.folder / "report.md").read_text()
    assert out.metrics["controllers"] == case1_short.metrics["controllers"]
    # over an earlier run with --force, the earlier run's figures go; a user's file stays
    import shutil

    earlier = tmp_path / "earlier"
    shutil.copytree(case1_short.folder, earlier)
    (earlier / "notes.txt").write_text("mine")
    assert len(list(earlier.glob("fig*.png"))) == 6
    reproduce_case(1, earlier, duration=2.2, robot=arm, figures=False, force=True,
                   results=case1_short.results)
    assert sorted(p.name for p in earlier.iterdir()) == ["metrics.json", "notes.txt",
                                                        "report.md"]


@pytest.mark.parametrize("workers", [1, 2], ids=["serial", "forked"])
def test_without_figures_no_log_is_kept_and_the_report_is_the_same(arm, tmp_path, workers):
    """Without figures or saved runs a run's log is dropped once its metrics (and, for UPPAC
    on case 2, the case's time-domain claims) are taken: the report is the same as with the
    logs kept, and nothing holds them (each is 110–150 MB for a whole case)."""
    kept = reproduce_case(2, tmp_path / "kept", duration=0.6, robot=arm, figures=False,
                          save_runs=True, workers=workers)
    light = reproduce_case(2, tmp_path / "light", duration=0.6, robot=arm, figures=False,
                           workers=workers)
    assert sorted(kept.results) == ["blftc", "nnsmc", "uppac"]
    assert light.results == {}

    def claims(folder: Path) -> list[str]:   # the report without its timing lines
        return [line for line in (folder / "report.md").read_text().splitlines()
                if "ompil" not in line and "imulat" not in line]

    assert claims(light.folder) == claims(kept.folder)
    assert any("UPPAC z₁ shakes within" in line for line in claims(light.folder))
    drop = ("wall_time_s",)
    for name, metrics in light.metrics["controllers"].items():
        other = kept.metrics["controllers"][name]
        assert {k: v for k, v in metrics.items() if k not in drop} == \
            {k: v for k, v in other.items() if k not in drop}


def test_all_cases_at_once_send_what_the_figures_draw_and_draw_the_same(arm, tmp_path):
    """``reproduce --case all`` (:func:`reproduce_cases`): the workers send what the figures
    draw of each run instead of its log (none is kept), and the figures are the same files as
    those drawn from the logs, case by case in this process."""
    from sulpes.studies.reproduce import reproduce_cases

    together = reproduce_cases({1: tmp_path / "all1", 2: tmp_path / "all2"}, duration=0.6,
                               workers=2)
    assert [o.results for o in together] == [{}, {}]
    for case, output in zip((1, 2), together, strict=True):
        alone = reproduce_case(case, tmp_path / f"one{case}", duration=0.6, robot=arm,
                               workers=1)
        assert alone.figures == output.figures and len(alone.figures) >= 5
        assert sorted(alone.results) == ["blftc", "nnsmc", "uppac"]  # drawn from the logs
        for name in alone.figures:
            assert (output.folder / name).read_bytes() == (alone.folder / name).read_bytes(), \
                name


@pytest.mark.parametrize("workers", [1, 2], ids=["serial", "forked"])
def test_one_case_without_its_logs_draws_the_same_figures(arm, tmp_path, workers):
    """``sulpes reproduce --case 1`` (``keep_logs=False``): no log is kept past its metrics,
    the figures are drawn from what they draw of each run, and they are the same files as
    those drawn from the logs."""
    logs = reproduce_case(1, tmp_path / "logs", duration=0.6, robot=arm, workers=workers)
    told: list[tuple[str, float]] = []
    light = reproduce_case(1, tmp_path / "light", duration=0.6, robot=arm, workers=workers,
                           keep_logs=False, progress=lambda name, f: told.append((name, f)))
    assert sorted(logs.results) == ["blftc", "nnsmc", "uppac"] and light.results == {}
    assert sorted({name for name, f in told if f == 1.0}) == ["blftc", "nnsmc", "uppac"]
    assert light.figures == logs.figures and len(light.figures) >= 5
    for name in light.figures:
        assert (light.folder / name).read_bytes() == (logs.folder / name).read_bytes(), name
    saved = reproduce_case(1, tmp_path / "saved", duration=0.6, robot=arm, workers=workers,
                           keep_logs=False, save_runs=True, figures=False)
    assert sorted(saved.results) == ["blftc", "nnsmc", "uppac"]  # save_runs keeps them


def test_all_cases_at_once_leave_nothing_when_a_run_fails(tmp_path, monkeypatch):
    """A run that fails in :func:`reproduce_cases`' pool (where the figures of a finished case
    are drawn while the other runs go on): the error reaches the caller, and neither a case
    folder, nor the hidden folder of drawn figures, nor the output folder made for them is
    left."""
    import sulpes.studies.reproduce as reproduce
    from sulpes.errors import SulpesError

    real = reproduce.run_scenario

    def failing(robot, definition, name, **kw):  # forked workers inherit the patch
        if definition.case == 1 and name == "blftc" and definition.duration > 0.1:
            raise SulpesError("planted failure")
        return real(robot, definition, name, **kw)

    monkeypatch.setattr(reproduce, "run_scenario", failing)
    with pytest.raises(SulpesError, match="planted failure"):
        reproduce.reproduce_cases({1: tmp_path / "out" / "case1", 2: tmp_path / "out" / "case2"},
                                  duration=0.6, workers=2)
    assert list(tmp_path.iterdir()) == []  # not even the output folder it made for them


def test_every_figure_has_a_drawing_cost():
    from sulpes.studies.case_figures import drawing_order, figure_kinds

    for case in (1, 2):
        order = drawing_order(case)
        assert sorted(order) == list(range(len(figure_kinds(case))))
        assert figure_kinds(case)[order[-1]] == "adaptive_weights"
