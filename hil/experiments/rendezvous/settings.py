"""The rendezvous experiment's settings: one frozen dataclass, read from the command line and
validated once; an error names the option (``--trials``), the value and what was expected."""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

from hil.config import CAFVI_POLICIES
from hil.experiments.cafvi_cli import CafviSettings
from hil.experiments.cafvi_paper import RENDEZVOUS

TASK = "rendezvous"
POLICIES = tuple(p for p in RENDEZVOUS if p in CAFVI_POLICIES)
"""The policies CAFVI Section IV-C compares, in its order: each flies the one learned θ."""
LEARN_POLICY = "convex-sum"
"""The policy θ is learned with, as in the paper: learning with discrete or HOOT would need
13^5 or 3 x 11^5 model evaluations per state and iteration."""


@dataclass(frozen=True, kw_only=True)
class RendezvousSettings(CafviSettings):
    """Everything one run of ``hil experiment rendezvous`` needs: :class:`CafviSettings`' fields
    (``learn_seeds`` are Convex Sum's) and ``fresh``: fly every trajectory again instead of
    reading ``out/trials``."""

    EXPERIMENT: ClassVar[str] = "rendezvous"
    TASK: ClassVar[str] = TASK
    POLICIES: ClassVar[tuple[str, ...]] = POLICIES

    fresh: bool = False

    @classmethod
    def from_args(cls, args) -> "RendezvousSettings":
        """The settings of the parsed command line (``add_arguments``'s options); raises ValueError
        (:class:`~hil.experiments.executors.ExecutorUnavailable` for a missing ray / dask)."""
        return cls(**cls.shared_from_args(args), fresh=args.fresh)
