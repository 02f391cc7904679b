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
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import sys
import time
from pathlib import Path

HELP = "cargo delivery (CAFVI Table III, Fig. 5, 6): learn, then fly 100 trials on the model, lockstep and realtime plants"

log = logging.getLogger(__name__)

TASK = "cargo"
POLICIES = ("discrete", "hoot", "manhattan", "axial-sum", "convex-sum")  # Table III's order
GRID_POLICIES = ("discrete", "hoot")

# CAFVI Table III (100 trials, Matlab, one core): mean and standard deviation of
# percent completed, time to goal (s), final distance (cm), final swing (deg),
# maximum swing (deg), compute time (s).
PAPER_TABLE3 = {
    "discrete": {"completed_pct": 70.0, "t": (10.81, 3.12), "p_cm": (0.98, 0.33), "eta": (0.16, 0.14),
                 "max_eta": (11.96, 1.63), "compute": (0.81, 0.23)},
    "hoot": {"completed_pct": 100.0, "t": (8.49, 1.33), "p_cm": (0.83, 0.27), "eta": (0.18, 0.20),
             "max_eta": (12.93, 1.49), "compute": (0.48, 0.07)},
    "manhattan": {"completed_pct": 100.0, "t": (8.66, 1.68), "p_cm": (0.89, 0.19), "eta": (0.15, 0.16),
                  "max_eta": (12.24, 1.58), "compute": (0.24, 0.05)},
    "axial-sum": {"completed_pct": 100.0, "t": (8.55, 1.56), "p_cm": (0.85, 0.22), "eta": (0.20, 0.18),
                  "max_eta": (12.61, 1.55), "compute": (0.17, 0.03)},
    "convex-sum": {"completed_pct": 100.0, "t": (9.61, 1.62), "p_cm": (0.97, 0.07), "eta": (0.03, 0.06),
                   "max_eta": (9.52, 1.29), "compute": (0.14, 0.02)},
}
FRESH = ("model", "lockstep", "realtime", "seeds", "shared")  # stages --fresh can fly again
MODEL_BUDGET_S = 600.0  # the issue's target: the 100-trial, 5-policy model experiment in 10 minutes


def add_arguments(parser: argparse.ArgumentParser) -> None:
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
    from hil.experiments.executors import ExecutorUnavailable

    try:
        settings = settings_from_args(args)
    except ExecutorUnavailable as exc:
        print(f"hil experiment cargo: {exc}", file=sys.stderr)
        return 2
    except ValueError as exc:
        print(f"hil experiment cargo: {exc}", file=sys.stderr)
        return 2
    say = (lambda msg: None) if args.no_progress else (lambda msg: print(msg, file=sys.stderr, flush=True))
    summary = run(settings, say=say)
    print(summary["text"])
    if args.results_page:
        from hil.experiments.results import write_page

        write_page(args.results_page, cargo_dir=settings["out"], rendezvous_dir=args.rendezvous_dir)
        print(f"results page: {args.results_page}")
    return 0


def settings_from_args(args) -> dict:
    """Validate the command line once; returns the experiment's settings."""
    from hil.experiments import executors, options, trials
    from plant.tasks import get_task

    policies = options.parse_list("--policies", args.policies, POLICIES)
    plants = options.parse_list("--plants", args.plants, trials.STAGES)
    options.positive_int("--trials", args.trials)
    options.positive_int("--realtime-workers", args.realtime_workers)
    if args.workers is not None:
        options.positive_int("--workers", args.workers)
    executors.check_executor(args.executor)
    horizon = args.horizon if args.horizon is not None else get_task(TASK).horizon_s
    if not (isinstance(horizon, (int, float)) and math.isfinite(horizon) and horizon > 0):
        raise ValueError(f"--horizon={horizon!r}: expected a duration > 0 s")
    for name in ("keep", "eval_trials", "eval_steps"):
        if getattr(args, name) < 0:
            raise ValueError(f"--{name.replace('_', '-')}={getattr(args, name)!r}: expected an integer >= 0")
    options.positive_int("--eval-every", args.eval_every)
    options.positive_int("--states", args.states)
    options.positive_int("--max-iterations", args.max_iterations)
    for name in ("faults", "lockstep_faults"):
        text = getattr(args, name)
        if text:
            _check_faults(f"--{name.replace('_', '-')}", text)
    return {
        "out": Path(args.out),
        "trials": args.trials,
        "plants": plants,
        "policies": policies,
        "executor": args.executor,
        "workers": args.workers or executors.default_workers(),
        "realtime_workers": args.realtime_workers,
        "faults": args.faults,
        "lockstep_faults": args.lockstep_faults,
        "seed": args.seed,
        "horizon_s": float(horizon),
        "learn_seeds": options.parse_seeds("--learn-seeds", args.learn_seeds),
        "grid_learn_seeds": options.parse_seeds("--grid-learn-seeds", args.grid_learn_seeds),
        "seed_trials": options.positive_int("--seed-trials", args.seed_trials if args.seed_trials is not None else args.trials),
        "states": args.states,
        "window": options.positive_int("--window", args.window),
        "max_iterations": args.max_iterations,
        "eval_trials": args.eval_trials,
        "eval_steps": args.eval_steps,
        "eval_every": args.eval_every,
        "keep": args.keep,
        "params_from": args.params_from,
        "shared_theta": () if args.shared_theta == "none" else options.parse_list("--shared-theta", args.shared_theta, POLICIES),
        "fresh": options.parse_list("--fresh", args.fresh, FRESH) if args.fresh else (),
        "progress": not args.no_progress,
        "command": "hil experiment cargo " + " ".join(sys.argv[3:]) if sys.argv[1:3] == ["experiment", "cargo"] else None,
    }


