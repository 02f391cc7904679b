"""What a connected live viewer costs the loops: the same realtime run with and without a
Foxglove WebSocket client on ``--live``, alternated in one command.

    python benchmarks/live_view_cost.py --rate 500 --seconds 10 --rounds 2

Setups: no live view; ``--live`` with nobody connected; ``--live`` with a client subscribed
to every channel. Prints, per round and setup, the deadline-miss rate, latency p50 / p99 and the number of
state messages the client received. Runs from the repository root (examples.pd_hover)."""

from __future__ import annotations

import argparse
import json
import tempfile
import threading
from pathlib import Path

from hil.config import RunConfig
from hil.lifecycle.pair import free_port, launch
from hil.live import watch as live_watch


def watch(port: int, stop: threading.Event, got: dict) -> None:
    def count(topic: str, payload: bytes) -> None:
        got["messages"] = got.get("messages", 0) + 1

    live_watch(port, stop, count)


def one(rate: float, seconds: float, setup: str, out: Path) -> dict:
    client = setup == "client"
    port = free_port() if setup != "no --live" else 0
    stop, got = threading.Event(), {}
    t = threading.Thread(target=watch, args=(port, stop, got), daemon=True) if client else None
    if t:
        t.start()
    cfg = RunConfig(task="cargo", controller="examples.pd_hover:PDHover", mode="realtime", rate_hz=rate,
                    duration_s=seconds, link="zenoh", seed=3, live=port)
    try:
        r = launch(cfg, out, plots=False)
    finally:
        stop.set()
        if t:
            t.join(10)
    m = r.metrics
    return {"setup": setup, "miss_rate": m["deadline_miss_rate"], "misses": m["deadline_misses"],
            "p50_us": m["latency_us"]["p50"], "p99_us": m["latency_us"]["p99"], "failsafe": m["failsafe_ticks"],
            "viewer_messages": got.get("messages", 0)}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--rate", type=float, default=500.0)
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--rounds", type=int, default=2)
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        for k in range(args.rounds):
            setups = ["no --live", "--live, no client", "client"]
            for setup in (setups if k % 2 == 0 else setups[::-1]):
                row = one(args.rate, args.seconds, setup, Path(tmp) / f"r{k}{setups.index(setup)}")
                print(json.dumps({"round": k, **row}), flush=True)


if __name__ == "__main__":
    main()
