"""The headline numbers from the runs' records (pure functions of the records).

Three measures of each composite-task episode: the paper's, the **task cost** of the LMDP
(state + control + terminal cost g' of eq. 14; ``learning.episode_cost``) and its terminal
part g' alone (what the composite task asks of the end point, the paper's Fig. 4), and
ours, the distance of the end point to the composite target (the midpoint of landmarks 1
and 2).
Intervals are 95 %, over runs (runs are independent; the episodes within a run are not,
and the policies of one run share starts and noise): Student-t intervals for means of
per-run values and of paired per-run differences; percentile intervals of a bootstrap over
runs for the episode counts and the energy distances, which have no closed form (every
resample keeps a run's episodes of all policies together). With few runs a bootstrap
interval is too narrow; the t-interval is not.
"""

from __future__ import annotations

import math

import numpy as np

from hil.learn_lmdp.settings import LABEL, POLICIES, ExperimentConfig
from plant.quadruped_tasks import composite_peak

#: The measures of a composite-task episode: column, label, unit.
#: Short names of the measures for the claims table.
MEASURE_NAMES = {"cost": "task cost (paper)", "cost_terminal": "g' (paper)", "distance_m": "distance (ours)",
                 "final positions": "final positions (paper, Fig. 9)"}
MEASURES = {"cost": ("task cost (state + control + terminal cost g')", ""),
            "cost_terminal": ("terminal cost g' (eq. 14)", ""),
            "distance_m": ("distance to the composite target", " m")}


def episodes_before_level(curve, level: float, window: int) -> int | None:
    """Episodes flown before the mean of the next ``window`` episodes is at or below ``level``.

    The first e >= 0 with mean(curve[e : e + window]) <= level; 0 means the policy was at the
    level from its first episode on (no learning needed), None that it never got there. The
    window looks ahead, so the count is not floored by it (a trailing window cannot report
    fewer than ``window`` episodes)."""
    y = np.asarray(curve, dtype=float)
    window = max(1, min(int(window), len(y)))
    c = np.cumsum(np.r_[0.0, y])
    means = (c[window:] - c[:-window]) / window
    hit = np.flatnonzero(means <= level + 1e-12)
    return int(hit[0]) if hit.size else None


def energy_distance(D: np.ndarray, x: np.ndarray, y: np.ndarray, ids_x: np.ndarray | None = None,
                    ids_y: np.ndarray | None = None) -> float:
    """Energy distance 2E‖X - Y‖ - E‖X - X'‖ - E‖Y - Y'‖ (Székely & Rizzo) between the samples
    indexed by ``x`` and ``y`` into the pairwise distance matrix ``D``.

    Every mean skips the pairs of points with the same id (``ids_x``, ``ids_y``; default: all
    different), so each term averages over independent pairs only: the within-sample means
    skip a point paired with itself (the unbiased form, which can come out slightly negative
    for equal distributions) and with its own copies in a bootstrap resample, and when the two
    samples are paired (episode e of both policies flown from the same start with the same
    noise, given the same id) the between-sample mean skips the matched pairs, whose
    closeness is the shared seed's, not the policies'."""
    ids_x = np.arange(len(x)) if ids_x is None else np.asarray(ids_x)
    ids_y = np.arange(len(x), len(x) + len(y)) if ids_y is None else np.asarray(ids_y)

    def mean(i, j, oi, oj):
        M = D[np.ix_(i, j)]
        keep = oi[:, None] != oj[None, :]
        return float(M[keep].mean()) if keep.any() else 0.0

    return 2 * mean(x, y, ids_x, ids_y) - mean(x, x, ids_x, ids_x) - mean(y, y, ids_y, ids_y)


#: 97.5 % quantiles of Student's t for 1..30 degrees of freedom (beyond: the normal's 1.96).
_T975 = (12.706, 4.303, 3.182, 2.776, 2.571, 2.447, 2.365, 2.306, 2.262, 2.228, 2.201, 2.179, 2.160, 2.145, 2.131,
         2.120, 2.110, 2.101, 2.093, 2.086, 2.080, 2.074, 2.069, 2.064, 2.060, 2.056, 2.052, 2.048, 2.045, 2.042)


