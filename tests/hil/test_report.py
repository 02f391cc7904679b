"""hil report on run folders written in the on-disk schema (see tests/hil/runfolder.py)."""

from __future__ import annotations

import json

import pyarrow as pa
import pytest

from hil import cli, logs, report
from tests.hil import runfolder as rf
from tests.hil.test_logs import EXACT, CargoLikeTask

REQUIRED = ["ticks", "control_rate_hz", "deadline_misses", "deadline_miss_rate", "latency_us", "lost_messages",
            "failsafe_ticks", "completed", "time_to_goal_s", "final_distance_m", "final_swing_deg", "max_swing_deg", "compute_s"]
PNG = b"\x89PNG\r\n\x1a\n"


def _strict_json(path):
    def no_constant(name):
        raise AssertionError(f"{path} holds {name}: not valid JSON")

    return json.loads(path.read_text(), parse_constant=no_constant)


def test_build_writes_metrics_plots_and_markdown(tmp_path):
    run_dir = rf.make_run(tmp_path / "run", ticks=100, drop_states=[5], drop_cmds_for_states=[30],
                          compute_ns=lambda tick: 21_000_000 if tick == 50 else 200_000, deadline_s=0.02)
    m = report.build(run_dir, task=CargoLikeTask())
    written = _strict_json(run_dir / "metrics.json")
    assert written == m
    assert all(k in m for k in REQUIRED)
    assert (m["ticks"], m["controller_ticks"], m["deadline_misses"]) == (100, 99, 1)
    assert m["deadline_miss_rate"] == pytest.approx(1 / 99)
    assert m["control_rate_hz"] == pytest.approx(50.0) and m["rate_hz"] == pytest.approx(50.0)
    assert m["real_time_factor"] == pytest.approx(1.0)
    assert set(m["latency_us"]) >= {"p50", "p99", "max"} and m["latency_us"]["p50"] == pytest.approx(450.0) and m["latency_us"]["max"] == pytest.approx(1450.0)
    assert m["lost_messages"] == 2 and m["lost"]["states_lost"] == 1 and m["lost"]["commands_lost"] == 1
    assert m["failsafe_ticks"] == 0 and m["dropouts"]["count"] == 3  # no command in periods 5, 30 and 50
    assert m["actions"] == {"late": 1, "policy": 98}
    assert m["completed"] is True and m["compute_s"] == pytest.approx((98 * 200e-6) + 21e-3)
    assert m["task_metrics_note"] is None and m["stopped_by"] == "duration"
    assert m["plots"] == ["trajectory.png", "swing.png", "latency.png", "compute.png"]
    for name in m["plots"]:
        assert (run_dir / name).read_bytes()[:8] == PNG
    md = (run_dir / "report.md").read_text()
    assert md.startswith("# Run report: cargo / convex-sum / realtime over zenoh")
    assert "| deadline misses | 1 (1.01%) |" in md and "![swing](swing.png)" in md and "lost messages | 2:" in md


def test_nan_becomes_null_and_missing_run_json_is_reported(tmp_path):
    data = rf.simulate(ticks=30, controller_dies_at_tick=0, with_run_json=False, **EXACT)
    run_dir = rf.write(tmp_path / "run", data)
    m = report.build(run_dir, plots=True)
    written = _strict_json(run_dir / "metrics.json")
    assert written["latency_us"]["p50"] is None and written["deadline_miss_rate"] is None
    assert written["run_json_present"] is False and written["stopped_by"] is None
    assert written["failsafe_ticks"] == 30 and written["lost_messages"] == 30
    assert m["plots"] == ["trajectory.png", "swing.png", "latency.png", "compute.png"]
    assert "no run.json" in (run_dir / "report.md").read_text()


def test_task_without_metrics_is_said_not_failed(tmp_path):
    class Quadruped:
        name = "quadruped"

    run_dir = rf.make_run(tmp_path / "run", ticks=20, **EXACT)
    m = report.build(run_dir, plots=False, task=Quadruped())
    assert m["task_metrics_note"] == "task 'quadruped' defines no metrics"
    assert all(m[k] is None for k in logs.TASK_METRIC_KEYS) and m["compute_s"] == pytest.approx(20 * 200e-6)
    assert m["plots"] == [] and not (run_dir / "trajectory.png").exists()
    assert "defines no metrics" in (run_dir / "report.md").read_text()
    assert "defines no metrics" in report.summary_text(m)


