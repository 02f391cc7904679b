"""``hil bench loop``: what the two-process loop sustains on this machine.

1. For each link, realtime runs at increasing control rates (the built-in zero-input
   controller, so the loop and the link are measured, not a policy), each for
   ``--seconds`` of wall time; the highest rate whose deadline-miss rate stays
   <= ``--max-miss`` (default 0.1%) is reported, with state-to-command-applied
   latency percentiles at each rate. Physics runs at >= 5 kHz so that the substep
   at which a command takes effect adds at most 0.2 ms.
2. The lockstep real-time factor of the cargo task: simulated seconds per wall
   second of one full lockstep run, end to end (process start to report).

Re-run: ``hil bench loop [--links zenoh,can,both] [--rates 100,200,500,1000] [--seconds 20]``.
The machine is shared; absolute figures vary from run to run.
"""

from __future__ import annotations

import json
import tempfile
import time
from pathlib import Path

HELP = "highest control rate each link sustains in realtime; lockstep real-time factor"


def add_arguments(parser) -> None:
    parser.add_argument("--links", default="zenoh,can,both")
    parser.add_argument("--rates", default="100,250,500,1000", help="control rates to try, Hz, ascending")
    parser.add_argument("--seconds", type=float, default=20.0, help="wall seconds per realtime run")
    parser.add_argument("--max-miss", type=float, default=0.001, help="highest acceptable deadline-miss rate")
    parser.add_argument("--lockstep-duration", type=float, default=15.0, help="simulated seconds of the lockstep run")
    parser.add_argument("--out", help="write the results as JSON here")
    parser.add_argument("--keep", help="keep the run folders under this directory")


def _physics_hz(rate: float) -> float:
    """At least 5 kHz physics: a command takes effect at the next physics substep, so the
    physics step bounds the latency's resolution (0.2 ms here)."""
    n = max(1, -(-5000 // int(rate)))
    return rate * n


def main(args) -> int:
    from hil.config import RunConfig
    from hil.launch import launch

    links = [s for s in args.links.split(",") if s]
    rates = sorted(float(r) for r in args.rates.split(","))
    root = Path(args.keep) if args.keep else Path(tempfile.mkdtemp(prefix="hil-bench-loop-"))
    start = (1.0, -0.5, 0.5, 0, 0, 0, 0, 0, 0, 0)
    results = {"realtime": {}, "lockstep": None}
    print(f"{'link':6} {'rate Hz':>8} {'ticks':>7} {'misses':>7} {'miss %':>7} {'lat p50 us':>10} {'lat p99 us':>10} {'lat max us':>10} {'lost':>5}")
    for link in links:
        best = None
        rows = []
        for rate in rates:
            cfg = RunConfig(task="cargo", policy="zero", mode="realtime", rate_hz=rate,
                            physics_hz=_physics_hz(rate), duration_s=args.seconds, link=link, start_state=start)
            r = launch(cfg, root / f"{link}-{int(rate)}")
            m = r.metrics or {}
            lat = m.get("latency_us") or {}
            row = {"rate_hz": rate, "ticks": m.get("ticks"), "deadline_misses": m.get("deadline_misses"),
                   "deadline_miss_rate": m.get("deadline_miss_rate"), "latency_us": lat,
                   "lost_messages": m.get("lost_messages"), "stopped_by": r.stopped_by}
            rows.append(row)
            miss = row["deadline_miss_rate"]
            print(f"{link:6} {rate:8.0f} {row['ticks'] or 0:7d} {row['deadline_misses'] or 0:7d} {100 * (miss or 0):7.3f} "
                  f"{lat.get('p50') or float('nan'):10.0f} {lat.get('p99') or float('nan'):10.0f} {lat.get('max') or float('nan'):10.0f} {row['lost_messages'] or 0:5d}")
            if r.stopped_by != "completed" or miss is None or miss > args.max_miss:
                break
            best = rate
        results["realtime"][link] = {"highest_sustained_hz": best, "runs": rows}
        print(f"{link}: highest sustained rate {best if best else 'none of the tried'} Hz (miss rate <= {100 * args.max_miss:g}%)")

    cfg = RunConfig(task="cargo", policy="zero", mode="lockstep", rate_hz=50.0,
                    duration_s=args.lockstep_duration, link="zenoh", start_state=start, realtime_sched=False)
    t0 = time.monotonic()
    r = launch(cfg, root / "lockstep")
    wall = time.monotonic() - t0
    rtf = args.lockstep_duration / wall
    import pandas as pd

    plant = pd.read_parquet(r.run_dir / "plant.parquet", columns=["t_tick_ns", "t_sim_s"])
    loop_wall = (plant["t_tick_ns"].iloc[-1] - plant["t_tick_ns"].iloc[0]) / 1e9
    loop_rtf = (plant["t_sim_s"].iloc[-1] - plant["t_sim_s"].iloc[0]) / loop_wall
    results["lockstep"] = {"sim_s": args.lockstep_duration, "wall_s": wall, "real_time_factor": rtf,
                           "loop_wall_s": loop_wall, "loop_real_time_factor": loop_rtf}
    print(f"lockstep cargo, {args.lockstep_duration:g} s simulated at 50 Hz: {wall:.2f} s wall end to end "
          f"(process start to report) = {rtf:.1f}x real time; the tick loop alone {loop_wall:.2f} s = {loop_rtf:.1f}x")
    print(f"run folders: {root}")
    if args.out:
        Path(args.out).write_text(json.dumps(results, indent=2, default=float) + "\n")
    return 0
