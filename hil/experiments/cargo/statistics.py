"""The cargo experiment's numbers beyond Table III's columns: the failed trials and how they
ended, time per decision, the learning curves as one table, and the targets checked against
the measured values. Pure functions of the rows and the learned parameters."""

from __future__ import annotations

import math

import numpy as np

from hil.experiments.cafvi_paper import TABLE3
from hil.experiments.cargo.settings import POLICIES
from hil.experiments.statistics import compute_time_s

MODEL_BUDGET_S = 600.0
"""The target wall time of the whole model stage: 100 trials of the 5 policies in 10 minutes."""


def failures(rows: list[dict]) -> list[dict]:
    """Every trial that did not complete, with where it ended (nothing is dropped). For the
    kept trajectories also the range of the distance to the goal over their last 10 s,
    which tells a limit cycle (bounded, not shrinking) from a slow approach or divergence."""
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
    """Per policy, over its model trials: decisions, and the mean (wall and CPU) and worst
    (wall) time per decision, ms."""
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


def curve_table(params: dict):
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


NO_WORSE = (("final_distance_cm_mean", "p_cm", "final distance (cm)"), ("final_swing_deg_mean", "eta", "final swing (°)"),
            ("max_swing_deg_mean", "max_eta", "maximum swing (°)"))
"""The Table III columns where Convex Sum must do no worse than the paper's mean: ours, the paper's key, label."""


def target_checks(table, stages: tuple[str, ...], stage_times: dict) -> list[dict]:
    """The targets, each with the measured value and whether it holds (None: not measured here).

    ``table`` is Table III (:func:`hil.experiments.statistics.summarise`); ``stage_times`` the
    whole-stage wall times (``stage_times.json``). The paper's values are :data:`TABLE3`'s."""
    paper = TABLE3["convex-sum"]

    def row(stage):
        sub = table[(table["plant"] == stage) & (table["policy"] == "convex-sum")]
        return None if sub.empty else sub.iloc[0]

    def no_worse(r, where: str) -> list[dict]:
        return [{"target": f"Convex Sum {label} {where} no worse than the paper's {paper[key][0]}",
                 "measured": f"{r[ours]:.3g}", "ok": bool(r[ours] <= paper[key][0])} for ours, key, label in NO_WORSE]

    checks = []
    cs = row("model")
    if cs is not None:
        checks.append({"target": "Convex Sum completes 100% on the generative model",
                       "measured": f"{cs['completed_pct']:.0f}% of {cs['trials']}", "ok": bool(cs["completed_pct"] == 100.0)})
        checks += no_worse(cs, "on the model")
        cpu, use = cs.get("compute_cpu_s_mean"), compute_time_s(cs)
        checks.append({"target": f"Convex Sum compute per trajectory well under the paper's {paper['compute'][0]} s (at most half)",
                       "measured": (f"{cpu:.4f} s CPU, {cs['compute_s_mean']:.4f} s wall" if use is cpu
                                    else f"{cs['compute_s_mean']:.4f} s wall"),
                       "ok": bool(use <= paper["compute"][0] / 2)})
    ls = row("lockstep")
    if ls is not None:
        checks.append({"target": "Convex Sum completes >= 95% on the PyBullet plant in lockstep",
                       "measured": f"{ls['completed_pct']:.0f}% of {ls['trials']}", "ok": bool(ls["completed_pct"] >= 95.0)})
        checks += no_worse(ls, "in lockstep")
    stage = stage_times.get("model")
    if "model" in stages:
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
