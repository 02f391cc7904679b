"""No takeover: a foreign process on the run's Zenoh port or CAN bus cannot steer the plant.

The attacker reads the run's ports from ``ports.json`` (as anyone on the machine could) and
publishes, while a lockstep run flies, garbage, truncated payloads and well-formed
commands that answer states far ahead (built with the project's own codecs, without the
run's key). The run must be the run it would have been without it, bit for bit, with
every refused message counted by reason.
"""

from __future__ import annotations

import json
import os
import threading
import time

import pandas as pd
import pytest

from hil import logs
from hil.config import RunConfig
from hil.lifecycle.pair import launch
from transport.messages import Command

PD = "examples.pd_hover:PDHover"
START = (1.0, -0.5, 0.5, 0, 0, 0, 0, 0, 0, 0)


def cfg(link: str) -> RunConfig:
    return RunConfig(task="cargo", controller=PD, mode="lockstep", rate_hz=50.0, duration_s=20.0, link=link,
                     start_state=START, seed=3, realtime_sched=False)  # ~1,000 ticks: seconds of wall time


def _ports(run_dir, stop: threading.Event) -> dict | None:
    t_end = time.monotonic() + 60
    while not stop.is_set() and time.monotonic() < t_end:
        try:
            return json.loads((run_dir / "ports.json").read_text())
        except (OSError, ValueError):
            time.sleep(0.01)
    return None


