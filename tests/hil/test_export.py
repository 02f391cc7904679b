"""hil export: a run folder as MCAP, read back with the ``mcap`` reader (protobuf channels decoded
from the schemas the file carries)."""

from __future__ import annotations

import dataclasses
import json
import math
import subprocess
import sys
from collections import defaultdict
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory

from hil import cli, logs
from hil.config import RunConfig
from hil.export import export_mcap
from hil.lifecycle.pair import launch
from plant.models import TETHER_M
from plant.quadruped import DEFAULT_LANDMARKS_M
from tests.hil import runfolder as rf

PD = "examples.pd_hover:PDHover"
START = (1.0, -0.5, 0.5, 0, 0, 0, 0, 0, 0, 0)  # off the goal: the PD hover swings the load


def read_mcap(path):
    """topic -> list of (log_time, decoded message); plus schema names, encodings and metadata."""
    decode_pb = DecoderFactory()
    messages, schemas, order = defaultdict(list), {}, []
    with open(path, "rb") as f:
        reader = make_reader(f)
        for schema, channel, msg in reader.iter_messages(log_time_order=False):
            if channel.message_encoding == "json":
                value = json.loads(msg.data)
            else:
                value = decode_pb.decoder_for(channel.message_encoding, schema)(msg.data)
            messages[channel.topic].append((msg.log_time, value))
            schemas[channel.topic] = (schema.name, channel.message_encoding)
            order.append(msg.log_time)
        metadata = {m.name: m.metadata for m in reader.iter_metadata()}
        attachments = {a.name: a.data for a in reader.iter_attachments()}
    return {"messages": messages, "schemas": schemas, "order": order, "metadata": metadata, "attachments": attachments}


def sim_ns(t_s) -> list[int]:
    return [int(round(t * 1e9)) for t in t_s]


@pytest.fixture(scope="module")
def cargo_run(tmp_path_factory):
    cfg = RunConfig(task="cargo", controller=PD, mode="lockstep", rate_hz=50.0, duration_s=1.0, link="zenoh",
                    start_state=START, seed=1, realtime_sched=False)
    r = launch(cfg, tmp_path_factory.mktemp("cargo"), plots=False)
    assert r.ok
    return r.run_dir


@pytest.fixture(scope="module")
def quadruped_run(tmp_path_factory):
    cfg = RunConfig(task="quadruped", policy="zero", mode="lockstep", rate_hz=50.0, duration_s=1.0, link="zenoh",
                    seed=2, realtime_sched=False)
    r = launch(cfg, tmp_path_factory.mktemp("quadruped"), plots=False)
    assert r.ok
    return r.run_dir


def check_logs_in_mcap(run_dir, m, clock="sim"):
    """Every plant tick, every command sent and received and every controller tick, at its log time."""
    run = logs.load(run_dir)
    msgs = m["messages"]
    plant = run.plant
    want_plant_ns = sim_ns(plant["t_sim_s"]) if clock == "sim" else plant["t_tick_ns"].tolist()

    state = msgs["/plant/state"]
    assert [d["tick"] for _, d in state] == plant["tick"].tolist()
    assert [t for t, _ in state] == want_plant_ns
    for name in run.obs_names:
        np.testing.assert_array_equal([d["x"][name] for _, d in state], plant[f"x_{name}"])
    for name in run.cmd_names:
        np.testing.assert_array_equal([d["u"][name] for _, d in state], plant[f"u_{name}"])

    sent = run.controller[run.controller["cmd_seq"] >= 0]
    cmds = msgs["/controller/cmd"]
    assert sorted(d["cmd_seq"] for _, d in cmds) == sorted(sent["cmd_seq"].tolist()) and len(cmds) > 0
    by_seq = {d["cmd_seq"]: (t, d) for t, d in cmds}
    for row in sent.itertuples():
        t, d = by_seq[row.cmd_seq]
        assert [d["u"][n] for n in run.cmd_names] == [getattr(row, f"u_{n}") for n in run.cmd_names]
        if clock == "mono":
            assert t == row.t_cmd_sent_ns

    rx = msgs["/plant/cmd_rx"]
    assert [(d["cmd_seq"], d["status"]) for _, d in rx] == list(zip(run.plant_rx["cmd_seq"], run.plant_rx["status"]))
    for (t, d), row in zip(rx, run.plant_rx.itertuples()):
        if clock == "sim" and row.status == "applied":
            assert t == int(round(row.t_applied_sim_s * 1e9))
        if clock == "mono":
            assert t == row.t_rx_ns

    ticks = msgs["/controller/tick"]
    assert [d["tick"] for _, d in ticks] == run.controller["tick"].tolist()
    assert [d["deadline_met"] for _, d in ticks] == run.controller["deadline_met"].tolist()
    latency = run.joined.set_index("ctrl_tick")["latency_ns"]
    for _, d in ticks:
        assert d["latency_ns"] == latency.loc[d["tick"]]
        assert sum(d[s] for s, _ in logs.STAGES) == d["latency_ns"]  # the stages travel with the tick

    assert m["order"] == sorted(m["order"])  # written in log-time order
    return want_plant_ns


