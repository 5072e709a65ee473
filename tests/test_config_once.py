"""A run config is resolved and validated once per run: one scenario, the chosen controller
built once (the other gain tables checked without building them), messages that name the file
and the key once, one name for each time (``plant_dt``, ``control_period``), and ``hw run``
taking its rate from ``[run] control_period``."""

from __future__ import annotations

import dataclasses
import json
from collections import Counter
from pathlib import Path
from typing import Any

import pytest
import tomllib

from sulpes.controllers import Blftc, MotorPD, NnSmc, Uppac
from sulpes.controllers.trainer import CompiledTrainer, Trainer
from sulpes.errors import ConfigError
from sulpes.studies import gains
from sulpes.studies.config import RunConfig, load_config, parse_config
from sulpes.studies.runs import execute

CLASSES = (Uppac, NnSmc, Blftc, MotorPD, Trainer, CompiledTrainer)


@pytest.fixture()
def built(monkeypatch: pytest.MonkeyPatch) -> Counter[str]:
    """How many times each controller class is constructed (its own ``__init__``), and how
    many times a scenario is sized for a robot (``sized``: every path of
    :meth:`RunConfig.resolve` sizes it with :func:`sulpes.studies.gains.extend_per_joint`)."""
    counts: Counter[str] = Counter()
    for cls in CLASSES:
        original = vars(cls)["__init__"]

        def counting(self: Any, *args: Any, _original: Any = original,
                     _name: str = cls.__name__, **kwargs: Any) -> None:
            counts[_name] += 1
            _original(self, *args, **kwargs)

        monkeypatch.setattr(cls, "__init__", counting)
    extend = gains.extend_per_joint

    def counting_extend(*args: Any, **kwargs: Any) -> Any:
        counts["sized"] += 1
        return extend(*args, **kwargs)

    monkeypatch.setattr(gains, "extend_per_joint", counting_extend)
    return counts


def _short(config: RunConfig, duration: float = 0.2) -> RunConfig:
    return dataclasses.replace(config, scenario=config.scenario.with_duration(duration))


@pytest.mark.parametrize(("controller", "expected"), [
    ("uppac", {"Uppac": 1}),
    ("pd", {"MotorPD": 1}),
    ("uppac_kf", {"CompiledTrainer": 1, "Uppac": 1}),  # the trainer's inner UPPAC
])
def test_one_run_builds_each_controller_once(tmp_path: Path, built: Counter[str],
                                             controller: str, expected: dict[str, int]) -> None:
    config = _short(parse_config({"run": {"controller": controller}}))
    out = execute(config, tmp_path / "run")
    assert built["sized"] == 1
    assert {k: v for k, v in built.items() if k != "sized"} == expected
    assert out.metrics["controllers"][controller] is not None


def test_other_gain_tables_are_checked_without_building(tmp_path: Path,
                                                        built: Counter[str]) -> None:
    """A gain table of another controller that does not fit the robot fails at resolve, with
    no controller built."""
    path = tmp_path / "run.toml"
    path.write_text("[run]\ncontroller = \"uppac\"\n[nnsmc]\nr1 = [1.0, 2.0, 3.0]\n")
    config = load_config(path)
    with pytest.raises(ConfigError) as info:
        config.resolve(config.load_robot())
    message = str(info.value)
    assert message.startswith(f"{path}: nnsmc.r1: needs one value, or one per joint of "
                              "sulpes_arm (2: shoulder, elbow)")
    assert message.count("(got ") == 1
    assert not any(built[cls.__name__] for cls in CLASSES)


@pytest.mark.parametrize(("table", "key"), [
    ("[uppac]\nc2 = -5.0", "uppac.c2"),
    ("[uppac.funnel]\nlower_rate = -5.0", "uppac.funnel.lower_rate"),
    ("[admittance]\nimpedance_stiffness = -5.0", "admittance.impedance_stiffness"),
    ("[run]\ncontroller = \"nnsmc\"\n[nnsmc]\nr1 = -5.0", "nnsmc.r1"),
])
def test_a_refused_gain_reads_cleanly_with_its_key_path(tmp_path: Path, table: str,
                                                        key: str) -> None:
    path = tmp_path / "run.toml"
    path.write_text(table + "\n")
    config = load_config(path)
    with pytest.raises(ConfigError) as info:
        config.resolve(config.load_robot())
    message = str(info.value)
    assert message == f"{path}: {key}: must be > 0 (got -5.0)."
    assert info.value.key == f"{path}: {key}" and info.value.value == -5.0


