"""The cargo experiment's settings: one frozen dataclass, read from the command line and
validated once; an error names the option (``--trials``), the value and what was expected."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import ClassVar

from hil.config import CAFVI_POLICIES
from hil.experiments.cafvi_cli import CafviSettings
from hil.experiments.cafvi_paper import TABLE3
from hil.experiments.options import check_faults, non_negative_int, parse_list, parse_seeds, positive_int, subset

TASK = "cargo"
POLICIES = tuple(sorted(CAFVI_POLICIES, key=list(TABLE3).index))
"""The CAFVI policies in Table III's order (its rows, and ours)."""
GRID_POLICIES = ("discrete", "hoot")
"""The policies that search a grid of inputs: every state of every iteration costs them far
more model evaluations than an axial policy, so they get their own learning seeds
(``--grid-learn-seeds``)."""
FRESH = ("model", "lockstep", "realtime", "seeds", "shared")
"""The trial sets ``--fresh`` can fly again: the three stages, the learning-seed spread and the shared θ."""


@dataclass(frozen=True, kw_only=True)
class CargoSettings(CafviSettings):
    """Everything one run of ``hil experiment cargo`` needs: :class:`CafviSettings`' fields and
    these (times in s).

    ``realtime_workers``: realtime trials flown at once; ``lockstep_faults``: the lockstep
    stage's link faults, in simulated time. ``grid_learn_seeds``: the grid policies' learning
    seeds (``learn_seeds`` are the axial policies'); every seed but the first flies
    ``seed_trials`` model trials. ``keep``: trials per stage and policy whose trajectories are
    kept; ``params_from``: an earlier run whose θ is reused; ``shared_theta``: policies whose
    θ every policy also flies on the model; ``fresh``: trial sets (:data:`FRESH`) flown again
    instead of read from ``out/trials``.
    """

    EXPERIMENT: ClassVar[str] = "cargo"
    TASK: ClassVar[str] = TASK
    POLICIES: ClassVar[tuple[str, ...]] = POLICIES

    realtime_workers: int
    lockstep_faults: str
    grid_learn_seeds: tuple[int, ...]
    seed_trials: int
    keep: int
    params_from: Path | None
    shared_theta: tuple[str, ...]
    fresh: tuple[str, ...]

    def __post_init__(self) -> None:
        super().__post_init__()
        positive_int("--realtime-workers", self.realtime_workers)
        check_faults("--lockstep-faults", self.lockstep_faults)
        positive_int("--seed-trials", self.seed_trials)
        non_negative_int("--keep", self.keep)
        subset("--shared-theta", self.shared_theta, POLICIES)
        subset("--fresh", self.fresh, FRESH)

    @classmethod
    def from_args(cls, args) -> "CargoSettings":
        """The settings of the parsed command line (``add_arguments``'s options); raises ValueError
        (:class:`~hil.experiments.executors.ExecutorUnavailable` for a missing ray / dask)."""
        return cls(
            **cls.shared_from_args(args),
            realtime_workers=args.realtime_workers,
            lockstep_faults=args.lockstep_faults,
            grid_learn_seeds=parse_seeds("--grid-learn-seeds", args.grid_learn_seeds),
            seed_trials=args.seed_trials if args.seed_trials is not None else args.trials,
            keep=args.keep,
            params_from=args.params_from,
            shared_theta=() if args.shared_theta == "none" else parse_list("--shared-theta", args.shared_theta, POLICIES),
            fresh=parse_list("--fresh", args.fresh, FRESH) if args.fresh else (),
        )

    def seeds_for(self, policy: str) -> tuple[int, ...]:
        """The learning seeds of ``policy``; the first one's θ flies Table III."""
        return self.grid_learn_seeds if policy in GRID_POLICIES else self.learn_seeds

    def stage_workers(self, stage: str) -> int:
        """Trials flown at once on ``stage``: ``workers``, and on realtime at most ``realtime_workers``."""
        return self.workers if stage != "realtime" else min(self.workers, self.realtime_workers)