def _check_faults(name: str, text: str) -> None:
    """Check a fault string with the transport's parser when it is there (it is being written)."""
    try:
        from transport.faults import parse_faults
    except ImportError:
        return
    try:
        parse_faults(text, seed=0)
    except ValueError as exc:
        raise ValueError(f"{name}={text!r}: {exc}") from None


def seeds_for(policy: str, settings: dict) -> tuple[int, ...]:
    return settings["grid_learn_seeds"] if policy in GRID_POLICIES else settings["learn_seeds"]


# --------------------------------------------------------------------------- the experiment


def run(settings: dict, say=lambda msg: None) -> dict:
    """Run both stages into ``settings["out"]``; returns the summary written to cargo.json
    (plus ``text``, the terminal summary)."""
    from hil.experiments import outputs, trials

    out = settings["out"]
    out.mkdir(parents=True, exist_ok=True)
    timings: dict[str, float] = {}
    t0 = time.perf_counter()
    params = learn_all(settings, say)
    timings["learning_s"] = time.perf_counter() - t0

    starts = trials.start_states(TASK, settings["trials"], settings["seed"])
    rows: list[dict] = []
    stages = _read_stage_times(out)
    for plant in settings["plants"]:
        t1 = time.perf_counter()
        flown, reused = fly(plant, settings, params, starts, say)
        rows += flown
        timings[f"{plant}_s"] = time.perf_counter() - t1
        if reused == 0:  # a clean measurement of this stage: keep it for runs that reuse these trials
            stages[plant] = {"wall_s": timings[f"{plant}_s"], "trials": settings["trials"],
                             "policies": list(settings["policies"]), "workers": settings["workers"],
                             "machine": outputs.machine_note()}
        elif reused < len(flown):
            stages.pop(plant, None)  # resumed part-way: no whole-stage time exists
        _write_trials(out, rows)
    (out / "stage_times.json").write_text(json.dumps(stages, indent=2) + "\n")
    settings = dict(settings, stage_times=stages)

    t1 = time.perf_counter()
    spread = seed_spread(settings, params, rows, say)
    timings["seed_spread_s"] = time.perf_counter() - t1
    shared = []
    t1 = time.perf_counter()
    for owner in settings["shared_theta"]:
        if owner not in settings["policies"]:
            say(f"shared θ: {owner} skipped, it is not among --policies")
        else:
            shared += shared_theta_trials(owner, settings, params, starts, say, rows)
    if shared:
        timings["shared_theta_s"] = time.perf_counter() - t1
    summary = write_outputs(settings, params, rows, spread, timings, shared)
    say(f"outputs in {out}")
    return summary


def _read_stage_times(out: Path) -> dict:
    try:
        return json.loads((out / "stage_times.json").read_text())
    except (OSError, ValueError):
        return {}


def learn_all(settings: dict, say) -> dict[tuple[str, int], dict]:
    """Learn (or read from the cache) θ for every policy and learning seed."""
    from hil.experiments import executors, learning_cache, outputs

    learn_dir = settings["out"] / "learning"
    learn_dir.mkdir(parents=True, exist_ok=True)
    jobs = []
    for policy in settings["policies"]:
        for seed in seeds_for(policy, settings):
            jobs.append(learning_cache.LearnJob(
                task=TASK, policy=policy, seed=seed, states_per_iteration=settings["states"],
                max_iterations=settings["max_iterations"], window=settings["window"],
                eval_trials=settings["eval_trials"],
                eval_steps=settings["eval_steps"], eval_every=settings["eval_every"],
                progress_file=str(learn_dir / f"{policy}-seed{seed}.progress"),
            ))
    reused = {}
    if settings.get("params_from"):
        for j in jobs:
            p = learning_cache.reuse_learned(settings["params_from"], j)
            if p is not None:
                reused[(j.policy, j.seed)] = p
        say(f"reusing θ of {len(reused)} (policy, seed) pairs from {settings['params_from']}")
    jobs_left = [j for j in jobs if (j.policy, j.seed) not in reused]
    todo = [j for j in jobs_left if not learning_cache.learned_path(j).exists()]
    if todo:
        say(f"learning {len(todo)} of {len(jobs)} (policy, seed) pairs with CAFVI (the rest are cached); "
            "discrete and HOOT take tens of minutes each here")
    names = {f"{j.policy}/{j.seed}": j.progress_file for j in jobs_left}
    learned = executors.run_jobs(learning_cache.learn_job, jobs_left, executor=settings["executor"], workers=settings["workers"],
                         desc="learning", unit="policy", progress=settings["progress"],
                         status=lambda: learning_cache.read_progress(names))
    by_key = dict(reused)
    by_key.update({(j.policy, j.seed): p for j, p in zip(jobs_left, learned)})
    results = [by_key[(j.policy, j.seed)] for j in jobs]
    params = {}
    for job, p in zip(jobs, results):
        params[(job.policy, job.seed)] = p
        (learn_dir / f"{job.policy}-seed{job.seed}.json").write_text(json.dumps(p) + "\n")
        say(f"  {outputs.LABEL[job.policy]} seed {job.seed}: {p['iterations']} iterations, {p['learn_s']:.1f} s"
            f"{' (cached)' if p.get('cached') else ''}{' (reused from ' + p['reused_from'] + ')' if p.get('reused_from') else ''}"
            f"; {p['verdict'].split(' Learning')[0]}")
    return params


