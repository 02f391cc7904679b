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
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import sys
import time
from pathlib import Path

HELP = "rendezvous (CAFVI Section IV-C, Fig. 9): Convex Sum vs HOOT vs discrete on the 16-D / 5-D task"

log = logging.getLogger(__name__)

TASK = "rendezvous"
POLICIES = ("convex-sum", "hoot", "discrete")
LEARN_POLICY = "convex-sum"
# CAFVI Section IV-C: Convex Sum finds an 8.54 s trajectory in 0.12 s of compute; HOOT
# fails (it destabilises the system and terminates after 20 s); discrete "yields similar
# results as HOOT".
PAPER = {
    "convex-sum": {"solved": True, "trajectory_s": 8.54, "compute_s": 0.12},
    "hoot": {"solved": False, "trajectory_s": 20.0, "compute_s": None},
    "discrete": {"solved": False, "trajectory_s": None, "compute_s": None},
}


def add_arguments(parser: argparse.ArgumentParser) -> None:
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
    try:
        settings = settings_from_args(args)
    except ValueError as exc:  # ExecutorUnavailable included
        print(f"hil experiment rendezvous: {exc}", file=sys.stderr)
        return 2
    say = (lambda msg: None) if args.no_progress else (lambda msg: print(msg, file=sys.stderr, flush=True))
    summary = run(settings, say=say)
    print(summary["text"])
    if args.results_page:
        from hil.experiments.results import write_page

        write_page(args.results_page, cargo_dir=args.cargo_dir, rendezvous_dir=settings["out"])
        print(f"results page: {args.results_page}")
    return 0


def settings_from_args(args) -> dict:
    from hil.experiments import executors, options, trials
    from plant.tasks import get_task

    executors.check_executor(args.executor)
    horizon = args.horizon if args.horizon is not None else get_task(TASK).horizon_s
    if not (isinstance(horizon, (int, float)) and math.isfinite(horizon) and horizon > 0):
        raise ValueError(f"--horizon={horizon!r}: expected a duration > 0 s")
    for name in ("eval_trials", "eval_steps"):
        if getattr(args, name) < 0:
            raise ValueError(f"--{name.replace('_', '-')}={getattr(args, name)!r}: expected an integer >= 0")
    return {
        "out": Path(args.out),
        "trials": options.positive_int("--trials", args.trials),
        "plants": options.parse_list("--plants", args.plants, trials.STAGES),
        "policies": options.parse_list("--policies", args.policies, POLICIES),
        "executor": args.executor,
        "workers": options.positive_int("--workers", args.workers) if args.workers is not None else executors.default_workers(),
        "faults": args.faults,
        "seed": args.seed,
        "horizon_s": float(horizon),
        "learn_seeds": options.parse_seeds("--learn-seeds", args.learn_seeds),
        "states": options.positive_int("--states", args.states),
        "window": options.positive_int("--window", args.window),
        "max_iterations": options.positive_int("--max-iterations", args.max_iterations),
        "eval_trials": args.eval_trials,
        "eval_steps": args.eval_steps,
        "eval_every": options.positive_int("--eval-every", args.eval_every),
        "fresh": args.fresh,
        "progress": not args.no_progress,
        "command": "hil experiment rendezvous " + " ".join(sys.argv[3:]) if sys.argv[1:3] == ["experiment", "rendezvous"] else None,
    }