def test_no_swing_plot_without_load_angles(tmp_path):
    data = rf.simulate(ticks=20, **EXACT)
    names = ["p", "q", "r", "v", "w", "s", "a", "b", "a_dot", "b_dot"]
    rename = {f"x_{o}": f"x_{n}" for o, n in zip(rf.OBS_NAMES, names)}
    renamed = data.plant.rename_columns([rename.get(c, c) for c in data.plant.column_names])
    data.plant = rf.with_header(renamed.replace_schema_metadata(data.plant.schema.metadata), obs_names=names)
    run_dir = rf.write(tmp_path / "run", data)
    assert report.swing_names(logs.load(run_dir)) == []
    m = report.build(run_dir, task=CargoLikeTask())
    assert "swing.png" not in m["plots"] and not (run_dir / "swing.png").exists() and "trajectory.png" in m["plots"]


def test_controller_death_in_the_report(tmp_path):
    run_dir = rf.make_run(tmp_path / "run", ticks=100, controller_dies_at_tick=40, **EXACT)
    m = report.build(run_dir, plots=False, task=CargoLikeTask())
    assert m["controller_died"] is True and m["exit"] == {"plant": 0, "controller": -9}
    assert m["failsafe_ticks"] == 58 and m["lost_messages"] == 0 and m["lost"]["states_unanswered_at_end"] == 60
    assert m["dropouts"] == {"count": 1, "total_s": pytest.approx(1.2), "max_s": pytest.approx(1.2), "mean_s": pytest.approx(1.2)}