@pytest.mark.parametrize(("table", "key"), [
    ("[patient]\nstiffness = -1.0", "patient.stiffness"),
    ("[noise]\nangle_std = -0.01", "noise.angle_std"),
    ("[task]\nradius = 0.0", "task.radius"),
])
def test_parse_errors_name_the_file_and_key_once(tmp_path: Path, table: str, key: str) -> None:
    path = tmp_path / "run.toml"
    path.write_text(table + "\n")
    with pytest.raises(ConfigError) as info:
        load_config(path)
    message = str(info.value)
    assert message.startswith(f"{path}: {key}: must be ")
    assert message.count("(got ") == 1 and message.count(key) == 1


def test_the_old_dt_key_names_plant_dt(tmp_path: Path) -> None:
    path = tmp_path / "run.toml"
    path.write_text("[run]\ndt = 2e-4\n")
    with pytest.raises(ConfigError) as info:
        load_config(path)
    assert str(info.value).startswith(f"{path}: run.dt: renamed: the plant step is plant_dt")
    assert "Write plant_dt = 0.0002 in [run]" in str(info.value)
    path.write_text("[run]\nplant_dt = 2e-4\ncontrol_period = 1e-3\n")
    sc = load_config(path).scenario
    assert sc.dt == 2e-4 and sc.control_period == 1e-3


def test_the_written_config_names_each_time_once(tmp_path: Path) -> None:
    config = _short(parse_config({"run": {"plant_dt": 2e-4, "control_period": 1e-3}}), 0.05)
    execute(config, tmp_path / "run")
    run = tomllib.loads((tmp_path / "run" / "config.toml").read_text())["run"]
    assert run["plant_dt"] == 2e-4 and run["control_period"] == 1e-3 and run["duration"] == 0.05
    assert "dt" not in run


# ---------------------------------------------------------------------------- hw run
def _hw(tmp_path: Path, text: str, name: str, **options: Any) -> tuple[dict[str, Any],
                                                                      dict[str, Any]]:
    from sulpes.hw.run import hw_run_config

    path = tmp_path / f"{name}.toml"
    path.write_text(text)
    config = _short(load_config(path), 0.2)
    hw_run_config(config, tmp_path / name, backend="sim", miss_limit=50, watchdog_periods=50,
                  **options)
    timing = json.loads((tmp_path / name / "timing.json").read_text())
    return timing, tomllib.loads((tmp_path / name / "config.toml").read_text())


def test_hw_run_takes_its_rate_from_the_configs_control_period(tmp_path: Path) -> None:
    timing, written = _hw(tmp_path, "[run]\ncontroller = \"pd\"\ncontrol_period = 0.01\n",
                          "from_config")
    assert timing["rate_hz"] == 100.0 and timing["cycles_planned"] == 20
    assert written["run"]["control_period"] == 0.01 and written["run"]["duration"] == 0.2
    assert "rate_hz" not in written["hw"] and "duration" not in written["hw"]
    # A rate given (--rate) wins, and the file says what ran.
    timing, written = _hw(tmp_path, "[run]\ncontroller = \"pd\"\ncontrol_period = 0.01\n",
                          "given", rate_hz=50.0)
    assert timing["rate_hz"] == 50.0 and written["run"]["control_period"] == 0.02


def test_hw_run_without_a_rate_says_how_to_give_one(tmp_path: Path) -> None:
    from sulpes.hw.run import hw_run_config

    path = tmp_path / "run.toml"
    path.write_text("[run]\ncontroller = \"pd\"\n")
    with pytest.raises(ConfigError, match=r"run.control_period: no control rate.*--rate HZ"):
        hw_run_config(_short(load_config(path)), tmp_path / "out", backend="sim")
    assert not (tmp_path / "out").exists()