def t_interval(values) -> list[float] | None:
    """95 % Student-t interval of the mean of ``values`` (None for fewer than 2)."""
    v = np.asarray(values, dtype=float)
    if len(v) < 2:
        return None
    t = _T975[len(v) - 2] if len(v) - 1 <= len(_T975) else 1.96
    half = t * v.std(ddof=1) / math.sqrt(len(v))
    return [float(v.mean() - half), float(v.mean() + half)]


def _mean_std_se(values) -> dict:
    v = np.asarray(values, dtype=float)
    return {"mean": float(v.mean()), "std": float(v.std(ddof=0)),
            "se": float(v.std(ddof=1) / math.sqrt(len(v))) if len(v) > 1 else math.nan}


def _ci(samples) -> list[float] | None:
    """2.5 and 97.5 percentiles of bootstrap values (the nearest sample: an episode count stays
    whole, and ±inf, "never", stays an end of the interval rather than turning into NaN)."""
    s = np.asarray([v for v in samples if v is not None and not np.isnan(v)], dtype=float)
    return [float(np.percentile(s, 2.5, method="nearest")), float(np.percentile(s, 97.5, method="nearest"))] if s.size else None


def summarise(cfg: ExperimentConfig, results: list[dict]) -> dict:
    """The headline numbers from the runs' records (pure; used by the report and tests).

    Per policy and measure (``cost``, ``distance_m``): ``initial`` and ``final`` are each
    run's mean over its first and last ``final_episodes`` episodes, then mean / std / SE over
    runs and a bootstrap interval of the mean; ``improvement`` is the per-run initial - final
    (paired), ``improved`` whether its interval excludes 0. ``episodes_to_level``: the
    episodes flown before the policy's next ``final_episodes`` episodes (mean over runs) are
    at or below the from-scratch policy's final level (:func:`episodes_before_level`), with an
    interval. ``final_positions``: the energy distance of every policy's final positions to
    the from-scratch optimum u*_z's, with an interval and a permutation p-value, and the
    distance between their mean positions. ``claims``: the paper's claims, judged.
    """
    import pandas as pd

    ep = pd.DataFrame([r for res in results for r in res["episodes"]])
    pc = pd.DataFrame([r for res in results for r in res["primitive_curves"]])
    runs = sorted(ep.run.unique())
    n_runs = len(runs)
    k = cfg.final_episodes
    n_ep = cfg.composite_episodes
    rng = np.random.default_rng([cfg.seed, 17])
    boot_runs = [rng.choice(n_runs, n_runs, replace=True) for _ in range(cfg.bootstrap_samples)]

    def per_run(col, sel):
        return ep[sel].groupby(["policy", "run"])[col].mean().unstack(0).reindex(runs)

    policies = {name: {"label": LABEL[name]} for name in POLICIES}
    levels, learning = {}, {}
    for col in MEASURES:
        init = per_run(col, ep.episode <= k)
        fin = per_run(col, ep.episode > n_ep - k)
        # curves[r, e, p]: run r's episode e of policy p
        curves = np.stack([ep[ep.policy == name].pivot(index="run", columns="episode", values=col).reindex(runs).to_numpy()
                           for name in POLICIES], axis=2)
        level = float(fin["scratch"].mean())
        levels[col] = level

        def counts(idx):
            m = curves[idx].mean(axis=0)
            lv = m[n_ep - k:, POLICIES.index("scratch")].mean()
            return [episodes_before_level(m[:, j], lv, k) for j in range(len(POLICIES))]

        n_obs = counts(np.arange(n_runs))
        n_boot = [counts(b) for b in boot_runs]
        for j, name in enumerate(POLICIES):
            imp = init[name] - fin[name]
            ci_imp = t_interval(imp)
            policies[name][col] = {
                "initial": dict(_mean_std_se(init[name]), ci=t_interval(init[name])),
                "final": dict(_mean_std_se(fin[name]), ci=t_interval(fin[name])),
                "improvement": dict(_mean_std_se(imp), ci=ci_imp),
                "improved": bool(n_runs > 1 and ci_imp is not None and ci_imp[0] > 0),
                "episodes_to_level": n_obs[j],
                "episodes_to_level_ci": _ci([nb[j] if nb[j] is not None else math.inf for nb in n_boot]),
                "episodes_to_level_never_share": float(np.mean([nb[j] is None for nb in n_boot])),
            }
        i_cl, i_s = POLICIES.index("composite+learning"), POLICIES.index("scratch")
        # composite + learning never at the level: it is the slower one (-inf); the from-scratch
        # policy always reaches its own final level (its last window is that level)
        diff_boot = [None if nb[i_s] is None else (-math.inf if nb[i_cl] is None else nb[i_s] - nb[i_cl]) for nb in n_boot]
        final_diff = {f"{other} - scratch": dict(_mean_std_se(fin[other] - fin["scratch"]), ci=t_interval(fin[other] - fin["scratch"]))
                      for other in POLICIES if other != "scratch"}
        d_cl = fin["composite+learning"] - fin["composite"]
        final_diff["composite+learning - composite"] = dict(_mean_std_se(d_cl), ci=t_interval(d_cl))
        learning[col] = {
            "scratch_final_level": level,
            "window_episodes": k,
            "scratch_minus_composite_learning_episodes": (None if n_obs[i_cl] is None or n_obs[i_s] is None
                                                          else n_obs[i_s] - n_obs[i_cl]),
            "scratch_minus_composite_learning_ci": _ci(diff_boot),
            "final_differences": final_diff,
        }
    for name in POLICIES:
        sub = ep[ep.policy == name]
        policies[name].update(reached_share=float(sub.reached.mean()), fallback_share=float(sub.fallback_share.mean()),
                              mean_abs_policy_a=float(sub.mean_abs_policy_a.mean()))

    final_positions = compare_final_positions(cfg, results, runs, boot_runs, rng)
    claims = judge_claims(policies, learning, final_positions)

    # primitives: per-run mean at each checkpoint, then mean/std over runs
    per_run_p = pc.groupby(["primitive", "passive_episodes", "run"]).distance_m.mean()
    primitives = {}
    for i in sorted(pc.primitive.unique()):
        c = per_run_p.loc[i]
        checkpoints = sorted(c.index.get_level_values(0).unique())
        first, last = c.loc[checkpoints[0]], c.loc[checkpoints[-1]]
        primitives[str(int(i))] = {
            "cpg_only_m": _mean_std_se(first),
            "learned_m": _mean_std_se(last),
            "improvement_m": _mean_std_se(first - last.reindex(first.index)),
            "checkpoints": [int(v) for v in checkpoints],
        }
    held = np.array([[r["heldout"]["lstd"], r["heldout"]["regression"]] for r in results])  # (runs, 2, tasks)
    learn_s = [r["primitive_learning_s"] for r in results]
    comp = cfg.tasks()[1]
    return {
        "runs": n_runs,
        "mode": "two-process (plant and controller processes over Zenoh, lockstep)" if cfg.two_process
        else "in-process (plant and controller loops over transport.inproc, lockstep)",
        "policies": policies,
        "learning": learning,
        "final_positions": final_positions,
        "claims": claims,
        "primitives": primitives,
        "heldout_error": {"tasks": ["landmark 1", "landmark 2", "landmark 3", "composite"],
                          "lstd_mean": held[:, 0].mean(axis=0).tolist(), "lstd_max": held[:, 0].max(axis=0).tolist(),
                          "regression_mean": held[:, 1].mean(axis=0).tolist(), "folds": cfg.heldout_folds},
        "primitive_learning_wall_s": {"mean": float(np.mean(learn_s)), "max": float(np.max(learn_s)),
                                      "passive_episodes": cfg.passive_episodes},
        "value_weights_chosen": [r["value_weights"] for r in results],
        "value_candidates": len(cfg.value_candidates()),
        "B_mean": np.mean([r["B"] for r in results], axis=0).tolist(),
        "B_condition_max": float(max(r["B_condition"] for r in results)),
        "A_condition_max": float(max(r["A_condition"] for r in results)),
        "composite_target_m": comp.target_m.tolist(),
        "composite_peak_exp_minus_g": composite_peak(comp),
        "episode_wall_s_mean": float(np.mean([r["episode_wall_s"] for r in results])),
        "episodes_total": int(sum(r["episode_count"] for r in results)),
    }


