"""``hil demo``: the README's main command.

With nothing configured it learns (or loads the cached) Convex Sum cargo controller,
flies one delivery in real time with the state over Zenoh and the commands over the
virtual CAN bus, and prints the report summary and where the run folder is.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

HELP = "learn (or load) a cargo controller, fly one delivery in real time over Zenoh + virtual CAN, report"


def add_arguments(parser) -> None:
    parser.add_argument("--out", help="run folder (default: runs/demo-YYYYmmdd-HHMMSS)")
    parser.add_argument("--overwrite", action="store_true",
                        help="OUT may hold an earlier run: remove that run's files first (other files are left)")
    parser.add_argument("--mode", choices=("realtime", "lockstep"), help="override the demo's realtime mode")
    parser.add_argument("--link", choices=("zenoh", "can", "both", "shm"), help="override the demo's link (both)")


def main(args) -> int:
    from hil import rundir
    from hil.config import ConfigError, builtin_scenario, load_scenario
    from hil.commands.run import print_result
    from hil.lifecycle.pair import launch
    from hil.learn import params_for
    from hil.signals import exit_code

    cfg = load_scenario(builtin_scenario("demo"))
    if args.mode:
        cfg = cfg.replace(mode=args.mode)
    if args.link:
        cfg = cfg.replace(link=args.link)
    out = Path(args.out) if args.out else Path("runs") / time.strftime("demo-%Y%m%d-%H%M%S")
    try:
        left = rundir.claim(out, overwrite=args.overwrite)
    except ConfigError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    if left:
        print(f"left in {out}: {', '.join(p.name for p in left)} (not a run's files)")
    print(f"hil demo: task {cfg.task}, policy {cfg.policy}, {cfg.mode} at {cfg.rate_hz:g} Hz, link {cfg.link}")
    params = params_for(cfg, progress=True, announce=print)
    result = launch(cfg, out, params=params, progress=sys.stderr.isatty(), reraise=False)
    print_result(result)
    if result.metrics:
        print(f"report: {out / 'report.md'}  (metrics: {out / 'metrics.json'}, plots: {out}/*.png)")
    code = exit_code(result.stopped_by)
    return code if code is not None else 0 if result.ok and not result.controller_died else 1
