"""The headline numbers from the runs' records (pure functions of the records).

Every policy is judged on the **paired evaluation set** (:func:`hil.learn_lmdp.runs.fly_composite_task`):
the same ``paired_episodes`` starts and noise seeds for every policy and checkpoint of a run, so
differences between policies are paired within a run, and a run's value is its mean over
those episodes. Measures of an episode: the **distance** of its end point to the composite
target, where exp(-g') peaks (the paper's measure, Fig. 6 and 8), and beside it the LMDP's
**task cost** (state + control + terminal cost) and its terminal part **g'** (eq. 14).

Statistics named before the full run (docs/quadruped.md):

- *learns faster* (Fig. 8): the paired difference of distance, from scratch minus composite +
  learning, at :data:`FASTER_AT` learning episodes, its 95 % Student-t interval over runs.
  Supported if both intervals are above 0; not supported if either is below 0, or both lie
  within ±:data:`EQUIVALENCE_M`; otherwise undecided.
- *the same eventually*: composite + learning minus from scratch at the last checkpoint:
  supported if the interval lies within ±:data:`EQUIVALENCE_M`, not supported if it excludes
  0, else undecided.
- *further learning improves u'_z*: composite + learning at the last checkpoint minus the
  composite: supported if the interval is below 0, not supported if above, else undecided.
- *u'_v performs poorly*: value-weighted minus from scratch at the last checkpoint: supported
  if above 0, not supported if below, else undecided.
- Fig. 9: the **energy distance** (m) of each policy's end-point distribution (the paired
  set, learners at the last checkpoint) to u*_z's, with a bootstrap interval over runs.
  *u'_v ends quite differently from u*_z, more than u'*_z*: the bootstrap interval of
  ED(u'_v) - ED(u'*_z) above 0 (supported), below 0 (not supported), else undecided; the
  same for u'_z against u'*_z (*u'_z slightly different, u'*_z similar*).

Intervals are 95 %: Student-t over runs for means of per-run values and paired per-run
differences; percentile intervals of a bootstrap over runs (a resample keeps a run's
episodes of all policies together) for energy distances. With few runs a bootstrap
interval is too narrow; the t-interval is not.
"""

from __future__ import annotations

import math

import numpy as np

from hil.learn_lmdp.settings import LABEL, LEARNING, POLICIES, ExperimentConfig
from plant.quadruped_tasks import composite_peak

#: The measures of a composite-task episode: column -> (label, unit).
MEASURES = {"distance_m": ("distance to the composite target (where exp(-g') peaks)", " m"),
            "cost": ("task cost (state + control + terminal cost g')", ""),
            "cost_terminal": ("terminal cost g' (eq. 14)", "")}
#: Checkpoints (learning episodes) of the named "learns faster" statistic.
FASTER_AT = (5, 10)
#: Half-width (m) within which two end-point distances count as the same.
EQUIVALENCE_M = 0.02
#: What the paired set holds besides the learners: the bases and the fixed policies.
EVALUATED = ("cpg",) + POLICIES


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


def _per_run(pr, policy: str, checkpoint: int, col: str, runs) -> np.ndarray:
    sel = pr[(pr.policy == policy) & (pr.checkpoint == checkpoint)]
    return sel.groupby("run")[col].mean().reindex(runs).to_numpy()


def _stat(v) -> dict:
    v = np.asarray(v, dtype=float)
    return dict(_mean_std_se(v), ci=t_interval(v))


