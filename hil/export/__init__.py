"""``hil export RUN --format mcap [--out FILE]``: a run folder in a format robotics tools open.

MCAP (Foxglove, PlotJuggler, the ROS 2 default log format): the plant state per tick, the
commands as sent and as applied, the controller's per-tick timing, the run's metadata
and, for the built-in worlds, a 3-D scene in Foxglove's well-known schemas. Channels and
clocks: :mod:`hil.export.writer`; how to open the file: ``docs/viewing.md``.

    from hil.export import export_mcap
    export_mcap("runs/cargo-1")                  # -> runs/cargo-1/run.mcap
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

HELP = "write a run folder as one MCAP file (Foxglove / PlotJuggler): state, commands, timing, 3-D scene"

FORMATS = ("mcap",)


def export_mcap(run_dir: str | Path, out_path: str | Path | None = None, *, clock: str = "sim") -> Path:
    """Write ``run_dir`` as an MCAP file (default ``run_dir/run.mcap``) and return its path.

    ``clock``: the log time, ``"sim"`` (simulated ns since reset) or ``"mono"`` (the logs'
    monotonic ns). See :func:`hil.export.writer.export_mcap` for the errors it raises.
    """
    from hil.export.writer import export_mcap as _export

    return _export(run_dir, out_path, clock=clock)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("run_dir", metavar="RUN", help="the run folder (hil run --out DIR)")
    parser.add_argument("--format", default="mcap", help="output format: mcap (the only one so far)")
    parser.add_argument("--out", metavar="FILE", help="output file (default RUN/run.mcap)")
    parser.add_argument("--clock", default="sim",
                        help="log time: sim (simulated time since reset, default) or mono (the logs' monotonic clock)")


def main(args: argparse.Namespace) -> int:
    if args.format not in FORMATS:
        print(f"hil export: --format {args.format!r}: expected one of {', '.join(FORMATS)}", file=sys.stderr)
        return 2
    from hil.export.writer import CLOCKS

    if args.clock not in CLOCKS:
        print(f"hil export: --clock {args.clock!r}: expected one of {', '.join(CLOCKS)}", file=sys.stderr)
        return 2
    from hil.logs import LogError

    try:
        path = export_mcap(args.run_dir, args.out, clock=args.clock)
    except (LogError, OSError) as exc:
        print(f"hil export: {exc}", file=sys.stderr)
        return 2
    print(path)
    return 0