def primary(policy: str, settings: dict, params: dict) -> dict:
    """The parameters the trials fly: the first learning seed's."""
    return params[(policy, seeds_for(policy, settings)[0])]


def trial_seed(seed: int, i: int) -> int:
    import numpy as np

    return int(np.random.SeedSequence([seed, i]).generate_state(1)[0] & 0x7FFFFFFF)


def fly(plant: str, settings: dict, params: dict, starts, say) -> tuple[list[dict], int]:
    """All trials of every policy on ``plant``; returns their rows and how many were reused."""
    from hil.experiments import trials

    jobs = []
    for policy in settings["policies"]:
        p = primary(policy, settings, params)
        for i, x0 in enumerate(starts):
            run_dir = None
            if plant != "model":
                run_dir = str(settings["out"] / "runs" / plant / policy / f"trial-{i:03d}")
            jobs.append(trials.Trial(
                task=TASK, stage=plant, policy=policy, theta=tuple(p["theta"]), trial=i,
                x0=tuple(float(v) for v in x0), seed=trial_seed(settings["seed"], i), horizon_s=settings["horizon_s"],
                keep=i < settings["keep"], run_dir=run_dir,
                faults={"realtime": settings["faults"], "lockstep": settings["lockstep_faults"]}.get(plant, ""),
                params=_flight_params(p) if plant != "model" else None, store=str(settings["out"] / "trials"),
            ))
    workers = settings["workers"] if plant != "realtime" else min(settings["workers"], settings["realtime_workers"])
    say(f"{plant}: {len(jobs)} trials ({len(settings['policies'])} policies x {len(starts)} start states) "
        f"on {settings['executor']} with {workers} worker(s)")
    rows, reused = trials.run_trials(jobs, reuse=plant not in settings["fresh"], executor=settings["executor"], workers=workers,
                                desc=f"{plant} trials", unit="trial", progress=settings["progress"])
    if reused:
        say(f"  {reused} of {len(jobs)} {plant} trials were already flown in {settings['out'] / 'trials'} and are reused"
            " (--fresh flies them again)")
    return rows, reused



def _flight_params(p: dict) -> dict:
    """What a run's params.json needs (θ and its provenance), without the learning history."""
    return {k: v for k, v in p.items() if k not in ("history",)}


def shared_theta_trials(owner: str, settings: dict, params: dict, starts, say, rows: list[dict]) -> list[dict]:
    """Every policy flying one θ (the first learning seed of ``owner``, one of
    ``--shared-theta``) on the model, from the same start states: the action selectors
    compared with learning taken out. Each row says whose θ it flew (``theta_of``).
    ``owner`` flying its own θ is its Table III model trials: taken from ``rows`` when
    this run has them, not flown twice."""
    from hil.experiments import outputs, trials

    p = primary(owner, settings, params)
    own = [r for r in rows if r["plant"] == "model" and r["policy"] == owner]
    fly = [policy for policy in settings["policies"] if policy != owner or len(own) != len(starts)]
    jobs = [trials.Trial(task=TASK, stage="model", policy=policy, theta=tuple(p["theta"]), trial=i,
                    x0=tuple(float(v) for v in x0), seed=trial_seed(settings["seed"], i), horizon_s=settings["horizon_s"],
                    store=str(settings["out"] / "trials" / "shared"))
            for policy in fly for i, x0 in enumerate(starts)]
    say(f"shared θ: {len(jobs)} model trials, every policy flying {outputs.LABEL[owner]}'s θ")
    flown, _ = trials.run_trials(jobs, reuse="shared" not in settings["fresh"], executor=settings["executor"],
                            workers=settings["workers"], desc="shared-θ trials", unit="trial", progress=settings["progress"])
    by_policy = {policy: [] for policy in settings["policies"]}
    for r in (flown if owner in fly else flown + own):
        by_policy[r["policy"]].append(r)
    return [{k: v for k, v in dict(r, theta_of=owner).items() if k != "trajectory"}
            for policy in settings["policies"] for r in by_policy[policy]]


