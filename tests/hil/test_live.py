"""hil run --live: a Foxglove WebSocket client watches a run while it flies."""

from __future__ import annotations

import json
import threading

import pytest

from hil.config import RunConfig
from hil.lifecycle.pair import free_port, launch
from hil.live import watch as live_watch

pytest.importorskip("websockets.sync.client")

PD = "examples.pd_hover:PDHover"
START = (1.0, -0.5, 0.5, 0, 0, 0, 0, 0, 0, 0)


def watch(port: int, stop: threading.Event, got: dict) -> None:
    """Count messages per topic with hil.live's minimal Foxglove client."""
    live_watch(port, stop, lambda topic, payload: got.setdefault(topic, []).append(payload))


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
    assert r.ok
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
