"""The cargo experiment's settings: one frozen dataclass, read from the command line and
validated once; an error names the option (``--trials``), the value and what was expected."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from hil.config import CAFVI_POLICIES
from hil.experiments.cafvi_paper import TABLE3
from hil.experiments.executors import check_executor, default_workers
from hil.experiments.learning_cache import LearnOptions
from hil.experiments.options import (check_faults, command_line, non_negative_int, parse_list, parse_seeds,
                                     positive_duration, positive_int, subset)
from hil.experiments.trials import STAGES

TASK = "cargo"
POLICIES = tuple(sorted(CAFVI_POLICIES, key=list(TABLE3).index))
"""The CAFVI policies in Table III's order (its rows, and ours)."""
GRID_POLICIES = ("discrete", "hoot")
"""The policies that search a grid of inputs: each learns for tens of minutes, so they get
their own learning seeds (``--grid-learn-seeds``)."""
FRESH = ("model", "lockstep", "realtime", "seeds", "shared")
"""The trial sets ``--fresh`` can fly again: the three stages, the learning-seed spread and the shared θ."""


@dataclass(frozen=True)
class CargoSettings:
    """Everything one run of ``hil experiment cargo`` needs (times in s).

    ``stages``: where the Table III trials fly (``--plants``, :data:`hil.experiments.trials.STAGES`);
    ``trials`` start states on each; ``keep``: trials per stage and policy whose trajectories
    are kept. ``learn_seeds`` / ``grid_learn_seeds``: the learning seeds of the axial and the
    grid policies, the first one's θ flies Table III, the others fly ``seed_trials`` model
    trials each. ``shared_theta``: policies whose θ every policy also flies on the model.
    ``fresh``: trial sets (:data:`FRESH`) flown again instead of read from ``out/trials``.
    ``command``: the command line that repeats the run, for the report.
    """

    out: Path
    trials: int
    stages: tuple[str, ...]
    policies: tuple[str, ...]
    executor: str
    workers: int
    realtime_workers: int
    faults: str
    lockstep_faults: str
    seed: int
    horizon_s: float
    learn_seeds: tuple[int, ...]
    grid_learn_seeds: tuple[int, ...]
    seed_trials: int
    learning: LearnOptions
    keep: int
    params_from: Path | None
    shared_theta: tuple[str, ...]
    fresh: tuple[str, ...]
    progress: bool = True
    command: str | None = None

    def __post_init__(self) -> None:
        positive_int("--trials", self.trials)
        subset("--plants", self.stages, STAGES)
        subset("--policies", self.policies, POLICIES)
        check_executor(self.executor)
        positive_int("--workers", self.workers)
        positive_int("--realtime-workers", self.realtime_workers)
        check_faults("--faults", self.faults)
        check_faults("--lockstep-faults", self.lockstep_faults)
        positive_duration("--horizon", self.horizon_s)
        positive_int("--seed-trials", self.seed_trials)
        non_negative_int("--keep", self.keep)
        subset("--shared-theta", self.shared_theta, POLICIES)
        subset("--fresh", self.fresh, FRESH)

    @classmethod
    def from_args(cls, args) -> "CargoSettings":
        """The settings of the parsed command line (``add_arguments``'s options); raises ValueError
        (:class:`~hil.experiments.executors.ExecutorUnavailable` for a missing ray / dask)."""
        from plant.tasks import get_task

        return cls(
            out=Path(args.out),
            trials=args.trials,
            stages=parse_list("--plants", args.plants, STAGES),
            policies=parse_list("--policies", args.policies, POLICIES),
            executor=args.executor,
            workers=args.workers if args.workers is not None else default_workers(),
            realtime_workers=args.realtime_workers,
            faults=args.faults,
            lockstep_faults=args.lockstep_faults,
            seed=args.seed,
            horizon_s=positive_duration("--horizon", args.horizon if args.horizon is not None else get_task(TASK).horizon_s),
            learn_seeds=parse_seeds("--learn-seeds", args.learn_seeds),
            grid_learn_seeds=parse_seeds("--grid-learn-seeds", args.grid_learn_seeds),
            seed_trials=args.seed_trials if args.seed_trials is not None else args.trials,
            learning=LearnOptions.from_args(args),
            keep=args.keep,
            params_from=args.params_from,
            shared_theta=() if args.shared_theta == "none" else parse_list("--shared-theta", args.shared_theta, POLICIES),
            fresh=parse_list("--fresh", args.fresh, FRESH) if args.fresh else (),
            progress=not args.no_progress,
            command=command_line("cargo"),
        )

    def seeds_for(self, policy: str) -> tuple[int, ...]:
        """The learning seeds of ``policy``; the first one's θ flies Table III."""
        return self.grid_learn_seeds if policy in GRID_POLICIES else self.learn_seeds

    def stage_workers(self, stage: str) -> int:
        """Trials flown at once on ``stage``: ``workers``, and on realtime at most ``realtime_workers``."""
        return self.workers if stage != "realtime" else min(self.workers, self.realtime_workers)