def run(settings: dict, say=lambda msg: None) -> dict:
    from hil.experiments import executors, learning_cache, trials

    out = settings["out"]
    out.mkdir(parents=True, exist_ok=True)
    (out / "learning").mkdir(exist_ok=True)
    timings = {}
    t0 = time.perf_counter()
    jobs = [learning_cache.LearnJob(task=TASK, policy=LEARN_POLICY, seed=s, states_per_iteration=settings["states"],
                       max_iterations=settings["max_iterations"], window=settings["window"],
                eval_trials=settings["eval_trials"],
                       eval_steps=settings["eval_steps"], eval_every=settings["eval_every"],
                       progress_file=str(out / "learning" / f"{LEARN_POLICY}-seed{s}.progress"))
            for s in settings["learn_seeds"]]
    learned = executors.run_jobs(learning_cache.learn_job, jobs, executor=settings["executor"], workers=settings["workers"],
                         desc="learning", unit="seed", progress=settings["progress"],
                         status=lambda: learning_cache.read_progress({f"seed {j.seed}": j.progress_file for j in jobs}))
    for job, p in zip(jobs, learned):
        (out / "learning" / f"{LEARN_POLICY}-seed{job.seed}.json").write_text(json.dumps(p) + "\n")
        say(f"Convex Sum seed {job.seed}: {p['iterations']} iterations, {p['learn_s']:.1f} s"
            f"{' (cached)' if p.get('cached') else ''}; {p['verdict']}")
    timings["learning_s"] = time.perf_counter() - t0
    params = learned[0]

    starts = trials.start_states(TASK, settings["trials"], settings["seed"])
    rows = []
    for plant in settings["plants"]:
        t1 = time.perf_counter()
        trial_jobs = []
        for policy in settings["policies"]:
            for i, x0 in enumerate(starts):
                trial_jobs.append(trials.Trial(
                    task=TASK, stage=plant, policy=policy, theta=tuple(params["theta"]), trial=i,
                    x0=tuple(float(v) for v in x0), seed=settings["seed"] * 1000 + i, horizon_s=settings["horizon_s"],
                    keep=True, run_dir=str(out / "runs" / plant / policy / f"trial-{i:03d}") if plant != "model" else None,
                    faults=settings["faults"] if plant == "realtime" else "",
                    params={k: v for k, v in params.items() if k != "history"} if plant != "model" else None,
                    store=str(out / "trials"),
                ))
        # the slow policies first, so the fast ones fill in around them
        order = sorted(range(len(trial_jobs)), key=lambda k: trial_jobs[k].policy == "convex-sum")
        say(f"{plant}: {len(trial_jobs)} trajectories; discrete and HOOT take minutes each (13^5 and 3 x 11^5 inputs per decision)")
        flown, reused = trials.run_trials([trial_jobs[k] for k in order], reuse=not settings["fresh"], executor=settings["executor"],
                                     workers=settings["workers"], desc=f"{plant} trajectories", unit="trajectory",
                                     progress=settings["progress"])
        if reused:
            say(f"  {reused} trajectories were already flown into {out / 'trials'} and are reused (--fresh flies them again)")
        back = [None] * len(flown)
        for k, r in zip(order, flown):
            back[k] = r
        rows += back
        timings[f"{plant}_s"] = time.perf_counter() - t1
    return write_outputs(settings, learned, rows, timings)


def write_outputs(settings: dict, learned: list[dict], rows: list[dict], timings: dict) -> dict:
    import pandas as pd

    from hil.experiments import outputs, statistics
    from plant.tasks import get_task

    out = settings["out"]
    task = get_task(TASK)
    statistics.trials_frame(rows).to_csv(out / "trials.csv", index=False)
    table = statistics.summarise(rows)
    table.to_csv(out / "table.csv", index=False)
    learning = pd.DataFrame([{
        "policy": LEARN_POLICY, "seed": s, **{f"theta_{i}": t for i, t in enumerate(p["theta"])},
        "all_negative": all(t < 0 for t in p["theta"]), "stable": p["stable"], "converged": p["converged"],
        "iterations": p["iterations"], "learn_s": p["learn_s"], "cached": bool(p.get("cached")), "verdict": p["verdict"],
    } for s, p in zip(settings["learn_seeds"], learned)])
    learning.to_csv(out / "learning.csv", index=False)
    traj = statistics.trajectories_frame(rows, task.obs_names, task.cmd_names)
    if not traj.empty:
        traj.to_parquet(out / "trajectories.parquet", index=False)
    plots = write_plots(settings, rows)
    md_table = table_markdown(table, settings)
    (out / "table.md").write_text(md_table + "\n")
    summary = {
        "experiment": "rendezvous",
        "settings": {k: (list(v) if isinstance(v, tuple) else str(v) if isinstance(v, Path) else v) for k, v in settings.items()},
        "timings_s": timings,
        "machine": outputs.machine_note(),
        "table": table.to_dict(orient="records"),
        "trials": [{k: v for k, v in r.items() if k != "trajectory"} for r in rows],
        "learning": learning.to_dict(orient="records"),
        "plots": plots,
        "paper": PAPER,
    }
    outputs.write_json(out / "rendezvous.json", summary)
    (out / "rendezvous.md").write_text(report_markdown(settings, md_table, learning, timings, plots, rows))
    summary["text"] = terminal_text(table, timings, out)
    return summary


