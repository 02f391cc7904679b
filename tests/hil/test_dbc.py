"""A CAN run uses, and leaves in its folder, the DBC of its task (bus.dbc): every built-in task's
DBC names its signals as the plant declares them and lays frames out byte for byte as hil.dbc;
a lockstep run's capture decodes with cantools to the task's names; the report, the bus
figures and the MCAP export read it (older runs without it fall back to hil.dbc); and
``hil dbc`` writes it for CAN tools, refusing a bad task or path with one line."""

from __future__ import annotations

import json
import shutil

import can
import cantools
import numpy as np
import pytest

from hil import logs
from hil.config import RunConfig
from hil.commands.dbc import task_signals
from hil.lifecycle.pair import launch
from hil.logs.bus import bus_capture, bus_figures, dbc_frames
from hil.lifecycle.pair import plant_info
from tests.hil.test_refused_at_the_edge import error_lines, hil
from transport.can_codec import CanCodec, Reassembler, default_codec, key_byte
from transport.dbc import build_database, dbc_text
from transport.messages import Command, State

PD = "examples.pd_hover:PDHover"
START = (1.0, -0.5, 0.5, 0.1, 0, 0, 0.02, 0, 0, 0)


@pytest.mark.parametrize("task", ["cargo", "ground", "rendezvous", "quadruped"])
def test_every_built_in_task_has_its_dbc_on_the_wire_of_hil_dbc(task):
    info = plant_info(RunConfig(task=task, policy="zero"))
    signals = task_signals(task)
    db = build_database(signals)
    value_sigs = {m.name: [s for s in m.signals if s.name not in ("COUNTER", "SEQ_FRAG", "CRC")]
                  for m in db.messages if m.name.startswith(("STATE_X", "CMD_U"))}
    state = [s for name, sigs in value_sigs.items() if name.startswith("STATE_X") for s in sigs]
    cmd = [s for name, sigs in value_sigs.items() if name.startswith("CMD_U") for s in sigs]
    assert [s.name for s in state] == info["obs_names"] and [s.unit for s in state] == info["obs_units"]
    assert [s.name for s in cmd] == info["cmd_names"] and [s.unit for s in cmd] == info["cmd_units"]
    assert [(s.minimum, s.maximum) for s in cmd] == list(zip(info["cmd_lo"], info["cmd_hi"]))
    assert f"Task {task}" in db.buses[0].comment
    ours, generic = CanCodec(signals), default_codec()
    rng = np.random.default_rng(7)
    for k in range(10):
        x = tuple(float(v) for v in rng.uniform(-5, 5, len(info["obs_names"])))
        u = tuple(float(v) for v in rng.uniform(info["cmd_lo"], info["cmd_hi"]))
        for msg in (State(seq=k, t_mono_ns=10**12 + k, t_sim_ns=k * 20_000_000, x=x),
                    Command(seq=k, t_mono_ns=10**12 + k, state_seq=k, u=u)):
            frames = ours.encode(msg, {}, key=0x33)
            assert frames == generic.encode(msg, {}, key=0x33)
            fields = {}
            for fid, data in frames:
                fields.update(db.decode_message(fid, data))
            names, values = (info["obs_names"], x) if type(msg) is State else (info["cmd_names"], u)
            assert [fields[n] for n in names] == pytest.approx(values, abs=1e-4)


@pytest.fixture(scope="module")
def can_run(tmp_path_factory):
    cfg = RunConfig(task="cargo", controller=PD, mode="lockstep", rate_hz=50.0, duration_s=0.5, link="can",
                    start_state=START, seed=3, realtime_sched=False, mcap=True)
    r = launch(cfg, tmp_path_factory.mktemp("dbc") / "run", plots=False)
    assert r.ok and not r.child_error
    return r.run_dir


def test_a_can_run_leaves_its_dbc_and_its_capture_decodes_to_the_tasks_names(can_run):
    db = cantools.database.load_file(str(can_run / "bus.dbc"))
    assert db.get_message_by_frame_id(0x103).name == "STATE_X0_1"
    states, fields = [], None
    for msg in can.LogReader(str(can_run / "bus.log")):
        name = db.get_message_by_frame_id(msg.arbitration_id).name
        if name == "STATE_HDR":
            fields = {}
            states.append(fields)
        if fields is not None and name.startswith("STATE_"):
            fields.update(db.decode_message(msg.arbitration_id, msg.data))
    run = logs.load(can_run)
    first = run.plant.iloc[0]
    assert states[0]["SEQ"] == first["state_seq"]
    for name in run.obs_names:
        assert states[0][name] == pytest.approx(first[f"x_{name}"], abs=1e-4)  # px ≈ the plant's first state
    assert states[0]["px"] == pytest.approx(START[0], abs=1e-4) and states[0]["vx"] == pytest.approx(START[3], abs=1e-4)
    assert (can_run / "bus.dbc").read_bytes() == dbc_text(task_signals("cargo")).encode()  # what `hil dbc --task cargo` writes
    # the run's processes laid frames out by it: both ends said so
    for role in ("plant", "controller"):
        assert "frames laid out by the DBC of task cargo" in (can_run / f"{role}.log").read_text()


