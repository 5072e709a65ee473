"""sulpes.export and SimulationResult.to_table: what a user opens in pandas, polars, Foxglove."""

from __future__ import annotations

import dataclasses
import json
import math
import sys
from pathlib import Path

import numpy as np
import pytest

from sulpes.errors import ConfigError, MissingExtraError, ResultFileError, SulpesError
from sulpes.export import FORMATS, MAX_POSE_RATE_HZ, export_run, link_poses, quaternions_xyzw
from sulpes.sim.result import SIGNALS, SimulationResult

pd = pytest.importorskip("pandas")
pytest.importorskip("pyarrow")
pytest.importorskip("mcap")


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A 0.2 s case-1 UPPAC run folder holding result.npz as `sulpes run --duration 0.2`
    writes it (same simulation, metadata and default log_every; metrics are not needed)."""
    from sulpes.studies.config import parse_config, resolved_config
    from sulpes.studies.runs import LOG_EVERY
    from sulpes.studies.scenarios import plant_times, run_scenario
    from sulpes.tasks import solve_joint_trajectory

    config = parse_config({"robot": {}, "run": {"case": 1}})
    config = dataclasses.replace(
        config, scenario=dataclasses.replace(config.scenario, duration=0.2))
    robot = config.load_robot()
    scenario = config.scenario_for(robot)
    trajectory = solve_joint_trajectory(robot, scenario.task, plant_times(scenario))
    result = run_scenario(robot, scenario, config.controller, trajectory=trajectory)
    result.metadata["config"] = resolved_config(config, robot)
    folder = tmp_path_factory.mktemp("export") / "run"
    result.save(folder / "result.npz", log_every=LOG_EVERY)
    return folder


@pytest.fixture(scope="module")
def result(run_dir: Path) -> SimulationResult:
    return SimulationResult.load(run_dir / "result.npz")


def test_to_table_columns(result: SimulationResult) -> None:
    table = result.to_table()
    n = len(result)
    assert n > 10
    assert all(np.asarray(c).ndim == 1 and len(c) == n for c in table.values())
    joints = result.metadata["robot"]["joint_names"]
    assert joints == ["shoulder", "elbow"]
    assert list(table)[:3] == ["t_s", "theta_link_shoulder_rad", "theta_link_elbow_rad"]
    np.testing.assert_array_equal(table["t_s"], result.t)
    np.testing.assert_array_equal(table["motor_torque_cmd_elbow_Nm"], result.motor_torque_cmd[:, 1])
    np.testing.assert_array_equal(table["ddtheta_d_shoulder_rad_s2"], result.ddtheta_d[:, 0])
    np.testing.assert_array_equal(table["dtheta_motor_elbow_rad_s"], result.dtheta_motor[:, 1])
    np.testing.assert_array_equal(table["p_desired_x_m"], result.p_desired[:, 0])
    np.testing.assert_array_equal(table["p_endpoint_z_m"], result.p_endpoint[:, 2])
    # every component of every signal and diagnostic, nothing else
    width = sum(np.asarray(getattr(result, s)).reshape(n, -1).shape[1] for s in SIGNALS)
    width += sum(np.asarray(v).reshape(n, -1).shape[1] for v in result.diagnostics.values())
    assert len(table) == 1 + width
    for key, value in result.diagnostics.items():
        if value.ndim == 1:
            np.testing.assert_array_equal(table[f"diag_{key}"], value)
        else:
            for j in range(value.shape[1]):
                np.testing.assert_array_equal(table[f"diag_{key}_{j + 1}"], value[:, j])
    assert pd.DataFrame(table).shape == (n, len(table))


def test_to_table_numbers_joints_without_names(result: SimulationResult) -> None:
    meta = {k: v for k, v in result.metadata.items() if k != "robot"}
    table = dataclasses.replace(result, metadata=meta).to_table()
    assert "theta_link_1_rad" in table and "patient_torque_2_Nm" in table
    clash = dict(result.metadata, robot={"joint_names": ["a.b", "a/b"]})
    assert "theta_link_2_rad" in dataclasses.replace(result, metadata=clash).to_table()
    sliding = dict(result.metadata, robot={"joint_names": ["shoulder", "slide"],
                                           "joint_types": ["revolute", "prismatic"]})
    table = dataclasses.replace(result, metadata=sliding).to_table()
    assert {"theta_link_slide_m", "dtheta_d_slide_m_s", "motor_torque_slide_N",
            "theta_link_shoulder_rad"} <= set(table)


def test_to_table_refuses_ragged_signal(result: SimulationResult) -> None:
    broken = dataclasses.replace(result, theta_d=result.theta_d[:-1])
    with pytest.raises(ResultFileError, match="theta_d"):
        broken.to_table()


@pytest.mark.parametrize("fmt", ["csv", "parquet"])
def test_tables_read_back_exactly(run_dir: Path, result: SimulationResult, tmp_path: Path,
                                  fmt: str) -> None:
    noisy = dataclasses.replace(result, assist_torque_ref=result.assist_torque_ref.copy())
    noisy.assist_torque_ref[1, 0] = np.nan  # e.g. a controller without τ_r
    noisy.assist_torque_ref[2, 1] = np.inf
    source = noisy.save(tmp_path / "nan.npz")
    out = export_run(source, fmt, tmp_path / f"log.{fmt}")
    assert out == tmp_path / f"log.{fmt}" and out.is_file()
    frame = pd.read_csv(out) if fmt == "csv" else pd.read_parquet(out)
    table = noisy.to_table()
    assert list(frame.columns) == list(table)
    for name, column in table.items():
        assert np.array_equal(frame[name].to_numpy(), column, equal_nan=True), name
        assert frame[name].dtype == column.dtype, name
    assert math.isnan(frame["assist_torque_ref_shoulder_Nm"][1])
    assert frame["assist_torque_ref_elbow_Nm"][2] == np.inf
    if fmt == "parquet":
        import pyarrow.parquet as pq

        schema = pq.read_schema(out)
        assert schema.field("theta_link_shoulder_rad").metadata == {b"unit": b"rad"}
        assert schema.field("dtheta_d_elbow_rad_s").metadata == {b"unit": b"rad/s"}
        meta = json.loads(schema.metadata[b"sulpes.metadata"])
        assert meta["robot"]["joint_names"] == ["shoulder", "elbow"]
    # the run folder and its result.npz give the same export
    again = export_run(run_dir, fmt, tmp_path / f"folder.{fmt}")
    frame = pd.read_csv(again) if fmt == "csv" else pd.read_parquet(again)
    np.testing.assert_array_equal(frame["theta_link_elbow_rad"], result.theta_link[:, 1])


def _mcap(path: Path) -> tuple[dict[str, str], dict[str, list[tuple[int, dict]]]]:
    from mcap.reader import make_reader

    def no_nan(value: str) -> float:
        raise AssertionError(f"{value} is not JSON")

    with path.open("rb") as handle:
        reader = make_reader(handle)
        summary = reader.get_summary()
        assert summary is not None
        schemas = {c.topic: summary.schemas[c.schema_id].name
                   for c in summary.channels.values()}
        for channel in summary.channels.values():
            assert channel.message_encoding == "json"
            assert summary.schemas[channel.schema_id].encoding == "jsonschema"
            json.loads(summary.schemas[channel.schema_id].data)
        messages: dict[str, list[tuple[int, dict]]] = {t: [] for t in schemas}
        for _, channel, message in reader.iter_messages():
            messages[channel.topic].append(
                (message.log_time, json.loads(message.data, parse_constant=no_nan)))
    return schemas, messages


def test_mcap_channels_and_poses(result: SimulationResult, arm, tmp_path: Path) -> None:
    noisy = dataclasses.replace(result, assist_torque_ref=result.assist_torque_ref.copy())
    noisy.assist_torque_ref[3, 0] = np.nan
    out = export_run(noisy.save(tmp_path / "nan.npz"), "mcap", tmp_path / "log.mcap")
    schemas, messages = _mcap(out)
    assert schemas == {"/sulpes/signals": "sulpes.Signals", "/sulpes/task": "foxglove.SceneUpdate",
                       "/tf": "foxglove.FrameTransforms", "/sulpes/arm": "foxglove.SceneUpdate"}
    n = len(result)
    rate = 1.0 / float(np.median(np.diff(result.t)))
    every = math.ceil(rate / MAX_POSE_RATE_HZ - 1e-9)
    assert every > 1  # the 1 kHz log is decimated
    poses = len(range(0, n, every))
    assert [len(messages[t]) for t in schemas] == [n, 1, poses, poses]

    # signals: one per sample, the table's columns as fields, NaN as null
    table = noisy.to_table()
    signals = messages["/sulpes/signals"]
    assert [t for t, _ in signals] == [round(x * 1e9) for x in result.t]
    assert set(signals[0][1]) == {"timestamp", *table}
    for k in (0, n // 2, n - 1):
        for name, column in table.items():
            value = signals[k][1][name]
            assert (value is None) if not np.isfinite(column[k]) else value == column[k], name
    assert signals[3][1]["assist_torque_ref_shoulder_Nm"] is None

    # the task: P_d as one line, once
    (_, task), = messages["/sulpes/task"]
    entities = {e["id"]: e for e in task["entities"]}
    points = np.array([[p["x"], p["y"], p["z"]] for p in entities["desired_path"]["lines"][0]["points"]])
    np.testing.assert_array_equal(points, result.p_desired)

    # /tf: every link's world pose by forward kinematics, rotations as unit quaternions
    names, positions, quats, _ = link_poses(arm, result.theta_link[::every])
    for m in (0, poses - 1):
        stamp, tf = messages["/tf"][m]
        assert stamp == round(result.t[m * every] * 1e9)
        frames = {x["child_frame_id"]: x for x in tf["transforms"]}
        assert set(frames) == {"base_link", "upper_arm", "forearm", "hand", "sulpes_end_effector"}
        assert all(x["parent_frame_id"] == "world" for x in tf["transforms"])
        hand = frames["sulpes_end_effector"]["translation"]
        np.testing.assert_allclose([hand["x"], hand["y"], hand["z"]],
                                   result.p_endpoint[m * every], atol=1e-12)
        for f, name in enumerate(names):
            r = frames[name]["rotation"]
            np.testing.assert_allclose([r["x"], r["y"], r["z"], r["w"]], quats[m, f])
            t = frames[name]["translation"]
            np.testing.assert_allclose([t["x"], t["y"], t["z"]], positions[m, f])
    arm_msg = messages["/sulpes/arm"][0][1]["entities"][0]
    assert arm_msg["lines"][0]["type"] == 2 and len(arm_msg["spheres"]) == arm.nq + 1


def test_quaternions_match_pinocchio() -> None:
    import pinocchio as pin

    rotations = [pin.SE3.Random().rotation for _ in range(200)]
    rotations += [np.diag([1.0, -1.0, -1.0]), np.diag([-1.0, 1.0, -1.0]),
                  np.diag([-1.0, -1.0, 1.0]), np.eye(3)]  # 180° turns: w = 0
    q = quaternions_xyzw(np.array(rotations))
    for rot, mine in zip(rotations, q, strict=True):
        ref = pin.Quaternion(rot).normalized().coeffs()  # x y z w
        assert np.allclose(mine, ref, atol=1e-12) or np.allclose(mine, -ref, atol=1e-12)
        np.testing.assert_allclose(pin.Quaternion(mine[3], *mine[:3]).toRotationMatrix(), rot,
                                   atol=1e-12)


def test_refusals_are_typed(run_dir: Path, tmp_path: Path) -> None:
    out = export_run(run_dir, "csv", tmp_path / "log.csv")
    before = out.read_bytes()
    with pytest.raises(ResultFileError, match="--force"):
        export_run(run_dir, "csv", out)
    assert out.read_bytes() == before
    out.write_text("mine")
    assert export_run(run_dir, "csv", out, force=True) == out
    assert out.read_bytes() == before
    with pytest.raises(ConfigError, match="csv, parquet, mcap"):
        export_run(run_dir, "xlsx", tmp_path / "log.xlsx")
    with pytest.raises(ConfigError, match="parquet"):
        export_run(run_dir, "csv", tmp_path / "log.parquet")
    with pytest.raises(ResultFileError, match="no such run"):
        export_run(tmp_path / "missing", "csv", tmp_path / "x.csv")
    empty = tmp_path / "empty"
    empty.mkdir()
    with pytest.raises(ResultFileError, match="no result.npz"):
        export_run(empty, "csv", tmp_path / "x.csv")
    with pytest.raises(ResultFileError, match="is a folder"):
        export_run(run_dir, "csv", empty)
    (tmp_path / "junk.npz").write_bytes(b"not a zip")
    with pytest.raises(ResultFileError, match="not a readable sulpes result"):
        export_run(tmp_path / "junk.npz", "parquet", tmp_path / "x.parquet")
    assert not (tmp_path / "x.csv").exists() and not (tmp_path / "x.parquet").exists()
    # no partial file is left behind by any of these
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]
    assert FORMATS == ("csv", "parquet", "mcap")


@pytest.mark.parametrize(("fmt", "module"), [("parquet", "pyarrow"), ("mcap", "mcap")])
def test_missing_library_says_how_to_install(run_dir: Path, tmp_path: Path,
                                             monkeypatch: pytest.MonkeyPatch, fmt: str,
                                             module: str) -> None:
    monkeypatch.setitem(sys.modules, module, None)  # import fails as if not installed
    with pytest.raises(MissingExtraError, match=r"pip install 'sulpes\[export\]'") as err:
        export_run(run_dir, fmt, tmp_path / f"log.{fmt}")
    assert isinstance(err.value, SulpesError) and isinstance(err.value, ImportError)
    assert not (tmp_path / f"log.{fmt}").exists()


def test_failed_write_leaves_no_file(run_dir: Path, tmp_path: Path,
                                     monkeypatch: pytest.MonkeyPatch) -> None:
    import sulpes.export as export

    def boom(result: SimulationResult, path: Path) -> None:
        path.write_bytes(b"half a file")
        raise KeyboardInterrupt

    monkeypatch.setattr(export, "_write_mcap", boom)
    with pytest.raises(KeyboardInterrupt):
        export_run(run_dir, "mcap", tmp_path / "log.mcap")
    assert list(tmp_path.iterdir()) == []


def test_root_link_called_world_is_the_world_frame(arm_text: str, write_urdf) -> None:
    from sulpes.model.robot import load_robot

    robot = load_robot(write_urdf(arm_text.replace('"base_link"', '"world"')))
    names, positions, quats, joints = link_poses(robot, np.zeros((3, robot.nq)))
    assert "world" not in names and "upper_arm" in names and "sulpes_end_effector" in names
    assert positions.shape == (3, len(names), 3) and quats.shape == (3, len(names), 4)
    assert joints.shape == (3, robot.model.njoints, 3)
