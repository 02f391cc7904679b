"""``hil experiment quadruped``: LMDP primitives and composites on the walking robot (LMDP paper Sec. IV, Fig. 6-9).

What it does, per landmark layout (``--layouts``: "paper", and "headroom", where the CPG's end
point is far from the composite target; ``plant.quadruped_tasks.LAYOUTS``) and per run
(``--runs``, each with its own seeds), one run of :func:`hil.learn_lmdp.runs.run_one`:

1. **Primitives, each learned on its own task** (the paper's Sec. IV-B): ``--primitive-episodes``
   episodes per primitive, the first ``--hold-episodes`` the CPG alone plus exploration noise
   (the passive dynamics; B of eq. 22 comes from these), then its own policy plus noise, its
   samples reweighted to the CPG by the likelihood ratio ρ, its own A and b (eq. 20-21). So the
   composite (eq. 16) is not the LSTD fit of the composite task on shared data (with one
   shared A, z' = Σ w_i z_i would be exactly that fit). Each primitive is then evaluated on
   ``--eval-episodes`` episodes (Fig. 6-7).
2. **Value-weighted weights** (eq. 18) by exhaustive search on the task cost, on the search's
   own starts and noise seeds.
3. **Composite task** (w = (0.86, 0.86, 0), eq. 14): u'*_z (learning from the composite) and
   u*_z (from scratch, from the CPG) learn for ``--composite-episodes`` episodes each, their
   correction held for the first ``--hold-episodes``; the **paired evaluation set**
   (``--paired-episodes`` starts and noise seeds per run) is flown by the CPG, u'_z, u'_v
   (searched weights and eq. 14's) and by both learners after every ``--checkpoints`` count:
   Fig. 8's curves and Fig. 9's end points, judged by the statistics named in
   :mod:`hil.experiments.quadruped.statistics`.

Every episode runs through the runtime: the plant loop and the controller loop in lockstep,
joined in this process by ``transport.inproc`` (default), or, with ``--two-process``, as a full
``hil run`` (plant and controller processes over Zenoh); ``--controller-at tcp/ADDR:PORT --key
FILE`` flies every episode's controller on that node, on the robot's computer (docs/deploy.md;
two processes per episode, one run at a time). The learner never sees the
controller's internals: it takes the plant's log and replays the controller to recover the
LMDP decisions, checking that the replayed commands equal the logged ones.

Outputs in ``--out DIR``: ``curves.csv``, ``paired_episodes.csv``, ``learning_episodes.csv``,
``primitive_curves.csv``, ``primitive_final_positions.csv``, ``value_search.csv``, ``runs.csv``,
``params_run0.json``, ``summary.json``, ``quadruped.md``, ``results.json`` (the raw records, for
``--report-only``) and per layout ``fig6_primitive_learning_<layout>.png``,
``fig7_primitive_positions_<layout>.png``, ``fig8_composite_learning_<layout>.png``,
``fig9_composite_positions_<layout>.png``.

Modules here: ``episodes`` (the ``--two-process`` runner), ``statistics`` (the numbers and the
verdicts), ``figures`` and ``outputs`` (the figures, CSV and Markdown), ``basis_study``
(held-out error of other bases).
"""

from __future__ import annotations

import argparse
import dataclasses
import functools
import json
import logging
import multiprocessing
import sys
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path
from typing import Any

import numpy as np

from hil.experiments.quadruped.episodes import make_runner
from hil.experiments.quadruped.figures import write_figures
from hil.experiments.quadruped.statistics import summarise
from hil.learn_lmdp.runs import progress_ticks, run_one
from hil.learn_lmdp.settings import ExperimentConfig
from plant.quadruped_tasks import LAYOUTS

__all__ = ["HELP", "QUICK", "add_arguments", "main", "command_line", "config_from_args", "layouts_from_args",
           "remote_from_args", "run_experiment"]

#: ``--quick``: a few episodes and 2 runs per layout (for CI); explicit options override it.
QUICK = dict(runs=2, primitive_episodes=2, hold_episodes=1, eval_episodes=0, composite_episodes=2, checkpoints=(2,),
             paired_episodes=1, value_grid=((1.0,), (1.0,), (0.0,)), value_search_episodes=1, bootstrap_samples=200,
             heldout_folds=2)

