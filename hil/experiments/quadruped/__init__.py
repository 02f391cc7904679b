"""``hil experiment quadruped``: LMDP primitives and composites on the walking robot (LMDP paper Sec. IV).

What it does, per run (``--runs``, default 10, each with its own seeds):

1. **Primitives from passive dynamics.** ``--passive-episodes`` episodes of the CPG alone plus
   exploration noise (a = ε, the paper's uncontrolled dynamics). After each, the LSTD
   statistics of eq. (20)-(21) are updated; A is shared by the three primitive tasks (only
   b_i depends on the task), so one set of episodes learns all three. B is estimated from
   the same samples by eq. (22). Every ``--eval-every`` episodes each primitive policy
   (eq. 13) is evaluated on ``--eval-episodes`` episodes: the learning curves of Fig. 6,
   and the final positions of Fig. 7.
2. **Composite task** (w = (0.86, 0.86, 0), eq. 14), four policies, ``--composite-episodes``
   episodes each, the same start and noise seeds for all four (paired):

   - ``composite``: u'_z of eq. (16)-(17) from the three primitives, no further learning;
   - ``composite+learning``: u'*_z, the composite replaces the CPG-only base and a correction
     desirability is learned on the composite cost from the episodes it runs;
   - ``scratch``: u*_z, learned on the composite cost from the CPG-only base;
   - ``value-weighted``: u'_v of eq. (18), its weights chosen by an exhaustive search over
     the grid ``ExperimentConfig.value_grid`` on the composite task's cost, as the paper did.

   Learning policies run their current policy plus exploration noise; their samples are
   reweighted to their base's dynamics with the per-step likelihood ratio ρ
   (``controller.lmdp.passive_likelihood_ratio``), the LSTD form of "redefine the passive
   dynamics as the base controller". The task cost of every episode (the paper's measure)
   and the distance of its end point to the target (ours) give Fig. 8; the end positions
   of the last ``--final-episodes``, compared with u*_z's by the energy distance, Fig. 9.

Every episode runs through the runtime: the plant loop (``plant.process.run_plant``) and the
controller loop (``controller.process.run_controller``) in lockstep, joined in this process by
``transport.inproc`` (default), or, with ``--two-process``, as a full ``hil run`` (plant and
controller processes over Zenoh, ``hil.launch.launch``). The learner never sees the
controller's internals: it takes the plant's log (observations and applied commands) and
replays the controller (deterministic in its observations and seed) to recover the LMDP
decisions, checking that the replayed commands equal the logged ones. Lockstep makes both
modes give the same numbers for the same seed.

The LMDP state, action and task choices (heading estimate, turn action and its ramp, landmarks and terminal width,
first exit at the landmark row) are explained in ``controller.lmdp_quadruped`` and
``plant.quadruped_tasks``.

Outputs in ``--out DIR``: ``primitive_curves.csv``, ``primitive_final_positions.csv``,
``learning_curves.csv`` (every composite-task episode), ``final_positions.csv``,
``summary.json``, ``quadruped.md``, and the figures ``fig6_primitive_learning.png``,
``fig7_primitive_positions.png``, ``fig8_composite_learning.png``,
``fig9_composite_positions.png``.

The learning itself is the product's (:mod:`hil.learn_lmdp`: the settings, an episode through
the runtime loops, one run of the protocol; :mod:`controller.lmdp_learning`: LMDP data from
episodes), which ``hil learn --task quadruped`` runs without the measuring episodes. Modules
here: ``episodes`` (the ``--two-process`` runner), ``statistics`` (the numbers), ``figures``
and ``outputs`` (the figures, CSV and Markdown), ``basis_study`` (held-out error of other bases).
"""

from __future__ import annotations

import argparse
import json
import logging
import multiprocessing
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np

from hil.experiments.quadruped.episodes import make_runner
from hil.experiments.quadruped.figures import write_figures
from hil.experiments.quadruped.statistics import summarise
from hil.learn_lmdp.runs import progress_ticks, run_one
from hil.learn_lmdp.settings import POLICIES, ExperimentConfig

__all__ = ["HELP", "QUICK", "add_arguments", "main", "command_line", "config_from_args", "run_experiment"]

