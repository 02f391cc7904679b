"""Tests for controller.lmdp against independently computed references.

References used:
* the definition of the Gaussian basis evaluated term by term, and finite differences;
* finite Markov chains with one-hot features, where LSTD must equal the certainty-equivalent
  (empirical-model) solution of z = exp(-q) P z exactly;
* a 1-D linear-Gaussian first-exit problem whose linearised Bellman equation (eq. 11-12) is
  solved on a fine grid as a dense linear system;
* known control-affine systems for eq. (22).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from controller import lmdp

SETTINGS = settings(max_examples=25, deadline=None)


# --------------------------------------------------------------------------- helpers


def random_basis(rng: np.random.Generator, n_z: int, n_x: int) -> lmdp.GaussianBasis:
    centres = rng.uniform(-1, 1, (n_z, n_x))
    L = rng.normal(size=(n_z, n_x, n_x))
    precisions = np.einsum("jab,jcb->jac", L, L) + 0.5 * np.eye(n_x)
    return lmdp.GaussianBasis(centres=centres, precisions=precisions)


def one_hot_basis(n_states: int) -> lmdp.GaussianBasis:
    """Tabular features: at integer state k, φ_j = exp(-½·1e4·(k-j)²) is exactly δ_jk in floats."""
    return lmdp.gaussian_basis(np.arange(n_states, dtype=float)[:, None], 1e4)


# 1-D linear-Gaussian passive dynamics x' = x + h(αx + β) + σ√h ε on the interior |x| < 1;
# an episode ends at the first state with |x| >= 1 (a terminal state, eq. 12).
ALPHA, BETA, H, SIGMA = 0.5, 0.2, 0.01, 1.0
Q_STEP = H * 1.0  # q(x) = 1 for all x, so the per-step discount is exp(-h q) (eq. 11)
SD = SIGMA * np.sqrt(H)


def g_1d(x):
    return 0.5 * (np.asarray(x) - 1.2) ** 2


def passive_mean(x):
    return x + H * (ALPHA * x + BETA)


def reference_desirability_1d(dx: float):
    """Solve z = exp(-q) G[z] (eq. 11) with z = exp(-g) outside (-1, 1) (eq. 12) on a grid.

    G is the Gaussian transition kernel of eq. (3) with u = 0, discretised on nodes of spacing
    dx over [-2, 2] (rows renormalised; mass beyond ±2 is < 1e-20). Returns interior nodes, z.
    """
    xs = np.arange(-2.0, 2.0 + dx / 2, dx)
    inside = np.abs(xs) < 1
    xi = xs[inside]
    K = np.exp(-0.5 * ((xs[None, :] - passive_mean(xi)[:, None]) / SD) ** 2)
    K /= K.sum(axis=1, keepdims=True)
    gamma = np.exp(-Q_STEP)
    M = np.eye(xi.size) - gamma * K[:, inside]
    rhs = gamma * K[:, ~inside] @ np.exp(-g_1d(xs[~inside]))
    return xi, np.linalg.solve(M, rhs)


@pytest.fixture(scope="module")
def reference_1d():
    x_fine, z_fine = reference_desirability_1d(SD / 80)
    x_coarse, z_coarse = reference_desirability_1d(SD / 40)
    # Grid error of the reference itself (halving dx): must be far below the test tolerance.
    grid_error = np.max(np.abs(np.interp(x_coarse, x_fine, z_fine) - z_coarse))
    assert grid_error < 1e-3
    return x_fine, z_fine


def simulate_1d(rng, n_episodes: int, u_of_x=None):
    """First-exit episodes from x_0 ~ U(-1, 1). With ``u_of_x`` the samples are taken under that
    policy and the per-step importance ratios are returned too."""
    x = rng.uniform(-1, 1, n_episodes)
    traj = [[v] for v in x]
    rhos = [[] for _ in x]
    alive = np.ones(n_episodes, bool)
    for _ in range(100_000):
        if not alive.any():
            break
        idx = np.flatnonzero(alive)
        if u_of_x is None:
            xn = passive_mean(x[idx]) + SD * rng.standard_normal(idx.size)
        else:
            u = u_of_x(x[idx])
            u_applied = u + SIGMA * rng.standard_normal(idx.size) / np.sqrt(H)  # B(u dt + σ dω), B = 1
            xn = passive_mean(x[idx]) + H * u_applied
            r = lmdp.passive_likelihood_ratio(u[:, None], u_applied[:, None], SIGMA, H)
            for i, rr in zip(idx, r):
                rhos[i].append(rr)
        x[idx] = xn
        for i, v in zip(idx, xn):
            traj[i].append(v)
        alive[idx[np.abs(xn) >= 1]] = False
    assert not alive.any()
    return [np.array(t)[:, None] for t in traj], [np.array(r) for r in rhos]


BASIS_1D = lmdp.grid_basis([-1.2], [1.2], [13], width=1.0)

# Tolerance for the learned z against the reference (z ranges over 0.08 .. 0.92).
# Measured with 2000 passive episodes (~130k transitions), 30 seeds: max |error| 0.013-0.026,
# RMS 0.003-0.012. The max sits at |x| -> 1: eq. (20)-(21) fit one smooth wᵀφ both to z just
# inside the boundary and to exp(-g) just outside it, which differ by O(σ√h); that bias is
# ~0.02 and does not shrink with more data (4000 episodes: 0.022). The best L2 fit of the
# reference by these 13 bases is within 1e-3, and the grid reference within 5e-4, so the
# rest is sampling error. 0.05 is about twice the worst of 30 seeds.
Z_MAX_TOL = 0.05
Z_RMS_TOL = 0.02


# --------------------------------------------------------------------------- basis


@SETTINGS
@given(seed=st.integers(0, 2**32 - 1), n_z=st.integers(1, 6), n_x=st.integers(1, 4), n=st.integers(1, 7))
def test_basis_values_and_gradient_match_definition(seed, n_z, n_x, n):
    rng = np.random.default_rng(seed)
    basis = random_basis(rng, n_z, n_x)
    X = rng.uniform(-1.5, 1.5, (n, n_x))
    Phi, G = basis(X), basis.gradient(X)
    assert Phi.shape == (n, n_z) and G.shape == (n, n_z, n_x)
    for k in range(n):
        for j in range(n_z):
            d = X[k] - basis.centres[j]
            expected = np.exp(-0.5 * d @ basis.precisions[j] @ d)
            assert Phi[k, j] == pytest.approx(expected, rel=1e-12, abs=1e-300)
            eps = 1e-6
            for a in range(n_x):
                e = np.zeros(n_x)
                e[a] = eps
                fd = (basis(X[k] + e)[j] - basis(X[k] - e)[j]) / (2 * eps)
                assert G[k, j, a] == pytest.approx(fd, rel=1e-5, abs=1e-8)
    # a single state drops the batch axis
    np.testing.assert_allclose(basis(X[0]), Phi[0])
    np.testing.assert_allclose(basis.gradient(X[0]), G[0])


def test_gaussian_basis_broadcasts_precision_forms():
    centres = np.array([[0.0, 0.0], [1.0, -1.0], [2.0, 0.5]])
    scalar = lmdp.gaussian_basis(centres, 2.0)
    diag = lmdp.gaussian_basis(centres, [2.0, 2.0])
    full = lmdp.gaussian_basis(centres, 2.0 * np.eye(2))
    per = lmdp.gaussian_basis(centres, np.broadcast_to(2.0 * np.eye(2), (3, 2, 2)))
    X = np.array([[0.3, -0.2], [1.5, 0.0]])
    for b in (diag, full, per):
        np.testing.assert_allclose(b(X), scalar(X))
    assert scalar.n_features == 3 and scalar.n_state == 2
    assert not scalar.centres.flags.writeable


def test_grid_basis_layout_and_ignored_axis():
    b = lmdp.grid_basis([0.0, -1.0, 5.0], [1.0, 1.0, 5.0], [3, 5, 1], width=2.0)
    assert b.n_features == 15 and b.n_state == 3
    np.testing.assert_allclose(np.diag(b.precisions[0]), [1 / (2 * 0.5) ** 2, 1 / (2 * 0.5) ** 2, 0.0])
    # precision 0 on the third axis: the bases do not depend on it
    X = np.array([[0.2, 0.1, -100.0], [0.2, 0.1, 100.0]])
    np.testing.assert_allclose(b(X)[0], b(X)[1])


@pytest.mark.parametrize(
    "centres, precisions, match",
    [
        (np.zeros((2, 2)), np.zeros((2, 3, 3)), "precisions: expected shape"),
        (np.zeros((1, 2)), np.array([[[1.0, 0.5], [0.0, 1.0]]]), "symmetric"),
        (np.zeros((1, 2)), np.array([[[1.0, 0.0], [0.0, -1.0]]]), r"precisions\[0\]: expected positive semi-definite"),
        (np.array([[0.0, np.nan]]), np.eye(2)[None], "centres: expected finite"),
        (np.zeros((0, 2)), np.zeros((0, 2, 2)), "centres"),
    ],
)
def test_basis_rejects_bad_parameters(centres, precisions, match):
    with pytest.raises(ValueError, match=match):
        lmdp.GaussianBasis(centres=centres, precisions=precisions)


def test_basis_rejects_bad_states():
    b = lmdp.grid_basis([0.0, 0.0], [1.0, 1.0], [2, 2])
    with pytest.raises(ValueError, match="X: expected states with 2 coordinates"):
        b(np.zeros((4, 3)))
    with pytest.raises(ValueError, match="X: expected finite"):
        b.gradient(np.array([[0.0, np.inf]]))
    with pytest.raises(ValueError, match="n_per_axis"):
        lmdp.grid_basis([0.0], [1.0], [0])


# --------------------------------------------------------------------------- LSTD (eq. 20-21)


@SETTINGS
@given(
    q=st.lists(st.floats(0.0, 2.0), min_size=1, max_size=8),
    g=st.floats(-1.0, 5.0),
)
def test_lstd_is_exact_on_a_deterministic_chain(q, g):
    """States 0 .. n, passive dynamics k -> k+1, terminal at n: z(k) = exp(-Σ_{m>=k} q_m - g)."""
    n = len(q)
    basis = one_hot_basis(n + 1)
    episode = np.arange(n + 1, dtype=float)[:, None]
    res = lmdp.learn_desirability(basis, [episode], lambda X: np.full(len(X), g), lambda X: np.asarray(q)[X[:, 0].astype(int)])
    expected = np.exp(-(np.cumsum(np.asarray(q)[::-1])[::-1]) - g)
    np.testing.assert_allclose(res.w[0, :n], expected, rtol=1e-10)
    assert res.w[0, n] == pytest.approx(np.exp(-g), rel=1e-12)
    # residuals come from second moments (w'Dw), so they are exact only to ~sqrt(eps)
    np.testing.assert_allclose(res.fit.td_residual_rms, 0.0, atol=1e-7)
    np.testing.assert_allclose(res.fit.terminal_residual_rms, 0.0, atol=1e-7)


@SETTINGS
@given(seed=st.integers(0, 2**32 - 1), n_inner=st.integers(2, 6), q=st.floats(0.0, 1.0))
def test_lstd_equals_certainty_equivalent_solution_on_random_chain(seed, n_inner, q):
    """With one-hot features LSTD must reproduce the empirical-model solution of eq. (11)-(12),
    for several tasks at once (one b_i per task, shared A)."""
    rng = np.random.default_rng(seed)
    n_term = 2
    n_states = n_inner + n_term
    P = rng.dirichlet(np.ones(n_states), size=n_inner)  # from inner states to any state
    P[:, n_inner:] += 0.2  # make exits likely so episodes end
    P /= P.sum(axis=1, keepdims=True)
    g = rng.uniform(0, 3, (n_states, 3))  # three tasks: terminal costs per terminal state

    episodes, counts = [], np.zeros((n_inner, n_states))
    for _ in range(40):
        s = int(rng.integers(n_inner))
        path = [s]
        while s < n_inner:
            s2 = int(rng.choice(n_states, p=P[s]))
            counts[path[-1], s2] += 1
            path.append(s2)
            s = s2
        episodes.append(np.array(path, dtype=float)[:, None])
    visited = counts.sum(axis=1) > 0
    terminal_seen = np.zeros(n_states, bool)
    for e in episodes:
        terminal_seen[int(e[-1, 0])] = True
    basis_idx = np.concatenate([np.flatnonzero(visited), n_inner + np.flatnonzero(terminal_seen[n_inner:])])
    basis = lmdp.gaussian_basis(basis_idx.astype(float)[:, None], 1e4)

    res = lmdp.learn_desirability(basis, episodes, lambda X: g[X[:, 0].astype(int)], q)

    # certainty-equivalent model: z_inner = e^{-q} (P̂_II z_inner + P̂_IT e^{-g_T})
    inner = np.flatnonzero(visited)
    P_hat = counts[inner] / counts[inner].sum(axis=1, keepdims=True)
    term = n_inner + np.flatnonzero(terminal_seen[n_inner:])
    z_T = np.exp(-g[term])
    M = np.eye(inner.size) - np.exp(-q) * P_hat[:, inner]
    z_inner = np.linalg.solve(M, np.exp(-q) * P_hat[:, term] @ z_T)
    expected = np.vstack([z_inner, z_T])  # ordered as basis_idx
    np.testing.assert_allclose(res.w.T, expected, rtol=1e-9, atol=1e-12)


@pytest.mark.parametrize("seed", [0, 1])
def test_learned_desirability_matches_linear_gaussian_reference(seed, reference_1d):
    x_ref, z_ref = reference_1d
    episodes, _ = simulate_1d(np.random.default_rng(seed), 2000)
    res = lmdp.learn_desirability(BASIS_1D, episodes, lambda X: g_1d(X[:, 0]), Q_STEP, solve_every=500)
    z = lmdp.desirability(BASIS_1D, res.w[0], x_ref[:, None])
    err = z - z_ref
    assert np.max(np.abs(err)) < Z_MAX_TOL
    assert np.sqrt(np.mean(err**2)) < Z_RMS_TOL
    # the result reports a well-conditioned solve and a per-iteration history
    assert 1 <= res.condition_number < 1e6
    assert len(res.history) == 4 and res.history[-1] is res.fit
    assert [h.n_episodes for h in res.history] == [500, 1000, 1500, 2000]
    assert res.fit.solve_residual[0] < 1e-10
    assert res.fit.n_transitions == sum(len(e) - 1 for e in episodes)


def test_importance_ratios_let_policy_samples_learn_the_passive_desirability(reference_1d):
    """Samples taken while pushing with u = 1 learn the z of the passive dynamics once each step
    is weighted by p⁰/pᵘ; without the weights the learned z is visibly biased."""
    x_ref, z_ref = reference_1d
    episodes, rhos = simulate_1d(np.random.default_rng(3), 2000, u_of_x=lambda x: np.ones_like(x))
    g = lambda X: g_1d(X[:, 0])  # noqa: E731
    weighted = lmdp.learn_desirability(BASIS_1D, episodes, g, Q_STEP, rho=rhos)
    unweighted = lmdp.learn_desirability(BASIS_1D, episodes, g, Q_STEP)
    err_w = np.abs(lmdp.desirability(BASIS_1D, weighted.w[0], x_ref[:, None]) - z_ref)
    err_u = np.abs(lmdp.desirability(BASIS_1D, unweighted.w[0], x_ref[:, None]) - z_ref)
    assert err_w.max() < Z_MAX_TOL
    assert err_u.max() > 2 * Z_MAX_TOL  # measured 0.21


def test_learned_desirabilities_superpose(reference_1d):
    """A is shared and b is linear in exp(-g), so learning the composite terminal cost of
    eq. (14) on the same data gives exactly Σ w_i z_i (eq. 15)."""
    episodes, _ = simulate_1d(np.random.default_rng(5), 300)
    g1 = lambda X: 0.5 * (X[:, 0] - 1.2) ** 2  # noqa: E731
    g2 = lambda X: 2.0 * (X[:, 0] + 1.2) ** 2  # noqa: E731
    mix = np.array([0.86, 0.3])
    both = lmdp.learn_desirability(BASIS_1D, episodes, lambda X: np.stack([g1(X), g2(X)], axis=1), Q_STEP)
    g_comp = lambda X: -np.log(mix[0] * np.exp(-g1(X)) + mix[1] * np.exp(-g2(X)))  # noqa: E731
    comp = lmdp.learn_desirability(BASIS_1D, episodes, g_comp, Q_STEP)
    np.testing.assert_allclose(comp.w[0], mix @ both.w, rtol=1e-9, atol=1e-12)


def test_accumulate_episode_is_pure_and_order_independent():
    rng = np.random.default_rng(0)
    basis = random_basis(rng, 4, 2)
    eps = [rng.normal(size=(int(rng.integers(2, 6)), 2)) for _ in range(5)]
    s0 = lmdp.empty_statistics(4, 1)
    s_fwd, s_rev = s0, s0
    for e in eps:
        s_fwd = lmdp.accumulate_episode(s_fwd, basis(e), 0.1, 0.5)
    for e in reversed(eps):
        s_rev = lmdp.accumulate_episode(s_rev, basis(e), 0.1, 0.5)
    assert np.all(s0.A == 0) and s0.n_episodes == 0
    np.testing.assert_allclose(s_fwd.A, s_rev.A, rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(s_fwd.b, s_rev.b, rtol=1e-12, atol=1e-14)
    assert s_fwd.n_episodes == 5 and s_fwd.n_transitions == sum(len(e) - 1 for e in eps)
    # A written out as eq. (20) term by term
    A = np.zeros((4, 4))
    for e in eps:
        P = basis(e)
        for k in range(len(e)):
            nxt = np.exp(-0.1) * P[k + 1] if k + 1 < len(e) else np.zeros(4)
            A += np.outer(P[k], P[k] - nxt)
    np.testing.assert_allclose(s_fwd.A, A, rtol=1e-12, atol=1e-14)


def test_truncated_episode_adds_no_terminal_term():
    basis = one_hot_basis(3)
    s = lmdp.empty_statistics(3, 1)
    s = lmdp.accumulate_episode(s, basis(np.array([[0.0], [1.0], [2.0]])), 0.0, terminal=False)
    assert s.n_terminal == 0 and np.all(s.b == 0)
    with pytest.raises(ValueError, match="no terminal state"):
        lmdp.solve_desirability(s)
    with pytest.raises(ValueError, match="g_terminal: must be None"):
        lmdp.accumulate_episode(s, basis(np.array([[0.0], [1.0]])), 0.0, 1.0, terminal=False)


def test_unvisited_basis_is_a_clear_degenerate_design_error():
    basis = lmdp.gaussian_basis(np.array([[0.0], [1.0], [50.0]]), 1e4)  # the third is never reached
    episode = np.array([[0.0], [1.0]])
    with pytest.raises(lmdp.DegenerateDesignError, match=r"LSTD matrix A \(eq. 20\) is degenerate") as info:
        lmdp.learn_desirability(basis, [episode], lambda X: np.zeros(len(X)), 0.1)
    assert isinstance(info.value, ValueError)
    assert info.value.rank < info.value.n_columns == 3


def test_duplicate_bases_are_rank_deficient_and_ridge_resolves_it():
    basis = lmdp.gaussian_basis(np.array([[0.0], [0.5], [0.5]]), 4.0)  # two identical columns
    rng = np.random.default_rng(1)
    episodes = [rng.uniform(-1, 1, (5, 1)) for _ in range(20)]
    with pytest.raises(lmdp.DegenerateDesignError) as info:
        lmdp.learn_desirability(basis, episodes, lambda X: np.zeros(len(X)), 0.1)
    assert info.value.rank == 2 or info.value.condition_number > lmdp.MAX_CONDITION
    res = lmdp.learn_desirability(basis, episodes, lambda X: np.zeros(len(X)), 0.1, ridge=1e-6)
    assert np.all(np.isfinite(res.w))
    assert res.w[0, 1] == pytest.approx(res.w[0, 2], rel=1e-6)  # symmetric split, to cond(A + ridge·I)·eps


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(Phi=np.ones((3, 2)), q=[0.1, 0.1, 0.1], g_terminal=0.0), r"q: expected a scalar or 2"),
        (dict(Phi=np.ones((3, 2)), q=0.1, g_terminal=[0.0, 1.0]), r"g_terminal: expected 1 terminal cost"),
        (dict(Phi=np.ones((3, 3)), q=0.1, g_terminal=0.0), r"Phi: expected shape \(N\+1 >= 1, 2\)"),
        (dict(Phi=np.array([[1.0, np.nan], [1.0, 1.0]]), q=0.1, g_terminal=0.0), "Phi: expected finite"),
        (dict(Phi=np.ones((3, 2)), q=0.1, g_terminal=0.0, rho=[1.0, -1.0]), "rho: expected non-negative"),
        (dict(Phi=np.ones((3, 2)), q=0.1), "g_terminal: required"),
    ],
)
def test_accumulate_episode_rejects_bad_input(kwargs, match):
    with pytest.raises(ValueError, match=match):
        lmdp.accumulate_episode(lmdp.empty_statistics(2, 1), **kwargs)


def test_learn_desirability_rejects_bad_episodes():
    with pytest.raises(ValueError, match=r"episodes\[1\]: expected shape \(N\+1, 1\)"):
        lmdp.learn_desirability(BASIS_1D, [np.zeros((3, 1)), np.zeros((3, 2))], lambda X: np.zeros(len(X)), 0.1)
    with pytest.raises(ValueError, match="episodes: expected at least one"):
        lmdp.learn_desirability(BASIS_1D, [], lambda X: np.zeros(len(X)), 0.1)


def test_passive_likelihood_ratio_is_the_density_ratio_and_has_unit_mean():
    rng = np.random.default_rng(2)
    sigma, h = 0.7, 0.05
    u = np.array([0.4, -0.3])
    u_applied = u + sigma / np.sqrt(h) * rng.standard_normal((200_000, 2))
    rho = lmdp.passive_likelihood_ratio(np.broadcast_to(u, u_applied.shape), u_applied, sigma, h)
    var = sigma**2 / h
    log_p0 = -0.5 * np.sum(u_applied**2, axis=1) / var
    log_pu = -0.5 * np.sum((u_applied - u) ** 2, axis=1) / var
    np.testing.assert_allclose(rho, np.exp(log_p0 - log_pu), rtol=1e-10)
    # E_pu[p0/pu] = 1; the ratio's std here is ~0.08, so the mean of 2e5 is within ~2e-4
    assert rho.mean() == pytest.approx(1.0, abs=2e-3)



def test_clipped_inputs_are_censored_samples_so_the_ratio_stays_an_expectation_reweighting():
    """ũ = clip(u + noise, -1, 1): at a bound ρ is the ratio of tail probabilities, and
    E_u[ρ f(ũ)] = E_0[f(ũ)] still holds (here f = ũ and f = [ũ at the upper bound])."""
    rng = np.random.default_rng(5)
    sigma, h = 0.8, 1.0
    n = 200_000
    for u0 in (0.3, 1.2, -6.0):  # inside the box, beyond it, far beyond it
        u = np.full((n, 1), u0)
        applied = np.clip(u + sigma * rng.standard_normal((n, 1)), -1.0, 1.0)
        passive = np.clip(sigma * rng.standard_normal((n, 1)), -1.0, 1.0)
        rho = lmdp.passive_likelihood_ratio(u, applied, sigma, h, lo=-1.0, hi=1.0)
        assert np.all(np.isfinite(rho))
        for bound, sign in ((1.0, 1.0), (-1.0, -1.0)):  # the exact censored ratios at each bound
            at = applied[:, 0] == bound
            if at.any():
                expect = math.erfc(1.0 / sigma / math.sqrt(2)) / math.erfc((1.0 - sign * u0) / sigma / math.sqrt(2))
                np.testing.assert_allclose(rho[at], expect, rtol=1e-9)
        if u0 == -6.0:  # the policy's samples are all at -1 (an interior one has probability ~1e-10)
            assert np.all(applied == -1.0)
            continue  # and reweighting them cannot recover E_0 (importance sampling needs overlap)
        assert np.mean(rho * applied[:, 0]) == pytest.approx(passive[:, 0].mean(), abs=0.02)
        assert np.mean(rho * (applied[:, 0] == 1.0)) == pytest.approx(np.mean(passive[:, 0] == 1.0), abs=0.01)
    # without the bounds, the far-away policy gets absurd ratios at the bound
    assert lmdp.passive_likelihood_ratio([[-6.0]], [[-1.0]], sigma, h)[0] > 1e6

# --------------------------------------------------------------------------- model learning (eq. 22)


@SETTINGS
@given(seed=st.integers(0, 2**32 - 1), n_x=st.integers(1, 4), n_u=st.integers(1, 3))
def test_linear_dynamics_recovered_exactly_without_noise(seed, n_x, n_u):
    rng = np.random.default_rng(seed)
    F, f0, B, h = rng.normal(size=(n_x, n_x)), rng.normal(size=n_x), rng.normal(size=(n_x, n_u)), 0.02
    X = rng.normal(size=(60, n_x))
    U = rng.normal(size=(60, n_u))
    X_next = X + h * (X @ F.T + f0 + U @ B.T)
    model = lmdp.estimate_linear_dynamics(X, U, X_next, h)
    np.testing.assert_allclose(model.B, B, atol=1e-8)
    np.testing.assert_allclose(model.a_matrix, F, atol=1e-8)
    np.testing.assert_allclose(model.a_offset, f0, atol=1e-8)
    assert np.all(model.fit.residual_rms < 1e-10)


def test_B_recovered_from_noisy_samples_of_a_control_affine_system():
    """2-D damped oscillator driven through B, sampled as eq. (2)-(3) would be on a robot: the
    applied input is exploration noise u_k (σ set by the experimenter), the noise enters
    through B. The tolerance is 5 standard errors of the least-squares estimate."""
    rng = np.random.default_rng(4)
    h, sigma, n = 0.02, 0.5, 20_000
    F = np.array([[0.0, 1.0], [-4.0, -0.5]])
    B = np.array([[0.2], [1.5]])
    X = rng.uniform(-1, 1, (n, 2))
    U = sigma / np.sqrt(h) * rng.standard_normal((n, 1))  # the injected exploration input
    process = 0.01 * rng.standard_normal((n, 2))  # unmodelled noise on top
    X_next = X + h * (X @ F.T + U @ B.T) + process
    model = lmdp.estimate_linear_dynamics(X, U, X_next, h)
    Phi = lmdp.linear_features(X, U)
    cov_w = np.linalg.inv(Phi.T @ Phi)[2, 2]  # the u-row of W
    se_B = np.sqrt(cov_w) * 0.01 / h
    np.testing.assert_allclose(model.B, B, atol=5 * se_B)
    np.testing.assert_allclose(model.a_matrix, F, atol=0.2)
    np.testing.assert_allclose(model.residual_cov, 1e-4 * np.eye(2), rtol=0.05, atol=5e-6)
    assert 1 <= model.condition_number < 100


def test_transition_model_with_a_nonlinear_basis():
    rng = np.random.default_rng(6)
    X = rng.uniform(-1, 1, (100, 1))
    U = rng.uniform(-1, 1, (100, 1))
    Phi = np.hstack([X, X**2, np.sin(X), U, np.ones_like(X)])
    dX = 0.1 * (0.3 * X - 0.5 * X**2 + np.sin(X)) + 0.05 * U
    fit = lmdp.fit_transition_model(Phi, dX)
    np.testing.assert_allclose(fit.W[:, 0], [0.03, -0.05, 0.1, 0.05, 0.0], atol=1e-10)
    assert fit.n_samples == 100


def test_passive_samples_without_input_give_a_clear_error():
    rng = np.random.default_rng(7)
    X = rng.normal(size=(50, 2))
    with pytest.raises(lmdp.DegenerateDesignError, match=r"u\[0\]") as info:
        lmdp.estimate_linear_dynamics(X, np.zeros((50, 1)), X * 0.99, 0.02)
    assert "exploration" in str(info.value)
    # an input that just repeats a state coordinate cannot be told apart from the drift
    with pytest.raises(lmdp.DegenerateDesignError, match="rank 3 of 4"):
        lmdp.estimate_linear_dynamics(X, 0.5 * X[:, :1], X * 0.99, 0.02)


def test_estimate_linear_dynamics_rejects_bad_shapes():
    X = np.zeros((10, 2))
    with pytest.raises(ValueError, match="X_next: expected the shape of X"):
        lmdp.estimate_linear_dynamics(X, np.zeros((10, 1)), np.zeros((10, 3)), 0.1)
    with pytest.raises(ValueError, match="U: expected 10 rows"):
        lmdp.estimate_linear_dynamics(X, np.zeros((9, 1)), X, 0.1)
    with pytest.raises(ValueError, match="h_s: expected a positive"):
        lmdp.estimate_linear_dynamics(X, np.zeros((10, 1)), X, -0.1)
    with pytest.raises(ValueError, match="expected more than 4 samples"):
        lmdp.estimate_linear_dynamics(X[:4], np.zeros((4, 1)), X[:4], 0.1)


# --------------------------------------------------------------------------- policies (eq. 13-18)


def positive_primitives(rng, n_tasks, n_z, n_x):
    basis = random_basis(rng, n_z, n_x)
    W = rng.uniform(0.1, 1.0, (n_tasks, n_z))  # positive weights, positive bases: z_i > 0
    return basis, W


@SETTINGS
@given(seed=st.integers(0, 2**32 - 1), n_x=st.integers(1, 3), n_u=st.integers(1, 3))
def test_primitive_policy_is_sigma2_Bt_grad_ln_z(seed, n_x, n_u):
    rng = np.random.default_rng(seed)
    basis, W = positive_primitives(rng, 1, 5, n_x)
    B = rng.normal(size=(n_x, n_u))
    sigma = 0.8
    X = rng.uniform(-1, 1, (4, n_x))
    u = lmdp.primitive_policy(basis, W[0], B, sigma, X)
    eps = 1e-6
    for k in range(4):
        grad = np.array([
            (np.log(lmdp.desirability(basis, W[0], X[k] + eps * e)) - np.log(lmdp.desirability(basis, W[0], X[k] - eps * e))) / (2 * eps)
            for e in np.eye(n_x)
        ])
        np.testing.assert_allclose(u[k], sigma**2 * B.T @ grad, rtol=1e-5, atol=1e-8)
    np.testing.assert_allclose(lmdp.primitive_policy(basis, W[0], B, sigma, X[0]), u[0])
    # B given per state
    np.testing.assert_allclose(lmdp.primitive_policy(basis, W[0], np.broadcast_to(B, (4, n_x, n_u)), sigma, X), u)


@SETTINGS
@given(seed=st.integers(0, 2**32 - 1), n_tasks=st.integers(2, 4))
def test_composite_policy_is_mixture_of_primitives(seed, n_tasks):
    """Eq. (16) evaluated as σ²Bᵀ∂ln z'/∂x equals Σ m_i u_i with m_i of eq. (17)."""
    rng = np.random.default_rng(seed)
    n_x, n_u = 3, 2
    basis, W = positive_primitives(rng, n_tasks, 6, n_x)
    B, sigma = rng.normal(size=(n_x, n_u)), 1.3
    w_mix = rng.uniform(0.0, 1.0, n_tasks) + np.eye(n_tasks)[0]
    X = rng.uniform(-1, 1, (5, n_x))
    Z = basis(X) @ W.T
    m = lmdp.mixing_weights(w_mix, Z)
    np.testing.assert_allclose(m.sum(axis=1), 1.0)
    np.testing.assert_allclose(lmdp.mixing_weights(3.7 * w_mix, Z), m)  # invariant to scaling w
    U_i = np.stack([lmdp.primitive_policy(basis, W[i], B, sigma, X) for i in range(n_tasks)], axis=1)
    expected = np.einsum("ni,niu->nu", m, U_i)
    got = lmdp.composite_policy(basis, W, w_mix, B, sigma, X)
    np.testing.assert_allclose(got, expected, rtol=1e-10, atol=1e-12)
    # and it is the primitive policy of the composite desirability z' = Σ w_i z_i (eq. 15)
    np.testing.assert_allclose(lmdp.primitive_policy(basis, w_mix @ W, B, sigma, X), got, rtol=1e-10, atol=1e-12)


