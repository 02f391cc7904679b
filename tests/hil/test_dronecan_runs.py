"""Runs under ``--can-profile dronecan``: they fly, the capture decodes with ``dronecan``'s own
transfer assembly with no error, a ``dronecan`` node on the bus sees both of our nodes and
the run's messages while it flies, and the bus report judges frames by the run's key (a
killed controller's frames are still ours)."""

from __future__ import annotations

import collections
import json
import os
import threading
import time

import can
import dronecan
import numpy as np
import pandas as pd
import pytest

from hil import logs
from hil.config import RunConfig
from hil.lifecycle.pair import launch
from tests.hil.test_refused_at_the_edge import error_lines, hil
from transport.dronecan import load_dsdl
from transport.dronecan.profile import ARRAY_COMMAND, COMMAND_REF, NODE_STATUS, STATE

PD = "examples.pd_hover:PDHover"
START = (1.0, -0.5, 0.5, 0, 0, 0, 0, 0, 0, 0)
load_dsdl()


def cfg(**kw) -> RunConfig:
    base = dict(task="cargo", controller=PD, mode="lockstep", rate_hz=50.0, duration_s=6.0, link="can",
                can_profile="dronecan", start_state=START, seed=1, realtime_sched=False)
    return RunConfig(**{**base, **kw})


def decode_capture(path) -> tuple[collections.Counter, int, int]:
    """(transfers by (type name, source node), transfer errors, frames) of a capture, with dronecan's
    own TransferManager and Transfer.from_frames."""
    tm, seen, errors, frames = dronecan.transport.TransferManager(), collections.Counter(), 0, 0
    for msg in can.LogReader(str(path)):
        frames += 1
        got = tm.receive_frame(dronecan.transport.Frame(msg.arbitration_id, bytes(msg.data)))
        if got:
            t = dronecan.transport.Transfer()
            try:
                t.from_frames(got)
            except Exception:  # TransferError, or a payload dronecan cannot unpack
                errors += 1
                continue
            seen[(dronecan.get_dronecan_data_type(t.payload).full_name, t.source_node_id)] += 1
    return seen, errors, frames


@pytest.mark.parametrize("link", ["can", "both"])
def test_a_lockstep_run_flies_on_dronecan_and_its_capture_decodes_with_dronecan(tmp_path, link):
    r = launch(cfg(mcap=True, link=link), tmp_path / "run", plots=False)
    assert r.ok and not r.child_error
    m = r.metrics
    ticks = m["ticks"]
    assert ticks == 300 and m["lost_messages"] == 0 and m["rejected_messages"] == 0, m["rejected_by_reason"]
    seen, errors, frames = decode_capture(r.run_dir / "bus.log")
    assert errors == 0 and frames == m["bus"]["frames"]
    # one transfer per control tick each way (on --link both the state travels over Zenoh)
    assert seen[(STATE, 10)] >= ticks if link == "can" else seen[(STATE, 10)] == 0
    assert seen[(ARRAY_COMMAND, 20)] >= ticks and seen[(COMMAND_REF, 20)] == seen[(ARRAY_COMMAND, 20)]
    assert seen[(NODE_STATUS, 10)] >= 1 and seen[(NODE_STATUS, 20)] >= 1
    assert {k[0] for k in seen} == {ARRAY_COMMAND, COMMAND_REF, NODE_STATUS} | ({STATE} if link == "can" else set())
    bus = m["bus"]
    assert bus["profile"] == "dronecan" and bus["frames_foreign"] == 0 and bus["frames_corrupt"] == 0
    assert bus["frames_ours"] + bus["frames_replayed"] == bus["frames"]
    assert bus["transfers"][ARRAY_COMMAND] == seen[(ARRAY_COMMAND, 20)] and bus["frames_per_transfer"][ARRAY_COMMAND] == 2
    assert set(bus["nodestatus"]["by_node"]) == {"10", "20"} and 0 < bus["nodestatus"]["load_pct"] < 1
    # quantisation is part of the run: the plant applied float16 values of u / 3 (the ±3 m/s² box)
    plant = pd.read_parquet(r.run_dir / "plant.parquet")
    u = plant[["u_ax", "u_ay", "u_az"]].to_numpy() / 3.0
    assert np.abs(u).max() > 0 and (u.astype(np.float16).astype(np.float64) == u).all()
    from mcap.reader import make_reader  # the export works under the profile, with the bus's transfers in it

    with open(r.run_dir / "run.mcap", "rb") as f:
        topics = collections.Counter(json.loads(m.data)["type"] for _, ch, m in make_reader(f).iter_messages()
                                     if ch.topic == "/can/transfers")
    assert sum(topics.values()) == sum(seen.values()) and topics[ARRAY_COMMAND] == seen[(ARRAY_COMMAND, 20)]
    frame = logs.bus_capture(logs.load(r.run_dir))
    assert set(frame["message"]) == {k[0] for k in seen} and set(frame["src"]) == {10, 20}