HELP = "LMDP on the quadruped: learn three primitives, compare the composite policies (LMDP paper Fig. 6-9)"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    d = ExperimentConfig()
    parser.add_argument("--out", type=Path, required=True, help="directory for the CSV, PNG and Markdown outputs")
    parser.add_argument("--quick", action="store_true", help="a few episodes and 2 runs per layout (for CI); explicit options override it")
    parser.add_argument("--layouts", help=f"comma-separated landmark layouts, of {', '.join(LAYOUTS)} (default all)")
    parser.add_argument("--runs", type=int, help=f"independent runs per layout (default {d.runs}; --quick: {QUICK['runs']})")
    parser.add_argument("--primitive-episodes", type=int, help=f"episodes each primitive learns from (default {d.primitive_episodes})")
    parser.add_argument("--hold-episodes", type=int,
                        help=f"episodes a learner flies its base before its correction is used (default {d.hold_episodes})")
    parser.add_argument("--eval-episodes", type=int, help=f"episodes per learned primitive's evaluation (default {d.eval_episodes})")
    parser.add_argument("--composite-episodes", type=int, help=f"learning episodes per composite-task learner (default {d.composite_episodes})")
    parser.add_argument("--checkpoints", help=f"comma-separated learning-episode counts evaluated on the paired set "
                                              f"(default {','.join(map(str, d.checkpoints))})")
    parser.add_argument("--paired-episodes", type=int, help=f"episodes of the paired evaluation set per run (default {d.paired_episodes})")
    parser.add_argument("--value-search-episodes", type=int, help=f"episodes per value-weight candidate (default {d.value_search_episodes})")
    parser.add_argument("--noise", dest="noise_std", type=float, help=f"exploration std per LMDP step, σ/√h (default {d.noise_std})")
    parser.add_argument("--q", dest="q_per_s", type=float, help=f"state cost rate q per s (default {d.q_per_s})")
    parser.add_argument("--seed", type=int, help="base seed (default 0)")
    parser.add_argument("--two-process", action="store_true",
                        help="run every episode as a plant process and a controller process over Zenoh (hil run, lockstep)")
    parser.add_argument("--jobs", type=int, help="runs in parallel worker processes (default 1)")
    parser.add_argument("--controller-at", metavar="tcp/ADDR:PORT",
                        help="fly every episode's controller on this node, on the robot's computer (implies --two-process; "
                             "docs/deploy.md)")
    parser.add_argument("--key", metavar="FILE", help="the pairing key of --controller-at's node")
    parser.add_argument("--report-only", action="store_true",
                        help="rewrite the tables, figures and Markdown from DIR/results.json of an earlier run (no episodes)")


_OPTIONS = (("runs", "--runs"), ("primitive_episodes", "--primitive-episodes"), ("hold_episodes", "--hold-episodes"),
            ("eval_episodes", "--eval-episodes"), ("composite_episodes", "--composite-episodes"),
            ("paired_episodes", "--paired-episodes"), ("value_search_episodes", "--value-search-episodes"),
            ("noise_std", "--noise"), ("q_per_s", "--q"), ("seed", "--seed"), ("jobs", "--jobs"))


def command_line(args: argparse.Namespace) -> str:
    """The command that repeats this run (for the Markdown summary)."""
    parts = ["hil experiment quadruped", f"--out {args.out}"]
    if args.quick:
        parts.append("--quick")
    if getattr(args, "layouts", None):
        parts.append(f"--layouts {args.layouts}")
    if getattr(args, "checkpoints", None):
        parts.append(f"--checkpoints {args.checkpoints}")
    parts += [f"{flag} {getattr(args, name)}" for name, flag in _OPTIONS if getattr(args, name, None) is not None]
    if args.two_process:
        parts.append("--two-process")
    if getattr(args, "controller_at", None):
        parts.append(f"--controller-at {args.controller_at} --key {args.key}")
    return " ".join(parts)


def remote_from_args(args: argparse.Namespace) -> dict:
    """``--controller-at`` / ``--key`` as the episode runner's keyword arguments ({} without a
    remote end); ValueError naming the option for a malformed endpoint, a bad key, a key
    without a node, or ``--jobs`` > 1 (a node flies one run at a time)."""
    at, key = getattr(args, "controller_at", None), getattr(args, "key", None)
    if not at and not key:
        return {}
    if not at:
        raise ValueError(f"--key {key!r}: is the pairing key of a remote node; expected --controller-at tcp/ADDR:PORT with it")
    from hil.lifecycle.session import Ends

    Ends(at, None, key)  # a malformed endpoint or a bad key: refused here (ConfigError is a ValueError)
    jobs = getattr(args, "jobs", None)
    if jobs is not None and jobs > 1:
        raise ValueError(f"--jobs {jobs}: a controller node flies one run at a time; with --controller-at expected --jobs 1")
    return {"controller_at": at, "key_file": key}