def table_markdown(table, settings: dict) -> str:
    from hil.experiments.cafvi_paper import LABEL
    from hil.experiments.outputs import markdown_table, mean_std

    header = ["plant", "Method", "solved", "trajectory time s", "compute s wall", "compute s CPU", "final distance cm",
              "max ‖η‖ °", "paper"]
    lines = []
    for _, r in table.iterrows():
        pp = PAPER[r["policy"]]
        paper = (f"solved, {pp['trajectory_s']} s, compute {pp['compute_s']} s" if pp["solved"]
                 else "fails" + (f" (terminates after {pp['trajectory_s']:.0f} s)" if pp["trajectory_s"] else ""))
        lines.append([r["plant"], LABEL[r["policy"]], f"{r['completed']} of {r['trials']}",
                      mean_std(r["time_to_goal_s_mean"], r["time_to_goal_s_std"]),
                      mean_std(r["compute_s_mean"], r["compute_s_std"], ".3f"),
                      mean_std(r.get("compute_cpu_s_mean"), r.get("compute_cpu_s_std"), ".3f"),
                      mean_std(r["final_distance_cm_mean"], r["final_distance_cm_std"]),
                      mean_std(r["max_swing_deg_mean"], r["max_swing_deg_std"]), paper])
    return markdown_table(header, lines)


def report_markdown(settings, md_table, learning, timings, plots, rows) -> str:
    from hil.experiments.cafvi_paper import LABEL
    from hil.experiments.outputs import fmt, machine_note, markdown_table

    lines = ["# Rendezvous: CAFVI Section IV-C and Fig. 9 through the harness", ""]
    if settings.get("command"):
        lines += [f"Command: `{settings['command']}`", ""]
    lines += [f"Measured on {machine_note()}.", "",
              f"θ learned with Convex Sum (seed {settings['learn_seeds'][0]}) and flown by every policy; "
              f"{settings['trials']} start state(s) (seed {settings['seed']}), horizon {settings['horizon_s']:.0f} s. "
              "Solved: the quadrotor's load reached the hand-over point above the ground robot inside the cargo "
              "task's strict success set (‖Δ‖ <= 1 cm, both robots <= 2.5 cm/s, ‖η‖ <= 1°, ‖η̇‖ <= 5°/s). "
              "Trajectory time is over the solved trials.", "", md_table, "", "## Learning", "",
              markdown_table(["seed", "θ", "all negative", "iterations", "learn s", "verdict"],
                             [[r["seed"], "[" + ", ".join(f"{r[c]:.4g}" for c in learning.columns if c.startswith("theta_")) + "]",
                               "yes" if r["all_negative"] else "**NO**", r["iterations"], fmt(r["learn_s"], ".1f"),
                               r["verdict"]] for _, r in learning.iterrows()]), "",
              "## Every trajectory", "",
              markdown_table(["plant", "Method", "trial", "solved", "time s", "duration s", "compute s wall",
                              "compute s CPU", "decision ms (mean wall)",
                              "final distance cm", "max ‖η‖ °", "accumulated reward"],
                             [[r["plant"], LABEL[r["policy"]], r["trial"], "yes" if r["completed"] else "**no**",
                               fmt(r["time_to_goal_s"]), fmt(r["duration_s"]), fmt(r["compute_s"], ".3f"),
                               fmt(r.get("compute_cpu_s"), ".3f"),
                               fmt(r.get("decision_mean_ms"), ".2f"), fmt(100 * r["final_distance_m"]),
                               fmt(r["max_swing_deg"]), fmt(r["accumulated_reward"], ".1f")] for r in rows]), "",
              "## Wall time", "", markdown_table(["stage", "s"], [[k[:-2], fmt(v, ".1f")] for k, v in timings.items()]), "",
              *(f"![{p}]({p})" for p in plots), ""]
    return "\n".join(lines)


