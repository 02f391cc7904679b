"""The rendezvous experiment's two stages: Convex Sum learns θ on the generative model, then
every policy flies that θ from the same start states on each stage."""

from __future__ import annotations

import json

from hil.experiments.executors import run_jobs
from hil.experiments.learning_cache import learn_job, read_progress
from hil.experiments.rendezvous.settings import LEARN_POLICY, TASK, RendezvousSettings
from hil.experiments.trials import Trial, run_trials


def learn(settings: RendezvousSettings, say) -> list[dict]:
    """θ of every learning seed (learned or read from the cache), in seed order; each also
    written to ``out/learning/``."""
    folder = settings.out / "learning"
    folder.mkdir(exist_ok=True)
    jobs = [settings.learning.job(TASK, LEARN_POLICY, s, progress_file=str(folder / f"{LEARN_POLICY}-seed{s}.progress"))
            for s in settings.learn_seeds]
    learned = run_jobs(learn_job, jobs, executor=settings.executor, workers=settings.workers,
                       desc="learning", unit="seed", progress=settings.progress,
                       status=lambda: read_progress({f"seed {j.seed}": j.progress_file for j in jobs}))
    for job, p in zip(jobs, learned):
        (folder / f"{LEARN_POLICY}-seed{job.seed}.json").write_text(json.dumps(p) + "\n")
        say(f"Convex Sum seed {job.seed}: {p['iterations']} iterations, {p['learn_s']:.1f} s"
            f"{' (cached: ' + p.get('cache_file', 'the cache') + ')' if p.get('cached') else ''}; {p['verdict']}")
    return learned


def fly(stage: str, settings: RendezvousSettings, params: dict, starts, say) -> list[dict]:
    """Every policy's trajectories with ``params``' θ on ``stage``, in policy then start order
    (each kept; the slow grid policies are started first so the fast ones fill in around them)."""
    jobs = []
    for policy in settings.policies:
        for i, x0 in enumerate(starts):
            two_process = stage != "model"
            jobs.append(Trial(
                task=TASK, stage=stage, policy=policy, theta=tuple(params["theta"]), trial=i,
                x0=tuple(float(v) for v in x0), seed=settings.seed * 1000 + i, horizon_s=settings.horizon_s,
                keep=True, run_dir=str(settings.out / "runs" / stage / policy / f"trial-{i:03d}") if two_process else None,
                faults=settings.faults if stage == "realtime" else "",
                params={k: v for k, v in params.items() if k != "history"} if two_process else None,
                store=str(settings.out / "trials"), controller_at=settings.controller_at, key_file=settings.key_file,
            ))
    order = sorted(range(len(jobs)), key=lambda k: jobs[k].policy == "convex-sum")
    say(f"{stage}: {len(jobs)} trajectories; discrete and HOOT take minutes each (13^5 and 3 x 11^5 inputs per decision)")
    flown, reused = run_trials([jobs[k] for k in order], reuse=not settings.fresh, executor=settings.executor,
                               workers=settings.workers, desc=f"{stage} trajectories", unit="trajectory",
                               progress=settings.progress)
    if reused:
        say(f"  {reused} trajectories were already flown into {settings.out / 'trials'} and are reused (--fresh flies them again)")
    back: list[dict] = [None] * len(flown)  # type: ignore[list-item]
    for k, r in zip(order, flown):
        back[k] = r
    return back
