"""The soak on short durations: soak.json's content, determinism, the scripted operator, chunks
that join without a jump, and the command line."""

from __future__ import annotations

import json

import pytest

import sulpes.studies.soak as soak
from sulpes.commands.cli import main
from sulpes.errors import ConfigError
from sulpes.safety import Fault
from sulpes.studies.soak import SOAK_FAULTS, SoakParams, draw_faults, run_soak

KEYS = {"simulated_s", "faults_injected", "supervisor_events", "stops", "resets", "invariants",
        "log_complete"}


@pytest.fixture(scope="module")
def short(arm):
    return run_soak(arm, SoakParams(duration=0.6, seed=4, chunk=0.3, fault_rate=8.0))


def test_soak_json_holds_what_was_asked(short):
    d = short
    assert set(d) >= KEYS
    assert d["simulated_s"] == pytest.approx(0.6, abs=3e-4)
    assert sum(d["faults_injected"].values()) == len(d["faults"]) > 0
    assert set(d["faults_injected"]) <= set(SOAK_FAULTS)
    kinds = [e["kind"] for e in d["events"]]
    assert d["supervisor_events"] == {k: kinds.count(k) for k in set(kinds)}
    assert d["stops"] == kinds.count("stop") and d["resets"] == kinds.count("reset")
    assert set(d["invariants"]) == {"I1", "I2", "I3", "I4", "I5"}
    assert set(d["invariant_layers"]) == {"I1.command", "I1.drive", "I2.command", "I2.drive"}
    for entry in d["invariants"].values():
        assert isinstance(entry["held"], bool) and "worst" in entry
    assert d["log_complete"] is True
    json.dumps(d, allow_nan=False)  # strict JSON


def test_the_same_seed_gives_the_same_soak(arm, short):
    again = run_soak(arm, SoakParams(duration=0.6, seed=4, chunk=0.3, fault_rate=8.0))
    for key in ("faults", "events", "invariants", "stops", "resets"):
        assert again[key] == short[key]
    other = draw_faults(__import__("numpy").random.default_rng(5), 0.0, 0.6, 8.0, 2, 1e-4)
    assert [f.as_dict() for f in other] != short["faults"]


def test_the_operator_resets_after_each_stop(arm, monkeypatch):
    planted = [Fault("dropout", 0.1, 10e-4, "theta_motor", 0)]
    monkeypatch.setattr(soak, "draw_faults",
                        lambda rng, start, end, *a: [f for f in planted if start <= f.start < end])
    d = run_soak(arm, SoakParams(duration=0.8, seed=0, chunk=0.4, reset_after=0.2))
    stop = next(e for e in d["events"] if e["kind"] == "stop")
    stopped = next(e for e in d["events"] if e["kind"] == "stopped")
    reset = next(e for e in d["events"] if e["kind"] == "reset")
    assert stop["t"] == pytest.approx(0.1005, abs=2e-4)
    assert reset["t"] == pytest.approx(stopped["t"] + 0.2, abs=2e-4)  # never automatic
    assert d["stops"] >= 1 and d["resets"] >= 1 and d["faults_injected"] == {"dropout": 1}


def test_chunks_join_without_a_jump(arm):
    d = run_soak(arm, SoakParams(duration=0.6, seed=1, chunk=0.2, fault_rate=0.0))
    assert d["faults_injected"] == {} and d["stops"] == 0 and d["resets"] == 0
    assert all(v["held"] for v in d["invariants"].values()), d["invariants"]
    # Three chunks of 2000 samples: the loop records its true end state, so each chunk starts
    # where the last ended and no instant is simulated twice.
    assert d["samples"] == 6000
    assert d["simulated_s"] == pytest.approx(0.6)


def test_drawn_faults_are_valid_and_inside_the_window():
    import numpy as np

    faults = draw_faults(np.random.default_rng(0), 10.0, 70.0, 1.0, 2, 1e-4)
    assert len(faults) > 20
    assert all(f.start >= 10.0 and f.start + f.duration <= 70.0 for f in faults)
    assert {f.kind for f in faults} <= set(SOAK_FAULTS)


@pytest.mark.parametrize(("key", "value"), [("duration", 0.0), ("chunk", float("nan")),
                                            ("fault_rate", -1.0), ("seed", -3)])
def test_bad_soak_settings(key, value):
    with pytest.raises(ConfigError, match=f"soak.{key}"):
        SoakParams(**{key: value})


def test_soak_command_writes_soak_json_once(tmp_path, capsys):
    args = ["soak", "--duration", "0.2", "--chunk", "0.1", "--seed", "2", "--fault-rate", "0",
            "--out", str(tmp_path), "--quiet"]
    assert main(args) == 0
    d = json.loads((tmp_path / "soak.json").read_text())
    assert set(d) >= KEYS and d["seed"] == 2
    assert "soak: " in capsys.readouterr().out
    assert main(args) == 2 and "--force" in capsys.readouterr().err