def test_the_run_folder_reads_with_its_dbc(can_run):
    run = logs.load(can_run)
    frames = bus_capture(run, decode=True)
    assert {"px", "theta", "ax", "az"} <= set(frames.columns) and "X0" not in frames.columns
    first_x01 = frames[frames["message"] == "STATE_X0_1"].iloc[0]
    assert first_x01["px"] == pytest.approx(run.plant["x_px"].iloc[0], abs=1e-4)
    df, units = dbc_frames(run)
    assert units["x"]["vx"] == "m/s" and units["u"]["ax"] == "m/s^2"
    assert df.loc[df["message"] == "CMD_U0_1", "u_ax"].notna().all()
    sent = run.controller[run.controller["cmd_seq"] >= 0]
    assert (df["message"] == "CMD_HDR").sum() == len(sent)
    assert df.loc[df["message"] == "CMD_U0_1", "u_ax"].to_numpy() == pytest.approx(sent["u_ax"].to_numpy(), abs=1e-4)


def test_the_mcap_export_decodes_can_frames_with_the_runs_dbc(can_run):
    from mcap.reader import make_reader

    with open(can_run / "run.mcap", "rb") as f:
        reader = make_reader(f)
        docs, schema = [], None
        for sch, _, msg in reader.iter_messages(topics=["/can/frames"]):
            schema = json.loads(sch.data)
            docs.append(json.loads(msg.data))
    with open(can_run / "run.mcap", "rb") as f:
        attached = {a.name for a in make_reader(f).iter_attachments()}
    assert "bus.dbc" in attached
    assert schema["properties"]["x"]["properties"]["vx"]["description"] == "m/s"
    x01 = [d for d in docs if d["message"] == "STATE_X0_1"]
    assert x01 and x01[0]["x"]["px"] == pytest.approx(START[0], abs=1e-4)
    # every state the plant sent (in lockstep a waiting plant sends its state again)
    assert sorted({d["SEQ"] for d in docs if d["message"] == "STATE_HDR"}) == logs.load(can_run).plant["state_seq"].tolist()


def test_an_old_run_folder_without_bus_dbc_still_reports(can_run, tmp_path):
    old = tmp_path / "old"
    shutil.copytree(can_run, old)
    (old / "bus.dbc").unlink()
    (old / "report.md").unlink()
    run = logs.load(old)
    frames = bus_capture(run, decode=True)
    assert "X0" in frames.columns and "px" not in frames.columns  # hil.dbc's generic names, the same wire
    assert frames.loc[frames["message"] == "STATE_X0_1", "X0"].iloc[0] == pytest.approx(run.plant["x_px"].iloc[0], abs=1e-4)
    assert bus_figures(run)["frames_ours"] == bus_figures(logs.load(can_run))["frames_ours"] > 0
    r = hil("report", str(old), "--no-plots", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    assert (old / "report.md").is_file()


def test_a_zenoh_run_has_no_bus_dbc(tmp_path):
    cfg = RunConfig(task="ground", policy="zero", mode="lockstep", rate_hz=50.0, duration_s=0.2, link="zenoh",
                    seed=1, realtime_sched=False)
    r = launch(cfg, tmp_path / "run", plots=False, report=False)
    assert r.ok and not (r.run_dir / "bus.dbc").exists()


def test_hil_dbc_writes_a_tasks_dbc(tmp_path):
    r = hil("dbc", "--task", "ground", "--out", str(tmp_path / "g.dbc"), cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    db = cantools.database.load_file(str(tmp_path / "g.dbc"))
    assert [s.name for s in db.get_message_by_name("STATE_X0_1").signals][:2] == ["px", "py"]
    assert db.get_message_by_name("CMD_U0_1").get_signal_by_name("ax").unit == "m/s^2"
    assert "g.dbc" in r.stdout and "ground" in r.stdout
    r = hil("dbc", "--task", "rendezvous", cwd=tmp_path)  # default: TASK.dbc here
    assert r.returncode == 0 and (tmp_path / "rendezvous.dbc").is_file()
    # what the run folder holds is what hil dbc writes
    assert (tmp_path / "rendezvous.dbc").read_text() == hil("dbc", "--task", "rendezvous", "--out", "-", cwd=tmp_path).stdout


@pytest.mark.parametrize("args, named", [
    (["--task", "nope"], "--task 'nope'"),
    (["--task", "cargo", "--out", "/nonexistent/dir/c.dbc"], "--out '/nonexistent/dir/c.dbc'"),
    (["--task", "cargo", "--out", "."], "--out '.'"),
])
def test_hil_dbc_refuses_bad_input_with_one_line(tmp_path, args, named):
    r = hil("dbc", *args, cwd=tmp_path)
    assert r.returncode == 2
    lines = error_lines(r)
    assert len(lines) == 1 and lines[0].startswith(f"error: {named}"), r.stderr


def test_a_reassembler_of_the_runs_dbc_reads_the_capture(can_run):
    codec = CanCodec(can_run / "bus.dbc")
    key = bytes.fromhex(json.loads((can_run / "ports.json").read_text())["key"])
    reasm = Reassembler(codec, State, key_byte(key))
    got = [m for msg in can.LogReader(str(can_run / "bus.log")) if msg.arbitration_id >= 0x100
           for m in [reasm.feed(msg.arbitration_id, bytes(msg.data))] if m is not None]
    plant = logs.load(can_run).plant
    assert sorted(set(m.seq for m in got)) == plant["state_seq"].tolist()  # a waiting lockstep plant sends again
    assert reasm.rejected == {}
    first = next(m for m in got if m.seq == 0)
    assert first.x == pytest.approx(plant.loc[0, [f"x_{n}" for n in logs.load(can_run).obs_names]].tolist(), abs=1e-4)
