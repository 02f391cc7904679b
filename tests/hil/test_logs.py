"""hil.logs on run folders written in the on-disk schema (see tests/hil/runfolder.py)."""

from __future__ import annotations

import importlib.util
import json
import math

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from hil import logs
from hil.logs import LogError
from tests.hil import runfolder as rf

# Exact delays: state sent 50 µs into the tick, reaches the controller 100 µs later,
# 200 µs of compute, command reaches the plant 160 µs later (T_k + 510 µs) and takes
# effect at the next 250 µs physics substep (T_k + 750 µs): 700 µs end to end.
EXACT = dict(send_lag_ns=50_000, uplink_ns=100_000, compute_ns=200_000, downlink_ns=160_000, physics_hz=4000.0)


class CargoLikeTask:
    """A task with its own metrics, as plant.tasks provides (distance and swing at the end)."""

    name = "cargo-like"

    def metrics(self, t_s, X):
        dist = np.linalg.norm(X[:, 0:3], axis=1)
        swing = np.degrees(np.linalg.norm(X[:, 6:8], axis=1))
        inside = dist <= 1.5
        return {"completed": bool(inside[-1]), "time_to_goal_s": float(t_s[np.argmax(inside)]) if inside.any() else None,
                "final_distance_m": float(dist[-1]), "final_swing_deg": float(swing[-1]),
                "max_swing_deg": float(swing.max()), "samples": len(t_s)}


@pytest.fixture
def clean(tmp_path):
    return rf.make_run(tmp_path / "run", ticks=100, **EXACT)


def test_load_gives_typed_frames(clean):
    run = logs.load(clean)
    assert len(run.plant) == 100 and len(run.controller) == 100 and len(run.plant_rx) == 100 and len(run.joined) == 100
    for frame, schema in ((run.plant, logs.PLANT_COLUMNS), (run.plant_rx, logs.PLANT_RX_COLUMNS), (run.controller, logs.CONTROLLER_COLUMNS)):
        for col, dtype in schema.items():
            assert str(frame[col].dtype) == dtype, col
    assert list(run.plant.columns[5:15]) == [f"x_{n}" for n in rf.OBS_NAMES]
    assert all(run.plant[f"u_{n}"].dtype == np.float64 for n in rf.CMD_NAMES)
    assert run.obs_names == rf.OBS_NAMES and run.cmd_units == rf.CMD_UNITS
    assert run.X.shape == (100, 10)
    assert run.period_s == pytest.approx(0.02)
    assert run.meta["config"]["some_future_key"] == {"opaque": True}
    assert run.meta["run"]["stopped_by"] == "duration"
    assert run.meta["controller_header"]["overrun_policy"] == "late"
    j = run.joined
    assert str(j["latency_ns"].dtype) == "Int64" and str(j["deadline_met"].dtype) == "boolean"
    assert str(j["action"].dtype) == "string" and str(j["cmd_status"].dtype) == "string"
    assert (j["ctrl_tick"] == j["tick"]).all()
    assert (j["cmd_status"] == "applied").all()


def test_exact_latency_and_stages(clean):
    run = logs.load(clean)
    j = run.joined
    assert (j["latency_ns"] == 700_000).all()
    expected = {"uplink_ns": 100_000, "wait_ns": 0, "compute_ns": 200_000, "send_ns": 0, "downlink_ns": 160_000, "apply_ns": 240_000}
    for col, value in expected.items():
        assert (j[col] == value).all(), col
    p = logs.latency_percentiles(run)
    assert list(p.index) == [50.0, 99.0, 100.0]
    assert (p["latency_us"] == 700.0).all() and (p["apply_us"] == 240.0).all()


