"""The cargo experiment's outputs: the tables (CSV, Parquet), ``cargo.json``, the Markdown
tables beside the paper's, ``cargo.md`` and the terminal summary.

What holds: every trial that was run is in ``trials.csv`` and counts in Table III; the
paper's numbers stand in brackets beside ours (:data:`hil.experiments.cafvi_paper.TABLE3`).
"""

from __future__ import annotations

from pathlib import Path

from hil.experiments.cafvi_paper import LABEL, TABLE3
from hil.experiments.cargo.figures import write_plots
from hil.experiments.cargo.settings import TASK, CargoSettings
from hil.experiments.cargo.stages import primary
from hil.experiments.cargo.statistics import curve_table, decision_times, failures, target_checks
from hil.experiments.outputs import (fmt, machine_note, markdown_table, mean_std, report_head, wall_time_line,
                                     wall_time_table, write_json)
from hil.experiments.statistics import SUMMARY_COLUMNS, harness_summary, summarise, trajectories_frame, trials_frame


def write_trials(out: Path, rows: list[dict]) -> None:
    """``trials.csv``: every trial's row so far (written after each stage, so an interrupted run keeps them)."""
    trials_frame(rows).to_csv(out / "trials.csv", index=False)


def write_outputs(settings: CargoSettings, params: dict, rows: list[dict], spread: list[dict], timings: dict,
                  shared: list[dict] = (), stage_times: dict | None = None) -> dict:
    """Every output file in ``settings.out``; returns the summary written to ``cargo.json``
    (plus ``harness`` and ``text``, the terminal summary)."""
    import pandas as pd

    from plant.registry import get_task

    out = settings.out
    stage_times = stage_times or {}
    task = get_task(TASK)
    write_trials(out, rows)
    table = summarise(rows) if rows else pd.DataFrame(columns=SUMMARY_COLUMNS)
    table.to_csv(out / "table3.csv", index=False)
    spread_df = pd.DataFrame(spread)
    spread_df.to_csv(out / "learning.csv", index=False)
    shared_md = ""
    shared_table = summarise(shared, keys=("theta_of", "plant", "policy")) if shared else None
    if shared:
        shared_table.to_csv(out / "table3_shared_theta.csv", index=False)
        parts = []
        for owner, sub in shared_table.groupby("theta_of", sort=False):
            theta = [round(t, 4) for t in primary(owner, settings, params)["theta"]]
            parts.append(f"Every policy flying {LABEL[owner]}'s θ {theta} on the model:\n\n"
                         + table3_markdown(sub.drop(columns="theta_of"), ("model",), settings.faults).split("\n\n", 1)[1])
        shared_md = "\n\n".join(parts)
        (out / "table3_shared_theta.md").write_text(shared_md + "\n")
    traj = trajectories_frame(rows, task.obs_names, task.cmd_names)
    if not traj.empty:
        traj.to_parquet(out / "trajectories.parquet", index=False)
    harness = harness_summary(rows)
    harness.to_csv(out / "harness.csv", index=False)
    curves = curve_table(params)
    curves.to_csv(out / "learning_curves.csv", index=False)
    plots = write_plots(settings, params, rows, curves)
    checks = target_checks(table, settings.stages, stage_times)
    table3_md = table3_markdown(table, settings.stages, settings.faults)
    learning_md = learning_markdown(spread_df)
    (out / "table3.md").write_text(table3_md + "\n")
    (out / "learning.md").write_text(learning_md + "\n")
    decision = decision_times(rows)
    summary = {
        "experiment": "cargo",
        "settings": {**settings.to_json(), "stage_times": stage_times},
        "timings_s": timings,
        "machine": machine_note(),
        "table3": table.to_dict(orient="records"),
        "learning": spread,
        "decision_ms": decision,
        "checks": checks,
        "plots": plots,
        "failures": failures(rows),
        "paper": TABLE3,
        "table3_shared_theta": shared_table.to_dict(orient="records") if shared else [],
    }
    write_json(out / "cargo.json", summary)
    summary["harness"] = harness.to_dict(orient="records")
    harness_md = harness_markdown(harness)
    (out / "harness.md").write_text(harness_md + "\n")
    text = report_markdown(settings, table3_md, learning_md, checks, timings, decision, plots, summary["failures"],
                           harness_md, shared_md, stage_times)
    (out / "cargo.md").write_text(text)
    summary["text"] = terminal_text(table, checks, timings, out, reused=set(settings.stages) - set(stage_times or {}))
    return summary


def table3_markdown(table, stages: tuple[str, ...], faults: str) -> str:
    """Table III per stage (one Markdown table each, under a bold heading), ours beside the
    paper's in brackets; ``faults`` are the realtime stage's link faults, for its heading."""
    blocks = []
    header = ["Method", "completed % (paper)", "t to goal s (paper)", "final ‖p‖ cm (paper)", "final ‖η‖ ° (paper)",
              "max ‖η‖ ° (paper)", "compute s (paper)"]
    for stage in stages:
        sub = table[table["plant"] == stage]
        if sub.empty:
            continue
        lines = []
        for _, r in sub.iterrows():
            pp = TABLE3[r["policy"]]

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
                 "realtime": f"PyBullet plant, realtime, link faults `{faults or 'none'}`"}[stage]
        blocks.append(f"**{stage}**: {title}\n\n" + markdown_table(header, lines))
    return "\n\n".join(blocks)


