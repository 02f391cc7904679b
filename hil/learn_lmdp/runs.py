"""One run of the quadruped's LMDP protocol (LMDP paper Sec. IV): learn the primitives from passive walks,
search the value-weighted weights, then fly the four composite-task policies, the two learning ones
learning as they go. ``evaluate=False`` flies only the episodes the learned parameters depend on
(what ``hil learn --task quadruped`` does); ``hil experiment quadruped`` flies the measuring ones too."""

from __future__ import annotations

import logging
import time
from typing import Any

import numpy as np

from controller.lmdp_quadruped import PolicyTerm, WalkerPolicy
from controller.lmdp_learning import (Transitions, add_episode, episode_cost, fit_input_matrix, heldout_error,
                                     importance_ratios, learner_for, transitions)
from hil.learn_lmdp.episodes import Episode, EpisodeSpec, ExperimentError, InprocRunner
from hil.learn_lmdp.params import params_dict
from hil.learn_lmdp.settings import POLICIES, ExperimentConfig

log = logging.getLogger(__name__)


def _seeds(cfg: ExperimentConfig, run: int) -> np.random.SeedSequence:
    return np.random.SeedSequence([cfg.seed, run])


def _ints(ss: np.random.SeedSequence, n: int) -> list[int]:
    return [int(v) for v in ss.generate_state(n, dtype=np.uint32)]


def checkpoints(cfg: ExperimentConfig) -> list[int]:
    """The passive-episode counts after which the primitives are solved (and, when evaluating, flown)."""
    return sorted(set(range(cfg.eval_every, cfg.passive_episodes + 1, cfg.eval_every)) | {cfg.passive_episodes})


def progress_ticks(cfg: ExperimentConfig, evaluate: bool = True) -> int:
    """How many times :func:`run_one` calls ``progress``: once per episode, once per value-weight
    candidate (its ``value_search_episodes`` count as one); at most this many when a checkpoint
    cannot evaluate yet (too few episodes for B)."""
    n = cfg.passive_episodes + len(cfg.value_candidates()) + 2 * cfg.composite_episodes
    if evaluate:
        n += 3 * cfg.eval_episodes * len(checkpoints(cfg)) + 2 * cfg.composite_episodes
    return n


def run_one(cfg: ExperimentConfig, run: int, progress=None, *, evaluate: bool = True, make_runner=None) -> dict:
    """One complete run (all phases); returns plain records (lists of dicts) and numbers.

    ``out["params"]``: the learned policies as a params dict (``controller.lmdp_controller``).
    ``evaluate=False`` skips the episodes that only measure (the primitives' evaluations and
    the fixed composite-task policies); the learned params are the same either way, because
    every phase draws its seeds from its own branch of the run's seed sequence.
    ``progress``: called with no argument once per episode flown (or None).
    ``make_runner(cfg)``: what flies the episodes (``run(EpisodeSpec) -> Episode``, ``close()``);
    default :class:`~hil.learn_lmdp.episodes.InprocRunner`. ``cfg.two_process`` needs the
    experiment's runner (``hil.experiments.quadruped.episodes.make_runner``)."""
    if make_runner is None:
        if cfg.two_process:
            raise ValueError("two_process=True: pass make_runner (hil.experiments.quadruped.episodes.make_runner); "
                             "the in-process runner flies both loops in this process")
        make_runner = InprocRunner
    ss_passive, ss_eval, ss_search, ss_comp = _seeds(cfg, run).spawn(4)
    inner = make_runner(cfg)
    out: dict[str, Any] = {"run": run, "primitive_curves": [], "primitive_positions": [], "episodes": [], "final_positions": []}
    tick = progress or (lambda: None)
    walls: list[float] = []

    class _Counting:
        def run(self, spec: EpisodeSpec) -> Episode:
            ep = inner.run(spec)
            walls.append(ep.wall_s)
            return ep

    runner = _Counting()
    basis = cfg.basis()
    try:
        W, B = learn_primitives(cfg, run, runner, ss_passive, ss_eval, out, tick, evaluate)
        value_w = search_value_weights(cfg, run, runner, W, B, ss_search, out, tick)
        fits = fly_composite_task(cfg, run, runner, W, B, value_w, ss_comp, out, tick, evaluate)
        out["params"] = params_dict(cfg, basis, B, W, value_w, fits["composite+learning"], fits["scratch"],
                                    seed=cfg.seed, run=run)
    finally:
        inner.close()
    out["episode_count"] = len(walls)
    out["episode_wall_s"] = float(np.mean(walls)) if walls else 0.0
    return out


