"""``hil bench sessions``: many short lockstep runs, a new pair of processes per run against one
persistent pair (:mod:`hil.pair`), in the same command.

The runs are cargo deliveries flown by Convex Sum with its learned θ (learned first if the
cache has none), each from the start state its seed gives, in lockstep over Zenoh, without
a report (``--report`` adds one to every run of both arms). The two arms alternate run by
run so that the machine's load falls on both alike: run ``i`` is flown by ``hil.launch.launch``
(two new processes) and by one :class:`~hil.pair.ProcessPair` kept for the whole bench.
Reported: each arm's runs per minute (runs over the sum of their wall times, launcher
side, from the call to its return; the pair's arm also pays for starting the pair), the ratio pair / new, and whether every run's logs are
the same in both arms (every column but wall-clock stamps, bit for bit).

Re-run: ``hil bench sessions [--trials 100] [--duration 15] [--out FILE]``.
"""

from __future__ import annotations

import json
import shutil
import tempfile
import time
from pathlib import Path

HELP = "throughput of many short lockstep runs: a new pair of processes per run vs one persistent pair"


def add_arguments(parser) -> None:
    parser.add_argument("--trials", type=int, default=100, help="runs per arm")
    parser.add_argument("--duration", type=float, default=15.0, help="simulated seconds per run")
    parser.add_argument("--policy", default="convex-sum")
    parser.add_argument("--report", action="store_true", help="build every run's report (both arms)")
    parser.add_argument("--out", help="write the results as JSON here")
    parser.add_argument("--keep", help="keep the run folders under this directory")


def same_logs(a: Path, b: Path) -> bool:
    """Whether two run folders hold the same logs but for wall-clock stamps, bit for bit."""
    from hil import logs

    ra, rb = logs.load(a), logs.load(b)
    for name in ("plant", "plant_rx", "controller"):
        da, db = getattr(ra, name), getattr(rb, name)
        cols = [c for c in da.columns if not c.endswith("_ns") and not (c.startswith("t_") and "sim" not in c)]
        if list(da.columns) != list(db.columns) or not da[cols].equals(db[cols]):
            return False
    return True


def main(args) -> int:
    import os

    from hil.config import RunConfig
    from hil.launch import launch
    from hil.learn import params_for
    from hil.pair import ProcessPair

    if args.trials < 1 or args.duration <= 0:
        import sys

        print(f"error: --trials {args.trials} / --duration {args.duration}: expected at least 1 run of a positive "
              "duration", file=sys.stderr)
        return 2
    root = Path(args.keep) if args.keep else Path(tempfile.mkdtemp(prefix="hil-bench-sessions-"))
    base = RunConfig(task="cargo", policy=args.policy, mode="lockstep", duration_s=args.duration, link="zenoh",
                     realtime_sched=False)
    params = params_for(base, progress=True)
    walls = {"new": [], "pair": []}
    same = 0
    t_pair_start = time.monotonic()
    with ProcessPair() as pair:
        pair_start_s = time.monotonic() - t_pair_start
        for i in range(args.trials):
            cfg = RunConfig(**{**base.to_dict(), "seed": i})
            dirs = {}
            for arm in ("new", "pair") if i % 2 == 0 else ("pair", "new"):
                fly = launch if arm == "new" else pair.run
                t0 = time.monotonic()
                r = fly(cfg, root / arm / f"run-{i:03d}", params=params, report=args.report, plots=False)
                walls[arm].append(time.monotonic() - t0)
                if r.stopped_by != "completed":
                    print(f"error: run {i} ({arm}) stopped: {r.stopped_by} {r.child_error or ''}")
                    return 1
                dirs[arm] = r.run_dir
            same += same_logs(dirs["new"], dirs["pair"])
            if (i + 1) % 10 == 0 or i + 1 == args.trials:
                print(f"{i + 1} of {args.trials}: new {sum(walls['new']):.1f} s, pair {sum(walls['pair']):.1f} s", flush=True)
        starts = dict(pair.starts)
    total = {"new": sum(walls["new"]), "pair": sum(walls["pair"]) + pair_start_s}  # the pair's start is its cost too
    per_min = {arm: 60.0 * len(walls[arm]) / total[arm] for arm in walls}
    load = os.getloadavg()
    results = {
        "trials": args.trials, "duration_s": args.duration, "policy": args.policy, "report": args.report,
        "runs_per_min": per_min, "ratio_pair_over_new": per_min["pair"] / per_min["new"],
        "wall_s": total, "pair_start_s": pair_start_s,
        "processes_started_by_pair": starts, "same_logs": same,
        "load_average": load,
    }
    print(f"{'arm':5} {'runs':>5} {'wall s':>8} {'runs/min':>9}")
    for arm in ("new", "pair"):
        print(f"{arm:5} {len(walls[arm]):5d} {total[arm]:8.1f} {per_min[arm]:9.1f}")
    print(f"throughput pair / new: {results['ratio_pair_over_new']:.2f}x (the pair's own start, {pair_start_s:.1f} s, "
          f"counted; processes it started: {starts}); same logs: {same} of {args.trials}; "
          f"load average {load[0]:.2f} at the end")
    if args.out:
        Path(args.out).write_text(json.dumps(results, indent=2) + "\n")
    if not args.keep:
        shutil.rmtree(root, ignore_errors=True)
    return 0 if same == args.trials else 1