def learning_markdown(spread_df) -> str:
    """One row per policy and learning seed: θ, the all-negative verdict, iterations, time to
    learn and how the seed's θ flies on the model."""
    from plant.registry import get_task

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
    features = get_task(TASK).feature_names
    header = ["Policy", "seed", "θ (" + ", ".join(n.replace("|", "‖") for n in features) + ")", "all negative", "iterations",
              "learn s wall (CPU)", "completed % on model", "t to goal s", "max ‖η‖ °"]
    return markdown_table(header, rows)


def harness_markdown(harness) -> str:
    """What the harness did per stage and policy (:func:`hil.experiments.statistics.harness_summary`)."""
    if harness.empty:
        return "No lockstep or realtime trials in this run."
    return markdown_table(
        ["plant", "Method", "trials", "latency p50 µs (median)", "latency p99 µs (worst)", "deadline misses",
         "failsafe ticks (trials)", "lost messages", "runs with errors"],
        [[r["plant"], LABEL[r["policy"]], r["trials"], fmt(r["latency_p50_us_median"], ".0f"),
          fmt(r["latency_p99_us_max"], ".0f"), f"{r['deadline_misses']} of {r['decisions']}",
          f"{r['failsafe_ticks']} ({r['trials_with_failsafe']})", r["lost_messages"], r["errors"]]
         for _, r in harness.iterrows()])


def report_markdown(settings: CargoSettings, table3_md, learning_md, checks, timings, decision, plots, fails,
                    harness_md="", shared_md="", stage_times: dict | None = None) -> str:
    """``cargo.md``: the tables, the targets, what the harness did, the learning-seed spread,
    time per decision, wall times and every trial that did not complete."""
    lines = report_head("Cargo delivery: CAFVI Table III, Fig. 5 and Fig. 6 through the harness", settings.command)
    lines += [f"{settings.trials} start states 3 m from the goal (seed {settings.seed}), horizon "
              f"{settings.horizon_s:.0f} s, strict success set ‖p‖ <= 1 cm, ‖v‖ <= 2.5 cm/s, ‖η‖ <= 1°, ‖η̇‖ <= 5°/s. "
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
              wall_time_table(timings), ""]
    if stage_times:
        lines += ["When each plant's trials were flown (whole stages only):", "",
                  markdown_table(["plant", "wall s", "trials x policies", "workers", "machine"],
                                 [[k, fmt(v["wall_s"], ".0f"), f"{v['trials']} x {len(v['policies'])}", v["workers"], v["machine"]]
                                  for k, v in stage_times.items()]), ""]
    by: dict[tuple[str, str], list[dict]] = {}
    for f in fails:
        by.setdefault((f["plant"], f["policy"]), []).append(f)
    lines += ["## Trials that did not complete", ""]
    if not by:
        lines += ["None.", ""]
    for (stage, policy), fs in by.items():
        shown = ", ".join(f"#{f['trial']} ({fmt(100 * f['final_distance_m'] if f['final_distance_m'] is not None else None)} cm"
                          f"{', diverged' if f.get('diverged') else ''})" for f in fs[:20])
        lines.append(f"- {stage} / {LABEL[policy]}: {len(fs)} trials: {shown}{' ...' if len(fs) > 20 else ''}")
    lines += ["", *(f"![{p}]({p})" for p in plots), ""]
    return "\n".join(lines)


def terminal_text(table, checks, timings, out: Path, reused: set[str] = frozenset()) -> str:
    """The summary printed at the end: Table III's rows, the targets, wall times, the report's path."""
    lines = ["plant     policy       done%   t_goal s        final cm   final °  max °          compute s"]
    for _, r in table.iterrows():
        lines.append(f"{r['plant']:<9} {LABEL[r['policy']]:<12} {fmt(r['completed_pct'], '5.0f')}   "
                     f"{fmt(r['time_to_goal_s_mean'], '6.2f')} ± {fmt(r['time_to_goal_s_std'], '4.2f')}   "
                     f"{fmt(r['final_distance_cm_mean'], '6.2f')}    {fmt(r['final_swing_deg_mean'], '5.2f')}   "
                     f"{fmt(r['max_swing_deg_mean'], '6.2f')} ± {fmt(r['max_swing_deg_std'], '4.2f')}   {fmt(r['compute_s_mean'], '.4f')}")
    for c in checks:
        lines.append(f"[{ {True: 'ok', False: 'MISS', None: '--'}[c['ok']] }] {c['target']}: {c['measured']}")
    lines.append(wall_time_line(timings, reused))
    lines.append(f"report: {out / 'cargo.md'}")
    return "\n".join(lines)