@settings(max_examples=25, deadline=None)
@given(
    up=st.lists(st.integers(20_000, 3_000_000), min_size=60, max_size=60),
    down=st.lists(st.integers(20_000, 3_000_000), min_size=60, max_size=60),
    compute=st.lists(st.integers(1_000, 5_000_000), min_size=60, max_size=60),
)
def test_stages_sum_to_latency(tmp_path_factory, up, down, compute):
    run = logs.load(rf.make_run(tmp_path_factory.mktemp("run"), ticks=60, uplink_ns=up, downlink_ns=down, compute_ns=compute))
    j = run.joined
    has = j["latency_ns"].notna()
    stages = sum(j.loc[has, name] for name, _ in logs.STAGES)
    assert (stages == j.loc[has, "latency_ns"]).all()
    assert (j.loc[has, "latency_ns"] == j.loc[has, "t_applied_ns"] - j.loc[has, "t_state_sent_ns"]).all()
    assert (j.loc[has, "cmd_status"] == "applied").all()
    p = logs.latency_percentiles(run, q=(0, 25, 50, 99, 100))
    assert p["latency_us"].is_monotonic_increasing
    assert p.at[100.0, "latency_us"] == j["latency_ns"].max() / 1e3
    assert p.at[0.0, "latency_us"] == j["latency_ns"].min() / 1e3


def test_latency_uses_the_stamp_of_the_state_copy_acted_on(tmp_path):
    # The plant re-sends state 0 until the controller answers and logs the last send.
    data = rf.simulate(ticks=20, **EXACT)
    stamps = data.plant.column("t_state_sent_ns").to_numpy().copy()
    stamps[0] += 300_000
    data.plant = data.plant.set_column(data.plant.schema.get_field_index("t_state_sent_ns"), "t_state_sent_ns", pa.array(stamps))
    j = logs.load(rf.write(tmp_path / "run", data)).joined
    assert j.at[0, "t_state_sent_ns"] - j.at[0, "t_state_sent_acted_ns"] == 300_000
    assert (j["latency_ns"] == 700_000).all()


def test_percentiles_reject_bad_q(clean):
    run = logs.load(clean)
    for q in [(), (101,), (-1, 50), "abc", None]:
        with pytest.raises(LogError, match="q="):
            logs.latency_percentiles(run, q)


def test_deadline_misses_over_time(tmp_path):
    slow = {10, 11, 60}
    run = logs.load(rf.make_run(tmp_path / "run", ticks=100, deadline_s=0.020,
                                compute_ns=lambda tick: 21_000_000 if tick in slow else 200_000))
    assert set(run.controller.index[~run.controller["deadline_met"]]) == slow
    for clock in ("sim", "mono"):
        w = logs.deadline_misses(run, window_s=1.0, clock=clock)
        assert list(w["ticks"]) == [50, 50] and list(w["misses"]) == [2, 1], clock
        assert list(w["miss_rate"]) == [0.04, 0.02]
    w = logs.deadline_misses(run, window_s=0.1)
    assert len(w) == 20 and w["misses"].sum() == 3 and w.loc[w["misses"] > 0, "t_start_s"].round(6).tolist() == [0.2, 1.2]
    with pytest.raises(LogError, match="window_s"):
        logs.deadline_misses(run, window_s=0)
    with pytest.raises(LogError, match="clock"):
        logs.deadline_misses(run, clock="wall")


def test_late_commands_make_one_tick_dropouts(tmp_path):
    slow = {10, 11, 60}
    run = logs.load(rf.make_run(tmp_path / "run", ticks=100, compute_ns=lambda tick: 21_000_000 if tick in slow else 200_000))
    d = logs.dropouts(run)
    # The late answers to states 10 and 60 take effect one period later; 11's is late
    # too but state 10's answer arrives in period 11, so only periods 10 and 60 are silent.
    assert d[["start_tick", "end_tick", "ticks"]].values.tolist() == [[10, 10, 1], [60, 60, 1]]
    assert d["duration_s"].round(9).tolist() == [0.02, 0.02] and not d["at_end"].any()
    assert (run.plant["new_cmds"].iloc[[11, 12, 61]] == 1).all()
    # The answers to states 11 and 12 reach the plant 2.3 and 2.5 ms into period 12 and
    # take effect at the same 250 µs substep: 12's wins, 11's is superseded.
    j = run.joined
    assert j.at[11, "cmd_status"] == "superseded" and pd.isna(j.at[11, "latency_ns"]) and j.at[12, "cmd_status"] == "applied"
    assert logs.dropouts(run, min_ticks=2).empty
    s = logs.dropout_summary(run)
    assert s["count"] == 2 and s["total_s"] == pytest.approx(0.04) and s["max_s"] == pytest.approx(0.02)


