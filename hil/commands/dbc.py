"""``hil dbc --task NAME [--out FILE]``: the DBC a task's CAN runs lay their frames out by.

The same file a CAN run leaves in its folder as ``bus.dbc`` (:func:`hil.lifecycle.plan.can_signals`,
:mod:`transport.dbc`): ``transport/hil.dbc``'s frames and bits, with the value signals
named after the task's components, in their units, the command signals bounded by the
command box. Open a run's capture with it in any CAN tool (docs/viewing.md).
"""

from __future__ import annotations

import sys
from pathlib import Path

HELP = "write a task's DBC (its CAN frames with the task's signal names and units) for CAN tools"


def add_arguments(parser) -> None:
    parser.add_argument("--task", required=True, help="the task whose DBC to write (a registered task, `hil tasks`, or "
                        "package.module:name)")
    parser.add_argument("--out", metavar="FILE", help="the file to write (default: TASK.dbc in this folder; - for stdout)")


def task_signals(task: str):
    """The task's :class:`transport.dbc.CanSignals`, from its declaration's interface (what a
    run of it writes to ``plant_info.json``; no world is built). Raises
    :class:`~hil.config.ConfigError` for a task that is not registered or does not load."""
    from hil.config import declared_task
    from transport.dbc import CanSignals

    return CanSignals.of(declared_task(task).interface())


def main(args) -> int:
    from hil.config import ConfigError
    from transport.dbc import dbc_text

    try:
        signals = task_signals(args.task)
    except ConfigError as exc:
        print(f"error: --task {args.task!r}: {str(exc).removeprefix(f'task={args.task!r}: ')}", file=sys.stderr)
        return 2
    text = dbc_text(signals)
    if args.out == "-":
        sys.stdout.write(text)
        return 0
    out = Path(args.out) if args.out else Path(f"{signals.task}.dbc")
    try:
        out.write_text(text)
    except OSError as exc:
        print(f"error: --out {str(out)!r}: cannot write it ({exc.strerror}); expected a file in an existing folder",
              file=sys.stderr)
        return 2
    print(f"{out}: the DBC of task {signals.task}: {len(signals.state_names)} state values "
          f"({', '.join(signals.state_names)}), {len(signals.command_names)} command values "
          f"({', '.join(signals.command_names)})")
    return 0
