"""``hil experiment cargo``: CAFVI Section IV-B, the cargo delivery task, through the harness.

Two stages, both written into ``--out DIR``:

1. **Learning** (CAFVI Fig. 5). For every policy and learning seed, CAFVI (Algorithm 1)
   on the generative model with DESIGN.md's recipe (:class:`hil.learn.LearnSettings`),
   recording the learning curve (mean accumulated reward of the current greedy policy
   from ``--eval-trials`` start states, every ``--eval-every`` iterations) and the time to
   learn. Results are cached (``$HIL_CACHE``); ``DIR/learning/`` keeps a copy.
   ``learning.csv``, ``learning.md``, ``fig5_learning.png``: θ, the all-negative verdict,
   iterations and time per seed, and how each seed's θ flies (completion on the model), so
   the spread across learning seeds is visible rather than one lucky seed.
2. **Trials** (CAFVI Table III, Fig. 6). ``--trials`` start states 3 m from the goal
   (the same ones for every plant and policy), flown with the θ of the first learning
   seed on each plant of ``--plants``: the generative model, the PyBullet plant in
   lockstep through the transport, and the PyBullet plant in realtime with link faults
   (``--faults``, default a few ms of latency and jitter). Success is the paper's strict
   set. ``trials.csv`` (every trial, failures included), ``table3.csv`` / ``table3.md``
   (one row per plant and policy, beside the paper's numbers), ``trajectories.parquet``
   and ``fig6_<plant>.png`` (quadrotor position and load swing, like Fig. 6).

``cargo.md`` gathers everything; ``cargo.json`` holds the settings, timings and the
target checks that ``docs/results.md`` (``--results-page``) is generated from.

Modules: ``settings`` (the frozen :class:`~hil.experiments.cargo.settings.CargoSettings`),
``stages`` (learning and the trial sets), ``statistics`` (failures, decision times, targets),
``figures`` (Fig. 5 and 6) and ``report`` (the tables, ``cargo.json`` and ``cargo.md``).
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

from hil.experiments.cargo.settings import FRESH, POLICIES, TASK, CargoSettings

__all__ = ["HELP", "add_arguments", "main", "run", "CargoSettings"]

HELP = "cargo delivery (CAFVI Table III, Fig. 5, 6): learn, then fly 100 trials on the model, lockstep and realtime plants"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The options of ``hil experiment cargo``; :meth:`CargoSettings.from_args` reads them."""
    from hil.experiments.executors import EXECUTORS
    from hil.experiments.trials import REALTIME_FAULTS
    from hil.learn import LearnSettings

    parser.add_argument("--out", type=Path, required=True, help="directory for all outputs")
    parser.add_argument("--trials", type=int, default=100, help="start states per plant and policy (default 100)")
    parser.add_argument("--plants", default="model,lockstep,realtime", help="comma list of model, lockstep, realtime")
    parser.add_argument("--policies", default=",".join(POLICIES), help=f"comma list of {', '.join(POLICIES)}")
    parser.add_argument("--executor", default="process", choices=EXECUTORS,
                        help="process (default, concurrent.futures), serial, or an installed ray / dask")
    parser.add_argument("--workers", type=int, default=None, help="parallel jobs (default: one per core)")
    parser.add_argument("--realtime-workers", type=int, default=2,
                        help="realtime trials at once (default 2: they mostly wait on the clock)")
    parser.add_argument("--faults", default=REALTIME_FAULTS, help=f"link faults of the realtime plant (default {REALTIME_FAULTS!r})")
    parser.add_argument("--controller-at", metavar="tcp/ADDR:PORT",
                        help="fly the lockstep / realtime trials' controllers on this node (docs/deploy.md)")
    parser.add_argument("--key", metavar="FILE", help="the pairing key of --controller-at's node")
    parser.add_argument("--lockstep-faults", default="", help="link faults of the lockstep plant, in simulated time (default none)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the trials' start states and link faults")
    parser.add_argument("--horizon", type=float, default=None, help="longest trajectory, s (default: the task's, 30 s)")
    parser.add_argument("--learn-seeds", default="0-7", help="learning seeds of the axial policies (default 0-7)")
    parser.add_argument("--grid-learn-seeds", default="0",
                        help="learning seeds of discrete and HOOT (default 0: each takes tens of minutes here)")
    parser.add_argument("--seed-trials", type=int, default=None,
                        help="model trials flown with each further learning seed's θ (default: --trials)")
    parser.add_argument("--states", type=int, default=LearnSettings.states_per_iteration, help="CAFVI states per iteration")
    parser.add_argument("--window", type=int, default=LearnSettings.window,
                        help="CAFVI moving-average window: stop when the mean of the last WINDOW iterates moves "
                             f"<= {LearnSettings.tol * 100:g}%% against the WINDOW before")
    parser.add_argument("--max-iterations", type=int, default=LearnSettings.max_iterations, help="CAFVI iteration cap")
    parser.add_argument("--eval-trials", type=int, default=10, help="start states of the learning curve (0: no curve)")
    parser.add_argument("--eval-steps", type=int, default=750, help="steps of each learning-curve roll-out (750 = 15 s)")
    parser.add_argument("--eval-every", type=int, default=20, help="learning-curve point every this many iterations")
    parser.add_argument("--params-from", type=Path, default=None,
                        help="reuse θ learned by an earlier run of this experiment (its DIR/learning/*.json, same "
                             "learning settings) even if the code has changed since; the report names their code version")
    parser.add_argument("--fresh", nargs="?", const=",".join(FRESH), default="", metavar="STAGES",
                        help=f"fly the trials of these stages (comma list of {', '.join(FRESH)}; default: all) again and "
                             "overwrite DIR/trials (without it: reuse the trials already flown there with the same θ, start "
                             "state, seed, horizon and faults, so a long run resumes)")
    parser.add_argument("--shared-theta", default="convex-sum,discrete", metavar="POLICIES",
                        help="also fly every policy on the model with each of these policies' θ (comma list; default "
                             "convex-sum,discrete: the θ that flies and the one that does not; none: skip)")
    parser.add_argument("--keep", type=int, default=3, help="trials per plant and policy whose trajectories are kept and plotted")
    parser.add_argument("--results-page", type=Path, default=None,
                        help="also write the results page (e.g. docs/results.md) from this and --rendezvous-dir")
    parser.add_argument("--rendezvous-dir", type=Path, default=None, help="a `hil experiment rendezvous` output for the results page")
    parser.add_argument("--no-progress", action="store_true", help="no progress bars")