#: ``--quick``: a few episodes and 2 runs (for CI); explicit options override it.
QUICK = dict(runs=2, passive_episodes=5, eval_every=5, eval_episodes=1, composite_episodes=3, final_episodes=1,
             value_grid=((0.5, 1.0), (1.0,), (0.0,)), value_search_episodes=1, bootstrap_samples=200)

HELP = "LMDP on the quadruped: learn three primitives, compare four composite policies (LMDP paper Fig. 6-9)"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    d = ExperimentConfig()
    parser.add_argument("--out", type=Path, required=True, help="directory for the CSV, PNG and Markdown outputs")
    parser.add_argument("--quick", action="store_true", help="a few episodes and 2 runs (for CI); explicit options override it")
    parser.add_argument("--runs", type=int, help=f"independent runs (default {d.runs}; --quick: {QUICK['runs']})")
    parser.add_argument("--passive-episodes", type=int, help=f"passive episodes the primitives learn from (default {d.passive_episodes})")
    parser.add_argument("--eval-every", type=int, help=f"evaluate the primitives every N passive episodes (default {d.eval_every})")
    parser.add_argument("--eval-episodes", type=int, help=f"episodes per primitive evaluation (default {d.eval_episodes})")
    parser.add_argument("--composite-episodes", type=int, help=f"episodes per composite-task policy (default {d.composite_episodes})")
    parser.add_argument("--final-episodes", type=int, help=f"last episodes counted as final (default {d.final_episodes})")
    parser.add_argument("--noise", dest="noise_std", type=float, help=f"exploration std per LMDP step, σ/√h (default {d.noise_std})")
    parser.add_argument("--q", dest="q_per_s", type=float, help=f"state cost rate q per s (default {d.q_per_s})")
    parser.add_argument("--seed", type=int, help="base seed (default 0)")
    parser.add_argument("--two-process", action="store_true",
                        help="run every episode as a plant process and a controller process over Zenoh (hil run, lockstep)")
    parser.add_argument("--jobs", type=int, help="runs in parallel worker processes (default 1)")
    parser.add_argument("--report-only", action="store_true",
                        help="rewrite the tables, figures and Markdown from DIR/results.json of an earlier run (no episodes)")


_OPTIONS = (("runs", "--runs"), ("passive_episodes", "--passive-episodes"), ("eval_every", "--eval-every"),
            ("eval_episodes", "--eval-episodes"), ("composite_episodes", "--composite-episodes"),
            ("final_episodes", "--final-episodes"), ("noise_std", "--noise"), ("q_per_s", "--q"), ("seed", "--seed"),
            ("jobs", "--jobs"))


def command_line(args: argparse.Namespace) -> str:
    """The command that repeats this run (for the Markdown summary)."""
    parts = ["hil experiment quadruped", f"--out {args.out}"]
    if args.quick:
        parts.append("--quick")
    parts += [f"{flag} {getattr(args, name)}" for name, flag in _OPTIONS if getattr(args, name, None) is not None]
    if args.two_process:
        parts.append("--two-process")
    return " ".join(parts)