def learn_primitives(cfg: ExperimentConfig, run: int, runner, ss_passive, ss_eval, out: dict, tick, evaluate: bool):
    """Phase 1: passive episodes -> the three primitives (shared A, eq. 20-21) and B (eq. 22),
    evaluated every ``eval_every`` episodes (Fig. 6-7). Returns (W (3, N_z), B)."""
    walker = cfg.spec
    basis = cfg.basis()
    prims, comp = cfg.tasks()
    passive_seeds = np.array(_ints(ss_passive, 2 * cfg.passive_episodes)).reshape(-1, 2)
    t0 = time.perf_counter()
    learner = learner_for(basis, prims, cfg.ridge)
    samples: list[Transitions] = []
    checks = checkpoints(cfg)
    eval_ss = ss_eval.spawn(len(checks))
    dyn = None
    learn_s = 0.0
    for n, (start, noise) in enumerate(passive_seeds, start=1):
        t_learn = time.perf_counter()
        ep = runner.run(EpisodeSpec(None, int(start), int(noise), cfg.noise_std))
        tick()
        tr = transitions(ep, walker)
        samples.append(tr)
        add_episode(learner, basis, prims, tr)
        learn_s += time.perf_counter() - t_learn
        for i, task in enumerate(prims):
            out["primitive_curves"].append({"run": run, "primitive": i + 1, "passive_episodes": 0, "eval": n - 1,
                                            "distance_m": task.distance_m(ep.end_position), "source": "passive"})
        if n not in checks or (not evaluate and n != cfg.passive_episodes):
            continue
        t_learn = time.perf_counter()
        fit = learner.solve()
        try:
            dyn = fit_input_matrix(samples, walker.h_s)
        except ValueError as exc:  # too few full-length steps yet, or a degenerate design
            if n == cfg.passive_episodes:
                raise ExperimentError(f"run {run}: B (eq. 22) cannot be estimated from {n} passive episodes: {exc}") from None
            log.warning("run %d: B not estimable after %d passive episodes (%s); primitives not evaluated", run, n, exc)
            continue
        learn_s += time.perf_counter() - t_learn
        if fit is None:
            log.warning("run %d: A is still degenerate after %d passive episodes; primitives not evaluated", run, n)
            continue
        final = n == cfg.passive_episodes
        if not evaluate:
            continue
        seeds = np.array(_ints(eval_ss[checks.index(n)], 2 * cfg.eval_episodes * len(prims))).reshape(len(prims), -1, 2)
        for i, task in enumerate(prims):
            policy = WalkerPolicy(basis, dyn.B, cfg.sigma, base=(PolicyTerm("primitive", fit.w[i]),))
            for e, (start, noise) in enumerate(seeds[i]):
                ev = runner.run(EpisodeSpec(policy, int(start), int(noise), cfg.noise_std))
                tick()
                out["primitive_curves"].append({"run": run, "primitive": i + 1, "passive_episodes": n, "eval": e,
                                                "distance_m": task.distance_m(ev.end_position), "source": "policy"})
                if final:
                    out["primitive_positions"].append({"run": run, "primitive": i + 1, "eval": e,
                                                       "x_m": float(ev.end_position[0]), "y_m": float(ev.end_position[1]),
                                                       "reached": ev.reached})
    out["primitive_learning_s"] = learn_s  # passive episodes, LSTD updates and solves, B: no evaluation episodes
    out["primitive_episodes_s"] = time.perf_counter() - t0
    if learner.fit is None or dyn is None:
        raise ExperimentError(f"run {run}: the primitives could not be learned from {cfg.passive_episodes} passive episodes "
                              "(A degenerate: add episodes or set ridge > 0)")
    W = learner.fit.w
    out["B"] = dyn.B.tolist()
    out["B_condition"] = dyn.condition_number
    out["A_condition"] = learner.fit.condition_number
    out["W"] = W.tolist()
    out["heldout"] = heldout_error(basis, samples, tuple(prims) + (comp,), cfg.ridge, cfg.heldout_folds)
    return W, dyn.B


