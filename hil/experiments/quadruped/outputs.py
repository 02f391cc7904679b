"""The experiment's tables (CSV) and its Markdown page."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pandas as pd

from controller.lmdp_quadruped import STATE_NAMES
from hil.experiments.quadruped.statistics import MEASURES, _iv as _ci
from hil.learn_lmdp.settings import POLICIES, ExperimentConfig

def write_tables(cfg: ExperimentConfig, results: list[dict], out: Path) -> list[str]:
    names = cfg.spec.action_names
    tables = {
        "primitive_curves.csv": [r for res in results for r in res["primitive_curves"]],
        "primitive_final_positions.csv": [r for res in results for r in res["primitive_positions"]],
        "learning_curves.csv": [r for res in results for r in res["episodes"]],
        "final_positions.csv": [r for res in results for r in res["final_positions"]],
        "value_search.csv": [r for res in results for r in res["value_search"]],
    }
    for name, rows in tables.items():
        pd.DataFrame(rows).to_csv(out / name, index=False)
    runs = pd.DataFrame([{
        "run": r["run"], "primitive_learning_s": r["primitive_learning_s"], **{f"value_w{i + 1}": w for i, w in enumerate(r["value_weights"])},
        "A_condition": r["A_condition"], "B_condition": r["B_condition"], "episodes": r["episode_count"],
        "episode_wall_s": r["episode_wall_s"],
        **{f"B_{STATE_NAMES[i]}_{names[j]}": r["B"][i][j] for i in range(3) for j in range(len(names))},
    } for r in results])
    runs.to_csv(out / "runs.csv", index=False)
    (out / "params_run0.json").write_text(json.dumps(results[0]["params"]) + "\n")
    return list(tables) + ["runs.csv", "params_run0.json"]


def _pm(d: dict, unit: str = " m") -> str:
    return f"{d['mean']:.3f} ± {d['std']:.3f}{unit}"


def _diff(d: dict) -> str:
    se = d.get("se", math.nan)
    return f"{d['mean']:+.3f} m (SE {se:.3f})" if math.isfinite(se) else f"{d['mean']:+.3f} m"


def _verdict(v) -> str:
    return "undecided" if v is None else ("**holds**" if v else "**does not hold**")


def _count(n) -> str:
    return "never" if n is None else str(n)


def write_markdown(cfg: ExperimentConfig, summary: dict, out: Path, command: str, elapsed_s: float) -> None:
    P = summary["policies"]
    k = cfg.final_episodes
    lines = [
        "# LMDP on the quadruped: primitives and composite policies",
        "",
        f"Reproduce: `{command}` ({elapsed_s:.0f} s wall on a shared 2-core machine; {summary['episodes_total']} "
        f"episodes, {summary['episode_wall_s_mean']:.2f} s each). Mode: {summary['mode']}.",
        "",
        f"{summary['runs']} runs; primitives learned from {cfg.passive_episodes} passive episodes (CPG + exploration noise "
        f"σ/√h = {cfg.noise_std} on the {cfg.spec.action} action per LMDP step of {cfg.spec.h_s:g} s); composite task "
        f"w = {tuple(cfg.weights)} (eq. 14), target ({summary['composite_target_m'][0]:.2f}, "
        f"{summary['composite_target_m'][1]:.2f}) m, exp(-g') there = {summary['composite_peak_exp_minus_g']:.3f}; "
        f"{cfg.composite_episodes} episodes per policy; q = {cfg.q_per_s}/s, terminal width {cfg.terminal_width_m} m.",
        "",
        "Three measures per composite-task episode: the **task cost** the LMDP minimises, the paper's measure "
        "(Σ q·dt + Σ ‖a‖²/(2(σ/√h)²)·dt/h + g'(p_end), g' of eq. 14, the policy's action a clipped to ±a_max as "
        "applied; dimensionless), its terminal part **g'** alone (what the composite task asks of the end point), "
        "and ours, the **distance** of the end point to the composite target. Intervals (in brackets): 95 % over runs, Student-t for means of per-run "
        "values and paired per-run differences, the percentile interval of a bootstrap over runs "
        f"({cfg.bootstrap_samples} resamples, a run's episodes of all policies together) for episode counts and "
        "energy distances.",
        "",
        "## The paper's claims, judged",
        "",
        "| claim | measure | verdict | numbers |",
        "|---|---|---|---|",
    ]
    for c in summary["claims"]:
        lines.append(f"| {c['claim']} | {c.get('measure_label', c['measure'])} | {_verdict(c['verdict'])} | {c['why']} |")
    lines += ["", "\"Undecided\": the interval does not decide it.", ""]
    for col, (label, unit) in MEASURES.items():
        L = summary["learning"][col]
        lines += [
            f"## Composite task by {label} (Fig. 8)",
            "",
            f"| policy | first {k} episodes | last {k} episodes | improvement [interval] | "
            "episodes before the from-scratch final level [interval] | mean policy abs(a) | base fallback |",
            "|---|---|---|---|---|---|---|",
        ]
        for name in POLICIES:
            p = P[name][col]
            lines.append(
                f"| {P[name]['label']} | {_pm(p['initial'], unit)} | {_pm(p['final'], unit)} | "
                f"{p['improvement']['mean']:+.3f}{unit} {_ci(p['improvement']['ci'])} | "
                f"{_count(p['episodes_to_level'])} {_ci(p['episodes_to_level_ci'], '{:.0f}')} | "
                f"{P[name]['mean_abs_policy_a']:.3f} | {100 * P[name]['fallback_share']:.0f} % |")
        fd = L["final_differences"]
        lines += [
            "",
            f"From-scratch final level: {L['scratch_final_level']:.3f}{unit} (mean over runs of the last {k} episodes). "
            f"\"Episodes before\": the episodes flown before the mean over runs of the next {k} is at or below it "
            "(0: from the first episode on; it cannot exceed "
            f"{cfg.composite_episodes - k} for the from-scratch policy). From scratch minus composite + learning: "
            f"{'n/a (composite + learning never got there)' if L['scratch_minus_composite_learning_episodes'] is None else L['scratch_minus_composite_learning_episodes']} episodes "
            f"{_ci(L['scratch_minus_composite_learning_ci'], '{:.0f}')}.",
            "",
            "Final differences (paired per run): " + "; ".join(
                f"{name}: {d['mean']:+.3f}{unit} {_ci(d['ci'])}" for name, d in fd.items()) + ".",
            "",
        ]
    F = summary["final_positions"]
    lines += [
        "## Final positions against the from-scratch optimum u*_z (Fig. 9)",
        "",
        f"Last {k} episodes of every run; u*_z's mean final position "
        f"({F['scratch_mean_position_m'][0]:.3f}, {F['scratch_mean_position_m'][1]:.3f}) m. Energy distance "
        "2E‖X−Y‖ − E‖X−X'‖ − E‖Y−Y'‖ (unbiased form: 0 for equal distributions, may come out slightly negative), "
        "permutation p-value from 999 label swaps within the paired episodes (same start and noise).",
        "",
        "| policy | mean final position | energy distance to u*_z [interval] | p (same distribution) | "
        "distance between mean positions [interval] |",
        "|---|---|---|---|---|",
    ]
    for name in POLICIES:
        if name == "scratch":
            continue
        f = F[name]
        lines.append(f"| {f['label']} | ({f['mean_position_m'][0]:.3f}, {f['mean_position_m'][1]:.3f}) m | "
                     f"{f['energy_distance_m']:.4f} m {_ci(f['energy_distance_ci'], '{:.4f}')} | {f['p_permutation']:.3f} | "
                     f"{f['mean_shift_m']:.3f} m {_ci(f['mean_shift_ci'], '{:.3f}')} |")
    chosen = summary["value_weights_chosen"]
    H = summary["heldout_error"]
    lines += [
        "",
        "## Value-weighted weights (eq. 18)",
        "",
        f"Exhaustive search per run over the grid w_1 ∈ {list(cfg.value_grid[0])}, w_2 ∈ {list(cfg.value_grid[1])}, "
        f"w_3 ∈ {list(cfg.value_grid[2])} ({summary['value_candidates']} weight vectors, all zero excluded), each flown "
        f"{cfg.value_search_episodes} episodes from the same starts with the same noise; the lowest mean task cost wins "
        f"(scores: `value_search.csv`). Chosen: {', '.join(str(tuple(w)) for w in chosen)}.",
        "",
        "## Desirability fits",
        "",
        f"Basis: {int(np.prod(cfg.basis_n))} unnormalised Gaussians (Sec. IV-A) on the grid {list(cfg.basis_n)} over "
        f"s = [p_x, p_y, ψ̂] in [{list(cfg.basis_lo)}, {list(cfg.basis_hi)}], diagonal precision 1/spacing², ridge "
        f"{cfg.ridge}. Held-out error ({H['folds']}-fold cross-validation over each run's passive episodes): the "
        "fraction of the variance of the Monte-Carlo desirability exp(-Σq·dt)·exp(-g(s_N)) at every decision state "
        "that the fit leaves unexplained; the regression column fits the same bases directly to those targets, "
        "i.e. what this basis can do with these episodes (the targets are noisy, so neither reaches 0).",
        "",
        "| task | LSTD (eq. 20-21), mean over runs | worst run | direct regression, same basis |",
        "|---|---|---|---|",
    ]
    for i, t in enumerate(H["tasks"]):
        lines.append(f"| {t} | {H['lstd_mean'][i]:.3f} | {H['lstd_max'][i]:.3f} | {H['regression_mean'][i]:.3f} |")
    lines += [
        "",
        "## Primitive tasks (Fig. 6 and 7)",
        "",
        "| landmark | CPG only (+ noise) | learned primitive | improvement |",
        "|---|---|---|---|",
    ]
    for i, p in summary["primitives"].items():
        lines.append(f"| {i} | {_pm(p['cpg_only_m'])} | {_pm(p['learned_m'])} | {_diff(p['improvement_m'])} |")
    lw = summary["primitive_learning_wall_s"]
    lines += [
        "",
        f"Learning the primitives ({lw['passive_episodes']} passive episodes, the LSTD solves and B; A is shared, so this "
        f"learns all three at once) took {lw['mean']:.1f} s per run on average, at most {lw['max']:.1f} s "
        f"(target: under 300 s for one primitive).",
        "",
        f"B (eq. 22, mean over runs; rows {', '.join(STATE_NAMES)}, columns {', '.join(cfg.spec.action_names)}, per s): "
        f"{np.round(summary['B_mean'], 3).tolist()}; largest condition numbers: A {summary['A_condition_max']:.3g}, "
        f"design of B {summary['B_condition_max']:.3g}.",
        "",
        "## Figures",
        "",
        "![primitive learning](fig6_primitive_learning.png)",
        "![primitive positions](fig7_primitive_positions.png)",
        "![composite learning](fig8_composite_learning.png)",
        "![composite positions](fig9_composite_positions.png)",
        "",
        "## How this differs from the paper",
        "",
        "Why each choice was made, with the measurements behind it: the dated decision notes in `docs/quadruped.md`.",
        "",
        "- **State** s = [p_x, p_y, ψ̂] (ψ̂: walking direction over the last stride), not [θ_hip, p]: where the robot "
        "ends depends on its heading, which [θ_hip, p] does not contain (`controller/lmdp_quadruped.py`).",
        f"- **Action**: one number a per LMDP step of {cfg.spec.h_s:g} s, the turn pattern "
        f"u = {cfg.spec.turn_scale_rad} rad·a·[+1, -1, -1, +1], ramped over {cfg.spec.ramp_ticks} ticks, not four free "
        "hip offsets: its heading response is odd in a, which eq. (22)'s linear B can describe.",
        f"- **Exploration noise** σ/√h = {cfg.noise_std}: the LMDP's optimal end point is the passive one reweighted by "
        "exp(-g) (eq. 8-13), so a policy can only steer as far as the passive walks spread.",
        f"- **Landmarks** 0.3 m apart, landmark 1 on the right, terminal width {cfg.terminal_width_m} m = "
        "(0.3/2)/√(2 ln 1.72), so that 0.86·(exp(-g_1) + exp(-g_2)) = 1 at the composite target (`plant/quadruped_tasks.py`).",
        f"- Episodes end at the landmark row (first exit), so z needs no time dependence; q = {cfg.q_per_s}/s instead "
        "of the paper's 0.95.",
        "- Learning policies run their current policy plus noise and reweight the samples to their base dynamics with "
        "per-step likelihood ratios ρ (actions clipped at ±a_max count as censored samples); a solve that fails keeps "
        "the previous fit. The primitives learn from passive episodes only.",
        "- Reading the distances: the composite's terminal cost g' (eq. 14) is nearly flat between landmarks 1 and 2 "
        "(exp(-g') >= 0.86 from one to the other), so the policies learned on it are not asked to end at the midpoint "
        "the distance is measured to; the task cost is what they minimise.",
        "",
        "Data: `learning_curves.csv`, `final_positions.csv`, `primitive_curves.csv`, `primitive_final_positions.csv`, "
        "`value_search.csv`, `runs.csv`, `summary.json`; `params_run0.json` holds run 0's learned policies in the format "
        "`controller.lmdp_controller` flies.",
        "",
    ]
    (out / "quadruped.md").write_text("\n".join(lines))