def seed_spread(settings: dict, params: dict, rows: list[dict], say) -> list[dict]:
    """Per policy and learning seed: θ, verdict, learning time, and completion on the model."""
    from hil.experiments import trials

    n = settings["seed_trials"]
    starts = trials.start_states(TASK, n, settings["seed"])
    jobs = []
    for policy in settings["policies"]:
        for k, seed in enumerate(seeds_for(policy, settings)):
            have_model = "model" in settings["plants"] and k == 0 and n <= settings["trials"]
            if have_model:
                continue
            p = params[(policy, seed)]
            for i, x0 in enumerate(starts):
                jobs.append(trials.Trial(task=TASK, stage="model", policy=policy, theta=tuple(p["theta"]), trial=i,
                                    x0=tuple(float(v) for v in x0), seed=seed, horizon_s=settings["horizon_s"],
                                    store=str(settings["out"] / "trials" / "seeds")))
    flown = []
    if jobs:
        say(f"learning-seed spread: {len(jobs)} model trials with the other seeds' θ")
        flown, _ = trials.run_trials(jobs, reuse="seeds" not in settings["fresh"], executor=settings["executor"],
                                workers=settings["workers"],
                                desc="seed trials", unit="trial", progress=settings["progress"])
    out = []
    for policy in settings["policies"]:
        for k, seed in enumerate(seeds_for(policy, settings)):
            p = params[(policy, seed)]
            if "model" in settings["plants"] and k == 0 and n <= settings["trials"]:
                mine = [r for r in rows if r["plant"] == "model" and r["policy"] == policy and r["trial"] < n]
            else:
                mine = [r for r in flown if r["policy"] == policy and r["seed"] == seed]
            done = [r for r in mine if r["completed"]]
            out.append({
                "policy": policy, "seed": seed, "flown_in_table3": k == 0,
                **{f"theta_{i}": t for i, t in enumerate(p["theta"])},
                "all_negative": bool(all(t < 0 for t in p["theta"])), "stable": p["stable"], "converged": p["converged"],
                "iterations": p["iterations"], "learn_s": p["learn_s"], "learn_cpu_s": p.get("learn_cpu_s", math.nan),
                "cached": bool(p.get("cached")), "code_version": p.get("code_version"), "reused_from": p.get("reused_from"),
                "model_trials": len(mine), "completed_pct": 100.0 * len(done) / len(mine) if mine else math.nan,
                "time_to_goal_s_mean": (sum(r["time_to_goal_s"] for r in done) / len(done)) if done else math.nan,
                "max_swing_deg_mean": (sum(r["max_swing_deg"] for r in mine) / len(mine)) if mine else math.nan,
            })
    return out


# --------------------------------------------------------------------------- outputs


def _write_trials(out: Path, rows: list[dict]) -> None:
    from hil.experiments import statistics

    statistics.trials_frame(rows).to_csv(out / "trials.csv", index=False)


def write_outputs(settings: dict, params: dict, rows: list[dict], spread: list[dict], timings: dict,
                  shared: list[dict] = ()) -> dict:
    import pandas as pd

    from hil.experiments import outputs, statistics
    from plant.tasks import get_task

    out = settings["out"]
    task = get_task(TASK)
    _write_trials(out, rows)
    table = statistics.summarise(rows) if rows else pd.DataFrame(columns=statistics.SUMMARY_COLUMNS)
    table.to_csv(out / "table3.csv", index=False)
    spread_df = pd.DataFrame(spread)
    spread_df.to_csv(out / "learning.csv", index=False)
    shared_md = ""
    shared_table = statistics.summarise(shared, keys=("theta_of", "plant", "policy")) if shared else None
    if shared:
        shared_table.to_csv(out / "table3_shared_theta.csv", index=False)
        parts = []
        for owner, sub in shared_table.groupby("theta_of", sort=False):
            theta = [round(t, 4) for t in primary(owner, settings, params)["theta"]]
            parts.append(f"Every policy flying {outputs.LABEL[owner]}'s θ {theta} on the model:\n\n"
                         + table3_markdown(sub.drop(columns="theta_of"), dict(settings, plants=("model",))).split("\n\n", 1)[1])
        shared_md = "\n\n".join(parts)
        (out / "table3_shared_theta.md").write_text(shared_md + "\n")
    traj = statistics.trajectories_frame(rows, task.obs_names, task.cmd_names)
    if not traj.empty:
        traj.to_parquet(out / "trajectories.parquet", index=False)
    harness = statistics.harness_summary(rows)
    harness.to_csv(out / "harness.csv", index=False)
    curves = curve_table(settings, params)
    curves.to_csv(out / "learning_curves.csv", index=False)
    plots = write_plots(settings, params, rows, curves)
    checks = target_checks(table, settings, timings)
    table3_md = table3_markdown(table, settings)
    learning_md = learning_markdown(spread_df, settings, params)
    (out / "table3.md").write_text(table3_md + "\n")
    (out / "learning.md").write_text(learning_md + "\n")
    decision = decision_times(rows)
    summary = {
        "experiment": "cargo",
        "settings": {k: (list(v) if isinstance(v, tuple) else str(v) if isinstance(v, Path) else v) for k, v in settings.items()},
        "timings_s": timings,
        "machine": outputs.machine_note(),
        "table3": table.to_dict(orient="records"),
        "learning": spread,
        "decision_ms": decision,
        "checks": checks,
        "plots": plots,
        "failures": failures(rows),
        "paper": PAPER_TABLE3,
        "table3_shared_theta": shared_table.to_dict(orient="records") if shared else [],
    }
    outputs.write_json(out / "cargo.json", summary)
    summary["harness"] = harness.to_dict(orient="records")
    harness_md = harness_markdown(harness)
    (out / "harness.md").write_text(harness_md + "\n")
    text = report_markdown(settings, table3_md, learning_md, checks, timings, decision, plots, summary["failures"],
                           harness_md, shared_md)
    (out / "cargo.md").write_text(text)
    summary["text"] = terminal_text(table, checks, timings, out)
    return summary


