"""``hil experiment rendezvous``: CAFVI Section IV-C, the quadrotor / ground-robot rendezvous.

The joint state is 16-D (the quadrotor-load's 10 and the ground robot's hand-over point's
6) and the input 5-D (3 for the quadrotor, 2 for the slower ground robot). CAFVI learns θ
with Convex Sum on the generative model (``--learn-seeds``; the paper learns with Convex
Sum only: discrete and HOOT would need 13^5 = 371,293 and 3 x 11^5 = 483,153 model
evaluations per state and per iteration). Then each policy of ``--policies`` (default
Convex Sum, HOOT, discrete) plans trajectories with that θ from ``--trials`` start states
(the ground robot at the origin, the quadrotor 3 m from the hand-over position, both at
rest), on each plant of ``--plants`` (default the generative model; ``lockstep`` and
``realtime`` fly the PyBullet rendezvous world through the harness).

Outputs in ``--out DIR``: ``trials.csv``, ``table.csv`` / ``table.md`` (trajectory time,
compute time, solved or not, beside the paper's), ``learning.csv``, ``trajectories.parquet``,
``fig9_<plant>.png`` (positions, load swing and accumulated reward, like Fig. 9),
``rendezvous.md`` and ``rendezvous.json``.

Modules: ``settings`` (the frozen :class:`~hil.experiments.rendezvous.settings.RendezvousSettings`),
``runs`` (learning, then the trajectories), ``report`` (the tables, JSON and Markdown) and
``figures`` (Fig. 9).
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from hil.experiments.rendezvous.settings import POLICIES, TASK, RendezvousSettings

__all__ = ["HELP", "add_arguments", "main", "run", "RendezvousSettings"]

HELP = "rendezvous (CAFVI Section IV-C, Fig. 9): Convex Sum vs HOOT vs discrete on the 16-D / 5-D task"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The options of ``hil experiment rendezvous``; :meth:`RendezvousSettings.from_args` reads them."""
    from hil.experiments.executors import EXECUTORS
    from hil.experiments.trials import REALTIME_FAULTS
    from hil.learn import LearnSettings

    parser.add_argument("--out", type=Path, required=True, help="directory for all outputs")
    parser.add_argument("--trials", type=int, default=1,
                        help="start states (default 1, as Fig. 9; discrete and HOOT take minutes per trajectory)")
    parser.add_argument("--plants", default="model", help="comma list of model, lockstep, realtime (default model)")
    parser.add_argument("--policies", default=",".join(POLICIES), help=f"comma list of {', '.join(POLICIES)}")
    parser.add_argument("--executor", default="process", choices=EXECUTORS)
    parser.add_argument("--workers", type=int, default=None, help="parallel jobs (default: one per core)")
    parser.add_argument("--faults", default=REALTIME_FAULTS, help=f"link faults of the realtime plant (default {REALTIME_FAULTS!r})")
    parser.add_argument("--controller-at", metavar="tcp/ADDR:PORT",
                        help="fly the lockstep / realtime trials' controllers on this node (docs/deploy.md)")
    parser.add_argument("--key", metavar="FILE", help="the pairing key of --controller-at's node")
    parser.add_argument("--seed", type=int, default=0, help="seed of the start states")
    parser.add_argument("--horizon", type=float, default=None, help="longest trajectory, s (default: the task's, 30 s)")
    parser.add_argument("--learn-seeds", default="0", help="Convex Sum learning seeds; the first one's θ is flown")
    parser.add_argument("--states", type=int, default=LearnSettings.states_per_iteration)
    parser.add_argument("--window", type=int, default=LearnSettings.window,
                        help="CAFVI moving-average window: stop when the mean of the last WINDOW iterates moves "
                             f"<= {LearnSettings.tol * 100:g}%% against the WINDOW before")
    parser.add_argument("--max-iterations", type=int, default=LearnSettings.max_iterations)
    parser.add_argument("--eval-trials", type=int, default=10, help="start states of the learning curve (0: none)")
    parser.add_argument("--eval-steps", type=int, default=750)
    parser.add_argument("--eval-every", type=int, default=20)
    parser.add_argument("--fresh", action="store_true", help="fly every trajectory again (default: reuse DIR/trials)")
    parser.add_argument("--results-page", type=Path, default=None, help="also write the results page from this and --cargo-dir")
    parser.add_argument("--cargo-dir", type=Path, default=None, help="a `hil experiment cargo` output for the results page")
    parser.add_argument("--no-progress", action="store_true")


def main(args) -> int:
    """``hil experiment rendezvous``: 2 (and the reason on stderr) for bad options, else 0."""
    from hil.experiments import cafvi_cli

    return cafvi_cli.main("rendezvous", args, RendezvousSettings.from_args, run, lambda s: {"cargo_dir": args.cargo_dir, "rendezvous_dir": s.out})


def run(settings: RendezvousSettings, say=lambda msg: None) -> dict:
    """Learn, then fly every stage into ``settings.out``; returns the summary written to
    rendezvous.json (plus ``text``, the terminal summary)."""
    from hil.experiments.rendezvous.report import write_outputs
    from hil.experiments.rendezvous.runs import fly, learn
    from hil.experiments.trials import start_states

    settings.out.mkdir(parents=True, exist_ok=True)
    timings = {}
    t0 = time.perf_counter()
    learned = learn(settings, say)
    timings["learning_s"] = time.perf_counter() - t0
    starts = start_states(TASK, settings.trials, settings.seed)
    rows = []
    for stage in settings.stages:
        t1 = time.perf_counter()
        rows += fly(stage, settings, learned[0], starts, say)
        timings[f"{stage}_s"] = time.perf_counter() - t1
    return write_outputs(settings, learned, rows, timings)