def terminal_text(table, timings, out) -> str:
    from hil.experiments.cafvi_paper import LABEL
    from hil.experiments.outputs import fmt

    lines = ["plant     policy       solved   t s            compute s   max °"]
    for _, r in table.iterrows():
        lines.append(f"{r['plant']:<9} {LABEL[r['policy']]:<12} {r['completed']:>2} of {r['trials']:<3} "
                     f"{fmt(r['time_to_goal_s_mean'], '6.2f')} ± {fmt(r['time_to_goal_s_std'], '4.2f')}   "
                     f"{fmt(r['compute_s_mean'], '8.3f')}   {fmt(r['max_swing_deg_mean'], '5.2f')}")
    lines.append("wall time: " + ", ".join(f"{k[:-2]} {v:.0f} s" for k, v in timings.items()))
    lines.append(f"report: {out / 'rendezvous.md'}")
    return "\n".join(lines)


STYLE = {"convex-sum": "-", "hoot": "--", "discrete": ":"}


def write_plots(settings: dict, rows: list[dict]) -> list[str]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    written = []
    for plant in settings["plants"]:
        kept = [r for r in rows if r["plant"] == plant and r["trial"] == 0 and r.get("trajectory") is not None]
        if not kept:
            continue
        fig = plot_fig9(kept, plant, plt)
        name = f"fig9_{plant}.png"
        fig.savefig(settings["out"] / name, dpi=110)
        plt.close(fig)
        written.append(name)
    return written


def plot_fig9(kept: list[dict], plant: str, plt):
    """Fig. 9 for trial 0: (a) the robots' positions in the plane (purple: the quadrotor's
    load, x its start; green: the ground robot's hand-over point, o where it ends; line
    style: policy) and their heights, (b) load swing, (c) accumulated reward."""
    import numpy as np

    from hil.experiments.cafvi_paper import LABEL
    from plant.models import load_position

    fig, (ax1, ax1z, ax2, ax3) = plt.subplots(1, 4, figsize=(18, 4.2))
    for r in kept:
        tr = r["trajectory"]
        t, X = tr["t_s"], tr["X"]
        ok = np.all(np.isfinite(X), axis=1)
        t, X, reward = t[ok], X[ok], tr["reward"][ok]
        ls = STYLE[r["policy"]]
        tag = LABEL[r["policy"]] + ("" if r["completed"] else " (not solved)")
        load = load_position(X)
        ax1.plot(load[:, 0], load[:, 1], ls, color="tab:purple", label=f"{tag}: aerial (load)")
        ax1.plot(X[:, 10], X[:, 11], ls, color="tab:green", label=f"{tag}: ground")
        ax1.plot(X[-1, 10], X[-1, 11], "o", color="tab:green", ms=4)
        ax1.plot(load[0, 0], load[0, 1], "x", color="tab:purple", ms=6)
        ax1z.plot(t, load[:, 2], ls, color="tab:purple", label=f"{tag}: load height")
        ax1z.plot(t, X[:, 12], ls, color="tab:green", label=f"{tag}: hand-over point")
        ax2.plot(t, np.degrees(np.hypot(X[:, 6], X[:, 7])), ls, color="k", label=tag)
        ax3.plot(t, np.cumsum(reward), ls, color="k", label=tag)
    ax1.set_xlabel("x (m)")
    ax1.set_ylabel("y (m)")
    ax1.set_title("(a) positions")
    ax1.axis("equal")
    ax1.legend(fontsize=7)
    ax1z.set_xlabel("time (s)")
    ax1z.set_ylabel("z (m)")
    ax1z.set_title("(a) heights")
    ax1z.legend(fontsize=7)
    ax2.set_xlabel("time (s)")
    ax2.set_ylabel("‖η‖ (°)")
    ax2.set_title("(b) load swing")
    ax2.legend(fontsize=7)
    ax3.set_xlabel("time (s)")
    ax3.set_ylabel("accumulated reward")
    ax3.set_title("(c) accumulated reward")
    ax3.legend(fontsize=7)
    for ax in (ax1, ax1z, ax2, ax3):
        ax.grid(alpha=0.3)
    fig.suptitle(f"rendezvous, trial 0, {plant} plant")
    fig.tight_layout()
    return fig