def layouts_from_args(args: argparse.Namespace) -> tuple[str, ...]:
    """``--layouts`` as a tuple of names (all of ``LAYOUTS`` when not given); ValueError names the option."""
    text = getattr(args, "layouts", None)
    if text is None:
        return tuple(LAYOUTS)
    names = tuple(v.strip() for v in text.split(","))
    if not names or any(n not in LAYOUTS for n in names) or len(set(names)) != len(names):
        raise ValueError(f"--layouts {text!r}: expected distinct names of {', '.join(LAYOUTS)}, comma-separated")
    return names


def config_from_args(args: argparse.Namespace) -> ExperimentConfig:
    values: dict[str, Any] = dict(QUICK) if args.quick else {}
    for name, _ in _OPTIONS:
        v = getattr(args, name, None)
        if v is not None:
            values[name] = v
    text = getattr(args, "checkpoints", None)
    if text is not None:
        try:
            values["checkpoints"] = tuple(int(v) for v in text.split(","))
        except ValueError:
            raise ValueError(f"--checkpoints {text!r}: expected comma-separated whole numbers of episodes >= 1") from None
    if args.two_process or getattr(args, "controller_at", None):
        values["two_process"] = True
    return ExperimentConfig(**values)


def _run_worker(args: tuple[dict, int]) -> dict:  # --jobs > 1: never with a remote end
    cfg_d, run = args
    logging.basicConfig(level=logging.WARNING)
    return run_one(ExperimentConfig.from_dict(cfg_d), run, make_runner=make_runner)