def compare_final_positions(cfg: ExperimentConfig, results: list[dict], runs, boot_runs, rng, permutations: int = 999) -> dict:
    """Fig. 9 by numbers: every policy's final positions against the from-scratch optimum u*_z's.

    Per policy: ``energy_distance`` (m) of the pooled final positions (last ``final_episodes``
    of every run) to u*_z's, its bootstrap interval over runs, and a permutation p-value
    (episode e of a run is flown from the same start with the same noise by every policy, so
    the permutation swaps the two policies' labels within each such pair, and the matched pairs
    are left out of the between-sample mean); ``mean_shift_m``:
    the distance between the two mean final positions, with its interval."""
    import pandas as pd

    fp = pd.DataFrame([r for res in results for r in res["final_positions"]])
    ref = fp[fp.policy == "scratch"].sort_values(["run", "episode"])
    out = {}
    for name in POLICIES:
        if name == "scratch":
            continue
        oth = fp[fp.policy == name].sort_values(["run", "episode"])
        P = np.vstack([oth[["x_m", "y_m"]].to_numpy(), ref[["x_m", "y_m"]].to_numpy()])
        n = len(oth)
        D = np.linalg.norm(P[:, None] - P[None], axis=2)
        run_of = oth.run.to_numpy()
        x_all, y_all = np.arange(n), np.arange(n, 2 * n)
        ed = energy_distance(D, x_all, y_all, x_all, x_all)  # pair ids: episode e of both policies
        by_run = {r: np.flatnonzero(run_of == r) for r in runs}
        boot_ed, boot_shift = [], []
        for b in boot_runs:
            ix = np.concatenate([by_run[runs[i]] for i in b])
            boot_ed.append(energy_distance(D, ix, ix + n, ix, ix))
            boot_shift.append(float(np.linalg.norm(P[ix].mean(axis=0) - P[ix + n].mean(axis=0))))
        exceed = 0
        for _ in range(permutations):
            swap = rng.random(n) < 0.5
            xs = np.where(swap, y_all, x_all)
            ys = np.where(swap, x_all, y_all)
            exceed += energy_distance(D, xs, ys, x_all, x_all) >= ed - 1e-15
        out[name] = {
            "label": LABEL[name],
            "energy_distance_m": ed,
            "energy_distance_ci": _ci(boot_ed),
            "p_permutation": (1 + exceed) / (1 + permutations),
            "mean_shift_m": float(np.linalg.norm(P[:n].mean(axis=0) - P[n:].mean(axis=0))),
            "mean_shift_ci": _ci(boot_shift),
            "mean_position_m": P[:n].mean(axis=0).tolist(),
            "n": int(n),
        }
    out["scratch_mean_position_m"] = ref[["x_m", "y_m"]].to_numpy().mean(axis=0).tolist()
    return out