def test_controller_death_gives_one_dropout_to_the_end_with_failsafe(tmp_path):
    run = logs.load(rf.make_run(tmp_path / "run", ticks=100, controller_dies_at_tick=40, **EXACT))
    d = logs.dropouts(run)
    assert len(d) == 1
    row = d.iloc[0]
    assert (row["start_tick"], row["end_tick"], row["ticks"], bool(row["at_end"])) == (40, 99, 60, True)
    assert row["duration_s"] == pytest.approx(1.2) and row["wall_s"] == pytest.approx(1.2)
    # The last command took effect 750 µs into period 39; 3 periods of silence end in period 42.
    assert row["failsafe_ticks"] == 58 and run.plant["failsafe"].sum() == 58
    lost = logs.lost_messages(run)
    assert (lost.states_lost, lost.states_unanswered_at_end, lost.commands_lost) == (0, 60, 0)


def test_lost_messages_count_drops_in_both_directions(tmp_path):
    run = logs.load(rf.make_run(tmp_path / "run", ticks=100, drop_states=[5, 17], drop_cmds_for_states=[30, 31, 77, 99], **EXACT))
    lost = logs.lost_messages(run)
    assert (lost.states_sent, lost.states_processed, lost.states_lost) == (100, 98, 2)
    # Two states never answered, so the commands for states 30, 31, 77, 99 carry seq 28, 29, 75, 97.
    assert (lost.commands_sent, lost.commands_received, lost.commands_lost) == (98, 94, 4)
    assert lost.lost_command_seqs == (28, 29, 75, 97)
    assert lost.total == 6 and lost.as_dict()["total"] == 6
    j = run.joined.set_index("state_seq")
    assert j.loc[[5, 17], "ctrl_tick"].isna().all() and j.loc[[30, 31], "t_cmd_rx_ns"].isna().all()
    assert j.loc[[5, 30], "latency_ns"].isna().all() and j.loc[[5, 30], "cmd_rx_count"].tolist() == [0, 0]


def test_a_state_sent_after_the_controller_stopped_is_not_lost(tmp_path):
    run = logs.load(rf.make_run(tmp_path / "run", ticks=50, drop_states=[49], **EXACT))
    lost = logs.lost_messages(run)
    assert (lost.states_lost, lost.states_unanswered_at_end, lost.total) == (0, 1, 0)


@settings(max_examples=20, deadline=None)
@given(st.data())
def test_lost_messages_match_injected_drops(tmp_path_factory, data):
    n = 40
    drop_s = data.draw(st.sets(st.integers(0, n - 1), max_size=8))
    drop_c = data.draw(st.sets(st.integers(0, n - 1), max_size=8))
    run = logs.load(rf.make_run(tmp_path_factory.mktemp("run"), ticks=n, drop_states=drop_s, drop_cmds_for_states=drop_c, **EXACT))
    lost = logs.lost_messages(run)
    last = max(set(range(n)) - drop_s, default=-1)  # the controller's last state
    assert lost.states_lost == sum(1 for s in drop_s if s < last)
    assert lost.states_unanswered_at_end == sum(1 for s in drop_s if s > last)
    assert lost.commands_lost == len(drop_c - drop_s)
    assert lost.commands_sent == n - len(drop_s) and lost.commands_after_plant_end == 0


def _replace(table: pa.Table, name: str, values, type_=None) -> pa.Table:
    i = table.schema.get_field_index(name)
    return table.set_column(i, pa.field(name, type_ or table.schema.field(name).type), pa.array(values, type=type_ or table.schema.field(name).type))


def test_commands_a_lockstep_channel_dropped_count_as_lost(tmp_path):
    data = rf.simulate(ticks=30, **EXACT)
    rx = data.plant_rx
    status, applied, applied_sim = rx.column("status").to_pylist(), rx.column("t_applied_ns").to_pylist(), rx.column("t_applied_sim_s").to_pylist()
    status[7], applied[7], applied_sim[7] = "dropped", -1, math.nan
    rx = _replace(_replace(_replace(rx, "status", status), "t_applied_ns", applied), "t_applied_sim_s", applied_sim)
    data.plant_rx = rx
    run = logs.load(rf.write(tmp_path / "run", data))
    lost = logs.lost_messages(run)
    assert (lost.commands_lost, lost.lost_command_seqs, lost.commands_received) == (1, (7,), 29)
    assert run.joined.at[7, "cmd_status"] == "dropped" and pd.isna(run.joined.at[7, "latency_ns"])