def failures(rows: list[dict]) -> list[dict]:
    """Every trial that did not complete, with where it ended (nothing is dropped). For the
    kept trajectories also the range of the distance to the goal over their last 10 s,
    which tells a limit cycle (bounded, not shrinking) from a slow approach or divergence."""
    import numpy as np

    out = []
    for r in rows:
        if r["completed"]:
            continue
        f = {k: r.get(k) for k in ("plant", "policy", "trial", "final_distance_m", "final_swing_deg", "duration_s",
                                   "diverged", "stopped_by", "error")}
        tr = r.get("trajectory")
        if tr is not None and len(tr["t_s"]) > 1:
            late = tr["t_s"] >= tr["t_s"][-1] - 10.0
            d = np.linalg.norm(tr["X"][late, 0:3], axis=1)
            d = d[np.isfinite(d)]
            if d.size:
                f["last_10s_distance_m"] = [float(d.min()), float(d.max())]
        out.append(f)
    return out


def decision_times(rows: list[dict]) -> dict:
    """Mean and worst time per decision on the model plant, ms, per policy."""
    out = {}
    for r in rows:
        if r["plant"] != "model" or not r.get("decisions"):
            continue
        d = out.setdefault(r["policy"], {"decisions": 0, "compute_s": 0.0, "cpu_s": 0.0, "max_ms": 0.0})
        d["decisions"] += r["decisions"]
        d["compute_s"] += r["compute_s"]
        d["cpu_s"] += r.get("compute_cpu_s", math.nan)
        d["max_ms"] = max(d["max_ms"], r["decision_max_ms"])
    for d in out.values():
        d["mean_ms"] = 1e3 * d["compute_s"] / d["decisions"]
        d["cpu_mean_ms"] = 1e3 * d["cpu_s"] / d["decisions"]
    return out


def curve_table(settings: dict, params: dict):
    """Long table of the learning curves: policy, seed, iteration, accumulated reward."""
    import pandas as pd

    from hil.experiments.learning_cache import learning_curve

    parts = []
    for (policy, seed), p in params.items():
        it, r = learning_curve(p)
        parts.append(pd.DataFrame({"policy": policy, "seed": seed, "iteration": it.astype(int), "accumulated_reward": r}))
    if not parts:
        return pd.DataFrame(columns=["policy", "seed", "iteration", "accumulated_reward"])
    return pd.concat(parts, ignore_index=True)


def table3_markdown(table, settings: dict) -> str:
    from hil.experiments.outputs import LABEL, fmt, markdown_table, mean_std

    blocks = []
    header = ["Method", "completed % (paper)", "t to goal s (paper)", "final ‖p‖ cm (paper)", "final ‖η‖ ° (paper)",
              "max ‖η‖ ° (paper)", "compute s (paper)"]
    for plant in settings["plants"]:
        sub = table[table["plant"] == plant]
        if sub.empty:
            continue
        lines = []
        for _, r in sub.iterrows():
            pp = PAPER_TABLE3[r["policy"]]

            def both(ours, paper, spec=".2f"):
                return f"{ours} ({paper[0]:{spec}} ± {paper[1]:{spec}})"

            lines.append([
                LABEL[r["policy"]],
                f"{fmt(r['completed_pct'], '.0f')}% of {r['trials']} ({pp['completed_pct']:.0f}%)",
                both(mean_std(r["time_to_goal_s_mean"], r["time_to_goal_s_std"]), pp["t"]),
                both(mean_std(r["final_distance_cm_mean"], r["final_distance_cm_std"]), pp["p_cm"]),
                both(mean_std(r["final_swing_deg_mean"], r["final_swing_deg_std"]), pp["eta"]),
                both(mean_std(r["max_swing_deg_mean"], r["max_swing_deg_std"]), pp["max_eta"]),
                both(mean_std(r["compute_s_mean"], r["compute_s_std"], ".3f")
                     + (f", CPU {mean_std(r['compute_cpu_s_mean'], r['compute_cpu_s_std'], '.3f')}"
                        if fmt(r.get("compute_cpu_s_mean")) != "n/a" else ""), pp["compute"], ".2f"),
            ])
        title = {"model": "generative model (the paper's setting)",
                 "lockstep": "PyBullet plant, lockstep through the transport",
                 "realtime": f"PyBullet plant, realtime, link faults `{settings['faults'] or 'none'}`"}[plant]
        blocks.append(f"**{plant}**: {title}\n\n" + markdown_table(header, lines))
    return "\n\n".join(blocks)


