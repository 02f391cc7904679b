"""The experiment's tables (CSV) and its Markdown page."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pandas as pd

from controller.lmdp_quadruped import STATE_NAMES
from hil.experiments.quadruped.settings import POLICIES, ExperimentConfig

def write_tables(cfg: ExperimentConfig, results: list[dict], out: Path) -> list[str]:
    import pandas as pd

    names = cfg.spec.action_names
    tables = {
        "primitive_curves.csv": [r for res in results for r in res["primitive_curves"]],
        "primitive_final_positions.csv": [r for res in results for r in res["primitive_positions"]],
        "learning_curves.csv": [r for res in results for r in res["episodes"]],
        "final_positions.csv": [r for res in results for r in res["final_positions"]],
    }
    for name, rows in tables.items():
        pd.DataFrame(rows).to_csv(out / name, index=False)
    runs = pd.DataFrame([{
        "run": r["run"], "primitive_learning_s": r["primitive_learning_s"], "value_scale": r["value_scale"],
        "A_condition": r["A_condition"], "B_condition": r["B_condition"], "episodes": r["episode_count"],
        "episode_wall_s": r["episode_wall_s"],
        **{f"B_{STATE_NAMES[i]}_{names[j]}": r["B"][i][j] for i in range(3) for j in range(len(names))},
    } for r in results])
    runs.to_csv(out / "runs.csv", index=False)
    return list(tables) + ["runs.csv"]


def _pm(d: dict, unit: str = " m") -> str:
    return f"{d['mean']:.3f} ± {d['std']:.3f}{unit}"


def _diff(d: dict) -> str:
    se = d.get("se", math.nan)
    return f"{d['mean']:+.3f} m (SE {se:.3f})" if math.isfinite(se) else f"{d['mean']:+.3f} m"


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
        "## Composite task (Fig. 8 and 9)",
        "",
        f"| policy | first {k} episodes | last {k} episodes | improvement | episodes to reach from-scratch final | "
        "mean policy action abs(a) | base fallback |",
        "|---|---|---|---|---|---|---|",
    ]
    for name in POLICIES:
        p = P[name]
        n = p["episodes_to_scratch_final"]
        lines.append(
            f"| {p['label']} | {_pm(p['initial_m'])} | {_pm(p['final_m'])} | {_diff(p['improvement_m'])}"
            f"{' (significant)' if p['improved'] else ''} | {'never' if n is None else n} | "
            f"{p['mean_abs_policy_a']:.3f} | {100 * p['fallback_share']:.0f} % |"
        )
    claim = summary["claim_half_the_episodes"]
    verdict = "cannot be judged" if claim is None else ("holds" if claim else "does NOT hold")
    window = summary["smoothing_window_episodes"]
    at_floor = [P[name]["label"] for name in POLICIES
                if name != "scratch" and P[name]["episodes_to_scratch_final"] == window]
    floor_note = (f" An episode count of {window} is the smallest the measure can give (its first full window): "
                  f"{', '.join(at_floor)} started at or below the from-scratch final level." if at_floor else "")
    lines += [
        "",
        f"Distances: to the composite target at the end of each episode; each run's mean over the episodes named, then "
        f"mean ± std over runs. Improvement: per-run first - last (paired), with its standard error. \"Episodes to "
        f"reach\": the first episode whose trailing {summary['smoothing_window_episodes']}-episode mean over runs is at "
        f"or below the from-scratch final level, {summary['scratch_final_m']:.3f} m. The exploration noise on the "
        f"{cfg.spec.action} action has std {cfg.noise_std} (clipped to ±{cfg.a_max}); the policy's own action is the mean abs(a) column. All four policies "
        f"run episode e of a run from the same start and with the same noise (paired), which is why their curves "
        f"share their ups and downs.",
        "",
        "Final differences to the composite policy (paired per run): "
        + "; ".join(f"{name}: {_diff(d)}" for name, d in summary["final_differences_m"].items()) + ".",
        "",
        f"**Claim** \"composite + learning reaches the from-scratch final performance in at most half the episodes\": "
        f"{verdict} ({summary['claim_reason']}).{floor_note}",
        "",
        f"Value-weighted weights c·w with c chosen per run by exhaustive search over {list(cfg.value_scales)} "
        f"({cfg.value_search_episodes} episodes each): chosen {summary['value_scales_chosen']}.",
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
        "Each choice below was measured on this robot first; the numbers and the code are in the docstrings named.",
        "",
        "- **State** s = [p_x, p_y, ψ̂] (ψ̂: walking direction over the last stride), not [θ_hip, p]: where the robot "
        "ends depends on its heading, which [θ_hip, p] does not contain (`controller/lmdp_quadruped.py`).",
        "- **Action**: one number a per LMDP step of one stride (1 s), the turn pattern u = 0.35 rad·a·[+1, -1, -1, +1] "
        "(one trot diagonal's hips forward, the other's back), not four free hip offsets. The first version used one "
        "stride gain per side; its heading response was even in the gain (a one-step pulse a_L = +1 turned the robot "
        "0.075 rad left, a_L = -1 0.20 rad left too), so eq. (22) estimated B_ψ ≈ 0.02 rad/s per unit gain against "
        "0.06 rad/s measured with a held gain, and the learned policies barely acted (mean abs(a) 0.01-0.06 for an "
        "exploration std of 0.5; primitive 1 ended 0.05 m worse than the CPG). The turn pattern is odd in a "
        "(held ±0.35 rad: ±0.077 rad/s) and eq. (22) gives B_ψ ≈ 0.09 rad/s.",
        "- **Ramp**: each decision's change of a reaches the hips linearly over half a stride (a first-order hold of "
        "the same step-wise action). Switched at once, a pulse a = +1 turned the robot 0.10-0.19 rad and a = -1 only "
        "0.07 rad depending on the gait phase, and noise-driven walks drifted 0.17 m left; ramped: +0.08 / -0.08 to "
        "-0.09 rad at every phase tried.",
        f"- **Exploration noise** σ/√h = {cfg.noise_std} (σ of eq. 2 also sets the control cost u'u/2σ²): the LMDP's "
        "optimal end point is the passive one reweighted by exp(-g) (eq. 8-13), so a policy can only steer as far as "
        "the passive walks spread. Spread of the end points across the row (std): 0.10 m at 0.5, 0.14-0.16 m at 0.7, "
        "0.17 m at 0.8 (600 episodes), 0.17-0.20 m at 1.0 (the turn rate saturates near 0.08 rad/s, so more noise "
        "adds little and is clipped more often at ±a_max).",
        f"- **Landmarks** 0.3 m apart (not a measured paper value; the first version used 0.5 m), landmark 1 on the "
        f"right, terminal width {cfg.terminal_width_m} m = (0.3/2)/√(2 ln 1.72) so that 0.86·(exp(-g_1) + exp(-g_2)) = 1 "
        "at the composite target. With 0.5 m and 0.24 m the LMDP optimum stops 0.33 m short of a side landmark. Noise "
        "walks drift 0.03 m left on average (SE 0.007, 600 episodes); with landmark 1 on the right the composite "
        "target (between 1 and 2) is further off the CPG's path, 0.18 m instead of 0.12 m, as in the paper, where the "
        "CPG walked to the front landmark and the composite needed learning (`plant/quadruped_tasks.py`).",
        f"- Episodes end at the landmark row (first exit), so z needs no time dependence; q = {cfg.q_per_s}/s instead "
        "of 0.95 (measured with the first version: with 0.95/s, z <= 0 at 36 % of the visited states of an 11 s walk, "
        "against 0.4-4.5 % with 0.1/s).",
        "- Learning policies run their current policy plus noise and reweight the samples to their base dynamics with "
        "per-step likelihood ratios ρ (actions clipped at ±a_max count as censored samples; without that one "
        "episode's ratios of 1e6 made A singular); a solve that fails keeps the previous fit. The primitives learn from "
        "passive episodes only.",
        "- \"Episodes to reach\" uses full trailing windows only (a partial window let a lucky first episode count).",
        "- The value-weighted composite's weights are c·w with c from an exhaustive search, as in the paper. Note for "
        "reading the distances: the composite's terminal cost g' (eq. 14) is nearly flat between landmarks 1 and 2 "
        "(exp(-g') >= 0.86 from one to the other), so the policies learned on it are not asked to end at the midpoint "
        "the distance is measured to; v' = c·Σ w_i v_i (eq. 18) has its minimum at the midpoint.",
        "",
        "Data: `learning_curves.csv`, `final_positions.csv`, `primitive_curves.csv`, `primitive_final_positions.csv`, "
        "`runs.csv`, `summary.json`.",
        "",
    ]
    (out / "quadruped.md").write_text("\n".join(lines))
