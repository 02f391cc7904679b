"""The experiment's tables (CSV) and its Markdown page, for every landmark layout run."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pandas as pd

from controller.lmdp_quadruped import STATE_NAMES
from hil.experiments.quadruped.statistics import EQUIVALENCE_M, EVALUATED, FASTER_AT, FIG9, MEASURES, _iv as _ci
from hil.learn_lmdp.settings import LABEL, LEARNING, ExperimentConfig


def _rows(results: list[dict], key: str, layout: str) -> list[dict]:
    return [dict(r, layout=layout) for res in results for r in res[key]]


def write_tables(layouts: dict, out: Path) -> list[str]:
    """``layouts``: {layout: (cfg, results, summary)}. Writes the CSV tables (a ``layout`` column
    in each) and ``params_run0.json`` (run 0 of the first layout); returns the file names."""
    tables: dict[str, list[dict]] = {k: [] for k in ("curves.csv", "paired_episodes.csv", "learning_episodes.csv",
                                                     "primitive_curves.csv", "primitive_final_positions.csv",
                                                     "value_search.csv", "runs.csv")}
    for layout, (cfg, results, summary) in layouts.items():
        names = cfg.spec.action_names
        for name, by_c in summary["curves"].items():
            for c, m in by_c.items():
                row = {"layout": layout, "policy": name, "checkpoint": int(c), "copied_from_base": m["copied"],
                       "runs": summary["runs"], "paired_episodes": cfg.paired_episodes}
                for col in MEASURES:
                    ci = m[col]["ci"] or [math.nan, math.nan]
                    row.update({f"{col}_mean": m[col]["mean"], f"{col}_std": m[col]["std"],
                                f"{col}_ci_lo": ci[0], f"{col}_ci_hi": ci[1]})
                tables["curves.csv"].append(row)
        tables["paired_episodes.csv"] += _rows(results, "paired", layout)
        tables["learning_episodes.csv"] += _rows(results, "episodes", layout)
        tables["primitive_curves.csv"] += _rows(results, "primitive_curves", layout)
        tables["primitive_final_positions.csv"] += _rows(results, "primitive_positions", layout)
        tables["value_search.csv"] += _rows(results, "value_search", layout)
        tables["runs.csv"] += [{
            "layout": layout, "run": r["run"], "primitive_learning_s": r["primitive_learning_s"],
            **{f"value_w{i + 1}": w for i, w in enumerate(r["value_weights"])},
            "A_condition": r["A_condition"], "B_condition": r["B_condition"], "episodes": r["episode_count"],
            "episode_wall_s": r["episode_wall_s"],
            **{f"B_{STATE_NAMES[i]}_{names[j]}": r["B"][i][j] for i in range(3) for j in range(len(names))},
        } for r in results]
    for name, rows in tables.items():
        pd.DataFrame(rows).to_csv(out / name, index=False)
    first = next(iter(layouts.values()))[1]
    (out / "params_run0.json").write_text(json.dumps(first[0]["params"]) + "\n")
    return list(tables) + ["params_run0.json"]


def _pm(d: dict, unit: str = " m") -> str:
    return f"{d['mean']:.3f} ± {d['std']:.3f}{unit}"


def _mci(d: dict, unit: str = "", fmt: str = "{:.3f}") -> str:
    return f"{fmt.format(d['mean'])}{unit} {_ci(d['ci'], fmt)}"


def _verdict(v) -> str:
    return "undecided" if v is None else ("**supported**" if v else "**not supported**")


def write_markdown(layouts: dict, out: Path, command: str, elapsed_s: float, note: str | None = None) -> None:
    """``quadruped.md``: the verdicts of both layouts side by side, then each layout's curves and tables."""
    cfgs = {k: v[0] for k, v in layouts.items()}
    sums = {k: v[2] for k, v in layouts.items()}
    cfg = next(iter(cfgs.values()))
    total = sum(s["episodes_total"] for s in sums.values())
    wall = np.mean([s["episode_wall_s_mean"] for s in sums.values()])
    lines = [
        "# LMDP on the quadruped: primitives and composite policies (LMDP paper Fig. 6-9)",
        "",
        f"Reproduce: `{command}` ({'' if note is None else f'this page reports {note}, an interrupted run; '}"
        f"{elapsed_s:.0f} s wall on a shared 2-core machine; {total} episodes, "
        f"{wall:.2f} s each). Mode: {next(iter(sums.values()))['mode']}. Layouts: "
        + "; ".join(f"**{k}** ({s['runs']} runs, landmarks {', '.join(f'({x:.2f}, {y:.2f})' for x, y in s['landmarks_m'])} m)"
                    for k, s in sums.items()) + ".",
        "",
        f"Per run: each primitive learned on its own task from {cfg.primitive_episodes} episodes (the first "
        f"{cfg.hold_episodes} CPG only, from which B comes, eq. 22; then its own policy plus noise, reweighted to the CPG by ρ); "
        f"the value-weighted weights searched (eq. 18, {cfg.value_search_episodes} episodes per candidate, lowest mean "
        f"task cost, on the search's own seeds); u'*_z and u*_z each learn for {cfg.composite_episodes} episodes, their "
        f"correction held (they fly their base) for the first {cfg.hold_episodes}. **Paired evaluation set**: "
        f"{cfg.paired_episodes} starts and noise seeds per run, the same for every policy and checkpoint "
        f"(learners after {', '.join(str(c) for c in next(iter(sums.values()))['checkpoints'])} episodes; a checkpoint at "
        "which a learner still flies its base repeats the base's episodes exactly and is copied). Exploration noise "
        f"σ/√h = {cfg.noise_std} on the {cfg.spec.action} action per LMDP step of {cfg.spec.h_s:g} s; composite "
        f"w = {tuple(cfg.weights)} (eq. 14); q = {cfg.q_per_s}/s, terminal width {cfg.terminal_width_m} m.",
        "",
        "Measures (on the paired set, a run's value its mean over those episodes): the **distance** of the end point "
        "to the composite target, where exp(-g') peaks (the paper's measure, Fig. 6 and 8), which decides the Fig. 8 "
        "claims; beside it the **task cost** (Σ q·dt + Σ ‖a‖²/(2(σ/√h)²)·dt/h + g'(p_end)) and its terminal part "
        "**g'**. Intervals in brackets: 95 %, Student-t over runs for means and paired differences; bootstrap over runs "
        f"({cfg.bootstrap_samples} resamples) for energy distances.",
        "",
        "Statistics named before the run (`hil/experiments/quadruped/statistics.py`): **learns faster**: "
        f"from scratch minus composite + learning, distance, after {' and '.join(str(c) for c in FASTER_AT)} episodes: "
        f"supported if every interval > 0, not supported if one is < 0 or all lie within ±{EQUIVALENCE_M} m. **The same "
        f"eventually**: their difference at the last checkpoint within ±{EQUIVALENCE_M} m (supported) or excluding 0 "
        "(not supported). **Fig. 9**: the energy distance 2E‖X−Y‖ − E‖X−X'‖ − E‖Y−Y'‖ of each policy's end points to "
        "u*_z's (learners at the last checkpoint); \"quite differently, more than u'*_z\": the bootstrap interval of "
        "ED(u'_v) − ED(u'*_z) > 0.",
        "",
        "## The paper's claims, judged",
        "",
        "| claim | " + " | ".join(f"{k} layout" for k in sums) + " |",
        "|---|" + "---|" * len(sums),
    ]
    first = next(iter(sums.values()))
    for i, c in enumerate(first["claims"]):
        cells = [f"{_verdict(s['claims'][i]['verdict'])}: {s['claims'][i]['why']}" for s in sums.values()]
        lines.append(f"| {c['claim']} | " + " | ".join(cells) + " |")
    lines += ["", "Task cost and g' beside the distance (same differences, same intervals):", ""]
    for k, s in sums.items():
        for c in s["claims"]:
            lines.append(f"- {k}: {c['claim']}: {c['beside']}")
    lines += [""]
    for k, s in sums.items():
        lines += _layout_section(cfgs[k], s)
    lines += [
        "## How this differs from the paper",
        "",
        "Why each choice was made, with the measurements behind it: the dated decision notes in `docs/quadruped.md`.",
        "",
        "- **State** s = [p_x, p_y, ψ̂] (ψ̂: walking direction over the last stride), not [θ_hip, p].",
        f"- **Action**: one turn command a per LMDP step of {cfg.spec.h_s:g} s, u = {cfg.spec.turn_scale_rad} rad·a·[+1, -1, -1, +1], "
        f"ramped over {cfg.spec.ramp_ticks} ticks.",
        f"- **Exploration noise** σ/√h = {cfg.noise_std}; **landmarks** 0.3 m apart, terminal width {cfg.terminal_width_m} m; "
        f"episodes end at the landmark row (first exit); q = {cfg.q_per_s}/s instead of 0.95.",
        f"- **Hold**: a learner's correction enters its policy only after {cfg.hold_episodes} episodes (the LSTD solve has no "
        "prior; corrections fitted from 5 episodes made episodes 6-10 worse than the base).",
        "- **Headroom layout**: the row moved right until the CPG's mean end point earns at most half the composite's "
        "peak exp(-g') (`plant.quadruped_tasks.headroom_shift`).",
        "",
        "Data: `curves.csv` (Fig. 8's points), `paired_episodes.csv`, `learning_episodes.csv`, `primitive_curves.csv`, "
        "`primitive_final_positions.csv`, `value_search.csv`, `runs.csv`, `summary.json`; `params_run0.json` holds run 0's "
        "learned policies in the format `controller.lmdp_controller` flies.",
        "",
    ]
    (out / "quadruped.md").write_text("\n".join(lines))