def test_composite_with_one_weight_zero_is_the_other_primitive():
    rng = np.random.default_rng(8)
    basis, W = positive_primitives(rng, 2, 6, 2)
    W[1] = -W[1]  # z_2 < 0 everywhere: harmless when its weight is 0
    B, sigma = np.array([[1.0, 0.0], [0.3, 0.5]]), 0.9
    X = rng.uniform(-1, 1, (10, 2))
    u1 = lmdp.primitive_policy(basis, W[0], B, sigma, X)
    for scale in (1.0, 0.86, 5.0):
        np.testing.assert_allclose(lmdp.composite_policy(basis, W, [scale, 0.0], B, sigma, X), u1, rtol=1e-12, atol=1e-14)
        np.testing.assert_allclose(lmdp.value_weighted_policy(basis, W, [1.0, 0.0], B, sigma, X), u1, rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(lmdp.mixing_weights([1.0, 0.0], np.abs(basis(X) @ W.T))[:, 1], 0.0)


def test_value_weighted_policy_is_the_weighted_sum_and_differs_from_the_composite():
    rng = np.random.default_rng(9)
    basis, W = positive_primitives(rng, 3, 8, 2)
    B, sigma = np.eye(2), 1.0
    w_mix = np.array([0.86, 0.86, 0.0])
    X = rng.uniform(-1, 1, (20, 2))
    U_i = np.stack([lmdp.primitive_policy(basis, W[i], B, sigma, X) for i in range(3)], axis=1)
    uv = lmdp.value_weighted_policy(basis, W, w_mix, B, sigma, X)
    np.testing.assert_allclose(uv, np.einsum("i,niu->nu", w_mix, U_i), rtol=1e-12)
    uz = lmdp.composite_policy(basis, W, w_mix, B, sigma, X)
    assert np.max(np.abs(uv - uz)) > 0.1 * np.max(np.abs(uz))


def test_non_positive_desirability_is_a_clear_error_or_floored():
    basis = lmdp.gaussian_basis(np.array([[0.0], [1.0]]), 4.0)
    w = np.array([1.0, -2.0])  # z < 0 near x = 1
    X = np.array([[0.0], [1.0]])
    with pytest.raises(lmdp.NonPositiveDesirabilityError, match=r"z = .* <= 0 at state \[1.0\]"):
        lmdp.primitive_policy(basis, w, np.eye(1), 1.0, X)
    u = lmdp.primitive_policy(basis, w, np.eye(1), 1.0, X, z_min=1e-3)
    assert np.all(np.isfinite(u))
    with pytest.raises(lmdp.NonPositiveDesirabilityError, match="composite desirability"):
        lmdp.composite_policy(basis, np.stack([w, w]), [0.5, 0.5], np.eye(1), 1.0, X)
    with pytest.raises(ValueError, match="Z: composite desirability"):
        lmdp.mixing_weights([1.0, 1.0], np.array([[0.5, -0.6]]))


@pytest.mark.parametrize(
    "call, match",
    [
        (lambda b, W: lmdp.composite_policy(b, W, [1.0], np.eye(2), 1.0, np.zeros(2)), r"w_mix: expected 2 weights"),
        (lambda b, W: lmdp.composite_policy(b, W[:, :2], [1.0, 1.0], np.eye(2), 1.0, np.zeros(2)), r"W: expected shape \(N_tasks, 3\)"),
        (lambda b, W: lmdp.primitive_policy(b, W[0], np.eye(3), 1.0, np.zeros(2)), r"B: expected shape \(2, N_u\)"),
        (lambda b, W: lmdp.primitive_policy(b, W[0], np.eye(2), 0.0, np.zeros(2)), "sigma: expected a positive"),
        (lambda b, W: lmdp.primitive_policy(b, W[0], np.eye(2), 1.0, np.zeros(3)), "X: expected states with 2"),
        (lambda b, W: lmdp.value_weighted_policy(b, W, [1.0, np.nan], np.eye(2), 1.0, np.zeros(2)), "w_mix: expected finite"),
    ],
)
def test_policies_reject_bad_input(call, match):
    rng = np.random.default_rng(10)
    basis, W = positive_primitives(rng, 2, 3, 2)
    with pytest.raises(ValueError, match=match):
        call(basis, W)


# --------------------------------------------------------------------------- composite task weights (eq. 14)


def test_composite_weights_recovered_from_the_target_terminal_cost():
    """The paper's composite task: w = (0.86, 0.86, 0) over three landmark costs."""
    rng = np.random.default_rng(11)
    P = rng.uniform(-2, 2, (400, 2))
    landmarks = np.array([[1.0, 1.0], [1.0, -1.0], [-1.0, 0.0]])
    g = 2.0 * np.sum((P[:, None, :] - landmarks[None]) ** 2, axis=2)  # (n, 3)
    w_true = np.array([0.86, 0.86, 0.0])
    g_target = -np.log(np.exp(-g) @ w_true)
    fit = lmdp.fit_composite_weights(g, g_target)
    np.testing.assert_allclose(fit.w, w_true, atol=1e-10)
    assert fit.residual_rms < 1e-12 and fit.max_abs_residual < 1e-10
    assert 1 <= fit.condition_number < 100
    # a target outside the span: least squares gives the best weights, with the residual reported
    g_off = 2.0 * np.sum((P - [0.0, 0.0]) ** 2, axis=1)
    off = lmdp.fit_composite_weights(g, g_off)
    E = np.exp(-g)
    np.testing.assert_allclose(off.w, np.linalg.lstsq(E, np.exp(-g_off), rcond=None)[0], rtol=1e-8)
    assert off.residual_rms > 1e-3


def test_composite_weights_degenerate_when_primitives_coincide():
    g = np.tile(np.linspace(0, 3, 50)[:, None], (1, 2))  # two identical primitive costs
    with pytest.raises(lmdp.DegenerateDesignError, match=r"eq. 14\) is degenerate: rank 1 of 2"):
        lmdp.fit_composite_weights(g, g[:, 0])
    with pytest.raises(ValueError, match="g_target: expected 50 costs"):
        lmdp.fit_composite_weights(g, g[:10, 0])


def test_reported_condition_number_is_that_of_the_equilibrated_matrix():
    rng = np.random.default_rng(12)
    basis = lmdp.grid_basis([-1.0, -1.0], [1.0, 1.0], [3, 3])
    episodes = [rng.uniform(-1.2, 1.2, (int(rng.integers(3, 9)), 2)) for _ in range(50)]
    res = lmdp.learn_desirability(basis, episodes, lambda X: np.sum(X**2, axis=1), 0.2)
    A = res.stats.A
    As = A / np.linalg.norm(A, axis=0)
    As = As / np.linalg.norm(As, axis=1)[:, None]
    assert res.condition_number == pytest.approx(np.linalg.cond(As), rel=1e-8)
    np.testing.assert_allclose(res.w[0], np.linalg.solve(A, res.stats.b[:, 0]), rtol=1e-8)
    with pytest.raises(lmdp.DegenerateDesignError, match="condition number"):
        lmdp.solve_desirability(res.stats, max_condition=0.5 * res.condition_number)
    with pytest.raises(AttributeError):
        res.fit.w = None  # frozen results