def main(args) -> int:
    """``hil experiment cargo``: 2 (and the reason on stderr) for bad options, else 0."""
    from hil.experiments import cafvi_cli

    return cafvi_cli.main("cargo", args, CargoSettings.from_args, run, lambda s: {"cargo_dir": s.out, "rendezvous_dir": args.rendezvous_dir})


def run(settings: CargoSettings, say=lambda msg: None) -> dict:
    """Run both stages into ``settings.out``; returns the summary written to cargo.json
    (plus ``text``, the terminal summary)."""
    from hil.experiments.cargo.report import write_outputs, write_trials
    from hil.experiments.cargo.stages import fly, learn_all, read_stage_times, seed_spread, shared_theta_trials
    from hil.experiments.outputs import machine_note
    from hil.experiments.trials import start_states

    out = settings.out
    out.mkdir(parents=True, exist_ok=True)
    timings: dict[str, float] = {}
    t0 = time.perf_counter()
    params = learn_all(settings, say)
    timings["learning_s"] = time.perf_counter() - t0

    starts = start_states(TASK, settings.trials, settings.seed)
    rows: list[dict] = []
    stage_times = read_stage_times(out)
    for stage in settings.stages:
        t1 = time.perf_counter()
        flown, reused = fly(stage, settings, params, starts, say)
        rows += flown
        timings[f"{stage}_s"] = time.perf_counter() - t1
        if reused == 0:  # a clean measurement of this stage: keep it for runs that reuse these trials
            stage_times[stage] = {"wall_s": timings[f"{stage}_s"], "trials": settings.trials,
                                  "policies": list(settings.policies), "workers": settings.workers,
                                  "machine": machine_note()}
        elif reused < len(flown):
            stage_times.pop(stage, None)  # resumed part-way: no whole-stage time exists
        write_trials(out, rows)
    (out / "stage_times.json").write_text(json.dumps(stage_times, indent=2) + "\n")

    t1 = time.perf_counter()
    spread = seed_spread(settings, params, rows, say)
    timings["seed_spread_s"] = time.perf_counter() - t1
    shared = []
    t1 = time.perf_counter()
    for owner in settings.shared_theta:
        if owner not in settings.policies:
            say(f"shared θ: {owner} skipped, it is not among --policies")
        else:
            shared += shared_theta_trials(owner, settings, params, starts, say, rows)
    if shared:
        timings["shared_theta_s"] = time.perf_counter() - t1
    summary = write_outputs(settings, params, rows, spread, timings, shared, stage_times)
    say(f"outputs in {out}")
    return summary
