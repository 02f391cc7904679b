"""One run of the quadruped's LMDP protocol (LMDP paper Sec. IV): learn each primitive on its own task,
search the value-weighted weights, then learn the composite task from the composite (u'*_z) and
from scratch (u*_z). ``evaluate=False`` flies only the episodes the learned parameters depend on
(what ``hil learn --task quadruped`` does); ``hil experiment quadruped`` flies the measuring ones
too: the primitives' evaluation (Fig. 7) and the paired evaluation set of the composite task
(Fig. 8-9), the same starts and noise seeds for every policy and checkpoint."""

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
from hil.learn_lmdp.settings import LEARNING, ExperimentConfig

log = logging.getLogger(__name__)


def _seeds(cfg: ExperimentConfig, run: int) -> np.random.SeedSequence:
    return np.random.SeedSequence([cfg.seed, run])


def _ints(ss: np.random.SeedSequence, n: int) -> list[int]:
    return [int(v) for v in ss.generate_state(n, dtype=np.uint32)]


def progress_ticks(cfg: ExperimentConfig, evaluate: bool = True) -> int:
    """How many times :func:`run_one` calls ``progress`` at most: once per episode flown, once per
    value-weight candidate (its ``value_search_episodes`` count as one). A paired evaluation of
    a learner whose correction is still held is not flown (it is its base's, copied), so it
    counts nothing; fewer ticks also come when a fit is degenerate."""
    n = 3 * cfg.primitive_episodes + len(cfg.value_candidates()) + len(LEARNING) * cfg.composite_episodes
    if evaluate:
        flown = [c for c in cfg.eval_checkpoints() if c >= cfg.hold_episodes and c > 0]
        n += 3 * cfg.eval_episodes + cfg.paired_episodes * (4 + len(LEARNING) * len(flown))
    return n


def run_one(cfg: ExperimentConfig, run: int, progress=None, *, evaluate: bool = True, make_runner=None) -> dict:
    """One complete run (all phases); returns plain records (lists of dicts) and numbers.

    ``out["params"]``: the learned policies as a params dict (``controller.lmdp_controller``).
    ``evaluate=False`` skips the episodes that only measure (the primitives' evaluation and the
    paired evaluation set); the learned params are the same either way, because every phase
    draws its seeds from its own branch of the run's seed sequence.
    ``progress``: called with no argument once per episode flown (or None).
    ``make_runner(cfg)``: what flies the episodes (``run(EpisodeSpec) -> Episode``, ``close()``);
    default :class:`~hil.learn_lmdp.episodes.InprocRunner`. ``cfg.two_process`` needs the
    experiment's runner (``hil.experiments.quadruped.episodes.make_runner``)."""
    if make_runner is None:
        if cfg.two_process:
            raise ValueError("two_process=True: pass make_runner (hil.experiments.quadruped.episodes.make_runner); "
                             "the in-process runner flies both loops in this process")
        make_runner = InprocRunner
    ss_passive, ss_eval, ss_search, ss_comp, ss_paired = _seeds(cfg, run).spawn(5)
    inner = make_runner(cfg)
    out: dict[str, Any] = {"run": run, "layout": cfg.layout, "primitive_curves": [], "primitive_positions": [],
                           "episodes": [], "paired": []}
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
        fits = fly_composite_task(cfg, run, runner, W, B, value_w, ss_comp, ss_paired, out, tick, evaluate)
        out["params"] = params_dict(cfg, basis, B, W, value_w, fits["composite+learning"], fits["scratch"],
                                    seed=cfg.seed, run=run)
    finally:
        inner.close()
    out["episode_count"] = len(walls)
    out["episode_wall_s"] = float(np.mean(walls)) if walls else 0.0
    return out


def _policy_with(base: WalkerPolicy, lrn, n_done: int, hold: int) -> WalkerPolicy:
    """``base`` with the learner's correction, once it has ``hold`` episodes and a fit (else ``base``)."""
    if n_done < hold or lrn.fit is None:
        return base
    return base.with_correction(PolicyTerm("primitive", lrn.fit.w[0]))