def test_lockstep_cargo_run_exports_every_tick_command_and_the_scene(cargo_run, tmp_path):
    out = export_mcap(cargo_run, tmp_path / "cargo.mcap")
    assert out == tmp_path / "cargo.mcap"
    m = read_mcap(out)
    plant_ns = check_logs_in_mcap(cargo_run, m)

    assert m["schemas"]["/scene"] == ("foxglove.SceneUpdate", "protobuf")
    assert m["schemas"]["/tf"] == ("foxglove.FrameTransforms", "protobuf")
    scene, tf = m["messages"]["/scene"], m["messages"]["/tf"]
    assert [t for t, _ in scene] == plant_ns and [t for t, _ in tf] == plant_ns
    run = logs.load(cargo_run)
    swung = 0
    for (t, update), x in zip(scene, run.plant.itertuples()):
        ents = {e.id: e for e in update.entities}
        assert {"quadrotor", "tether", "load", "goal"} <= set(ents)
        assert ents["quadrotor"].timestamp.seconds * 10**9 + ents["quadrotor"].timestamp.nanos == t
        body = ents["quadrotor"].cubes[0].pose.position
        load = ents["load"].spheres[0].pose.position
        th, ph = x.x_theta, x.x_phi
        want = np.array([x.x_px, x.x_py, x.x_pz]) + TETHER_M * np.array(
            [math.sin(th) * math.cos(ph), math.sin(ph), -math.cos(th) * math.cos(ph)])
        np.testing.assert_allclose([body.x, body.y, body.z], [x.x_px, x.x_py, x.x_pz])
        np.testing.assert_allclose([load.x, load.y, load.z], want, atol=1e-12)
        ends = ents["tether"].lines[0].points
        np.testing.assert_allclose([[p.x, p.y, p.z] for p in ends], [[body.x, body.y, body.z], want], atol=1e-12)
        swung += abs(th) > 1e-3
    assert swung > 0  # the load did swing, so the load position was tested off the vertical
    frames = {f.child_frame_id for f in tf[0][1].transforms}
    assert frames == {"quadrotor", "load"}

    meta = m["metadata"]
    assert json.loads(meta["hil.config"]["task"]) == "cargo"
    assert json.loads(meta["hil.scene_geometry"]["tether_m"]) == TETHER_M
    assert json.loads(meta["hil.export"]["clock"]) == "sim"
    assert "ticks" in meta["hil.metrics"]
    assert json.loads(meta["hil.plant_header"]["process"]) == "plant"
    assert json.loads(meta["hil.controller_header"]["process"]) == "controller"
    assert json.loads(m["attachments"]["config.json"]) == json.loads((cargo_run / "config.json").read_text())
    (t_info, info), = m["messages"]["/run/info"]
    assert t_info == plant_ns[0] and info["config"]["task"] == "cargo" and info["plant_info"]["cmd_names"] == ["ax", "ay", "az"]


def test_mono_clock_puts_every_record_at_its_logged_stamp(cargo_run, tmp_path):
    m = read_mcap(export_mcap(cargo_run, tmp_path / "mono.mcap", clock="mono"))
    plant_ns = check_logs_in_mcap(cargo_run, m, clock="mono")
    assert [t for t, _ in m["messages"]["/scene"]] == plant_ns
    assert json.loads(m["metadata"]["hil.export"]["clock"]) == "mono"


