"""LMDP data from the walker's episodes: the steps of an episode, their importance ratios, B (eq. 22),
z (eq. 20-21), the episode's cost and the held-out error of the desirability fits.

Pure numpy on what the plant logged: an episode is anything with ``X`` (n, 6), the plant's
observations (the body position in columns 4-5), and ``decisions``, the controller's
replayed decisions (:func:`controller.lmdp_quadruped.decision_arrays`); a task is anything
with ``q_step(dt)`` and ``terminal_cost(s)`` (``plant.quadruped_tasks.NavigationTask``,
which this package does not import: the controller never imports the plant).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol, Sequence

import numpy as np

from controller import lmdp
from controller.lmdp_quadruped import WalkerSpec, state_from_positions


class EpisodeLog(Protocol):
    """What an episode offers the learner: the plant's observations ``X`` (n, 6) and the
    controller's decisions as :func:`controller.lmdp_quadruped.decision_arrays` lays them out."""

    X: np.ndarray
    decisions: dict


class NavigationTask(Protocol):
    """The costs of a first-exit navigation task (LMDP Sec. II-B-C): the state cost of a step
    of ``dt`` seconds, and the terminal cost g at the exit state s."""

    def q_step(self, dt: float) -> float: ...

    def terminal_cost(self, s) -> float: ...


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


def transitions(ep: EpisodeLog, walker: WalkerSpec) -> Transitions:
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


def episode_cost(tr: Transitions, task: NavigationTask, noise_std: float, h_s: float, a_max: float | None = None) -> dict:
    """The LMDP cost of one episode on ``task`` (Sec. II-B-C): Σ q·dt + Σ ‖a‖²/(2 (σ/√h)²)·dt/h + g(s_N).

    The control cost is the per-step KL term h‖u‖²/(2σ²) of c(x, u) with σ² = (σ/√h)²·h,
    evaluated on the policy's own action a = base + correction (the noise is the passive
    dynamics' and costs nothing), clipped to ±``a_max`` as the controller clips what it
    applies: where z is tiny, ∂ln z and so a can be huge, but no more than a_max is ever
    commanded. A step shorter than h (the last one) counts pro rata. Returns ``state``,
    ``control``, ``terminal`` (g(s_N)), their sum ``total`` (dimensionless) and
    ``control_unclipped`` (the same sum on the unclipped a, a diagnostic)."""
    state = float(sum(task.q_step(dt) for dt in tr.dt_s))
    a = tr.base + tr.correction
    a_c = a if a_max is None else np.clip(a, -a_max, a_max)
    w = (tr.dt_s / h_s) / (2 * noise_std**2)
    control = float(np.sum(np.sum(a_c * a_c, axis=1) * w)) if len(tr.dt_s) else 0.0
    unclipped = float(np.sum(np.sum(a * a, axis=1) * w)) if len(tr.dt_s) else 0.0
    terminal = float(task.terminal_cost(tr.S[-1]))
    return {"state": state, "control": control, "terminal": terminal, "total": state + control + terminal,
            "control_unclipped": unclipped}


def monte_carlo_desirability(tr: Transitions, tasks: Sequence[NavigationTask]) -> np.ndarray:
    """exp(-Σ_(j>=k) q_j) exp(-g_i(s_N)) at every decision state k of a passive episode: (m+1, N_tasks).

    Its expectation given s_k is z_i(s_k) (eq. 10-12 for a first-exit episode under the
    passive dynamics), so it is the held-out target of a desirability fit."""
    q = np.array([tasks[0].q_step(dt) for dt in tr.dt_s])
    g = np.array([t.terminal_cost(tr.S[-1]) for t in tasks])
    to_go = np.r_[np.cumsum(q[::-1])[::-1], 0.0]
    return np.exp(-to_go)[:, None] * np.exp(-g)[None, :]


def split_error(basis: lmdp.GaussianBasis, samples: Sequence[Transitions], tasks: Sequence[NavigationTask], ridge: float,
                train, test) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Squared held-out errors of the fits trained on the episodes ``train``, on the episodes ``test``.

    Returns (SSE of the LSTD fit, SSE of the direct regression, SST of the targets about
    their mean), each (N_tasks,); see :func:`heldout_error`."""
    lrn = learner_for(basis, tasks, ridge)
    for i in train:
        add_episode(lrn, basis, tasks, samples[i])
    W_lstd = lrn.solve(strict=True).w
    Phi_tr = np.vstack([basis(samples[i].S) for i in train])
    Y_tr = np.vstack([monte_carlo_desirability(samples[i], tasks) for i in train])
    W_reg = np.linalg.solve(Phi_tr.T @ Phi_tr + ridge * np.eye(basis.n_features), Phi_tr.T @ Y_tr).T
    Phi_te = np.vstack([basis(samples[i].S) for i in test])
    Y_te = np.vstack([monte_carlo_desirability(samples[i], tasks) for i in test])
    return (np.sum((Phi_te @ W_lstd.T - Y_te) ** 2, axis=0), np.sum((Phi_te @ W_reg.T - Y_te) ** 2, axis=0),
            np.sum((Y_te - Y_te.mean(axis=0)) ** 2, axis=0))


def heldout_error(basis: lmdp.GaussianBasis, samples: Sequence[Transitions], tasks: Sequence[NavigationTask], ridge: float,
                  folds: int = 5) -> dict:
    """Held-out error of the desirability fits, by ``folds``-fold cross-validation over passive episodes.

    Per task: the fraction of the Monte-Carlo targets' variance (:func:`monte_carlo_desirability`,
    about each test fold's mean) that the fit leaves unexplained, Σ (z(s_k) - ẑ_k)² / Σ (ẑ_k - mean)²,
    pooled over folds. ``lstd``: the LSTD fit of eq. (20)-(21) on the training folds; ``regression``:
    a least-squares regression of the same bases directly on the training folds' targets, the
    reference of what this basis can fit from these episodes (the targets are noisy, so
    neither reaches 0)."""
    n = len(samples)
    k = max(2, min(int(folds), n))
    sse_l, sse_r, sst = np.zeros(len(tasks)), np.zeros(len(tasks)), np.zeros(len(tasks))
    for test in np.array_split(np.arange(n), k):
        el, er, et = split_error(basis, samples, tasks, ridge, np.setdiff1d(np.arange(n), test), test)
        sse_l, sse_r, sst = sse_l + el, sse_r + er, sst + et
    sst = np.where(sst > 0, sst, 1.0)
    return {"lstd": (sse_l / sst).tolist(), "regression": (sse_r / sst).tolist()}