def learn_primitives(cfg: ExperimentConfig, run: int, runner, ss_passive, ss_eval, out: dict, tick, evaluate: bool):
    """Phase 1: each primitive learned on its own task (LMDP paper Sec. IV-B), ``primitive_episodes``
    each, the three in turn: its own LSTD statistics (eq. 20-21) from its own episodes, flown
    with the CPG plus its current correction (held for the first ``hold_episodes``, which are
    passive walks) and reweighted to the CPG's dynamics by ρ. B (eq. 22) is estimated from the
    passive episodes of all three once they are flown, before any correction is. Afterwards each
    primitive is evaluated on ``eval_episodes`` episodes (Fig. 7). Returns (W (3, N_z), B)."""
    walker = cfg.spec
    basis = cfg.basis()
    prims, comp = cfg.tasks()
    P, hold = cfg.primitive_episodes, cfg.hold_episodes
    seeds = np.array(_ints(ss_passive, 2 * P * len(prims))).reshape(P, len(prims), 2)
    t0 = time.perf_counter()
    learners = [learner_for(basis, [task], cfg.ridge) for task in prims]
    passive: list[Transitions] = []
    base = None
    learn_s = 0.0
    for n in range(1, P + 1):
        for i, task in enumerate(prims):
            t_learn = time.perf_counter()
            policy = None if base is None else _policy_with(base, learners[i], n - 1, hold)
            if policy is not None and policy.correction is None:
                policy = None  # the CPG alone: the same episode as a WalkerPolicy without terms
            ep = runner.run(EpisodeSpec(policy, int(seeds[n - 1, i, 0]), int(seeds[n - 1, i, 1]), cfg.noise_std))
            tick()
            tr = transitions(ep, walker)
            rho = None if policy is None else importance_ratios(tr, cfg.sigma, walker.h_s, walker.a_max)
            add_episode(learners[i], basis, [task], tr, rho=rho)
            learners[i].solve()
            if n <= hold:
                passive.append(tr)
            learn_s += time.perf_counter() - t_learn
            out["primitive_curves"].append({"run": run, "primitive": i + 1, "episode": n, "distance_m": task.distance_m(ep.end_position),
                                            "source": "held" if policy is None else "learning"})
        if n == hold:
            try:
                dyn = fit_input_matrix(passive, walker.h_s)
            except ValueError as exc:  # too few full-length steps, or a degenerate design
                raise ExperimentError(f"run {run}: B (eq. 22) cannot be estimated from {len(passive)} passive episodes: {exc}") from None
            base = WalkerPolicy(basis, dyn.B, cfg.sigma)
    out["primitive_learning_s"] = learn_s  # the primitives' episodes, LSTD updates and solves, B: no evaluation episodes
    if any(lrn.fit is None for lrn in learners):
        raise ExperimentError(f"run {run}: a primitive could not be learned from {P} episodes "
                              "(A degenerate: add episodes or set ridge > 0)")
    W = np.vstack([lrn.fit.w[0] for lrn in learners])
    if evaluate and cfg.eval_episodes:
        ev_seeds = np.array(_ints(ss_eval, 2 * cfg.eval_episodes * len(prims))).reshape(len(prims), -1, 2)
        for i, task in enumerate(prims):
            policy = base.with_correction(PolicyTerm("primitive", W[i]))
            for e, (start, noise) in enumerate(ev_seeds[i]):
                ev = runner.run(EpisodeSpec(policy, int(start), int(noise), cfg.noise_std))
                tick()
                out["primitive_curves"].append({"run": run, "primitive": i + 1, "episode": P, "distance_m": task.distance_m(ev.end_position),
                                                "source": "eval"})
                out["primitive_positions"].append({"run": run, "primitive": i + 1, "eval": e,
                                                   "x_m": float(ev.end_position[0]), "y_m": float(ev.end_position[1]),
                                                   "reached": ev.reached})
    out["primitive_episodes_s"] = time.perf_counter() - t0
    out["B"] = base.B.tolist()
    out["B_condition"] = dyn.condition_number
    out["A_condition"] = float(max(lrn.fit.condition_number for lrn in learners))
    out["W"] = W.tolist()
    try:
        out["heldout"] = heldout_error(basis, passive, tuple(prims) + (comp,), cfg.ridge, cfg.heldout_folds)
    except ValueError as exc:  # too few passive episodes for a fold's fit
        log.warning("run %d: no held-out error from %d passive episodes (%s)", run, len(passive), exc)
        out["heldout"] = None
    return W, base.B


def search_value_weights(cfg: ExperimentConfig, run: int, runner, W, B, ss_search, out: dict, tick) -> np.ndarray:
    """Phase 2: the value-weighted weights of eq. (18) by exhaustive search over ``cfg.value_grid``.
    Criterion: the lowest mean task cost of the composite task over ``value_search_episodes``
    episodes from the search's own starts and noise seeds (the paired evaluation set it is
    judged on is a different branch of the seeds). Returns the chosen weights (3,)."""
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


def _record(cfg: ExperimentConfig, ep: Episode, comp, run: int, policy: str, **extra) -> dict:
    walker = cfg.spec
    tr = transitions(ep, walker)
    dec = ep.decisions
    some = len(dec["tick"]) > 0
    cost = episode_cost(tr, comp, cfg.noise_std, walker.h_s, walker.a_max)
    return {"run": run, "policy": policy, **extra, "cost": cost["total"], "cost_state": cost["state"],
            "cost_control": cost["control"], "cost_terminal": cost["terminal"],
            "cost_control_unclipped": cost["control_unclipped"],
            "distance_m": comp.distance_m(ep.end_position),
            "x_m": float(ep.end_position[0]), "y_m": float(ep.end_position[1]), "reached": ep.reached,
            "t_end_s": (len(ep.X) - 1) / cfg.rate_hz,
            "fallback_share": float(np.mean(dec["fallbacks"] > 0)) if some else 0.0,
            "mean_abs_policy_a": float(np.mean(np.abs(dec["base"] + dec["correction"]))) if some else 0.0}