def config_from_args(args: argparse.Namespace) -> ExperimentConfig:
    values: dict[str, Any] = dict(QUICK) if args.quick else {}
    for name, _ in _OPTIONS:
        v = getattr(args, name, None)
        if v is not None:
            values[name] = v
    if args.two_process:
        values["two_process"] = True
    if "final_episodes" not in values and "composite_episodes" in values:
        values["final_episodes"] = max(1, min(ExperimentConfig.final_episodes, values["composite_episodes"] // 4))
    return ExperimentConfig(**values)


def _run_worker(args: tuple[dict, int]) -> dict:
    cfg_d, run = args
    logging.basicConfig(level=logging.WARNING)
    return run_one(ExperimentConfig.from_dict(cfg_d), run, make_runner=make_runner)


def run_experiment(cfg: ExperimentConfig, out: Path, command: str = "hil experiment quadruped", progress: bool = False) -> dict:
    """All runs, then the CSV, figures, ``summary.json`` and ``quadruped.md`` in ``out``; returns the summary.

    ``progress``: a bar of the episodes flown on stderr when it is a terminal (and the runs
    are flown here), else a line when the episodes start (the CLI prints the end)."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    total = progress_ticks(cfg) * cfg.runs
    parallel = cfg.jobs > 1 and cfg.runs > 1
    bar = None
    if progress and sys.stderr.isatty() and not parallel:
        from tqdm import tqdm

        bar = tqdm(total=total, unit="episode", desc="quadruped", file=sys.stderr)
    elif progress:
        how = f"{min(cfg.jobs, cfg.runs)} worker processes" if parallel else "in this process"
        print(f"hil experiment quadruped: {cfg.runs} runs, at most {total} episodes "
              f"({'two processes per episode' if cfg.two_process else 'both loops in process'}, lockstep; {how})...",
              file=sys.stderr, flush=True)
    if parallel:
        with ProcessPoolExecutor(max_workers=min(cfg.jobs, cfg.runs), mp_context=multiprocessing.get_context("spawn")) as pool:
            results = list(pool.map(_run_worker, [(cfg.to_dict(), r) for r in range(cfg.runs)]))
    else:
        results = []
        try:
            for r in range(cfg.runs):
                results.append(run_one(cfg, r, progress=(bar.update if bar is not None else None), make_runner=make_runner))
        finally:
            if bar is not None:
                bar.close()
    elapsed = time.perf_counter() - t0
    (out / "results.json").write_text(json.dumps({"config": cfg.to_dict(), "elapsed_s": elapsed, "command": command,
                                                  "results": results}, default=_json_default) + "\n")
    return write_report(cfg, results, out, command, elapsed)


def _json_default(v):
    if isinstance(v, np.generic):
        return v.item()
    if isinstance(v, np.ndarray):
        return v.tolist()
    raise TypeError(f"{type(v).__name__} is not JSON-able")


def write_report(cfg: ExperimentConfig, results: list[dict], out: Path, command: str, elapsed: float) -> dict:
    """The CSV, figures, ``summary.json`` and ``quadruped.md`` from the runs' records."""
    from hil.experiments.quadruped.outputs import write_markdown, write_tables  # pandas: kept out of `hil --help`

    summary = summarise(cfg, results)
    summary["elapsed_s"] = elapsed
    summary["config"] = cfg.to_dict()
    write_tables(cfg, results, out)
    summary["figures"] = write_figures(cfg, results, out)
    (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    write_markdown(cfg, summary, out, command, elapsed)
    return summary


def main(args: argparse.Namespace) -> int:
    from hil.experiments.quadruped.outputs import _pm

    if args.report_only:
        path = Path(args.out) / "results.json"
        try:
            d = json.loads(path.read_text())
        except (OSError, json.JSONDecodeError) as exc:
            print(f"error: --report-only needs {path} from an earlier run ({exc})", file=sys.stderr)
            return 2
        summary = write_report(ExperimentConfig.from_dict(d["config"]), d["results"], Path(args.out), d["command"], d["elapsed_s"])
    else:
        try:
            cfg = config_from_args(args)
        except ValueError as exc:
            print(f"error: {exc}", file=sys.stderr)
            return 2
        summary = run_experiment(cfg, args.out, command=command_line(args), progress=True)
    P = summary["policies"]
    print(f"wrote {args.out}/quadruped.md (+ CSV, PNG, summary.json) in {summary['elapsed_s']:.0f} s, {summary['mode']}")
    for name in POLICIES:
        c = P[name]["cost"]
        n = c["episodes_to_level"]
        print(f"  {P[name]['label']:30s} task cost first {_pm(c['initial'], '')}  last {_pm(c['final'], '')}  "
              f"episodes before the from-scratch final level: {'never' if n is None else n}")
    for c in summary["claims"]:
        verdict = "undecided" if c["verdict"] is None else ("holds" if c["verdict"] else "does not hold")
        print(f"  [{c['measure']}] {c['claim']}: {verdict}")
    lw = summary["primitive_learning_wall_s"]
    print(f"  primitives learned in {lw['mean']:.1f} s per run (max {lw['max']:.1f} s) from {lw['passive_episodes']} passive episodes")
    return 0