def summarise(cfg: ExperimentConfig, results: list[dict]) -> dict:
    """The headline numbers of one layout's runs (pure; used by the report and tests).

    ``curves[policy][checkpoint][measure]``: mean / std / SE / t-interval over runs of the
    per-run means on the paired set (fixed policies at checkpoint 0 only); ``differences``:
    the paired per-run differences the claims use; ``final_positions``: the Fig. 9 energy
    distances; ``claims``: the verdicts (module docstring)."""
    import pandas as pd

    pr = pd.DataFrame([r for res in results for r in res["paired"]])
    runs = sorted(pr.run.unique())
    checks = cfg.eval_checkpoints()
    last = checks[-1]
    curves: dict = {}
    for name in EVALUATED:
        curves[name] = {}
        for c in (checks if name in LEARNING else [0]):
            curves[name][str(c)] = {col: _stat(_per_run(pr, name, c, col, runs)) for col in MEASURES}
            curves[name][str(c)]["copied"] = bool(pr[(pr.policy == name) & (pr.checkpoint == c)].copied.all())

    def d(a, ca, b, cb, col):
        return _stat(_per_run(pr, a, ca, col, runs) - _per_run(pr, b, cb, col, runs))

    differences: dict = {col: {} for col in MEASURES}
    for col in MEASURES:
        D = differences[col]
        for c in checks:
            D[f"scratch - composite+learning @{c}"] = d("scratch", c, "composite+learning", c, col)
        D["composite+learning - scratch @last"] = d("composite+learning", last, "scratch", last, col)
        D["composite+learning @last - composite"] = d("composite+learning", last, "composite", 0, col)
        D["composite - cpg"] = d("composite", 0, "cpg", 0, col)
        D["scratch @last - cpg"] = d("scratch", last, "cpg", 0, col)
        for vw in ("value-weighted", "value-weighted-eq14"):
            D[f"{vw} - scratch @last"] = d(vw, 0, "scratch", last, col)
            D[f"{vw} - composite"] = d(vw, 0, "composite", 0, col)
    rng = np.random.default_rng([cfg.seed, 17])
    boot_runs = [rng.choice(len(runs), len(runs), replace=True) for _ in range(cfg.bootstrap_samples)]
    fp = compare_final_positions(pr, runs, last, boot_runs, rng)
    claims = judge_claims(cfg, differences, fp, last)
    pc = pd.DataFrame([r for res in results for r in res["primitive_curves"]])
    primitives = {}
    for i in sorted(pc.primitive.unique()):
        sub = pc[pc.primitive == i]
        held = sub[sub.source == "held"].groupby("run").distance_m.mean()
        ev = sub[sub.source == "eval"].groupby("run").distance_m.mean()
        primitives[str(int(i))] = {"cpg_only_m": _mean_std_se(held),
                                   "learned_m": _mean_std_se(ev) if len(ev) else None,
                                   "improvement_m": _mean_std_se((held - ev).dropna()) if len(ev) else None}
    held = [r["heldout"] for r in results if r["heldout"] is not None]
    comp = cfg.tasks()[1]
    tr = pd.DataFrame([r for res in results for r in res["episodes"]])
    passive_y = pc[pc.source == "held"]
    cpg_end = pr[(pr.policy == "cpg")][["x_m", "y_m"]].to_numpy()
    return {
        "layout": cfg.layout,
        "landmarks_m": [list(v) for v in comp.landmarks_m],
        "runs": len(runs),
        "mode": "two-process (plant and controller processes over Zenoh, lockstep)" if cfg.two_process
        else "in-process (plant and controller loops over transport.inproc, lockstep)",
        "checkpoints": checks,
        "curves": curves,
        "differences": differences,
        "final_positions": fp,
        "claims": claims,
        "primitives": primitives,
        "headroom": {
            "cpg_mean_end_m": cpg_end.mean(axis=0).tolist(),
            "cpg_end_y_std_m": float(cpg_end[:, 1].std(ddof=1)) if len(cpg_end) > 1 else math.nan,
            "cpg_distance_to_target_m": float(np.linalg.norm(cpg_end.mean(axis=0) - comp.target_m)),
            "exp_minus_g_at_cpg_mean_end": float(math.exp(-comp.terminal_cost(cpg_end.mean(axis=0)))),
            "passive_episodes": int(len(passive_y)),
        },
        "learning_fallback_share": {name: float(tr[tr.policy == name].fallback_share.mean()) for name in LEARNING} if len(tr) else {},
        "heldout_error": None if not held else {
            "tasks": ["landmark 1", "landmark 2", "landmark 3", "composite"],
            "lstd_mean": np.mean([h["lstd"] for h in held], axis=0).tolist(),
            "lstd_max": np.max([h["lstd"] for h in held], axis=0).tolist(),
            "regression_mean": np.mean([h["regression"] for h in held], axis=0).tolist(), "folds": cfg.heldout_folds},
        "primitive_learning_wall_s": {"mean": float(np.mean([r["primitive_learning_s"] for r in results])),
                                      "max": float(np.max([r["primitive_learning_s"] for r in results])),
                                      "episodes": 3 * cfg.primitive_episodes},
        "value_weights_chosen": [r["value_weights"] for r in results],
        "value_candidates": len(cfg.value_candidates()),
        "value_search_criterion": (f"lowest mean task cost over {cfg.value_search_episodes} episodes per candidate, "
                                   "on the search's own starts and noise seeds (not the paired set)"),
        "B_mean": np.mean([r["B"] for r in results], axis=0).tolist(),
        "B_condition_max": float(max(r["B_condition"] for r in results)),
        "A_condition_max": float(max(r["A_condition"] for r in results)),
        "composite_target_m": comp.target_m.tolist(),
        "composite_peak_exp_minus_g": composite_peak(comp),
        "episode_wall_s_mean": float(np.mean([r["episode_wall_s"] for r in results])),
        "episodes_total": int(sum(r["episode_count"] for r in results)),
    }


