"""LMDP data from episodes: the steps of an episode, their importance ratios, B (eq. 22), z (eq. 20-21)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np

from controller import lmdp
from controller.lmdp_quadruped import WalkerSpec, state_from_positions
from hil.experiments.quadruped.episodes import Episode
from plant.quadruped_tasks import NavigationTask

@dataclass(frozen=True, eq=False)
class Transitions:
    """One episode as LMDP steps: states S (m+1, 3) (decision states, then the terminal
    state), durations dt_s (m,), applied actions (m, 2), base and correction actions (m, 2),
    and which steps lasted a full h (``full``, for eq. 22)."""

    S: np.ndarray
    dt_s: np.ndarray
    applied: np.ndarray
    base: np.ndarray
    correction: np.ndarray
    full: np.ndarray


def transitions(ep: Episode, walker: WalkerSpec) -> Transitions:
    d = ep.decisions
    n = len(ep.X)
    P = ep.X[:, 4:6]
    ticks = np.r_[d["tick"], n - 1]
    S = np.array([state_from_positions(P, k, walker) for k in ticks]).reshape(-1, 3)
    dt = np.diff(ticks) / walker.rate_hz
    full = np.diff(ticks) == walker.decision_ticks
    return Transitions(S=S, dt_s=dt, applied=d["applied"], base=d["base"], correction=d["correction"], full=full)


def learner_for(basis: lmdp.GaussianBasis, tasks: Sequence[NavigationTask], ridge: float) -> lmdp.DesirabilityLearner:
    """A :class:`controller.lmdp.DesirabilityLearner` for ``tasks`` (they share A: one b column each)."""
    return lmdp.DesirabilityLearner(basis.n_features, len(tasks), ridge=ridge)


def add_episode(learner: lmdp.DesirabilityLearner, basis: lmdp.GaussianBasis, tasks: Sequence[NavigationTask],
                tr: Transitions, rho: np.ndarray | None = None) -> None:
    """Accumulate one episode's LMDP steps for every task: q·dt per step, g_i at the terminal state."""
    q = np.array([tasks[0].q_step(dt) for dt in tr.dt_s])
    g = np.array([t.terminal_cost(tr.S[-1]) for t in tasks])
    learner.add(basis(tr.S), q, g, rho=rho)


def importance_ratios(tr: Transitions, sigma: float, h_s: float, a_max: float | None = None) -> np.ndarray:
    """ρ_k = p_base(x'|x) / p_policy(x'|x): the sample of the policy base + correction, seen
    as a sample of the base (the new passive dynamics). ``a_max``: the controller clips the
    applied action to ±a_max, so actions at a bound are censored samples (see
    ``controller.lmdp.passive_likelihood_ratio``)."""
    if len(tr.dt_s) == 0:
        return np.ones(0)
    if a_max is None:
        return lmdp.passive_likelihood_ratio(tr.correction, tr.applied - tr.base, sigma, h_s)
    return lmdp.passive_likelihood_ratio(tr.correction, tr.applied - tr.base, sigma, h_s,
                                         lo=-a_max - tr.base, hi=a_max - tr.base)


def fit_input_matrix(samples: list[Transitions], h_s: float) -> lmdp.LinearDynamics:
    """B (and a(s)) of s from the full-length steps of passive episodes (eq. 22)."""
    X, U, Xn = [], [], []
    for tr in samples:
        idx = np.flatnonzero(tr.full)
        X.append(tr.S[idx])
        U.append(tr.applied[idx])
        Xn.append(tr.S[idx + 1])
    return lmdp.estimate_linear_dynamics(np.vstack(X), np.vstack(U), np.vstack(Xn), h_s)
