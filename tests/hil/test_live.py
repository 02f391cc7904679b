"""hil run --live: a Foxglove WebSocket client watches a run while it flies."""

from __future__ import annotations

import json
import struct
import threading
import time

import pytest

from hil.config import RunConfig
from hil.launch import free_port, launch

websockets = pytest.importorskip("websockets.sync.client")
websockets_exceptions = pytest.importorskip("websockets.exceptions")

PD = "examples.pd_hover:PDHover"
START = (1.0, -0.5, 0.5, 0, 0, 0, 0, 0, 0, 0)


def watch(port: int, stop: threading.Event, got: dict) -> None:
    """A minimal Foxglove WebSocket client: subscribe to every advertised channel, count messages per topic."""
    t_end = time.monotonic() + 60
    while not stop.is_set() and time.monotonic() < t_end:
        try:
            ws = websockets.connect(f"ws://127.0.0.1:{port}", subprotocols=["foxglove.sdk.v1"], open_timeout=1)
            break
        except (OSError, websockets_exceptions.InvalidHandshake):
            time.sleep(0.02)
    else:
        return
    topics: dict[int, str] = {}
    with ws:
        while not stop.is_set():
            try:
                frame = ws.recv(timeout=0.2)
            except TimeoutError:
                continue
            except Exception:  # the server went away with the run
                return
            if isinstance(frame, str):
                msg = json.loads(frame)
                if msg.get("op") == "advertise":
                    subs = []
                    for ch in msg["channels"]:
                        sub_id = len(topics)
                        topics[sub_id] = ch["topic"]
                        subs.append({"id": sub_id, "channelId": ch["id"]})
                    ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))
                continue
            if frame[0] == 1:  # message data: opcode, subscription id, timestamp, payload
                sub_id, _ = struct.unpack_from("<IQ", frame, 1)
                topic = topics.get(sub_id, "?")
                got.setdefault(topic, []).append(frame[13:])


def test_a_websocket_client_receives_the_run_as_it_flies(tmp_path):
    port = free_port()
    stop, got = threading.Event(), {}
    t = threading.Thread(target=watch, args=(port, stop, got), daemon=True)
    t.start()
    cfg = RunConfig(task="cargo", controller=PD, mode="lockstep", rate_hz=50.0, duration_s=30.0, link="zenoh",
                    start_state=START, seed=3, realtime_sched=False, live=port)
    try:
        r = launch(cfg, tmp_path / "run", plots=False)
    finally:
        stop.set()
        t.join(timeout=10)
    assert r.stopped_by == "completed"
    states = [json.loads(p) for p in got.get("/plant/state", [])]
    assert states, f"no state messages; topics seen: {sorted(got)}"
    ticks = [s["tick"] for s in states]
    assert ticks == sorted(ticks) and all(0 <= k < 1500 for k in ticks) and "px" in states[0]["x"]  # as hil export lays it out
    assert got.get("/controller/tick") and got.get("/scene")  # controller timing and the 3-D scene too


def test_a_port_that_cannot_be_served_is_refused_before_the_run(tmp_path):
    import socket

    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        port = busy.getsockname()[1]
        with pytest.raises(ValueError, match=f"--live {port}"):
            launch(RunConfig(task="cargo", policy="zero", mode="lockstep", duration_s=1.0, live=port), tmp_path / "r")