def learning_markdown(spread_df, settings: dict, params: dict) -> str:
    from hil.experiments.outputs import LABEL, fmt, markdown_table

    rows = []
    for _, r in spread_df.iterrows():
        theta = [r[c] for c in spread_df.columns if c.startswith("theta_")]
        rows.append([
            LABEL[r["policy"]] + (" (flown)" if r["flown_in_table3"] else ""), r["seed"],
            "[" + ", ".join(f"{t:.4g}" for t in theta if t == t) + "]",
            "yes" if r["all_negative"] else "**NO**",
            f"{r['iterations']}" + ("" if r["converged"] else " (not converged)"),
            fmt(r["learn_s"], ".1f") + f" ({fmt(r.get('learn_cpu_s'), '.1f')})" + (" (cached)" if r["cached"] else "")
            + (f" (reused, code {r['code_version']})" if isinstance(r.get("reused_from"), str) else ""),
            f"{fmt(r['completed_pct'], '.0f')}% of {r['model_trials']}",
            fmt(r["time_to_goal_s_mean"]), fmt(r["max_swing_deg_mean"]),
        ])
    header = ["Policy", "seed", "θ (" + ", ".join(n.replace("|", "‖") for n in _feature_names()) + ")", "all negative", "iterations",
              "learn s wall (CPU)", "completed % on model", "t to goal s", "max ‖η‖ °"]
    return markdown_table(header, rows)


def _feature_names() -> tuple[str, ...]:
    from plant.tasks import get_task

    return get_task(TASK).feature_names


def target_checks(table, settings: dict, timings: dict) -> list[dict]:
    """The issue's targets, each with the measured value and whether it holds."""
    from hil.experiments import statistics

    checks = []

    def row(plant, policy):
        sub = table[(table["plant"] == plant) & (table["policy"] == policy)]
        return None if sub.empty else sub.iloc[0]

    cs = row("model", "convex-sum")
    if cs is not None:
        checks.append({"target": "Convex Sum completes 100% on the generative model",
                       "measured": f"{cs['completed_pct']:.0f}% of {cs['trials']}", "ok": bool(cs["completed_pct"] == 100.0)})
        for key, paper, label in (("final_distance_cm_mean", 0.97, "final distance (cm)"),
                                  ("final_swing_deg_mean", 0.03, "final swing (°)"),
                                  ("max_swing_deg_mean", 9.52, "maximum swing (°)")):
            checks.append({"target": f"Convex Sum {label} on the model no worse than the paper's {paper}",
                           "measured": f"{cs[key]:.3g}", "ok": bool(cs[key] <= paper)})
        cpu, use = cs.get("compute_cpu_s_mean"), statistics.compute_time_s(cs)
        checks.append({"target": "Convex Sum compute per trajectory well under the paper's 0.14 s (at most half)",
                       "measured": (f"{cpu:.4f} s CPU, {cs['compute_s_mean']:.4f} s wall" if use is cpu
                                    else f"{cs['compute_s_mean']:.4f} s wall"),
                       "ok": bool(use <= 0.14 / 2)})
    ls = row("lockstep", "convex-sum")
    if ls is not None:
        checks.append({"target": "Convex Sum completes >= 95% on the PyBullet plant in lockstep",
                       "measured": f"{ls['completed_pct']:.0f}% of {ls['trials']}", "ok": bool(ls["completed_pct"] >= 95.0)})
        for key, paper, label in (("final_distance_cm_mean", 0.97, "final distance (cm)"),
                                  ("final_swing_deg_mean", 0.03, "final swing (°)"),
                                  ("max_swing_deg_mean", 9.52, "maximum swing (°)")):
            checks.append({"target": f"Convex Sum {label} in lockstep no worse than the paper's {paper}",
                           "measured": f"{ls[key]:.3g}", "ok": bool(ls[key] <= paper)})
    stage = (settings.get("stage_times") or {}).get("model")
    if "model" in settings["plants"]:
        target = "the 100-trial, 5-policy model experiment in under 10 minutes (trials only, θ learned)"
        if stage is None:
            checks.append({"target": target, "measured": "not measured: the model trials were resumed part-way", "ok": None})
        else:
            full = stage["trials"] >= 100 and set(stage["policies"]) == set(POLICIES)
            checks.append({"target": target,
                           "measured": f"{stage['wall_s']:.0f} s for {stage['trials']} trials x {len(stage['policies'])} "
                                       f"policies on {stage['workers']} workers" + ("" if full else " (not the full experiment)"),
                           "ok": bool(stage["wall_s"] < MODEL_BUDGET_S) if full else None})
    return checks


def harness_markdown(harness) -> str:
    from hil.experiments.outputs import LABEL, fmt, markdown_table

    if harness.empty:
        return "No lockstep or realtime trials in this run."
    return markdown_table(
        ["plant", "Method", "trials", "latency p50 µs (median)", "latency p99 µs (worst)", "deadline misses",
         "failsafe ticks (trials)", "lost messages", "runs with errors"],
        [[r["plant"], LABEL[r["policy"]], r["trials"], fmt(r["latency_p50_us_median"], ".0f"),
          fmt(r["latency_p99_us_max"], ".0f"), f"{r['deadline_misses']} of {r['decisions']}",
          f"{r['failsafe_ticks']} ({r['trials_with_failsafe']})", r["lost_messages"], r["errors"]]
         for _, r in harness.iterrows()])


