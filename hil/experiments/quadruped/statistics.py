"""The headline numbers from the runs' records (pure functions of the records)."""

from __future__ import annotations

import math

import numpy as np

from hil.experiments.quadruped.settings import LABEL, POLICIES, ExperimentConfig
from plant.quadruped_tasks import composite_peak

def moving_average(y: np.ndarray, window: int) -> np.ndarray:
    """Trailing mean over the last ``window`` points (fewer at the start)."""
    y = np.asarray(y, dtype=float)
    c = np.cumsum(np.r_[0.0, y])
    idx = np.arange(1, len(y) + 1)
    lo = np.maximum(0, idx - window)
    return (c[idx] - c[lo]) / (idx - lo)


def episodes_to_reach(curve: np.ndarray, level: float, window: int) -> int | None:
    """First episode (1-based, at least ``window``) whose trailing mean distance over the last
    ``window`` episodes is <= ``level``, or None.

    Only full windows count: with a partial one, the first episode alone (the mean over runs
    of a single, noisy episode) could "reach" the level, which in a measured 2-run test made
    the from-scratch policy reach its own final level at episode 1."""
    window = max(1, min(int(window), len(curve)))
    hit = np.flatnonzero(moving_average(curve, window)[window - 1:] <= level + 1e-12)
    return int(hit[0]) + window if hit.size else None


def _mean_std_se(values) -> dict:
    v = np.asarray(values, dtype=float)
    return {"mean": float(v.mean()), "std": float(v.std(ddof=0)),
            "se": float(v.std(ddof=1) / math.sqrt(len(v))) if len(v) > 1 else math.nan}


def summarise(cfg: ExperimentConfig, results: list[dict]) -> dict:
    """The headline numbers from the runs' records (pure; used by the report and tests).

    Per policy: ``initial_m`` and ``final_m`` are each run's mean distance over its first and
    last ``final_episodes`` episodes, then mean / std / standard error over runs;
    ``improvement_m`` is the per-run initial - final (paired), and ``improved`` says whether it
    exceeds two standard errors. ``episodes_to_scratch_final``: the first episode whose
    trailing mean (over runs, window ``smoothing_window_episodes``) is at or below the
    from-scratch policy's final mean. The paper's claim is judged only when the from-scratch
    policy improved measurably (else reaching "its final performance" is immediate and the
    comparison says nothing).
    """
    import pandas as pd

    ep = pd.DataFrame([r for res in results for r in res["episodes"]])
    pc = pd.DataFrame([r for res in results for r in res["primitive_curves"]])
    n_runs = len(results)
    k = cfg.final_episodes
    curves = ep.groupby(["policy", "episode"]).distance_m.mean().unstack(0)
    final_runs = ep[ep.episode > cfg.composite_episodes - k].groupby(["policy", "run"]).distance_m.mean().unstack(0)
    initial_runs = ep[ep.episode <= k].groupby(["policy", "run"]).distance_m.mean().unstack(0)
    window = max(1, min(5, cfg.composite_episodes // 4))
    scratch_final = float(final_runs["scratch"].mean())
    policies = {}
    for name in POLICIES:
        sub = ep[ep.policy == name]
        imp = _mean_std_se(initial_runs[name] - final_runs[name])
        policies[name] = {
            "label": LABEL[name],
            "initial_m": _mean_std_se(initial_runs[name]),
            "final_m": _mean_std_se(final_runs[name]),
            "improvement_m": imp,
            "improved": bool(n_runs > 1 and imp["mean"] > 2 * imp["se"]),
            "episodes_to_scratch_final": episodes_to_reach(curves[name].to_numpy(), scratch_final, window),
            "reached_share": float(sub.reached.mean()),
            "fallback_share": float(sub.fallback_share.mean()),
            "mean_abs_policy_a": float(sub.mean_abs_policy_a.mean()),
        }
    n_cl = policies["composite+learning"]["episodes_to_scratch_final"]
    n_s = policies["scratch"]["episodes_to_scratch_final"]
    if not policies["scratch"]["improved"]:
        claim, why = None, "the from-scratch policy did not improve measurably (initial - final <= 2 standard errors)"
    elif n_cl is None or n_s is None:
        claim, why = None, "a learning curve never reached the from-scratch final level"
    else:
        claim = bool(n_cl <= 0.5 * n_s)
        why = f"composite + learning needed {n_cl} episodes, from scratch {n_s}"
    # composite vs the others at the end: paired differences per run
    diffs = {f"{other} - composite": _mean_std_se(final_runs[other] - final_runs["composite"])
             for other in POLICIES if other != "composite"}
    # primitives: per-run mean at each checkpoint, then mean/std over runs
    per_run = pc.groupby(["primitive", "passive_episodes", "run"]).distance_m.mean()
    primitives = {}
    for i in sorted(pc.primitive.unique()):
        c = per_run.loc[i]
        checkpoints = sorted(c.index.get_level_values(0).unique())
        first, last = c.loc[checkpoints[0]], c.loc[checkpoints[-1]]
        primitives[str(int(i))] = {
            "cpg_only_m": _mean_std_se(first),
            "learned_m": _mean_std_se(last),
            "improvement_m": _mean_std_se(first - last.reindex(first.index)),
            "checkpoints": [int(v) for v in checkpoints],
        }
    learn_s = [r["primitive_learning_s"] for r in results]
    comp = cfg.tasks()[1]
    return {
        "runs": n_runs,
        "mode": "two-process (plant and controller processes over Zenoh, lockstep)" if cfg.two_process
        else "in-process (plant and controller loops over transport.inproc, lockstep)",
        "scratch_final_m": scratch_final,
        "smoothing_window_episodes": window,
        "claim_half_the_episodes": claim,
        "claim_reason": why,
        "policies": policies,
        "final_differences_m": diffs,
        "primitives": primitives,
        "primitive_learning_wall_s": {"mean": float(np.mean(learn_s)), "max": float(np.max(learn_s)),
                                      "passive_episodes": cfg.passive_episodes},
        "value_scales_chosen": [r["value_scale"] for r in results],
        "B_mean": np.mean([r["B"] for r in results], axis=0).tolist(),
        "B_condition_max": float(max(r["B_condition"] for r in results)),
        "A_condition_max": float(max(r["A_condition"] for r in results)),
        "composite_target_m": comp.target_m.tolist(),
        "composite_peak_exp_minus_g": composite_peak(comp),
        "episode_wall_s_mean": float(np.mean([r["episode_wall_s"] for r in results])),
        "episodes_total": int(sum(r["episode_count"] for r in results)),
    }