def _ending(run_dir) -> bool:
    """Whether the run is in its last half second (its ``progress`` file: ticks done, ticks in all)."""
    try:
        k, n = (int(v) for v in (run_dir / "progress").read_text().split())
    except (OSError, ValueError):
        return False
    return k >= n - 25


def _observe(run_dir, stop: threading.Event, seen: collections.Counter, enough) -> None:
    """A dronecan node (node ID 100) on the run's virtual bus through python-can's socketcand
    interface, counting what it hears until ``enough(seen)`` or the run is about to end."""
    t_end = time.monotonic() + 60
    while not stop.is_set() and time.monotonic() < t_end:
        try:
            port = json.loads((run_dir / "ports.json").read_text())["can_port"]
            break
        except (OSError, ValueError, KeyError):
            time.sleep(0.01)
    else:
        return
    os.environ["CAN_CONFIG"] = json.dumps({"host": "127.0.0.1", "port": port, "tcp_tune": True})
    try:
        node = dronecan.make_node("vcan0", bustype="socketcand", bitrate=1_000_000, node_id=100)
    finally:
        del os.environ["CAN_CONFIG"]
    try:
        for kind in (dronecan.uavcan.protocol.NodeStatus, dronecan.thirdparty.hil.State,
                     dronecan.uavcan.equipment.actuator.ArrayCommand):
            node.add_handler(kind, lambda e: seen.update([(dronecan.get_dronecan_data_type(e.message).full_name,
                                                           e.transfer.source_node_id)]))
        node.broadcast(dronecan.uavcan.protocol.NodeStatus(uptime_sec=0, health=0, mode=0))  # one frame of its own, now
        t_stop = time.monotonic() + 60
        while not stop.is_set() and time.monotonic() < t_stop and not enough(seen) and not _ending(run_dir):
            node.spin(0.001)  # its python-can driver waits 1000x the timeout it is given: keep it small
    finally:
        node.close()  # before the bus goes: python-can's socketcand client spins once the server is gone


@pytest.mark.parametrize("link", ["can", "both"])
def test_a_dronecan_node_on_the_bus_sees_our_nodes_and_the_run_while_it_flies(tmp_path, link, monkeypatch):
    from can.interfaces.socketcand import SocketCanDaemonBus

    # dronecan's python-can driver flushes after every frame it sends (its NodeStatus), which
    # python-can's socketcand interface does not implement (docs/dronecan.md): a no-op here
    monkeypatch.setattr(SocketCanDaemonBus, "flush_tx_buffer", lambda self: None, raising=False)
    run_dir = tmp_path / "run"
    stop, seen = threading.Event(), collections.Counter()

    def enough(seen) -> bool:
        return (seen[(NODE_STATUS, 10)] >= 1 and seen[(NODE_STATUS, 20)] >= 1 and seen[(ARRAY_COMMAND, 20)] >= 50
                and (link != "can" or seen[(STATE, 10)] >= 50))

    t = threading.Thread(target=_observe, args=(run_dir, stop, seen, enough), daemon=True)
    t.start()
    try:
        r = launch(cfg(mode="realtime", link=link, duration_s=8.0), run_dir, plots=False)
    finally:
        stop.set()
        t.join(timeout=30)
    assert r.ok
    assert seen[(NODE_STATUS, 10)] >= 1 and seen[(NODE_STATUS, 20)] >= 1
    assert seen[(ARRAY_COMMAND, 20)] >= 50  # commands heard live
    if link == "can":
        assert seen[(STATE, 10)] >= 50
    decoded, errors, _ = decode_capture(run_dir / "bus.log")
    assert errors == 0
    ticks = r.metrics["ticks"]
    if link == "can":
        assert decoded[(STATE, 10)] >= ticks
    ctl_sent = logs.load(run_dir).meta["controller_header"]["link_stats"]["sent"]
    # every command the controller sent is one ArrayCommand + one CommandRef; at most a handful of
    # the plant's realtime ticks pass without one (the first, before the controller has a state)
    assert decoded[(ARRAY_COMMAND, 20)] == decoded[(COMMAND_REF, 20)] == ctl_sent >= ticks - 3
    bus = r.metrics["bus"]
    assert bus["foreign_nodes"] == 1 and bus["nodes_known"] == 2  # the observer, and our two
    assert bus["frames_foreign"] > 0 and bus["frames_corrupt"] == 0  # the observer's own NodeStatus