def report_markdown(settings, table3_md, learning_md, checks, timings, decision, plots, fails, harness_md="",
                    shared_md="") -> str:
    from hil.experiments.outputs import LABEL, fmt, machine_note, markdown_table

    lines = ["# Cargo delivery: CAFVI Table III, Fig. 5 and Fig. 6 through the harness", ""]
    if settings.get("command"):
        lines += [f"Command: `{settings['command']}`", ""]
    lines += [f"Measured on {machine_note()}.", "",
              f"{settings['trials']} start states 3 m from the goal (seed {settings['seed']}), horizon "
              f"{settings['horizon_s']:.0f} s, strict success set ‖p‖ <= 1 cm, ‖v‖ <= 2.5 cm/s, ‖η‖ <= 1°, ‖η̇‖ <= 5°/s. "
              "Time to goal is averaged over the completed trials; the other columns over all trials "
              "(a failed trial's final values are where it was at the horizon). Compute: the summed decision time of "
              "one trajectory, wall clock, and on the model also the deciding thread's CPU time (which other "
              "processes on a shared machine do not inflate). Our numbers, then the paper's in brackets.",
              "", "## Table III", "", table3_md, ""]
    if checks:
        lines += ["## Targets", "", markdown_table(["target", "measured", "met"],
                                                  [[c["target"], c["measured"], {True: "yes", False: "**no**", None: "n/a"}[c["ok"]]]
                                                   for c in checks]), ""]
    if harness_md:
        lines += ["## What the harness did (lockstep and realtime trials)", "", harness_md, "",
                  "Latency: state sent by the plant to the command applied; failsafe ticks: periods in which the plant "
                  "applied its failsafe input because the command in force was too old.", ""]
    if shared_md:
        lines += ["## The action selectors with one θ", "", shared_md, "",
                  "Table III compares policies that each learned their own θ, so it mixes the action selector with "
                  "the learning run; here the θ is the same for all, so only the selector differs.", ""]
    lines += ["## Learning (Fig. 5) and learning-seed spread", "", learning_md, "",
              "Each row is one learning seed; the first seed of each policy is the one Table III flies. "
              "Completion on the model is over the same start states as Table III.", ""]
    if decision:
        lines += ["## Time per decision on the model", "",
                  markdown_table(["Policy", "decisions", "mean ms (wall)", "mean ms (CPU)", "worst ms (wall)"],
                                 [[LABEL[p], d["decisions"], fmt(d["mean_ms"], ".3f"), fmt(d.get("cpu_mean_ms"), ".3f"),
                                   fmt(d["max_ms"], ".2f")] for p, d in decision.items()]), ""]
    lines += ["## Wall time", "", "This run (stages whose trials were reused from DIR/trials take only the time to read them):", "",
              markdown_table(["stage", "s"], [[k[:-2], fmt(v, ".1f")] for k, v in timings.items()]), ""]
    stages = settings.get("stage_times") or {}
    if stages:
        lines += ["When each plant's trials were flown (whole stages only):", "",
                  markdown_table(["plant", "wall s", "trials x policies", "workers", "machine"],
                                 [[k, fmt(v["wall_s"], ".0f"), f"{v['trials']} x {len(v['policies'])}", v["workers"], v["machine"]]
                                  for k, v in stages.items()]), ""]
    by = {}
    for f in fails:
        by.setdefault((f["plant"], f["policy"]), []).append(f)
    lines += ["## Trials that did not complete", ""]
    if not by:
        lines += ["None.", ""]
    for (plant, policy), fs in by.items():
        shown = ", ".join(f"#{f['trial']} ({fmt(100 * f['final_distance_m'] if f['final_distance_m'] is not None else None)} cm"
                          f"{', diverged' if f.get('diverged') else ''})" for f in fs[:20])
        lines.append(f"- {plant} / {LABEL[policy]}: {len(fs)} trials: {shown}{' ...' if len(fs) > 20 else ''}")
    lines += ["", *(f"![{p}]({p})" for p in plots), ""]
    return "\n".join(lines)


def terminal_text(table, checks, timings, out) -> str:
    from hil.experiments.outputs import LABEL, fmt

    lines = ["plant     policy       done%   t_goal s        final cm   final °  max °          compute s"]
    for _, r in table.iterrows():
        lines.append(f"{r['plant']:<9} {LABEL[r['policy']]:<12} {fmt(r['completed_pct'], '5.0f')}   "
                     f"{fmt(r['time_to_goal_s_mean'], '6.2f')} ± {fmt(r['time_to_goal_s_std'], '4.2f')}   "
                     f"{fmt(r['final_distance_cm_mean'], '6.2f')}    {fmt(r['final_swing_deg_mean'], '5.2f')}   "
                     f"{fmt(r['max_swing_deg_mean'], '6.2f')} ± {fmt(r['max_swing_deg_std'], '4.2f')}   {fmt(r['compute_s_mean'], '.4f')}")
    for c in checks:
        lines.append(f"[{ {True: 'ok', False: 'MISS', None: '--'}[c['ok']] }] {c['target']}: {c['measured']}")
    lines.append("wall time: " + ", ".join(f"{k[:-2]} {v:.0f} s" for k, v in timings.items()))
    lines.append(f"report: {out / 'cargo.md'}")
    return "\n".join(lines)


# --------------------------------------------------------------------------- plots