FIG9 = ("composite", "composite+learning", "value-weighted", "value-weighted-eq14")


def compare_final_positions(pr, runs, last: int, boot_runs, rng, permutations: int = 999) -> dict:
    """Fig. 9 by numbers: the end points on the paired set of u'_z, u'*_z (at the last checkpoint),
    u'_v (searched and eq. 14's weights) against u*_z's (at the last checkpoint).

    Per policy: ``energy_distance_m`` of the end-point distributions (:func:`energy_distance`,
    matched pairs, episode e of a run from the same start and noise, left out of the between
    mean), its bootstrap interval over runs, a permutation p-value (labels swapped within
    matched pairs), and ``mean_shift_m``; ``differences``: ED(policy) - ED(u'*_z) with its
    bootstrap interval (the same resamples)."""
    def points(name, c):
        sel = pr[(pr.policy == name) & (pr.checkpoint == c)].sort_values(["run", "eval"])
        return sel[["x_m", "y_m"]].to_numpy(), sel.run.to_numpy()

    ref, ref_runs = points("scratch", last)
    n = len(ref)
    by_run = {r: np.flatnonzero(ref_runs == r) for r in runs}
    out: dict = {}
    boots: dict = {}
    for name in FIG9:
        P0, _ = points(name, last if name in LEARNING else 0)
        P = np.vstack([P0, ref])
        D = np.linalg.norm(P[:, None] - P[None], axis=2)
        x_all, y_all = np.arange(n), np.arange(n, 2 * n)
        ed = energy_distance(D, x_all, y_all, x_all, x_all)
        boot_ed, boot_shift = [], []
        for b in boot_runs:
            ix = np.concatenate([by_run[runs[i]] for i in b])
            boot_ed.append(energy_distance(D, ix, ix + n, ix, ix))
            boot_shift.append(float(np.linalg.norm(P[ix].mean(axis=0) - P[ix + n].mean(axis=0))))
        exceed = 0
        for _ in range(permutations):
            swap = rng.random(n) < 0.5
            exceed += energy_distance(D, np.where(swap, y_all, x_all), np.where(swap, x_all, y_all), x_all, x_all) >= ed - 1e-15
        boots[name] = np.array(boot_ed)
        out[name] = {"label": LABEL[name], "energy_distance_m": ed, "energy_distance_ci": _ci(boot_ed),
                     "p_permutation": (1 + exceed) / (1 + permutations),
                     "mean_shift_m": float(np.linalg.norm(P0.mean(axis=0) - ref.mean(axis=0))),
                     "mean_shift_ci": _ci(boot_shift), "mean_position_m": P0.mean(axis=0).tolist(), "n": int(n)}
    for name in FIG9:
        if name != "composite+learning":
            diff = boots[name] - boots["composite+learning"]
            out[name]["minus_composite_learning"] = {"mean": out[name]["energy_distance_m"] - out["composite+learning"]["energy_distance_m"],
                                                     "ci": _ci(diff)}
    out["scratch_mean_position_m"] = ref.mean(axis=0).tolist()
    return out


def _iv(ci, fmt: str = "{:+.3f}") -> str:
    """An interval as text: [lo, hi]; +inf (an episode count: never) as "never", -inf (a difference
    of counts whose subtrahend never got there) as "-∞"; "n/a" for none."""
    if ci is None:
        return "n/a"
    return "[" + ", ".join("never" if v == math.inf else ("-∞" if v == -math.inf else fmt.format(v)) for v in ci) + "]"


def _excludes_zero(ci) -> bool | None:
    return None if ci is None else bool(ci[0] > 0 or ci[1] < 0)


def _above(ci) -> bool | None:
    """True if the interval is above 0, False if below, None if it contains 0 (or is missing)."""
    if ci is None:
        return None
    return True if ci[0] > 0 else (False if ci[1] < 0 else None)


def _within(ci, margin: float) -> bool:
    return ci is not None and -margin < ci[0] and ci[1] < margin