def test_lockstep_quadruped_run_exports_ticks_commands_and_landmarks(quadruped_run):
    out = export_mcap(quadruped_run)
    assert out == quadruped_run / "run.mcap"
    m = read_mcap(out)
    plant_ns = check_logs_in_mcap(quadruped_run, m)
    scene = m["messages"]["/scene"]
    assert m["schemas"]["/scene"] == ("foxglove.SceneUpdate", "protobuf")
    assert [t for t, _ in scene] == plant_ns
    run = logs.load(quadruped_run)
    for (_, update), x in zip(scene, run.plant.itertuples()):
        ents = {e.id: e for e in update.entities}
        body = ents["quadruped"].cubes[0].pose.position
        assert (body.x, body.y) == (x.x_p_x_m, x.x_p_y_m)
        assert {f"leg_{leg}" for leg in ("fl", "fr", "hl", "hr")} <= set(ents)
        posts = [ents[f"landmark_{i + 1}"].cylinders[0].pose.position for i in range(len(DEFAULT_LANDMARKS_M))]
        assert [(p.x, p.y) for p in posts] == [tuple(lm) for lm in DEFAULT_LANDMARKS_M]
    assert run.plant["x_p_x_m"].iloc[-1] != run.plant["x_p_x_m"].iloc[0]  # it walked: the body moved in the scene


def test_realtime_clock_mapping_and_sentinels_left_out(tmp_path):
    """A realtime run with exact delays: a command sent 350 µs into period k is at k·P + 350 µs of
    simulated time; a dropped command's state has no command; -1 / NaN sentinels are absent."""
    run_dir = rf.make_run(tmp_path / "rt", ticks=20, drop_cmds_for_states=[0, 7], task="ground")
    m = read_mcap(export_mcap(run_dir, clock="sim"))
    run = logs.load(run_dir)
    lag = 50_000 + 100_000 + 200_000  # send lag + uplink + compute, ns
    for t, d in m["messages"]["/controller/cmd"]:
        assert t == d["state_seq"] * 20_000_000 + lag
    first = m["messages"]["/plant/state"][0][1]
    assert run.plant["cmd_state_seq"].iloc[0] == -1 and "cmd_state_seq" not in first  # no command in force yet
    assert first["failsafe"] is True and "x" in first and "t_tick_ns" in first
    rx_states = [d["state_seq"] for _, d in m["messages"]["/plant/cmd_rx"]]
    assert 0 not in rx_states and 7 not in rx_states and len(rx_states) == len(run.plant_rx)
    # the synthetic run's observation is the cargo one, not the ground robot's: no scene, said so
    assert "/scene" not in m["messages"]
    assert "no 3-D scene" in json.loads(m["metadata"]["hil.export"]["scene_note"])