def _iv(ci, fmt: str = "{:+.3f}") -> str:
    """An interval as text: [lo, hi]; +inf (an episode count: never) as "never", -inf (a difference
    of counts whose subtrahend never got there) as "-∞"; "n/a" for none."""
    if ci is None:
        return "n/a"
    return "[" + ", ".join("never" if v == math.inf else ("-∞" if v == -math.inf else fmt.format(v)) for v in ci) + "]"


def _excludes_zero(ci) -> bool | None:
    return None if ci is None else bool(ci[0] > 0 or ci[1] < 0)


def judge_claims(policies: dict, learning: dict, fp: dict) -> list[dict]:
    """The paper's claims (Sec. IV-B, Fig. 8-9), each judged under the task cost (the paper's
    measure) and the distance to the composite target (ours): verdict True / False / None
    (the interval does not decide)."""
    claims = []
    for col, (label, unit) in MEASURES.items():
        L = learning[col]
        d = L["scratch_minus_composite_learning_episodes"]
        ci = L["scratch_minus_composite_learning_ci"]
        if not policies["scratch"][col]["improved"]:
            v, why = None, "the from-scratch policy did not improve measurably, so its final level says nothing"
        elif d is None:
            v, why = None, "a learning curve never reached the from-scratch final level"
        else:
            v = False if d <= 0 else (True if ci is not None and ci[0] > 0 else None)
            why = (f"composite + learning reached the from-scratch final level after "
                   f"{policies['composite+learning'][col]['episodes_to_level']} episodes, from scratch after "
                   f"{policies['scratch'][col]['episodes_to_level']}; difference {d} episodes {_iv(ci, '{:.0f}')}")
        claims.append({"claim": "composite + learning u'*_z learns faster than from scratch u*_z (Fig. 8)", "measure": col,
                       "verdict": v, "why": why})
        diff = L["final_differences"]["composite+learning - composite"]
        v = None if diff["ci"] is None else (True if diff["ci"][1] < 0 else (False if diff["ci"][0] >= 0 else None))
        claims.append({"claim": "further learning improves the composite u'_z (u'_z not optimal; Fig. 8)", "measure": col,
                       "verdict": v, "why": f"final composite+learning - composite = {diff['mean']:+.3f}{unit} {_iv(diff['ci'])}"})
        diff = L["final_differences"]["composite+learning - scratch"]
        v = None if diff["ci"] is None else (not _excludes_zero(diff["ci"]))
        claims.append({"claim": "u'*_z and u*_z eventually perform the same (Fig. 8)", "measure": col, "verdict": v,
                       "why": f"final composite+learning - scratch = {diff['mean']:+.3f}{unit} {_iv(diff['ci'])} "
                              "(holds if the interval contains 0, which is no proof of equality)"})
        diff = L["final_differences"]["value-weighted - scratch"]
        v = None if diff["ci"] is None else bool(diff["ci"][0] > 0)
        claims.append({"claim": "the value-weighted composite u'_v performs poorly (worse than u*_z)", "measure": col,
                       "verdict": v, "why": f"final value-weighted - scratch = {diff['mean']:+.3f}{unit} {_iv(diff['ci'])}"})
    cl, vw, co = fp["composite+learning"], fp["value-weighted"], fp["composite"]
    claims.append({"claim": "u'*_z ends in similar areas as u*_z (Fig. 9)", "measure": "final positions",
                   "verdict": bool(cl["p_permutation"] > 0.05),
                   "why": f"energy distance {cl['energy_distance_m']:.4f} m, permutation p = {cl['p_permutation']:.3f} "
                          "(holds if p > 0.05)"})
    claims.append({"claim": "u'_v ends quite differently from u*_z, more than u'*_z does (Fig. 9)", "measure": "final positions",
                   "verdict": bool(vw["p_permutation"] <= 0.05 and vw["energy_distance_ci"] is not None
                                   and vw["energy_distance_ci"][0] > cl["energy_distance_m"]),
                   "why": f"energy distance {vw['energy_distance_m']:.4f} m {_iv(vw['energy_distance_ci'], '{:.4f}')}, "
                          f"p = {vw['p_permutation']:.3f}, against {cl['energy_distance_m']:.4f} m for u'*_z"})
    claims.append({"claim": "u'_z ends slightly differently from u*_z (Fig. 9)", "measure": "final positions",
                   "verdict": None,
                   "why": f"energy distance {co['energy_distance_m']:.4f} m {_iv(co['energy_distance_ci'], '{:.4f}')}, "
                          f"p = {co['p_permutation']:.3f}; \"slightly\" has no threshold, so this is reported, not judged"})
    for c in claims:
        c["measure_label"] = MEASURE_NAMES[c["measure"]]
    return claims