@pytest.mark.parametrize("profile", ["dbc", "dronecan"])
def test_a_killed_controller_s_frames_stay_ours(tmp_path, profile):
    """Issue 23: the controller killed -9 on a --link both run wrote no log header; the bus
    report still counts its frames as ours (by the run's key), none as foreign."""
    r = launch(cfg(mode="realtime", link="both", can_profile=profile, duration_s=4.0), tmp_path / "run",
               kill_controller_after_s=1.0, plots=False)
    assert r.controller_died
    run = logs.load(r.run_dir)
    assert "link_stats" not in (run.meta.get("controller_header") or {})  # it never said who it was
    bus = logs.bus_figures(run)
    assert bus["frames_ours"] > 40 and bus["frames_foreign"] == 0 and bus["frames_replayed"] == 0
    assert bus["frames_ours"] + bus["frames_corrupt"] == bus["frames"]
    assert bus["foreign_nodes"] == 0 and bus["nodes_known"] == 2  # its bus address from its log line


@pytest.mark.parametrize("args, named", [
    (["--can-profile", "cyphal", "--link", "can"], "error: can_profile='cyphal' (--can-profile): expected one of dbc, dronecan"),
    (["--can-profile", "dronecan", "--link", "zenoh"], "error: can_profile='dronecan' (--can-profile): a CAN profile needs a CAN link"),
    (["--can-profile", "dronecan", "--link", "can", "--task", "quadruped", "--policy", "zero"],
     "error: can_profile='dronecan' (--can-profile): the dronecan profile has no mapping for task 'quadruped'"),
    (["--can-profile", "dronecan", "--link", "can", "--plant-node-id", "20"],
     "error: plant_node_id=20 (--plant-node-id): the same as controller_node_id"),
    (["--can-profile", "dronecan", "--link", "can", "--controller-node-id", "0"],
     "error: controller_node_id=0 (--controller-node-id): expected a DroneCAN node ID in 1..127"),
])
def test_a_profile_the_run_cannot_use_is_refused_at_the_edge(tmp_path, args, named):
    r = hil("run", "--task", "cargo", "--policy", "zero", "--mode", "lockstep", "--duration", "1", *args,
            "--out", str(tmp_path / "run"), cwd=tmp_path)
    lines = error_lines(r)
    assert r.returncode == 2 and len(lines) == 1 and lines[0].startswith(named), r.stderr
    assert not (tmp_path / "run").exists()


def test_hil_vbus_reads_its_capture_as_dronecan_nodes(tmp_path):
    import subprocess
    import sys

    from tests.transport.peers import hil_vbus
    from transport.dronecan.profile import DroneCanEnd
    from transport.link import CanConfig
    from transport.messages import State

    log_file = tmp_path / "bus.log"
    with hil_vbus("--log", str(log_file), "--can-profile", "dronecan") as vbus:
        plant = DroneCanEnd("plant", b"k", CanConfig(profile="dronecan", cmd_lo=(-1.0,), cmd_hi=(1.0,)))
        frames = plant.heartbeat() + plant.frames(plant.prepare(State(seq=0, t_mono_ns=1, t_sim_ns=0, x=[0.5] * 10)))
        with can.Bus(interface="socketcand", host="127.0.0.1", port=vbus.port, channel="vcan0", tcp_tune=True) as bus:
            for i, d, e in frames:
                bus.send(can.Message(arbitration_id=i, data=d, is_extended_id=e))
            time.sleep(0.2)  # the wire carries them in about 2 ms
    out = vbus.out
    assert vbus.returncode == 0, vbus.err
    assert f"capture {log_file}: {len(frames)} frames" in out
    assert ("dronecan node 10: hil.State=1  uavcan.protocol.NodeStatus=1  (NodeStatus: uptime 0 s, health OK, mode 0)"
            in out.splitlines())
    r = subprocess.run([sys.executable, "-m", "hil", "vbus", "--can-profile", "dronecan"], capture_output=True, text=True,
                       timeout=60)
    assert r.returncode == 2 and "give --log FILE" in r.stderr


@pytest.mark.parametrize("task", ["cargo", "ground", "rendezvous"])
def test_the_box_the_profile_scales_to_is_the_world_s_declared_box(task):
    """The links take the box from plant.tasks (no world needed); the controller clamps to the world's."""
    from hil.lifecycle.pair import plant_info
    from hil.lifecycle.plan import command_box
    from transport.dronecan.profile import MAPPINGS

    assert task in MAPPINGS
    info = plant_info(RunConfig(task=task, policy="zero"))
    assert command_box(task) == (tuple(info["cmd_lo"]), tuple(info["cmd_hi"]))