def test_duplicate_command_rows_are_one_command(tmp_path):
    data = rf.simulate(ticks=20, **EXACT)
    dup = data.plant_rx.slice(3, 1)
    dup = _replace(_replace(dup, "status", ["stale"]), "t_applied_ns", [-1])
    dup = _replace(dup, "t_rx_ns", [dup.column("t_rx_ns")[0].as_py() + 5_000])
    data.plant_rx = pa.concat_tables([data.plant_rx, dup.replace_schema_metadata(data.plant_rx.schema.metadata)])
    run = logs.load(rf.write(tmp_path / "run", data))
    assert logs.lost_messages(run).commands_received == 20 and logs.lost_messages(run).total == 0
    assert run.joined.at[3, "cmd_rx_count"] == 2 and run.joined.at[3, "cmd_status"] == "applied"
    assert run.joined.at[3, "latency_ns"] == 700_000


def test_no_controller_ticks(tmp_path):
    data = rf.simulate(ticks=30, controller_dies_at_tick=0, **EXACT)
    run = logs.load(rf.write(tmp_path / "died", data))
    assert run.controller.empty and run.plant_rx.empty
    assert logs.latency_percentiles(run)["latency_us"].isna().all()
    assert logs.deadline_misses(run).empty
    lost = logs.lost_messages(run)
    assert (lost.states_lost, lost.states_unanswered_at_end) == (0, 30)  # run.json: the controller died
    data.run_json = None
    run = logs.load(rf.write(tmp_path / "silent", data))
    assert run.meta["run"] is None and logs.lost_messages(run).states_lost == 30
    assert logs.dropouts(run)[["start_tick", "end_tick"]].values.tolist() == [[0, 29]]
    assert logs.task_metrics(run, task=CargoLikeTask())["compute_s"] == 0.0


def test_task_metrics_with_a_task(clean):
    run = logs.load(clean)
    m = logs.task_metrics(run, task=CargoLikeTask())
    X = rf.trajectory(np.arange(100) / 50.0)
    assert m["final_distance_m"] == pytest.approx(np.linalg.norm(X[-1, :3]))
    assert m["max_swing_deg"] == pytest.approx(np.degrees(np.linalg.norm(X[:, 6:8], axis=1)).max())
    assert m["completed"] is True and m["time_to_goal_s"] == pytest.approx(1.40)
    assert m["compute_s"] == pytest.approx(100 * 200e-6) and m["task_metrics_note"] is None
    assert m["task_extra"] == {"samples": 100}


def test_task_metrics_say_why_they_are_missing(tmp_path, clean):
    run = logs.load(clean)

    class NoMetrics:
        name = "quadruped"

    class Broken:
        def metrics(self, t_s, X):
            raise RuntimeError("boom")

    class Partial:
        def metrics(self, t_s, X):
            return {"completed": False}

    m = logs.task_metrics(run, task=NoMetrics())
    assert m["task_metrics_note"] == "task 'quadruped' defines no metrics" and m["completed"] is None
    assert m["compute_s"] == pytest.approx(0.02)
    assert "RuntimeError: boom" in logs.task_metrics(run, task=Broken())["task_metrics_note"]
    m = logs.task_metrics(run, task=Partial())
    assert m["completed"] is False and "does not report" in m["task_metrics_note"] and "max_swing_deg" in m["task_metrics_note"]
    no_task = logs.load(rf.make_run(tmp_path / "no_task", ticks=10, task=None))
    assert "names no task" in logs.task_metrics(no_task)["task_metrics_note"]


def test_task_metrics_default_lookup(clean):
    m = logs.task_metrics(logs.load(clean))
    if importlib.util.find_spec("plant.tasks") is None:
        assert "plant.tasks" in m["task_metrics_note"]
    else:  # the real cargo task
        assert m["task_metrics_note"] is None and isinstance(m["completed"], (bool, np.bool_))


# -- bad input ------------------------------------------------------------------------------


def _broken(tmp_path, change):
    data = rf.simulate(ticks=10, **EXACT)
    change(data)
    return rf.write(tmp_path / "run", data)