def test_cli_prints_a_summary(tmp_path, capsys):
    run_dir = rf.make_run(tmp_path / "run", ticks=50, **EXACT)
    assert cli.main(["report", str(run_dir), "--no-plots"]) == 0
    out = capsys.readouterr().out
    assert "50 ticks at 50.0 Hz" in out and "deadline misses 0 / 50" in out and "latency (wall clock) p50 700 µs" in out
    assert f"report: {run_dir / 'report.md'}" in out
    assert cli.main(["report", str(run_dir), "--no-plots", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["ticks"] == 50


def test_cli_names_the_bad_file_without_a_traceback(tmp_path, capsys):
    run_dir = rf.make_run(tmp_path / "run", ticks=10, **EXACT)
    (run_dir / "controller.parquet").unlink()
    assert cli.main(["report", str(run_dir)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("hil report: ") and "controller.parquet: missing" in err and "Traceback" not in err
    assert not (run_dir / "metrics.json").exists()


def test_metrics_json_is_rewritten_not_appended(tmp_path):
    run_dir = rf.make_run(tmp_path / "run", ticks=10, **EXACT)
    (run_dir / "metrics.json").write_text("stale")
    report.build(run_dir, plots=False)
    assert _strict_json(run_dir / "metrics.json")["ticks"] == 10
    assert sorted(p.name for p in run_dir.iterdir() if p.name.startswith(".")) == []


def test_jsonable_turns_numpy_and_nan_into_plain_json():
    import numpy as np
    import pandas as pd

    value = {"a": np.float64("nan"), "b": np.int64(3), "c": [np.bool_(True), pd.NA, float("inf")], 4: (1.5,)}
    assert report._jsonable(value) == {"a": None, "b": 3, "c": [True, None, None], "4": [1.5]}
    assert json.dumps(report._jsonable(value), allow_nan=False)


def test_string_columns_with_unknown_actions_are_counted(tmp_path):
    data = rf.simulate(ticks=10, **EXACT)
    actions = data.controller.column("action").to_pylist()
    actions[3] = "clamped"
    i = data.controller.schema.get_field_index("action")
    data.controller = data.controller.set_column(i, "action", pa.array(actions, pa.string()))
    m = report.build(rf.write(tmp_path / "run", data), plots=False)
    assert m["actions"] == {"clamped": 1, "policy": 9}


def test_docs_name_every_metric(tmp_path):
    from pathlib import Path

    doc = (Path(__file__).parents[2] / "docs" / "logs.md").read_text()
    m = report.build(rf.make_run(tmp_path / "run", ticks=10, **EXACT), plots=False)
    assert sorted(k for k in m if f"`{k}`" not in doc) == []


def test_report_on_logs_written_by_the_real_loops(tmp_path):
    """The plant and controller loops write the logs (in one process, lockstep, the real
    cargo world); the plant's simulated link drops 10% of the commands."""
    from controller.api import ZeroController
    from controller.process import ControllerLoopConfig
    from hil.runtime import fly_in_process
    from plant import make_world
    from plant.process import PlantLoopConfig
    from plant.registry import get_task
    from transport.faults import ChannelFaults, FaultConfig

    run_dir = tmp_path / "run"
    run_dir.mkdir()
    cfg = {"task": "cargo", "policy": "zero", "mode": "lockstep", "rate_hz": 50.0, "duration_s": 2.0, "link": "inproc",
           "seed": 3, "deadline_s": 0.5, "failsafe_silence_ticks": 3}
    (run_dir / "config.json").write_text(json.dumps(cfg))
    world = make_world("cargo")
    info = {**get_task("cargo").interface(), "rate_hz": 50.0}
    try:
        summary = fly_in_process(
            world, ZeroController(),
            PlantLoopConfig(rate_hz=50.0, duration_s=2.0, mode="lockstep",
                            faults=ChannelFaults(command=FaultConfig(drop=0.1, seed=3))),
            ControllerLoopConfig(rate_hz=50.0, deadline_s=0.5, mode="lockstep"), info, run_dir,
            plant_header={**info, "config": cfg}, controller_header={**info, "config": cfg}).plant
    finally:
        world.close()
    dropped = summary["kept_from_input"]["dropped"]
    assert dropped > 0 and dropped == summary["channel"]["command"]["fault_dropped"]

    m = report.build(run_dir, plots=False)
    assert m["ticks"] == 100 and m["controller_ticks"] == 100 and m["deadline_misses"] == 0
    assert m["lost"]["commands_lost"] == dropped and m["lost"]["states_lost"] == 0
    assert m["messages"]["command"]["faults"] == {"fault_dropped": dropped} and m["rejected_messages"] == 0
    assert m["failsafe_ticks"] == summary["failsafe_ticks"] and m["task_metrics_note"] is None
    run = logs.load(run_dir)
    applied = run.joined["cmd_status"] == "applied"
    assert applied.sum() == 100 - dropped and (run.joined.loc[applied, "latency_ns"] > 0).all()


def _overhead_run(tmp_path, name, faults="", link="zenoh", mode="realtime", **options):
    opts = dict(EXACT, **options)
    data = rf.simulate(ticks=60, mode=mode, **opts)
    data.config.update(faults=faults, link=link, physics_hz=opts["physics_hz"], seed=0)
    return report.build(rf.write(tmp_path / name, data), plots=False)


def test_harness_overhead_is_the_stages_less_the_substep_wait(tmp_path):
    # uplink 100 µs and downlink 160 µs, all of it the harness's over Zenoh; the command then
    # waits for the next 250 µs substep, which is by design and taken out
    h = _overhead_run(tmp_path, "clean")["harness_overhead_us"]
    assert h["state"]["p50"] == pytest.approx(100.0) and h["state"]["p99"] == pytest.approx(100.0)
    assert h["command"]["p50"] == pytest.approx(160.0) and h["command"]["max"] == pytest.approx(160.0)
    assert h["state"]["count"] == 59  # tick 0's stamps are the start-up handshake's
    assert h["subtracted_p50"]["quantisation"] > 0 and h["subtracted_p50"]["wire_state"] == 0.0


def test_harness_overhead_takes_out_the_injected_latency_of_each_direction(tmp_path):
    # the links added 2 ms (state) and 3 ms (command) on the way: the harness's share stays 100 / 160 µs
    m = _overhead_run(tmp_path, "faulty", faults="state.latency=2ms,cmd.latency=3ms",
                      uplink_ns=2_100_000, downlink_ns=3_160_000, deadline_s=0.02)
    h = m["harness_overhead_us"]
    assert h["state"]["p50"] == pytest.approx(100.0) and h["command"]["p50"] == pytest.approx(160.0)
    assert h["subtracted_p50"]["injected_state"] == pytest.approx(2000.0)
    assert h["subtracted_p50"]["injected_command"] == pytest.approx(3000.0)


def test_harness_overhead_takes_out_the_can_wire_time(tmp_path):
    # commands over CAN: 5 frames of 111-135 bits at 1 Mbit/s; the state over Zenoh has none
    h = _overhead_run(tmp_path, "both", link="both", downlink_ns=900_000)["harness_overhead_us"]
    wire = h["subtracted_p50"]["wire_command"]
    assert 5 * 111 <= wire <= 5 * 135 and h["subtracted_p50"]["wire_state"] == 0.0
    assert h["command"]["p50"] == pytest.approx(900.0 - wire, abs=30.0)


def test_lockstep_has_no_harness_overhead_figure(tmp_path):
    m = _overhead_run(tmp_path, "lockstep", mode="lockstep")
    assert m["harness_overhead_us"] is None and m["compute_replay"] is None