def search_value_weights(cfg: ExperimentConfig, run: int, runner, W, B, ss_search, out: dict, tick) -> np.ndarray:
    """Phase 2: the value-weighted weights of eq. (18) by exhaustive search over ``cfg.value_grid``
    on the composite task's cost. Returns the chosen weights (3,)."""
    walker = cfg.spec
    basis = cfg.basis()
    comp = cfg.tasks()[1]
    search_seeds = np.array(_ints(ss_search, 2 * cfg.value_search_episodes)).reshape(-1, 2)
    out["value_search"] = []
    for w_v in cfg.value_candidates():
        pol = WalkerPolicy(basis, B, cfg.sigma, base=(PolicyTerm("value_weighted", W, w_v),))
        costs, dists = [], []
        for a, b in search_seeds:
            ep = runner.run(EpisodeSpec(pol, int(a), int(b), cfg.noise_std))
            costs.append(episode_cost(transitions(ep, walker), comp, cfg.noise_std, walker.h_s, walker.a_max)["total"])
            dists.append(comp.distance_m(ep.end_position))
        tick()
        out["value_search"].append({"run": run, "w1": w_v[0], "w2": w_v[1], "w3": w_v[2],
                                    "cost": float(np.mean(costs)), "distance_m": float(np.mean(dists))})
    best = min(out["value_search"], key=lambda r: r["cost"])  # the first of equal costs, in grid order
    value_w = np.array([best["w1"], best["w2"], best["w3"]])
    out["value_weights"] = value_w.tolist()
    return value_w


def fly_composite_task(cfg: ExperimentConfig, run: int, runner, W, B, value_w, ss_comp, out: dict, tick,
                       evaluate: bool) -> dict:
    """Phase 3: the four policies on the composite task, ``composite_episodes`` each, the two
    learning ones learning as they go (Fig. 8-9). Returns the learned corrections' weights
    {"composite+learning": (N_z,) or None, "scratch": ...}."""
    walker = cfg.spec
    basis = cfg.basis()
    comp = cfg.tasks()[1]
    w_mix = np.asarray(cfg.weights, dtype=float)
    composite = PolicyTerm("composite", W, w_mix)
    fixed = {
        "composite": WalkerPolicy(basis, B, cfg.sigma, base=(composite,)),
        "value-weighted": WalkerPolicy(basis, B, cfg.sigma, base=(PolicyTerm("value_weighted", W, value_w),)),
    }
    learners = {
        "composite+learning": (WalkerPolicy(basis, B, cfg.sigma, base=(composite,)), learner_for(basis, [comp], cfg.ridge)),
        "scratch": (WalkerPolicy(basis, B, cfg.sigma), learner_for(basis, [comp], cfg.ridge)),
    }
    comp_seeds = np.array(_ints(ss_comp, 2 * cfg.composite_episodes)).reshape(-1, 2)
    for name in POLICIES:
        if not evaluate and name in fixed:
            continue
        for e, (start, noise) in enumerate(comp_seeds):
            if name in fixed:
                policy = fixed[name]
            else:
                policy0, lrn = learners[name]
                corr = None if lrn.fit is None else PolicyTerm("primitive", lrn.fit.w[0])
                policy = policy0.with_correction(corr)
            ep = runner.run(EpisodeSpec(policy, int(start), int(noise), cfg.noise_std))
            tick()
            tr = transitions(ep, walker)
            if name in learners:
                lrn = learners[name][1]
                add_episode(lrn, basis, [comp], tr, rho=importance_ratios(tr, cfg.sigma, walker.h_s, walker.a_max))
                lrn.solve()
            dec = ep.decisions
            some = len(dec["tick"]) > 0
            cost = episode_cost(tr, comp, cfg.noise_std, walker.h_s, walker.a_max)
            row = {"run": run, "policy": name, "episode": e + 1, "cost": cost["total"], "cost_state": cost["state"],
                   "cost_control": cost["control"], "cost_terminal": cost["terminal"],
                   "cost_control_unclipped": cost["control_unclipped"],
                   "distance_m": comp.distance_m(ep.end_position),
                   "x_m": float(ep.end_position[0]), "y_m": float(ep.end_position[1]), "reached": ep.reached,
                   "t_end_s": (len(ep.X) - 1) / cfg.rate_hz,
                   "fallback_share": float(np.mean(dec["fallbacks"] > 0)) if some else 0.0,
                   "mean_abs_policy_a": float(np.mean(np.abs(dec["base"] + dec["correction"]))) if some else 0.0}
            out["episodes"].append(row)
            if e >= cfg.composite_episodes - cfg.final_episodes:
                out["final_positions"].append({k: row[k] for k in ("run", "policy", "episode", "x_m", "y_m", "distance_m", "cost", "reached")})
    for name, (_, lrn) in learners.items():
        out[f"{name}_A_condition"] = None if lrn.fit is None else lrn.fit.condition_number
        out[f"{name}_failed_solves"] = lrn.failed_solves
    return {name: (None if lrn.fit is None else lrn.fit.w[0]) for name, (_, lrn) in learners.items()}
