"""What the command lines of the CAFVI experiments (cargo, rendezvous) share: the settings both
take (:class:`CafviSettings`), parsed and checked in one place, and the ``main`` that runs one.

The checks raise ValueError naming the option (``--trials``), the value and what was expected;
``main`` prints it and returns 2, so a bad option never starts a run.
"""

from __future__ import annotations

import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, ClassVar

from hil.experiments.executors import check_executor, default_workers
from hil.experiments.learning_cache import LearnOptions
from hil.experiments.options import (check_faults, command_line, parse_list, parse_seeds, positive_duration, positive_int,
                                     subset)
from hil.experiments.trials import STAGES


@dataclass(frozen=True, kw_only=True)
class CafviSettings:
    """The settings both CAFVI experiments take (times in s); each experiment's settings class
    adds its own fields and names its task, policies and command (the class variables).

    ``stages``: where the trials fly (``--plants``, :data:`hil.experiments.trials.STAGES`);
    ``trials`` start states on each (seeded by ``seed``), flown for at most ``horizon_s``;
    ``faults``: the realtime stage's link faults; ``learn_seeds``: the learning seeds, the
    first one's θ is flown; ``learning``: the CAFVI and learning-curve options; ``command``:
    the command line that repeats the run, for the report.
    """

    EXPERIMENT: ClassVar[str] = ""
    TASK: ClassVar[str] = ""
    POLICIES: ClassVar[tuple[str, ...]] = ()

    out: Path
    trials: int
    stages: tuple[str, ...]
    policies: tuple[str, ...]
    executor: str
    workers: int
    faults: str
    seed: int
    horizon_s: float
    learn_seeds: tuple[int, ...]
    learning: LearnOptions
    progress: bool = True
    command: str | None = None
    controller_at: str | None = None  # the two-process trials' controllers on this node (docs/deploy.md)
    key_file: str | None = None

    def __post_init__(self) -> None:
        positive_int("--trials", self.trials)
        if self.controller_at or self.key_file:
            from hil.lifecycle.session import Ends

            Ends(self.controller_at, None, self.key_file)  # a malformed endpoint or a bad key: refused here
            if self.workers > 1:  # the trials would take turns being refused as "busy"
                raise ValueError(f"--workers {self.workers}: a controller node flies one run at a time; with "
                                 "--controller-at expected --workers 1 (the default then)")
        subset("--plants", self.stages, STAGES)
        subset("--policies", self.policies, self.POLICIES)
        check_executor(self.executor)
        positive_int("--workers", self.workers)
        check_faults("--faults", self.faults)
        positive_duration("--horizon", self.horizon_s)

    @classmethod
    def shared_from_args(cls, args) -> dict[str, Any]:
        """This class's fields from the parsed command line, as keyword arguments: ``workers``
        defaults to one per core, ``horizon_s`` to the task's, ``policies`` are checked against
        :attr:`POLICIES`."""
        from plant.registry import get_task

        return dict(
            out=Path(args.out),
            trials=args.trials,
            stages=parse_list("--plants", args.plants, STAGES),
            policies=parse_list("--policies", args.policies, cls.POLICIES),
            executor=args.executor,
            workers=args.workers if args.workers is not None else 1 if args.controller_at else default_workers(),
            faults=args.faults,
            seed=args.seed,
            horizon_s=positive_duration("--horizon", args.horizon if args.horizon is not None else get_task(cls.TASK).horizon_s),
            learn_seeds=parse_seeds("--learn-seeds", args.learn_seeds),
            learning=LearnOptions.from_args(args),
            progress=not args.no_progress,
            controller_at=args.controller_at,
            key_file=args.key,
            command=command_line(cls.EXPERIMENT),
        )

    def to_json(self) -> dict[str, Any]:
        """The ``settings`` block of the experiment's JSON (see :func:`hil.experiments.outputs.settings_json`)."""
        from hil.experiments.outputs import settings_json

        return settings_json(self, rename={"stages": "plants"})


def main(experiment: str, args, from_args: Callable[[Any], CafviSettings], run: Callable[..., dict],
         page_dirs: Callable[[Any], dict]) -> int:
    """``hil experiment EXPERIMENT``: the settings from ``args`` (2, and the reason on stderr,
    when an option is bad), ``run`` them (progress on stderr unless ``--no-progress``), print
    the summary, and with ``--results-page`` write the results page from the folders
    ``page_dirs(settings)`` names. Returns 0."""
    try:
        settings = from_args(args)
    except ValueError as exc:  # ExecutorUnavailable included
        print(f"hil experiment {experiment}: {exc}", file=sys.stderr)
        return 2
    from hil.experiments.learning_cache import CannotReuse

    say = (lambda msg: None) if args.no_progress else (lambda msg: print(msg, file=sys.stderr, flush=True))
    try:
        summary = run(settings, say=say)
    except CannotReuse as exc:  # found when the learning stage looks at --params-from, before any trial
        print(f"hil experiment {experiment}: {exc}", file=sys.stderr)
        return 2
    print(summary["text"])
    if args.results_page:
        from hil.experiments.results import write_page

        write_page(args.results_page, **page_dirs(settings))
        print(f"results page: {args.results_page}")
    return 0