def judge_claims(cfg: ExperimentConfig, differences: dict, fp: dict, last: int) -> list[dict]:
    """The paper's claims (Sec. IV-B, Fig. 8-9) by the statistics named in the module docstring:
    verdict True (supported) / False (not supported) / None (undecided by the interval).
    Each Fig. 8 claim is judged by distance, its task cost and g' differences reported beside."""
    D = differences["distance_m"]

    def beside(key: str) -> str:
        return "; ".join(f"{MEASURES[col][0].split(' (')[0]} {differences[col][key]['mean']:+.3f} {_iv(differences[col][key]['ci'])}"
                         for col in ("cost", "cost_terminal"))

    claims = []
    at = [c for c in FASTER_AT if f"scratch - composite+learning @{c}" in D]
    stats = [D[f"scratch - composite+learning @{c}"] for c in at]
    if not at:
        v, why = None, f"no checkpoint among {FASTER_AT} in this run"
    else:
        lows = [s["ci"] for s in stats]
        if any(ci is None for ci in lows):
            v = None
        elif all(ci[0] > 0 for ci in lows):
            v = True
        elif any(ci[1] < 0 for ci in lows) or all(_within(ci, EQUIVALENCE_M) for ci in lows):
            v = False
        else:
            v = None
        why = "; ".join(f"scratch - composite+learning after {c} episodes {s['mean']:+.3f} m {_iv(s['ci'])}" for c, s in zip(at, stats))
    claims.append({"claim": "composite + learning u'*_z learns faster than from scratch u*_z (Fig. 8)", "verdict": v,
                   "why": why + " (supported if every interval > 0)",
                   "beside": "; ".join(f"@{c}: {beside(f'scratch - composite+learning @{c}')}" for c in at)})
    s = D["composite+learning - scratch @last"]
    v = True if _within(s["ci"], EQUIVALENCE_M) else (False if _above(s["ci"]) is not None else None)
    claims.append({"claim": "u'*_z and u*_z eventually perform the same (Fig. 8)", "verdict": v,
                   "why": f"composite+learning - scratch after {last} episodes {s['mean']:+.3f} m {_iv(s['ci'])} "
                          f"(supported if within ±{EQUIVALENCE_M} m, not if it excludes 0)",
                   "beside": beside("composite+learning - scratch @last")})
    s = D["composite+learning @last - composite"]
    a = _above(s["ci"])
    claims.append({"claim": "further learning improves the composite u'_z (u'_z not optimal; Fig. 8)",
                   "verdict": None if a is None else (not a),
                   "why": f"composite+learning after {last} episodes - composite {s['mean']:+.3f} m {_iv(s['ci'])} (supported if < 0)",
                   "beside": beside("composite+learning @last - composite")})
    for vw, label in (("value-weighted", "searched weights"), ("value-weighted-eq14", "eq. 14's weights")):
        s = D[f"{vw} - scratch @last"]
        claims.append({"claim": f"the value-weighted composite u'_v ({label}) performs poorly (worse than u*_z)",
                       "verdict": _above(s["ci"]),
                       "why": f"{vw} - scratch after {last} episodes {s['mean']:+.3f} m {_iv(s['ci'])} (supported if > 0)",
                       "beside": beside(f"{vw} - scratch @last")})
    cl = fp["composite+learning"]
    for vw, label in (("value-weighted", "searched weights"), ("value-weighted-eq14", "eq. 14's weights")):
        s = fp[vw]["minus_composite_learning"]
        claims.append({"claim": f"u'_v ({label}) ends quite differently from u*_z, more than u'*_z does (Fig. 9)",
                       "verdict": _above(s["ci"]),
                       "why": f"energy distance to u*_z {fp[vw]['energy_distance_m']:.4f} m against {cl['energy_distance_m']:.4f} m "
                              f"for u'*_z; difference {s['mean']:+.4f} m {_iv(s['ci'], '{:+.4f}')} (supported if > 0)",
                       "beside": f"p (u'_v = u*_z, permutation) = {fp[vw]['p_permutation']:.3f}"})
    s = fp["composite"]["minus_composite_learning"]
    claims.append({"claim": "u'_z ends slightly differently from u*_z, u'*_z in similar areas (Fig. 9)",
                   "verdict": _above(s["ci"]),
                   "why": f"energy distance to u*_z {fp['composite']['energy_distance_m']:.4f} m for u'_z against "
                          f"{cl['energy_distance_m']:.4f} m for u'*_z; difference {s['mean']:+.4f} m {_iv(s['ci'], '{:+.4f}')} "
                          "(supported if > 0)",
                   "beside": f"p (u'*_z = u*_z, permutation) = {cl['p_permutation']:.3f}"})
    return claims
