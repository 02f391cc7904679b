"""The cargo experiment's stages: learning θ for every policy and learning seed, the Table III
trials on each stage, the learning-seed spread on the model and every policy with a shared θ.

Each function returns plain rows (dicts, :func:`hil.experiments.trials.run_trial`'s) and reads
back the trials a run has already flown into ``out/trials`` unless ``--fresh`` names their set.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from hil.experiments.cafvi_paper import LABEL
from hil.experiments.cargo.settings import TASK, CargoSettings
from hil.experiments.executors import run_jobs
from hil.experiments.learning_cache import learn_job, learned_path, read_progress, reuse_learned
from hil.experiments.trials import Trial, run_trials, start_states


def learn_all(settings: CargoSettings, say) -> dict[tuple[str, int], dict]:
    """θ for every policy and learning seed, keyed ``(policy, seed)``: learned, read from the
    cache, or reused from ``--params-from``; each also written to ``out/learning/``."""
    learn_dir = settings.out / "learning"
    learn_dir.mkdir(parents=True, exist_ok=True)
    jobs = [settings.learning.job(TASK, policy, seed, progress_file=str(learn_dir / f"{policy}-seed{seed}.progress"))
            for policy in settings.policies for seed in settings.seeds_for(policy)]
    reused = {}
    if settings.params_from:
        for j in jobs:
            p = reuse_learned(settings.params_from, j)
            if p is not None:
                reused[(j.policy, j.seed)] = p
        say(f"reusing θ of {len(reused)} (policy, seed) pairs from {settings.params_from}")
    jobs_left = [j for j in jobs if (j.policy, j.seed) not in reused]
    todo = [j for j in jobs_left if not learned_path(j).exists()]
    if todo:
        say(f"learning {len(todo)} of {len(jobs)} (policy, seed) pairs with CAFVI (the rest are cached); "
            "discrete and HOOT take tens of minutes each here")
    names = {f"{j.policy}/{j.seed}": j.progress_file for j in jobs_left}
    learned = run_jobs(learn_job, jobs_left, executor=settings.executor, workers=settings.workers,
                       desc="learning", unit="policy", progress=settings.progress, status=lambda: read_progress(names))
    by_key = dict(reused)
    by_key.update({(j.policy, j.seed): p for j, p in zip(jobs_left, learned)})
    params = {}
    for job in jobs:
        p = params[(job.policy, job.seed)] = by_key[(job.policy, job.seed)]
        (learn_dir / f"{job.policy}-seed{job.seed}.json").write_text(json.dumps(p) + "\n")
        say(f"  {LABEL[job.policy]} seed {job.seed}: {p['iterations']} iterations, {p['learn_s']:.1f} s"
            f"{' (cached: ' + p.get('cache_file', 'the cache') + ')' if p.get('cached') else ''}{' (reused from ' + p['reused_from'] + ')' if p.get('reused_from') else ''}"
            f"; {p['verdict'].split(' Learning')[0]}")
    return params


def primary(policy: str, settings: CargoSettings, params: dict) -> dict:
    """The parameters the trials fly: the first learning seed's."""
    return params[(policy, settings.seeds_for(policy)[0])]


def trial_seed(seed: int, i: int) -> int:
    """The link-fault seed of trial ``i``: the same for every stage and policy, different per trial."""
    return int(np.random.SeedSequence([seed, i]).generate_state(1)[0] & 0x7FFFFFFF)


def fly(stage: str, settings: CargoSettings, params: dict, starts, say) -> tuple[list[dict], int]:
    """The Table III trials of every policy on ``stage``; returns their rows and how many were reused."""
    jobs = []
    for policy in settings.policies:
        p = primary(policy, settings, params)
        for i, x0 in enumerate(starts):
            two_process = stage != "model"
            jobs.append(Trial(
                task=TASK, stage=stage, policy=policy, theta=tuple(p["theta"]), trial=i,
                x0=tuple(float(v) for v in x0), seed=trial_seed(settings.seed, i), horizon_s=settings.horizon_s,
                keep=i < settings.keep,
                run_dir=str(settings.out / "runs" / stage / policy / f"trial-{i:03d}") if two_process else None,
                faults={"realtime": settings.faults, "lockstep": settings.lockstep_faults}.get(stage, ""),
                params=_flight_params(p) if two_process else None, store=str(settings.out / "trials"),
                controller_at=settings.controller_at, key_file=settings.key_file,
            ))
    workers = settings.stage_workers(stage)
    say(f"{stage}: {len(jobs)} trials ({len(settings.policies)} policies x {len(starts)} start states) "
        f"on {settings.executor} with {workers} worker(s)")
    rows, reused = run_trials(jobs, reuse=stage not in settings.fresh, executor=settings.executor, workers=workers,
                              desc=f"{stage} trials", unit="trial", progress=settings.progress)
    if reused:
        say(f"  {reused} of {len(jobs)} {stage} trials were already flown in {settings.out / 'trials'} and are reused"
            " (--fresh flies them again)")
    return rows, reused