def zenoh_attacker(run_dir, stop: threading.Event, sent: dict) -> None:
    import zenoh

    from transport.zenoh_codec import encode
    from transport.zenoh_link import loopback_config

    ports = _ports(run_dir, stop)
    if ports is None:
        return
    session = zenoh.open(zenoh.Config.from_json5(json.dumps(loopback_config(ports["zenoh_port"], listen=False))))
    try:
        pub = session.declare_publisher(f"hil/{ports['rig']}/cmd")
        k = 0
        while not stop.is_set() and k < 20_000:
            pub.put(os.urandom(40))  # garbage
            pub.put(encode(Command(seq=k, t_mono_ns=1, state_seq=0, u=(3.0, 3.0, 3.0)))[:20])  # truncated
            pub.put(encode(Command(seq=1_000_000 + k, t_mono_ns=1, state_seq=1_000_000, u=(3.0, -3.0, 3.0))))
            pub.put(encode(Command(seq=k, t_mono_ns=1, state_seq=k // 10, u=(3.0, 3.0, -3.0))))  # plausible seqs
            sent["n"] = sent.get("n", 0) + 4
            k += 1
            time.sleep(0.001)
    finally:
        session.close()


def can_attacker(run_dir, stop: threading.Event, sent: dict) -> None:
    import can

    from transport.can_codec import default_codec

    ports = _ports(run_dir, stop)
    if ports is None:
        return
    codec, counters = default_codec(), {}
    with can.Bus(interface="socketcand", host="127.0.0.1", port=ports["can_port"], channel="vcan0", tcp_tune=True) as bus:
        k = 0
        try:
            while not stop.is_set() and k < 5_000:
                bus.send(can.Message(arbitration_id=0x010, data=os.urandom(8), is_extended_id=False))  # a foreign node's own ID
                for fid, data in codec.encode(Command(seq=1_000_000 + k, t_mono_ns=1, state_seq=k // 10, u=(3.0, 3.0, 3.0)),
                                              counters):  # the DBC's command frames, without the run's key
                    bus.send(can.Message(arbitration_id=fid, data=data, is_extended_id=False))
                sent["n"] = sent.get("n", 0) + 6
                k += 1
                time.sleep(0.002)
        except OSError:  # the run ended and its bus went away
            pass


@pytest.mark.parametrize("link, attacker", [("zenoh", zenoh_attacker), ("can", can_attacker)])
def test_a_foreign_publisher_cannot_steer_the_plant(tmp_path, link, attacker):
    clean = launch(cfg(link), tmp_path / "clean", plots=False)
    stop, sent = threading.Event(), {}
    t = threading.Thread(target=attacker, args=(tmp_path / "attacked", stop, sent), daemon=True)
    t.start()
    try:
        attacked = launch(cfg(link), tmp_path / "attacked", plots=False)
    finally:
        stop.set()
        t.join(timeout=30)
    assert sent.get("n", 0) > 300, "the attacker never got going"
    a, c = logs.load(attacked.run_dir), logs.load(clean.run_dir)
    cols = [col for col in c.plant.columns if col.startswith(("x_", "u_")) or col in ("tick", "cmd_state_seq", "failsafe")]
    pd.testing.assert_frame_equal(a.plant[cols], c.plant[cols])  # the flight is the flight it would have been
    m = attacked.metrics
    assert m["failsafe_ticks"] == 0 and m["lost_messages"] == 0 and m["completed"] == clean.metrics["completed"]
    refused = m["messages"]["command"]["rejected"]
    assert m["rejected_messages"] >= 300
    if link == "zenoh":
        assert refused.get("foreign", 0) > 0 and refused.get("truncated", 0) > 0
        assert m["messages"]["state"]["rejected_total"] == 0
    else:  # every node hears every frame: the controller refuses the attacker's frames too
        assert refused.get("foreign", 0) > 0 and refused.get("unknown_id", 0) > 0
        state = m["messages"]["state"]
        assert set(state["rejected"]) <= {"unknown_id", "wrong_direction", "incomplete"}
        # a state cut short is only ever one of state 0's start-up re-sends, joined part-way
        assert state["rejected"].get("incomplete", 0) <= state["handshake_resends"] + 1
    applied = a.plant_rx[a.plant_rx["status"] == "applied"]
    assert (applied["state_seq"] <= a.plant["state_seq"].max()).all()
    stats = a.meta["plant_header"]["link_stats"]
    assert stats["restarts"] == 0 and stats["gaps"] == 0  # the forged seqs never reached seq tracking


def test_a_foreign_node_loading_the_bus_shows_in_the_run_s_bus_figures(tmp_path):
    import can

    run_dir = tmp_path / "flooded"
    stop, sent = threading.Event(), {"n": 0}

    def flood() -> None:
        ports = _ports(run_dir, stop)
        if ports is None:
            return
        with can.Bus(interface="socketcand", host="127.0.0.1", port=ports["can_port"], channel="vcan0", tcp_tune=True) as bus:
            try:
                while not stop.is_set() and sent["n"] < 20_000:
                    for _ in range(4):  # about 2,000 frames/s: a quarter of what the 1 Mbit/s wire carries
                        bus.send(can.Message(arbitration_id=0x010, data=bytes(8), is_extended_id=False))
                    sent["n"] += 4
                    time.sleep(0.002)
            except OSError:
                pass

    t = threading.Thread(target=flood, daemon=True)
    t.start()
    try:
        r = launch(cfg("can"), run_dir, plots=False)
    finally:
        stop.set()
        t.join(timeout=30)
    bus = r.metrics["bus"]
    assert sent["n"] > 0 and bus["foreign_nodes"] == 1 and bus["nodes_known"] == 2
    # judged by the run's key; the plant's start-up re-sends of State 0 repeat a delivered seq: replays
    assert bus["frames_foreign"] > 0 and bus["frames_ours"] + bus["frames_foreign"] + bus["frames_replayed"] == bus["frames"]
    assert bus["capture"]["by_message"]["(not in the DBC)"] == bus["frames_foreign"]  # the capture holds them all
    assert bus["capture"]["frames"] == bus["frames"]
    # every node hears the foreign frames and refuses them (what they do to our timing is the bus's
    # business: a node with a lower ID wins every contest, so under load our frames can be late)
    assert r.metrics["messages"]["command"]["rejected"]["unknown_id"] > 0
    report = (run_dir / "report.md").read_text()
    assert "from 1 foreign node(s)" in report and "arbitration contests" in report
