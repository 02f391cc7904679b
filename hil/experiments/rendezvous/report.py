"""The rendezvous experiment's outputs: ``trials.csv``, ``table.csv`` / ``table.md`` beside the
paper's outcomes (:data:`hil.experiments.cafvi_paper.RENDEZVOUS`), ``learning.csv``,
``trajectories.parquet``, ``rendezvous.json``, ``rendezvous.md`` and the terminal summary."""

from __future__ import annotations

from pathlib import Path

from hil.experiments.cafvi_paper import LABEL, RENDEZVOUS
from hil.experiments.outputs import (fmt, machine_note, markdown_table, mean_std, report_head, wall_time_line,
                                     wall_time_table, write_json)
from hil.experiments.rendezvous.figures import write_plots
from hil.experiments.rendezvous.settings import LEARN_POLICY, TASK, RendezvousSettings
from hil.experiments.statistics import summarise, trajectories_frame, trials_frame


def write_outputs(settings: RendezvousSettings, learned: list[dict], rows: list[dict], timings: dict) -> dict:
    """Every output file in ``settings.out``; returns the summary written to ``rendezvous.json``
    (plus ``text``, the terminal summary)."""
    import pandas as pd

    from plant.registry import get_task

    out = settings.out
    task = get_task(TASK)
    trials_frame(rows).to_csv(out / "trials.csv", index=False)
    table = summarise(rows)
    table.to_csv(out / "table.csv", index=False)
    learning = pd.DataFrame([{
        "policy": LEARN_POLICY, "seed": s, **{f"theta_{i}": t for i, t in enumerate(p["theta"])},
        "all_negative": all(t < 0 for t in p["theta"]), "stable": p["stable"], "converged": p["converged"],
        "iterations": p["iterations"], "learn_s": p["learn_s"], "cached": bool(p.get("cached")), "verdict": p["verdict"],
    } for s, p in zip(settings.learn_seeds, learned)])
    learning.to_csv(out / "learning.csv", index=False)
    traj = trajectories_frame(rows, task.obs_names, task.cmd_names)
    if not traj.empty:
        traj.to_parquet(out / "trajectories.parquet", index=False)
    plots = write_plots(settings, rows)
    md_table = table_markdown(table)
    (out / "table.md").write_text(md_table + "\n")
    summary = {
        "experiment": "rendezvous",
        "settings": settings.to_json(),
        "timings_s": timings,
        "machine": machine_note(),
        "table": table.to_dict(orient="records"),
        "trials": [{k: v for k, v in r.items() if k != "trajectory"} for r in rows],
        "learning": learning.to_dict(orient="records"),
        "plots": plots,
        "paper": RENDEZVOUS,
    }
    write_json(out / "rendezvous.json", summary)
    (out / "rendezvous.md").write_text(report_markdown(settings, md_table, learning, timings, plots, rows))
    summary["text"] = terminal_text(table, timings, out)
    return summary


def table_markdown(table) -> str:
    """One row per stage and policy: solved trials, trajectory and compute time, beside the paper's outcome."""
    header = ["plant", "Method", "solved", "trajectory time s", "compute s wall", "compute s CPU", "final distance cm",
              "max ‖η‖ °", "paper"]
    lines = []
    for _, r in table.iterrows():
        pp = RENDEZVOUS[r["policy"]]
        paper = (f"solved, {pp['trajectory_s']} s, compute {pp['compute_s']} s" if pp["solved"]
                 else "fails" + (f" (terminates after {pp['trajectory_s']:.0f} s)" if pp["trajectory_s"] else ""))
        lines.append([r["plant"], LABEL[r["policy"]], f"{r['completed']} of {r['trials']}",
                      mean_std(r["time_to_goal_s_mean"], r["time_to_goal_s_std"]),
                      mean_std(r["compute_s_mean"], r["compute_s_std"], ".3f"),
                      mean_std(r.get("compute_cpu_s_mean"), r.get("compute_cpu_s_std"), ".3f"),
                      mean_std(r["final_distance_cm_mean"], r["final_distance_cm_std"]),
                      mean_std(r["max_swing_deg_mean"], r["max_swing_deg_std"]), paper])
    return markdown_table(header, lines)


def report_markdown(settings: RendezvousSettings, md_table: str, learning, timings: dict, plots: list[str],
                    rows: list[dict]) -> str:
    """``rendezvous.md``: the table, the learning seeds, every trajectory, wall times and the figures."""
    lines = report_head("Rendezvous: CAFVI Section IV-C and Fig. 9 through the harness", settings.command)
    lines += [f"θ learned with Convex Sum (seed {settings.learn_seeds[0]}) and flown by every policy; "
              f"{settings.trials} start state(s) (seed {settings.seed}), horizon {settings.horizon_s:.0f} s. "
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
              "## Wall time", "", wall_time_table(timings), "",
              *(f"![{p}]({p})" for p in plots), ""]
    return "\n".join(lines)


def terminal_text(table, timings: dict, out: Path) -> str:
    """The summary printed at the end: one line per stage and policy, wall times, the report's path."""
    lines = ["plant     policy       solved   t s            compute s   max °"]
    for _, r in table.iterrows():
        lines.append(f"{r['plant']:<9} {LABEL[r['policy']]:<12} {r['completed']:>2} of {r['trials']:<3} "
                     f"{fmt(r['time_to_goal_s_mean'], '6.2f')} ± {fmt(r['time_to_goal_s_std'], '4.2f')}   "
                     f"{fmt(r['compute_s_mean'], '8.3f')}   {fmt(r['max_swing_deg_mean'], '5.2f')}")
    lines.append(wall_time_line(timings))
    lines.append(f"report: {out / 'rendezvous.md'}")
    return "\n".join(lines)