def run_experiment(cfg: ExperimentConfig, out: Path, command: str = "hil experiment quadruped", progress: bool = False,
                   layouts: tuple[str, ...] = tuple(LAYOUTS), remote: dict | None = None) -> dict:
    """All runs of every layout, then the CSV, figures, ``summary.json`` and ``quadruped.md`` in ``out``;
    returns the summary. ``cfg.layout`` is replaced by each of ``layouts`` in turn. ``remote``
    (:func:`remote_from_args`): every episode's controller on that node, one run at a time.

    ``progress``: a bar of the episodes flown on stderr when it is a terminal (and the runs
    are flown here), else a line when the episodes start (the CLI prints the end)."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    cfgs = {name: dataclasses.replace(cfg, layout=name) for name in layouts}
    jobs = [(name, r) for r in range(cfg.runs) for name in layouts]  # interleaved: an interrupted run keeps both layouts
    total = progress_ticks(cfg) * len(jobs)
    if remote and cfg.jobs > 1:
        raise ValueError(f"--jobs {cfg.jobs}: a controller node flies one run at a time; with --controller-at expected --jobs 1")
    runner = functools.partial(make_runner, **remote) if remote else make_runner
    parallel = cfg.jobs > 1 and len(jobs) > 1
    bar = None
    if progress and sys.stderr.isatty() and not parallel:
        from tqdm import tqdm

        bar = tqdm(total=total, unit="episode", desc="quadruped", file=sys.stderr)
    elif progress:
        how = f"{min(cfg.jobs, len(jobs))} worker processes" if parallel else "in this process"
        print(f"hil experiment quadruped: {cfg.runs} runs x {len(layouts)} layouts, at most {total} episodes "
              f"({'two processes per episode' if cfg.two_process else 'both loops in process'}, lockstep; {how})...",
              file=sys.stderr, flush=True)
    partial = out / "partial"
    partial.mkdir(exist_ok=True)
    for old in partial.glob("*.json"):
        old.unlink()
    (partial / "meta.json").write_text(json.dumps({"config": cfg.to_dict(), "layouts": list(layouts), "command": command,
                                                   "started_unix_s": time.time()}) + "\n")

    def keep(job, res) -> None:  # every finished run at once, so that an interrupted experiment keeps them
        (partial / f"{job[0]}_run{job[1]}.json").write_text(json.dumps(res, default=_json_default) + "\n")

    done: dict = {}
    if parallel:
        with ProcessPoolExecutor(max_workers=min(cfg.jobs, len(jobs)), mp_context=multiprocessing.get_context("spawn")) as pool:
            futures = {pool.submit(_run_worker, (cfgs[name].to_dict(), r)): (name, r) for name, r in jobs}
            for f in as_completed(futures):
                done[futures[f]] = f.result()
                keep(futures[f], done[futures[f]])
    else:
        try:
            for job in jobs:
                done[job] = run_one(cfgs[job[0]], job[1], progress=(bar.update if bar is not None else None), make_runner=runner)
                keep(job, done[job])
        finally:
            if bar is not None:
                bar.close()
    results = {name: [done[(name, r)] for r in range(cfg.runs)] for name in layouts}
    elapsed = time.perf_counter() - t0
    (out / "results.json").write_text(json.dumps({"config": cfg.to_dict(), "layouts": list(layouts), "elapsed_s": elapsed,
                                                  "command": command, "results": results}, default=_json_default) + "\n")
    return write_report(cfg, results, out, command, elapsed)


def _json_default(v):
    if isinstance(v, np.generic):
        return v.item()
    if isinstance(v, np.ndarray):
        return v.tolist()
    raise TypeError(f"{type(v).__name__} is not JSON-able")


def write_report(cfg: ExperimentConfig, results: dict[str, list[dict]], out: Path, command: str, elapsed: float,
                 note: str | None = None) -> dict:
    """The CSV, figures, ``summary.json`` and ``quadruped.md`` from the runs' records ({layout: runs}).
    ``note``: said beside the command (a report of an interrupted run: how many runs it has)."""
    from hil.experiments.quadruped.outputs import write_markdown, write_tables  # pandas: kept out of `hil --help`

    layouts = {}
    for name, res in results.items():
        c = dataclasses.replace(cfg, layout=name)
        s = summarise(c, res)
        s["figures"] = write_figures(c, res, out, s)
        layouts[name] = (c, res, s)
    write_tables(layouts, out)
    summary = {"elapsed_s": elapsed, "command": command, "note": note, "config": cfg.to_dict(),
               "episodes_total": int(sum(v[2]["episodes_total"] for v in layouts.values())),
               "layouts": {name: v[2] for name, v in layouts.items()}}
    (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    write_markdown(layouts, out, command, elapsed, note)
    return summary


def _from_partial(partial: Path) -> dict:
    """The records of the runs an interrupted experiment finished (``DIR/partial``), as results.json lays them
    out; the elapsed time is from the start to the last finished run, and the command says how many runs."""
    meta = json.loads((partial / "meta.json").read_text())
    results: dict[str, list] = {name: [] for name in meta["layouts"]}
    last = meta["started_unix_s"]
    for f in sorted(partial.glob("*_run*.json"), key=lambda p: (p.stem.rsplit("_run", 1)[0], int(p.stem.rsplit("_run", 1)[1]))):
        results[f.stem.rsplit("_run", 1)[0]].append(json.loads(f.read_text()))
        last = max(last, f.stat().st_mtime)
    n = {k: len(v) for k, v in results.items()}
    if not all(n.values()):
        raise ValueError(f"{partial} holds no finished run for every layout ({n})")
    cfg = dict(meta["config"], runs=min(n.values()))
    results = {k: v[: cfg["runs"]] for k, v in results.items()}
    return {"config": cfg, "elapsed_s": last - meta["started_unix_s"], "results": results,
            "command": meta["command"], "partial": f"{cfg['runs']} of {meta['config']['runs']} runs per layout, from {partial}"}


def main(args: argparse.Namespace) -> int:
    if args.report_only:
        path = Path(args.out) / "results.json"
        try:
            d = json.loads(path.read_text()) if path.exists() else _from_partial(Path(args.out) / "partial")
            cfg = ExperimentConfig.from_dict(d["config"])
            results = d["results"]
            if not isinstance(results, dict):
                raise ValueError("results.json is from an earlier version of this experiment (no layouts)")
        except (OSError, json.JSONDecodeError, KeyError, TypeError, ValueError) as exc:
            print(f"error: --report-only needs {path} from an earlier run of this version ({exc})", file=sys.stderr)
            return 2
        summary = write_report(cfg, results, Path(args.out), d["command"], d["elapsed_s"], note=d.get("partial"))
    else:
        try:
            cfg = config_from_args(args)
            layouts = layouts_from_args(args)
            remote = remote_from_args(args)
        except ValueError as exc:
            msg = str(exc)
            for name, flag in _OPTIONS + (("checkpoints", "--checkpoints"),):
                if msg.startswith(f"{name}="):  # the option the user typed, not the setting's name
                    msg = f"{flag} {msg[len(name) + 1:]}"
            print(f"error: {msg}", file=sys.stderr)
            return 2
        summary = run_experiment(cfg, args.out, command=command_line(args), progress=True, layouts=layouts, remote=remote)
    print(f"wrote {args.out}/quadruped.md (+ CSV, PNG, summary.json) in {summary['elapsed_s']:.0f} s, "
          f"{summary['episodes_total']} episodes")
    for name, s in summary["layouts"].items():
        for c in s["claims"]:
            verdict = "undecided" if c["verdict"] is None else ("supported" if c["verdict"] else "not supported")
            print(f"  [{name}] {c['claim']}: {verdict}")
    return 0
