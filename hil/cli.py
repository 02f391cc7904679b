"""The ``hil`` command line.

Each subcommand lives in its own module, which provides ``HELP`` (one line),
``add_arguments(parser)`` and ``main(args) -> int``. Modules keep their top level
light (heavy imports such as pybullet or zenoh go inside ``main``) so that
``hil --help`` stays fast. A subcommand appears only once its module exists.
"""

from __future__ import annotations

import argparse
import importlib
import importlib.util
import logging
import os
import sys

# name -> module, or name -> {subname -> module} for command groups.
COMMANDS: dict[str, str | dict[str, str]] = {
    "demo": "hil.commands.demo",
    "run": "hil.commands.run",
    "learn": "hil.learn",
    "tasks": "hil.commands.tasks",
    "report": "hil.report",
    "export": "hil.export",
    "vbus": "hil.commands.vbus",
    "node": "hil.lifecycle.node",
    "key": "hil.commands.key",
    "dbc": "hil.commands.dbc",
    "experiment": {
        "policies": "hil.experiments.policy_comparison",
        "model-gap": "hil.experiments.model_gap",
        "cargo": "hil.experiments.cargo",
        "rendezvous": "hil.experiments.rendezvous",
        "quadruped": "hil.experiments.quadruped",
        "hardware": "hil.experiments.hardware",
    },
    "bench": {
        "policies": "hil.bench.policies",
        "plants": "hil.bench.plants",
        "transport": "hil.bench.transport",
        "loop": "hil.bench.loop",
        "learn": "hil.bench.learning",
        "sessions": "hil.bench.sessions",
        "decide": "hil.bench.decisions",
    },
}

GROUP_HELP = {
    "experiment": "reproduce the papers' experiments",
    "bench": "measure speed (ratios against a baseline in the same run)",
}


def _exists(module: str) -> bool:
    try:
        return importlib.util.find_spec(module) is not None
    except ModuleNotFoundError:
        return False


def _add(subparsers, name: str, module_name: str) -> None:
    try:
        module = importlib.import_module(module_name)
        probe = argparse.ArgumentParser(add_help=False)
        module.add_arguments(probe)  # what it imports to describe its options must be there too
    except ImportError as exc:  # e.g. a controller node's host, installed without pybullet (docs/deploy.md)
        why = f"not available on this host ({exc})"
        parser = subparsers.add_parser(name, help=why, description=why, add_help=False, prefix_chars="\0")
        parser.add_argument("rest", nargs="*")
        parser.set_defaults(_main=lambda args: (print(f"error: hil {name}: {why}", file=sys.stderr), 2)[1])
        return
    parser = subparsers.add_parser(name, help=module.HELP, description=module.HELP)
    module.add_arguments(parser)
    parser.set_defaults(_main=module.main)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="hil",
        description="Learned control, tested the way it will fly: PyBullet plant and "
        "real-time controller processes over Zenoh and virtual CAN.",
    )
    parser.add_argument("-v", "--verbose", action="count", default=0, help="more log output (-vv for debug)")
    subparsers = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name, target in COMMANDS.items():
        if isinstance(target, str):
            if _exists(target):
                _add(subparsers, name, target)
            continue
        present = {sub: mod for sub, mod in target.items() if _exists(mod)}
        if not present:
            continue
        group = subparsers.add_parser(name, help=GROUP_HELP[name], description=GROUP_HELP[name])
        group_sub = group.add_subparsers(dest="subcommand", metavar="WHAT")
        group.set_defaults(_main=lambda args, g=group: (g.print_help(), 2)[1])
        for sub, mod in present.items():
            _add(group_sub, sub, mod)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    level = logging.WARNING - 10 * min(args.verbose, 2)
    logging.basicConfig(level=level, format="%(asctime)s %(name)s %(levelname)s: %(message)s")
    if not getattr(args, "_main", None):
        parser.print_help()
        return 2
    from hil.signals import Stopped, as_exceptions, describe

    try:
        with as_exceptions():  # SIGTERM and SIGHUP end a command as Ctrl-C does
            return int(args._main(args) or 0)
    except KeyboardInterrupt:
        print(describe("interrupted"), file=sys.stderr)
        return 130
    except Stopped as exc:
        print(describe(exc.ending), file=sys.stderr)
        return exc.exit_code
    except BrokenPipeError:  # `hil tasks | head`: the reader has gone; say nothing more, as a Unix tool does
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())  # Python's own flush at exit would fail again
        return 141  # 128 + SIGPIPE


if __name__ == "__main__":
    sys.exit(main())