def fly_composite_task(cfg: ExperimentConfig, run: int, runner, W, B, value_w, ss_comp, ss_paired, out: dict, tick,
                       evaluate: bool) -> dict:
    """Phase 3: the composite task. The two learners fly ``composite_episodes`` learning episodes
    each, from the composite u'_z (u'*_z) and from the CPG (u*_z), both holding their correction
    for ``hold_episodes``; with ``evaluate``, every policy is flown on the paired evaluation set
    (``paired_episodes`` starts and noise seeds, the same for all): the CPG, the composite, the
    value-weighted with the searched weights and with eq. 14's, and the learners after every
    checkpoint of :meth:`ExperimentConfig.eval_checkpoints` (Fig. 8-9). A learner still
    holding its correction flies its base, and so would fly the base's episodes exactly
    (lockstep, same seeds): those rows are copied, marked ``copied``. Returns the learned
    corrections' weights {"composite+learning": (N_z,) or None, "scratch": ...}."""
    walker = cfg.spec
    basis = cfg.basis()
    comp = cfg.tasks()[1]
    composite = PolicyTerm("composite", W, np.asarray(cfg.weights, dtype=float))
    bases = {"cpg": None, "composite": WalkerPolicy(basis, B, cfg.sigma, base=(composite,))}
    fixed = {
        "value-weighted": WalkerPolicy(basis, B, cfg.sigma, base=(PolicyTerm("value_weighted", W, value_w),)),
        "value-weighted-eq14": WalkerPolicy(basis, B, cfg.sigma, base=(PolicyTerm("value_weighted", W, np.asarray(cfg.weights)),)),
    }
    learners = {
        "composite+learning": ("composite", bases["composite"], learner_for(basis, [comp], cfg.ridge)),
        "scratch": ("cpg", WalkerPolicy(basis, B, cfg.sigma), learner_for(basis, [comp], cfg.ridge)),
    }
    comp_seeds = np.array(_ints(ss_comp, 2 * cfg.composite_episodes)).reshape(-1, 2)
    paired_seeds = np.array(_ints(ss_paired, 2 * cfg.paired_episodes)).reshape(-1, 2)
    base_rows: dict[str, list[dict]] = {}

    def paired(name: str, checkpoint: int, policy) -> list[dict]:
        rows = []
        for e, (start, noise) in enumerate(paired_seeds):
            ep = runner.run(EpisodeSpec(policy, int(start), int(noise), cfg.noise_std))
            tick()
            rows.append(_record(cfg, ep, comp, run, name, checkpoint=checkpoint, eval=e, copied=False))
        out["paired"].extend(rows)
        return rows

    def copied(name: str, checkpoint: int, base_name: str) -> None:
        out["paired"].extend(dict(r, policy=name, checkpoint=checkpoint, copied=True) for r in base_rows[base_name])

    if evaluate:
        for name, pol in bases.items():
            base_rows[name] = paired(name, 0, pol)
        for name, pol in fixed.items():
            paired(name, 0, pol)
    checks = cfg.eval_checkpoints()
    for name, (base_name, policy0, lrn) in learners.items():
        if evaluate:
            copied(name, 0, base_name)
        for e, (start, noise) in enumerate(comp_seeds):
            policy = _policy_with(policy0, lrn, e, cfg.hold_episodes)
            ep = runner.run(EpisodeSpec(policy, int(start), int(noise), cfg.noise_std))
            tick()
            tr = transitions(ep, walker)
            add_episode(lrn, basis, [comp], tr, rho=importance_ratios(tr, cfg.sigma, walker.h_s, walker.a_max))
            lrn.solve()
            out["episodes"].append(_record(cfg, ep, comp, run, name, episode=e + 1, held=policy.correction is None))
            if evaluate and e + 1 in checks:
                pol = _policy_with(policy0, lrn, e + 1, cfg.hold_episodes)
                if pol.correction is None:
                    copied(name, e + 1, base_name)
                else:
                    paired(name, e + 1, pol)
    for name, (_, _, lrn) in learners.items():
        out[f"{name}_A_condition"] = None if lrn.fit is None else lrn.fit.condition_number
        out[f"{name}_failed_solves"] = lrn.failed_solves
    return {name: (None if lrn.fit is None else lrn.fit.w[0]) for name, (_, _, lrn) in learners.items()}