def test_the_soak_measures_memory_and_the_hold_after_stops(short):
    memory = short["memory"]
    assert len(memory["resident_mb_after_chunk"]) == 2
    assert all(m > 10 for m in memory["resident_mb_after_chunk"])  # a real measurement
    assert memory["first_mb"] == memory["resident_mb_after_chunk"][0]
    held = short["held_after_stops"]
    assert short["stops"] == 0 or held["worst_excursion_rad"] is not None


def _planted_dropout(monkeypatch):
    planted = [Fault("dropout", 0.1, 10e-4, "theta_motor", 0)]
    monkeypatch.setattr(soak, "draw_faults",
                        lambda rng, start, end, *a: [f for f in planted if start <= f.start < end])


def test_log_complete_fails_when_the_injector_skips_a_fault(arm, monkeypatch):
    from sulpes.safety import FaultInjector

    _planted_dropout(monkeypatch)
    params = SoakParams(duration=0.4, seed=0, chunk=0.2, reset_after=0.1)
    assert run_soak(arm, params)["log_complete"] is True
    from sulpes.safety.faults import TABLE

    original = FaultInjector.__init__

    def late(self, faults, n, dt, seed=0):  # the injector forgets each fault's first sample
        original(self, faults, n, dt, seed)
        self.table[:, TABLE.index.low] += dt

    monkeypatch.setattr(FaultInjector, "__init__", late)
    assert run_soak(arm, params)["log_complete"] is False


def test_log_complete_fails_when_the_supervisor_loses_an_event(arm, monkeypatch):
    from sulpes.safety import Supervisor

    _planted_dropout(monkeypatch)
    params = SoakParams(duration=0.4, seed=0, chunk=0.2, reset_after=0.1)
    original = Supervisor._record

    def forgetful(self, t, count, torque=None):
        before = len(self.events)
        original(self, t, count, torque)
        self.events[before:] = [e for e in self.events[before:] if e.kind != "stop"]

    monkeypatch.setattr(Supervisor, "_record", forgetful)
    d = run_soak(arm, params)
    assert d["stops"] == 0 and d["log_complete"] is False


def test_a_chunk_a_whole_number_of_cycles_on_reuses_the_first_reference(arm):
    import numpy as np

    from sulpes.sim.setup import plant_grid, run_reference
    from sulpes.studies.scenarios import case1
    from sulpes.tasks import solve_joint_trajectory

    scenario = case1(duration=0.3)
    cycle = scenario.task.cycle
    first = run_reference(arm, scenario, repeat=True)
    for k in (2, 7):  # cycles on
        t0 = k * cycle + 0.1
        later = run_reference(arm, scenario, t0=t0, repeat=True)
        assert np.array_equal(later.t, plant_grid(0.3, scenario.dt, t0))
        assert later.theta is run_reference(arm, scenario, t0=0.1, repeat=True).theta
        fresh = solve_joint_trajectory(arm, scenario.task, later.t, cache=False)
        # the task's phase rounds differently; the IK's acceleration resolves ~1e-9 rad/s²
        for key, tolerance in (("theta", 1e-12), ("dtheta", 1e-10), ("ddtheta", 1e-7)):
            np.testing.assert_allclose(getattr(later, key), getattr(fresh, key), rtol=0,
                                       atol=tolerance)
    assert first.theta is run_reference(arm, scenario, t0=3 * cycle, repeat=True).theta
    # off the cycle, or without repeat, the reference is solved at its own times
    assert run_reference(arm, scenario, t0=0.05).theta is not first.theta


def test_i3_is_attributed_to_the_patient_only_inside_a_patient_fault(arm, monkeypatch):
    # a spasm at 0.1 s: every sample where the spring's rate breaks its bound lies in it (or
    # in the settle time after it)
    def spasm(rng, start, end, rate, n, dt):
        return [Fault("link_torque", 0.1, 0.05, joint=1, magnitude=40.0)] if start < 0.1 else []

    monkeypatch.setattr(soak, "draw_faults", spasm)
    document = run_soak(arm, SoakParams(duration=0.4, seed=0, chunk=0.2, reset_after=0.1))
    split = document["i3_attribution"]
    assert not document["invariants"]["I3"]["held"]
    assert split["violating_samples"] > 0 and split["outside"] == 0
    assert split["in_windows_by_kind"] == {"link_torque": split["violating_samples"], "resist": 0}
    assert split["worst_outside"] is None and split["first_outside_s"] is None
    # the same spasm with no settle time: what breaks after the spasm's end is counted outside
    short = run_soak(arm, SoakParams(duration=0.4, seed=0, chunk=0.2, reset_after=0.1,
                                     patient_settle=1e-9))["i3_attribution"]
    assert short["violating_samples"] == split["violating_samples"]
    assert short["outside"] > 0 and short["first_outside_s"] >= 0.15 - 1e-9
    assert short["worst_outside"] > 0