def _flight_params(p: dict) -> dict:
    """What a run's params.json needs (θ and its provenance), without the learning history."""
    return {k: v for k, v in p.items() if k not in ("history",)}


def shared_theta_trials(owner: str, settings: CargoSettings, params: dict, starts, say, rows: list[dict]) -> list[dict]:
    """Every policy flying one θ (the first learning seed of ``owner``, one of
    ``--shared-theta``) on the model, from the same start states: the action selectors
    compared with learning taken out. Each row says whose θ it flew (``theta_of``).
    ``owner`` flying its own θ is its Table III model trials: taken from ``rows`` when
    this run has them, not flown twice."""
    p = primary(owner, settings, params)
    own = [r for r in rows if r["plant"] == "model" and r["policy"] == owner]
    flying = [policy for policy in settings.policies if policy != owner or len(own) != len(starts)]
    jobs = [Trial(task=TASK, stage="model", policy=policy, theta=tuple(p["theta"]), trial=i,
                  x0=tuple(float(v) for v in x0), seed=trial_seed(settings.seed, i), horizon_s=settings.horizon_s,
                  store=str(settings.out / "trials" / "shared"))
            for policy in flying for i, x0 in enumerate(starts)]
    say(f"shared θ: {len(jobs)} model trials, every policy flying {LABEL[owner]}'s θ")
    flown, _ = run_trials(jobs, reuse="shared" not in settings.fresh, executor=settings.executor,
                          workers=settings.workers, desc="shared-θ trials", unit="trial", progress=settings.progress)
    by_policy: dict[str, list[dict]] = {policy: [] for policy in settings.policies}
    for r in (flown if owner in flying else flown + own):
        by_policy[r["policy"]].append(r)
    return [{k: v for k, v in dict(r, theta_of=owner).items() if k != "trajectory"}
            for policy in settings.policies for r in by_policy[policy]]


def seed_spread(settings: CargoSettings, params: dict, rows: list[dict], say) -> list[dict]:
    """Per policy and learning seed: θ, verdict, learning time, and completion on the model
    (``seed_trials`` trials; the first seed's are its Table III model trials when this run has them)."""
    n = settings.seed_trials
    starts = start_states(TASK, n, settings.seed)

    def from_table3(k: int) -> bool:
        return "model" in settings.stages and k == 0 and n <= settings.trials

    jobs = [Trial(task=TASK, stage="model", policy=policy, theta=tuple(params[(policy, seed)]["theta"]), trial=i,
                  x0=tuple(float(v) for v in x0), seed=seed, horizon_s=settings.horizon_s,
                  store=str(settings.out / "trials" / "seeds"))
            for policy in settings.policies for k, seed in enumerate(settings.seeds_for(policy)) if not from_table3(k)
            for i, x0 in enumerate(starts)]
    flown = []
    if jobs:
        say(f"learning-seed spread: {len(jobs)} model trials with the other seeds' θ")
        flown, _ = run_trials(jobs, reuse="seeds" not in settings.fresh, executor=settings.executor,
                              workers=settings.workers, desc="seed trials", unit="trial", progress=settings.progress)
    out = []
    for policy in settings.policies:
        for k, seed in enumerate(settings.seeds_for(policy)):
            p = params[(policy, seed)]
            if from_table3(k):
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


def read_stage_times(out: Path) -> dict:
    """``out/stage_times.json``: when each stage's trials were last flown whole (empty if none)."""
    try:
        return json.loads((out / "stage_times.json").read_text())
    except (OSError, ValueError):
        return {}