def write_plots(settings: dict, params: dict, rows: list[dict], curves) -> list[str]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out = settings["out"]
    written = []
    fig = plot_learning(settings, params, curves, plt)
    fig.savefig(out / "fig5_learning.png", dpi=110)
    plt.close(fig)
    written.append("fig5_learning.png")
    for plant in settings["plants"]:
        fig = plot_trajectories(plant, rows, plt)
        if fig is None:
            continue
        name = f"fig6_{plant}.png"
        fig.savefig(out / name, dpi=110)
        plt.close(fig)
        written.append(name)
    return written


COLORS = {"discrete": "tab:red", "hoot": "tab:orange", "manhattan": "tab:purple", "axial-sum": "tab:green",
          "convex-sum": "tab:blue"}


def plot_learning(settings, params, curves, plt):
    """Fig. 5: (a) time to learn per policy (bar: mean over seeds, ticks: each seed);
    (b) learning curve: the accumulated reward of the greedy policy (mean over the evaluation
    start states), one thin line per learning seed and their median, log of its magnitude."""
    import numpy as np

    from hil.experiments.outputs import LABEL

    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(11, 4))
    pols = list(settings["policies"])
    for i, pol in enumerate(pols):
        ps = [params[(pol, s)] for s in seeds_for(pol, settings)]
        wall = [p["learn_s"] for p in ps]
        cpu = [p.get("learn_cpu_s", math.nan) for p in ps]
        ax1.bar(i, np.mean(wall), color=COLORS[pol], alpha=0.35, label="wall" if i == 0 else None)
        ax1.plot([i - 0.2] * len(wall), wall, "k_", ms=10)
        if np.all(np.isfinite(cpu)):
            ax1.bar(i + 0.15, np.mean(cpu), width=0.3, color=COLORS[pol], alpha=0.9, label="CPU" if i == 0 else None)
    ax1.set_xticks(range(len(pols)), [LABEL[p] for p in pols], rotation=20)
    ax1.set_ylabel("time to learn (s)")
    ax1.legend(fontsize=8)
    ax1.set_yscale("log")
    ax1.set_title("(a) time to learn: wall (light; ticks: seeds) and CPU (dark)")
    for pol in pols:
        c = curves[curves["policy"] == pol]
        if c.empty:
            continue
        for _, one in c.groupby("seed"):
            ax2.plot(one["iteration"], -one["accumulated_reward"].to_numpy(), color=COLORS[pol], lw=0.5, alpha=0.35)
        # the median over the seeds still learning at each iteration (seeds stop at different iterations)
        med = c.groupby("iteration")["accumulated_reward"].median()
        ax2.plot(med.index, -med.to_numpy(), color=COLORS[pol], lw=1.6, label=f"{LABEL[pol]} (median of {c['seed'].nunique()} seeds)")
    ax2.set_yscale("log")
    ax2.set_xlabel("iteration")
    ax2.set_ylabel("−accumulated reward (log)")
    ax2.set_title(f"(b) learning curve, {settings['eval_trials']} starts x {settings['eval_steps']} steps")
    ax2.grid(alpha=0.3)
    if ax2.get_legend_handles_labels()[0]:
        ax2.legend(fontsize=8)
    else:
        ax2.text(0.5, 0.5, "no learning curve recorded (--eval-trials 0)", ha="center", transform=ax2.transAxes)
    fig.tight_layout()
    return fig


def plot_trajectories(plant: str, rows: list[dict], plt):
    """Fig. 6 for trial 0 on ``plant``: (a) quadrotor position per axis, (b) load angles, every policy."""
    import numpy as np

    from hil.experiments.outputs import LABEL

    kept = [r for r in rows if r["plant"] == plant and r["trial"] == 0 and r.get("trajectory") is not None]
    if not kept:
        return None
    fig, axes = plt.subplots(3, 2, figsize=(11, 7), sharex=True)
    for r in kept:
        tr = r["trajectory"]
        t, X = tr["t_s"], tr["X"]
        style = dict(color=COLORS[r["policy"]], lw=1.2 if r["policy"] == "convex-sum" else 0.9,
                     label=LABEL[r["policy"]] + ("" if r["completed"] else " (not completed)"))
        for k, name in enumerate("xyz"):
            axes[k, 0].plot(t, X[:, k], **style)
            axes[k, 0].set_ylabel(f"{name} (m)")
        axes[0, 1].plot(t, np.degrees(X[:, 6]), **style)
        axes[1, 1].plot(t, np.degrees(X[:, 7]), **style)
        axes[2, 1].plot(t, np.degrees(np.hypot(X[:, 6], X[:, 7])), **style)
    axes[0, 1].set_ylabel("θ (°)")
    axes[1, 1].set_ylabel("φ (°)")
    axes[2, 1].set_ylabel("‖η‖ (°)")
    for ax in axes.ravel():
        ax.grid(alpha=0.3)
    axes[2, 0].set_xlabel("time (s)")
    axes[2, 1].set_xlabel("time (s)")
    axes[0, 0].set_title("(a) quadrotor position")
    axes[0, 1].set_title("(b) load swing")
    axes[0, 0].legend(fontsize=8)
    fig.suptitle(f"cargo delivery, trial 0, {plant} plant")
    fig.tight_layout()
    return fig
