"""``hil tasks``: the registered tasks (the ``hil.tasks`` entry points) and what each declares.

    hil tasks                 one line per task: name, dimensions, learner, where it comes from
    hil tasks cargo           one task in full: its states and inputs with units and bounds,
                              rate, learner and the policies that fly it, world, plots, Gymnasium id
    hil tasks my_pkg.mod:TASK a task named by module, not registered

A registered task that cannot be loaded is listed with one line saying why; the command
then exits 1 (2 for a task named on the command line that does not load).
"""

from __future__ import annotations

import sys

HELP = "list the tasks a run can fly (registered hil.tasks entry points) and what each declares"


def add_arguments(parser) -> None:
    parser.add_argument("task", nargs="?", help="show this task in full (a registered name or package.module:name)")


def _policies(learner: str | None) -> str:
    from hil.config import POLICY_LEARNER

    names = [p for p, by in POLICY_LEARNER.items() if by == learner]
    return ", ".join(names) if names else "none built in: fly your own --controller package.module:Name"


def _origin(name: str) -> str:
    from plant.registry import entry_points

    ep = entry_points().get(name)
    if ep is None:
        return "named by module"
    dist = ep.dist.name if ep.dist else "an installed package"
    return f"{ep.value} ({dist})"


def _summary(name: str, t) -> str:
    learner = t.learner.upper() if t.learner else "no learner"
    return f"{name:<12} {t.obs_dim:>2} states, {t.cmd_dim} inputs, {t.rate_hz:g} Hz, {learner:<10} {t.description}"


def _full(name: str, t) -> list[str]:
    lines = [f"task {name}: {t.description}" if t.description else f"task {name}", f"  from       {_origin(name)}",
             "  states     " + ", ".join(f"{n} [{u}]" for n, u in zip(t.obs_names, t.obs_units)),
             "  inputs     " + ", ".join(f"{n} [{u}] in [{lo:g}, {hi:g}]"
                                          for n, u, lo, hi in zip(t.cmd_names, t.cmd_units, t.cmd_lo, t.cmd_hi)),
             f"  rate       {t.rate_hz:g} Hz (control period {t.control_dt_s:g} s), horizon {t.horizon_s:g} s",
             f"  failsafe   {t.failsafe_input().tolist()}",
             f"  learner    {t.learner or 'none'}; built-in policies: {_policies(t.learner)}",
             f"  world      {t.world}",
             f"  plots      {', '.join(t.plots) or 'the common ones only'}",
             f"  gymnasium  {t.gym_id or 'none'}"]
    if t.feature_names:
        lines.insert(7, f"  basis      {', '.join(t.feature_names)}")
    return lines


def main(args) -> int:
    from plant.registry import get_task, load_all
    from plant.tasks import TaskError

    if args.task:
        try:
            t = get_task(args.task)
        except TaskError as exc:
            print(f"error: {exc}", file=sys.stderr)
            return 2
        print("\n".join(_full(args.task, t)))
        return 0
    good, broken = load_all()
    if not good and not broken:
        print("error: no tasks are registered (is the project installed? pip install -e .)", file=sys.stderr)
        return 1
    for name in sorted({*good, *broken}):
        print(_summary(name, good[name]) if name in good else f"{name:<12} cannot be loaded: {broken[name]}")
    return 1 if broken else 0