@pytest.mark.parametrize("setup, argv_tail, needle", [
    (lambda d: None, [], "not a directory"),
    (lambda d: (d.mkdir(), (d / "config.json").write_text("{}")), [], "plant.parquet: missing"),
    (lambda d: rf.make_run(d, ticks=5), ["--format", "bag"], "--format 'bag': expected one of mcap"),
    (lambda d: rf.make_run(d, ticks=5), ["--clock", "gps"], "--clock 'gps': expected one of sim, mono"),
    (lambda d: rf.make_run(d, ticks=5), ["--out", "/nonexistent-dir/x.mcap"], "does not exist"),
    (lambda d: rf.make_run(d, ticks=5), ["--out", "/tmp"], "is a folder"),
])
def test_bad_input_exits_2_with_one_line_naming_the_problem(tmp_path, capsys, setup, argv_tail, needle):
    run_dir = tmp_path / "run"
    setup(run_dir)
    assert cli.main(["export", str(run_dir), *argv_tail]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("hil export: ") and needle in err and len(err.splitlines()) == 1
    assert not (run_dir / "run.mcap").exists()


def test_cli_writes_the_file_and_prints_its_path(tmp_path):
    run_dir = rf.make_run(tmp_path / "run", ticks=10)
    out = tmp_path / "x.mcap"
    proc = subprocess.run([sys.executable, "-m", "hil", "export", str(run_dir), "--out", str(out)],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip().splitlines()[-1] == str(out)
    m = read_mcap(out)
    assert len(m["messages"]["/plant/state"]) == 10
    assert pd.Series([t for t, _ in m["messages"]["/plant/state"]]).is_monotonic_increasing


@pytest.mark.parametrize("task, bodies", [
    ("ground", {"ground_robot", "goal"}),
    ("rendezvous", {"quadrotor", "tether", "load", "ground_robot", "handover", "load_to_handover"}),
])
def test_ground_and_rendezvous_runs_get_their_scene(tmp_path, task, bodies):
    cfg = RunConfig(task=task, policy="zero", mode="lockstep", rate_hz=50.0, duration_s=0.2, link="zenoh",
                    seed=4, realtime_sched=False)
    r = launch(cfg, tmp_path / task, plots=False)
    assert r.ok
    m = read_mcap(export_mcap(r.run_dir))
    plant_ns = check_logs_in_mcap(r.run_dir, m)
    scene = m["messages"]["/scene"]
    assert [t for t, _ in scene] == plant_ns
    run = logs.load(r.run_dir)
    gx, gy = ("x_gx", "x_gy") if task == "rendezvous" else ("x_px", "x_py")
    for (_, update), x in zip(scene, run.plant.itertuples()):
        ents = {e.id: e for e in update.entities}
        assert bodies <= set(ents)
        deck = ents["ground_robot"].cubes[0]
        # the deck's top centre is the hand-over point the observation reports
        top = (deck.pose.position.x, deck.pose.position.y, deck.pose.position.z + deck.size.z / 2)
        assert top == pytest.approx((getattr(x, gx), getattr(x, gy), 0.0))


def test_the_foxglove_layout_names_only_topics_and_fields_a_cargo_export_has(cargo_run, tmp_path):
    layout = json.loads((Path(__file__).parents[2] / "docs" / "foxglove-layout.json").read_text())
    m = read_mcap(export_mcap(cargo_run, tmp_path / "cargo.mcap"))
    paths = [p["value"] for cfg in layout["configById"].values() for p in cfg.get("paths", [])]
    paths += [cfg["topicPath"] for cfg in layout["configById"].values() if "topicPath" in cfg]
    topics = [t for cfg in layout["configById"].values() for t in cfg.get("topics", {})]
    assert len(paths) > 10 and set(topics) == {"/scene", "/tf"}
    for topic in topics:
        assert m["messages"][topic]
    for path in paths:
        topic, *fields = path.split(".")
        docs = [d for _, d in m["messages"][topic]]
        assert docs, path

        def has(doc, keys):
            for k in keys:
                if not isinstance(doc, dict) or k not in doc:
                    return False
                doc = doc[k]
            return True

        assert any(has(d, fields) for d in docs), path


def test_a_can_run_on_a_capturing_bus_holds_every_state_and_command_sent(tmp_path):
    """The run's processes attach to a bus we started (``can_port``) with a capture: every frame
    decodes with the DBC, and the capture has one state per plant tick and one command per
    command the controller logged, with the logged values; per-node counts split the two."""
    import can
    import cantools

    from transport.vbus import VirtualCanBus

    db = cantools.database.load_file(str(Path(__file__).parents[2] / "transport" / "hil.dbc"))
    capture = tmp_path / "bus.blf"
    cfg = RunConfig(task="cargo", controller=PD, mode="lockstep", rate_hz=50.0, duration_s=0.5, link="can",
                    start_state=START, seed=5, realtime_sched=False)
    with VirtualCanBus(port=0, capture=capture) as vbus:
        r = launch(dataclasses.replace(cfg, can_port=vbus.port), tmp_path / "run", plots=False)
    assert r.ok
    run = logs.load(r.run_dir)
    with can.LogReader(capture) as reader:
        frames = [(db.get_message_by_frame_id(m.arbitration_id).name, db.decode_message(m.arbitration_id, m.data))
                  for m in reader]
    states, cmds, last = {}, {}, None
    for name, sig in frames:  # a message's frames follow its header frame
        if name == "STATE_HDR":
            last = states.setdefault(sig["SEQ"], {})
        elif name == "CMD_HDR":
            last = cmds.setdefault(sig["SEQ"], {})
        last.update(sig)
    assert sorted(states) == run.plant["state_seq"].tolist()
    sent = run.controller[run.controller["cmd_seq"] >= 0]
    assert sorted(cmds) == sorted(sent["cmd_seq"].tolist())
    assert sum(name == "CMD_HDR" for name, _ in frames) == len(sent)  # each command on the wire once
    for row in run.plant.itertuples():
        assert states[row.state_seq]["X0"] == pytest.approx(row.x_px, abs=1e-4)  # DBC resolution 0.0001
    for row in sent.itertuples():
        assert (cmds[row.cmd_seq]["U0"], cmds[row.cmd_seq]["STATE_SEQ"]) == (pytest.approx(row.u_ax, abs=1e-4),
                                                                             row.state_seq)
    per_node = vbus.stats()["channels"]["vcan0"]["per_node"]
    plant_frames = sum(name.startswith("STATE_") for name, _ in frames)
    assert sorted(n["frames_sent"] for n in per_node.values() if n["frames_sent"]) == sorted(
        [plant_frames, len(frames) - plant_frames])