def _cast(table: pa.Table, name: str, type_) -> pa.Table:
    i = table.schema.get_field_index(name)
    return table.set_column(i, pa.field(name, type_), table.column(name).cast(type_))


def _drop_col(table, name):
    return table.drop_columns([name])


def _nulls(table, name):
    values = table.column(name).to_pylist()
    values[4] = None
    return _replace(table, name, values)


CASES = [
    ("drop a plant column", lambda d: setattr(d, "plant", _drop_col(d.plant, "t_tick_ns")), r"plant\.parquet: missing column.*'t_tick_ns'"),
    ("drop an obs column", lambda d: setattr(d, "plant", _drop_col(d.plant, "x_theta")), r"plant\.parquet: missing column.*'x_theta'"),
    ("drop a controller column", lambda d: setattr(d, "controller", _drop_col(d.controller, "deadline_met")), r"controller\.parquet: missing column.*'deadline_met'"),
    ("drop an rx column", lambda d: setattr(d, "plant_rx", _drop_col(d.plant_rx, "status")), r"plant_rx\.parquet: missing column.*'status'"),
    ("float tick", lambda d: setattr(d, "plant", _cast(d.plant, "tick", pa.float64())), r"plant\.parquet: column 'tick' has type double: expected int64"),
    ("int failsafe", lambda d: setattr(d, "plant", _cast(d.plant, "failsafe", pa.int64())), r"column 'failsafe' has type int64: expected bool"),
    ("string compute", lambda d: setattr(d, "controller", _cast(d.controller, "compute_ns", pa.string())), r"column 'compute_ns' has type string: expected int64"),
    ("int status", lambda d: setattr(d, "plant_rx", _cast(_replace(d.plant_rx, "status", ["1"] * d.plant_rx.num_rows), "status", pa.int64())), r"column 'status' has type int64: expected string"),
    ("null seq", lambda d: setattr(d, "controller", _nulls(d.controller, "state_seq")), r"column 'state_seq' has 1 null value\(s\), first at row 4"),
    ("no header", lambda d: setattr(d, "plant", d.plant.replace_schema_metadata({})), r"plant\.parquet: no 'hil\.header' key"),
    ("bad header json", lambda d: setattr(d, "controller", d.controller.replace_schema_metadata({b"hil.header": b"{not json"})), r"controller\.parquet: metadata 'hil\.header' is not valid JSON"),
    ("no obs_names", lambda d: setattr(d, "plant", rf.with_header(d.plant, obs_names=None)), r"plant\.parquet: header obs_names=None"),
    ("short obs_units", lambda d: setattr(d, "plant", rf.with_header(d.plant, obs_units=["m"])), r"header obs_units=\['m'\]: expected a list of 10 strings"),
    ("undeclared x column", lambda d: setattr(d, "plant", rf.with_header(d.plant, obs_names=rf.OBS_NAMES[:-1], obs_units=rf.OBS_UNITS[:-1])), r"\['x_dphi'\] are not named in the header"),
    ("tick gap", lambda d: setattr(d, "plant", _replace(d.plant, "tick", [0, 1, 2, 4, 5, 6, 7, 8, 9, 10])), r"plant\.parquet: column 'tick' is 4 at row 3"),
    ("state twice", lambda d: setattr(d, "controller", _replace(d.controller, "state_seq", [0, 1, 2, 3, 3, 5, 6, 7, 8, 9])), r"controller\.parquet: column 'state_seq' repeats 3 at row 4"),
    ("applied without time", lambda d: setattr(d, "plant_rx", _replace(d.plant_rx, "t_applied_ns", [-1] * 10)), r"row 0 has status 'applied' but t_applied_ns=-1"),
    ("bad rate", lambda d: d.config.update(rate_hz=-5), r"config\.json: rate_hz=-5: expected a positive number"),
]


@pytest.mark.parametrize("change,message", [c[1:] for c in CASES], ids=[c[0] for c in CASES])
def test_bad_logs_raise_naming_the_problem(tmp_path, change, message):
    run_dir = _broken(tmp_path, change)
    with pytest.raises(LogError, match=message):
        logs.load(run_dir)