def _layout_section(cfg: ExperimentConfig, s: dict) -> list[str]:
    k = s["layout"]
    H = s["headroom"]
    checks = s["checkpoints"]
    lines = [
        f"## {k} layout",
        "",
        f"Composite target ({s['composite_target_m'][0]:.2f}, {s['composite_target_m'][1]:.2f}) m. CPG alone on the paired set: "
        f"mean end point ({H['cpg_mean_end_m'][0]:.3f}, {H['cpg_mean_end_m'][1]:.3f}) m, {H['cpg_distance_to_target_m']:.3f} m "
        f"from the target, lateral spread (std) {H['cpg_end_y_std_m']:.3f} m (ratio {H['cpg_distance_to_target_m'] / H['cpg_end_y_std_m']:.2f}), "
        f"exp(-g') at its mean end point {H['exp_minus_g_at_cpg_mean_end']:.3f} (peak {s['composite_peak_exp_minus_g']:.3f}).",
        "",
        "### Learning curves on the paired set (Fig. 8)",
        "",
    ]
    for col, (label, unit) in MEASURES.items():
        lines += [f"**{label}**", "", "| policy | " + " | ".join(f"after {c}" for c in checks) + " |",
                  "|---|" + "---|" * len(checks)]
        for name in EVALUATED:
            by_c = s["curves"][name]
            if name in LEARNING:
                cells = [_mci(by_c[str(c)][col]) + (" (base)" if by_c[str(c)]["copied"] else "") for c in checks]
            else:
                cells = [_mci(by_c["0"][col])] + ["" for _ in checks[1:]]
            lines.append(f"| {LABEL[name]} | " + " | ".join(cells) + " |")
        D = s["differences"][col]
        lines += ["", "From scratch minus composite + learning (paired per run): " + "; ".join(
            f"after {c}: {_mci(D[f'scratch - composite+learning @{c}'], unit, '{:+.3f}')}" for c in checks) + ". "
            f"Composite minus CPG: {_mci(D['composite - cpg'], unit, '{:+.3f}')}; from scratch after {checks[-1]} minus CPG: "
            f"{_mci(D['scratch @last - cpg'], unit, '{:+.3f}')}; value-weighted (searched) minus composite: "
            f"{_mci(D['value-weighted - composite'], unit, '{:+.3f}')}; (eq. 14) minus composite: "
            f"{_mci(D['value-weighted-eq14 - composite'], unit, '{:+.3f}')}.", ""]
    F = s["final_positions"]
    lines += [
        "### End points against u*_z (Fig. 9)",
        "",
        f"u*_z's mean end point ({F['scratch_mean_position_m'][0]:.3f}, {F['scratch_mean_position_m'][1]:.3f}) m; "
        "p: permutation test (999 swaps within matched episodes).",
        "",
        "| policy | mean end point | energy distance to u*_z | minus u'*_z's | p (same distribution) | shift of the mean |",
        "|---|---|---|---|---|---|",
    ]
    for name in FIG9:
        f = F[name]
        m = f.get("minus_composite_learning")
        minus = "" if m is None else _mci(m, " m", "{:+.4f}")
        lines.append(f"| {f['label']} | ({f['mean_position_m'][0]:.3f}, {f['mean_position_m'][1]:.3f}) m | "
                     f"{f['energy_distance_m']:.4f} m {_ci(f['energy_distance_ci'], '{:.4f}')} | "
                     f"{minus} | {f['p_permutation']:.3f} | "
                     f"{f['mean_shift_m']:.3f} m {_ci(f['mean_shift_ci'], '{:.3f}')} |")
    chosen = s["value_weights_chosen"]
    lines += ["", f"Value-weighted weights: search criterion {s['value_search_criterion']}; grid w_1 ∈ {list(cfg.value_grid[0])}, "
              f"w_2 ∈ {list(cfg.value_grid[1])}, w_3 ∈ {list(cfg.value_grid[2])} ({s['value_candidates']} candidates). Chosen: "
              f"{', '.join(str(tuple(w)) for w in chosen)}. Reference row: eq. 14's weights {tuple(cfg.weights)}.", "",
              "### Primitives (Fig. 6-7)", "", "| landmark | CPG only (held episodes) | learned primitive (evaluation) | improvement |",
              "|---|---|---|---|"]
    for i, p in s["primitives"].items():
        lines.append(f"| {i} | {_pm(p['cpg_only_m'])} | {'n/a' if p['learned_m'] is None else _pm(p['learned_m'])} | "
                     f"{'n/a' if p['improvement_m'] is None else _pm(p['improvement_m'])} |")
    Hd = s["heldout_error"]
    lw = s["primitive_learning_wall_s"]
    lines += ["", f"Learning the three primitives ({lw['episodes']} episodes, the LSTD solves and B) took {lw['mean']:.1f} s per run "
              f"(at most {lw['max']:.1f} s). B (eq. 22, mean over runs; rows {', '.join(STATE_NAMES)}, per s): "
              f"{np.round(s['B_mean'], 3).tolist()}; largest condition numbers: A {s['A_condition_max']:.3g}, design of B "
              f"{s['B_condition_max']:.3g}. Base fallback share while learning: "
              + ", ".join(f"{n} {100 * v:.1f} %" for n, v in s["learning_fallback_share"].items()) + "."]
    if Hd is not None:
        lines += ["", f"Held-out error of the desirability fits on the passive episodes ({Hd['folds']}-fold; unexplained share of the "
                  "Monte-Carlo desirability's variance, LSTD / direct regression): "
                  + "; ".join(f"{t} {a:.3f} / {b:.3f}" for t, a, b in zip(Hd["tasks"], Hd["lstd_mean"], Hd["regression_mean"])) + "."]
    lines += ["", f"![primitive learning](fig6_primitive_learning_{k}.png)", f"![primitive positions](fig7_primitive_positions_{k}.png)",
              f"![composite learning](fig8_composite_learning_{k}.png)", f"![composite positions](fig9_composite_positions_{k}.png)", ""]
    return lines