@pytest.mark.parametrize("name", ["plant.parquet", "plant_rx.parquet", "controller.parquet", "config.json"])
def test_missing_or_garbled_files(clean, name):
    path = clean / name
    path.write_bytes(b"\x00garbage\xff")
    with pytest.raises(LogError, match=rf"{name}: not (a readable Parquet file|valid JSON)"):
        logs.load(clean)
    path.unlink()
    with pytest.raises(LogError, match=rf"{name}: missing"):
        logs.load(clean)
    if name.endswith(".parquet"):
        path.with_suffix(".arrows").write_bytes(b"")
        with pytest.raises(LogError, match=rf"{name}: missing, but {path.stem}\.arrows is there: the process died"):
            logs.load(clean)


def test_other_bad_folders(tmp_path, clean):
    with pytest.raises(LogError, match="not a directory"):
        logs.load(tmp_path / "nowhere")
    (clean / "run.json").write_text("[1, 2]")
    with pytest.raises(LogError, match=r"run\.json: holds a list, expected a JSON object"):
        logs.load(clean)
    assert issubclass(LogError, ValueError)


def test_extra_columns_pass_through_and_int32_widens(tmp_path):
    data = rf.simulate(ticks=10, **EXACT)
    data.controller = data.controller.append_column("gpu_temp_c", pa.array([40.0] * 10))
    data.plant = _cast(data.plant, "new_cmds", pa.int32())
    run = logs.load(rf.write(tmp_path / "run", data))
    assert run.controller["gpu_temp_c"].tolist() == [40.0] * 10
    assert run.plant["new_cmds"].dtype == np.int64


def test_joined_is_written_by_load_and_files_are_untouched(clean):
    before = {p.name: p.read_bytes() for p in clean.iterdir()}
    logs.load(clean)
    assert {p.name: p.read_bytes() for p in clean.iterdir()} == before
    assert json.loads((clean / "config.json").read_text())["task"] == "cargo"
    assert pq.read_table(clean / "plant.parquet").num_rows == 100


def test_docs_name_every_column(clean):
    from pathlib import Path

    doc = (Path(__file__).parents[2] / "docs" / "logs.md").read_text()
    run = logs.load(clean)
    columns = set(run.joined.columns) | set(run.plant_rx.columns) | set(run.controller.columns)
    vectors = {c for c in columns if c.startswith(("x_", "u_", "ctrl_u_"))}
    undocumented = sorted(c for c in columns - vectors if f"`{c}`" not in doc)
    assert undocumented == []
    assert all(f"`{p}<" in doc for p in ("x_", "u_", "ctrl_u_"))
    j = run.joined
    assert j["t_tick_ns"].dtype == np.int64 and j["failsafe"].dtype == bool and str(j["cmd_state_seq"].dtype) == "Int64"


def test_the_injected_latency_replay_matches_the_realtime_injector(monkeypatch):
    """harness_overhead takes out what the fault injector added: its replay of the seeded
    decisions gives each message the departure the injector itself scheduled."""
    import types

    from hil.logs.overhead import _replay_injection
    from transport import faults as F

    cfg = F.parse_faults("latency=2ms,jitter=1.5ms,drop=0.1,reorder=0.1,duplicate=0.05,reorder_hold=1s", seed=7)
    clock = {"now": 10**12}
    monkeypatch.setattr(F, "time", types.SimpleNamespace(monotonic_ns=lambda: clock["now"]))
    inj = F.FaultInjector(cfg, lambda item, corrupt: None, stream="plant/zenoh")
    departures: dict[int, int] = {}
    real_push = inj._push
    inj._push = lambda due, txs: (departures.setdefault(txs[0].item, due), real_push(due, txs))
    t_submit = [10**12 + k * 20_000_000 + (k % 3) * 1_000 for k in range(200)]
    for k, t in enumerate(t_submit):
        clock["now"] = t
        inj.submit(k)
    clock["now"] = 10**15
    inj.close()
    replayed = _replay_injection(cfg, "plant/zenoh", np.arange(200), np.asarray(t_submit, dtype=np.int64))
    dropped = [k for k in range(200) if k not in departures]
    assert dropped and np.isnan(replayed[dropped]).all()
    sent = sorted(departures)[:-1]  # the last one, still held at close, left when it was closed
    assert [int(replayed[k]) for k in sent] == [departures[k] - t_submit[k] for k in sent]
    assert inj.counts["fault_reordered"] > 0
