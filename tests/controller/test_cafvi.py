"""CAFVI (Algorithm 1) on small known control-affine systems: double integrators."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from controller import cafvi, policies

DT = 0.1


def double_integrator(d: int):
    """x = (p, v) in R^d x R^d, u = acceleration: p' = p + dt v + dt^2/2 u, v' = v + dt u."""

    def step(X, U):
        p, v = X[:, :d], X[:, d:]
        return np.concatenate([p + DT * v + 0.5 * DT**2 * U, v + DT * U], axis=1)

    def reward(X):
        return -np.sum(X[:, :d] ** 2, axis=1)

    features = cafvi.quadratic_basis([range(d), range(d, 2 * d)])
    sample = cafvi.uniform_states([-2.0] * (2 * d), [2.0] * (2 * d))
    return step, reward, features, sample, np.full(d, -1.0), np.full(d, 1.0)


def learn_di(d=1, policy="convex_sum", **kw):
    step, reward, features, sample, lo, hi = double_integrator(d)
    kw.setdefault("states_per_iteration", 2000)
    kw.setdefault("rng", 0)
    return cafvi.learn(step, reward, features, sample, policy, lo, hi, 0.9, **kw)


@pytest.mark.parametrize("d,policy", [(1, "convex_sum"), (2, "convex_sum"), (2, "manhattan"), (2, "axial_sum")])
def test_learns_an_all_negative_theta_that_brings_the_system_home(d, policy):
    step, reward, features, sample, lo, hi = double_integrator(d)
    result = cafvi.learn(step, reward, features, sample, policy, lo, hi, 0.9, states_per_iteration=2000, rng=1)
    assert result.converged and result.stable
    assert np.all(result.theta < 0)
    assert result.verdict.startswith("stable: all 2 components")
    assert "converged after" in result.verdict
    act = cafvi.make_policy(step, features, result.theta, policy, lo, hi)
    x = np.array([1.5] * d + [-0.5] * d)
    for _ in range(300):
        u = act(x)
        assert np.all(lo <= u) and np.all(u <= hi)
        x = step(x[None], u[None])[0]
    assert np.linalg.norm(x) < 1e-3


def test_same_seed_same_theta_other_seed_close_but_different():
    a, b, c = learn_di(rng=7), learn_di(rng=7), learn_di(rng=np.random.default_rng(8))
    np.testing.assert_array_equal(a.theta, b.theta)
    assert not np.array_equal(a.theta, c.theta)
    np.testing.assert_allclose(a.theta, c.theta, rtol=0.2)


def test_history_rows_count_iterations_states_and_model_samples():
    d, n = 2, 200
    for policy, per_state in (("convex_sum", 3 * d + 1), ("axial_sum", 3 * d + 2 + 1), ("manhattan", 3 * d + 1)):
        result = learn_di(d, policy, states_per_iteration=n, max_iterations=30)
        assert len(result.history) == result.iterations
        assert [r.iteration for r in result.history] == list(range(1, result.iterations + 1))
        assert all(r.states == n and r.model_samples == n * per_state for r in result.history)
        assert result.model_samples == result.iterations * n * per_state
        times = [r.elapsed_s for r in result.history]
        assert times == sorted(times) and times[-1] <= result.elapsed_s
        deltas = np.array([r.delta_theta for r in result.history])
        thetas = np.array([r.theta for r in result.history])
        np.testing.assert_allclose(deltas[1:], np.linalg.norm(np.diff(thetas, axis=0), axis=1))


def test_moving_average_rule_returns_the_window_mean_and_paper_rule_the_last_iterate():
    window = 10
    ma = learn_di(stop="moving_average", window=window)
    assert ma.stop_rule == "moving_average" and ma.converged
    last = np.array([r.theta for r in ma.history[-window:]])
    np.testing.assert_allclose(ma.theta, last.mean(axis=0))
    assert ma.history[-1].average_change <= 1e-3

    paper = learn_di(stop="paper", tol=1e-2)
    assert paper.stop_rule == "paper" and paper.converged
    np.testing.assert_array_equal(paper.theta, paper.history[-1].theta)
    assert paper.history[-1].delta_theta <= 1e-2 * np.linalg.norm(paper.theta)


def test_paper_rule_stops_short_of_the_fixed_point_the_moving_average_finds():
    # Reference fixed point: many states per iteration, a long window.
    reference = learn_di(rng=99, states_per_iteration=10000, max_iterations=200, tol=1e-12, window=50).theta
    paper = learn_di(stop="paper", tol=1e-2)
    ma = learn_di(stop="moving_average", tol=1e-2)
    assert paper.converged and ma.converged and paper.iterations < ma.iterations
    paper_gap = np.linalg.norm(paper.theta - reference)
    ma_gap = np.linalg.norm(ma.theta - reference)
    assert paper_gap > 3 * ma_gap
    assert np.linalg.norm(paper.theta) < np.linalg.norm(reference)  # short of it, coming from theta = 0


def test_max_iterations_reached_is_reported_as_not_converged():
    result = learn_di(max_iterations=5)
    assert not result.converged and result.iterations == 5
    assert "did NOT converge within 5 iterations" in result.verdict


def test_accumulated_reward_is_recorded_and_improves():
    starts = np.array([[1.5, 0.0], [-1.0, 1.0], [0.5, -1.5]])
    result = learn_di(eval_states=starts, eval_steps=60, eval_every=5, max_iterations=60)
    recorded = [(r.iteration, r.accumulated_reward) for r in result.history if r.accumulated_reward is not None]
    assert recorded[0][0] == 1 and all(i == 1 or i % 5 == 0 for i, _ in recorded)
    rewards = [a for _, a in recorded]
    assert all(a < 0 for a in rewards)
    assert rewards[-1] > rewards[0]


def test_positive_theta_is_called_not_stable():
    # Reward grows with |x|: the learned V is a positive quadratic, no Lyapunov function.
    def step(X, U):
        return 0.5 * X + 0.1 * U

    result = cafvi.learn(step, lambda X: X[:, 0] ** 2, cafvi.quadratic_basis([[0]]),
                         cafvi.uniform_states([-1.0], [1.0]), "convex_sum", [-1.0], [1.0], 0.5,
                         states_per_iteration=100, rng=0)
    assert not result.stable and result.theta[0] > 0
    assert result.verdict.startswith("NOT STABLE: theta[0] = +")
    assert "Theorem III.2" in result.verdict


def test_divergence_is_stopped_and_reported():
    # Unstable drift the bounded input cannot hold: theta runs away geometrically.
    def step(X, U):
        return 3.0 * X + 0.01 * U

    result = cafvi.learn(step, lambda X: -X[:, 0] ** 2, cafvi.quadratic_basis([[0]]),
                         cafvi.uniform_states([-1.0], [1.0]), "convex_sum", [-1.0], [1.0], 0.95,
                         states_per_iteration=50, max_iterations=2000, rng=0)
    assert not result.stable and not result.converged
    assert result.verdict.startswith("NOT STABLE")
    assert "diverg" in result.verdict
    assert result.iterations < 2000


@settings(max_examples=10, deadline=None)
@given(theta=st.lists(st.floats(-5, 5), min_size=2, max_size=2),
       x=st.lists(st.floats(-2, 2), min_size=4, max_size=4),
       u=st.lists(st.floats(-1, 1), min_size=6, max_size=6))
def test_q_function_is_theta_dot_features_of_the_next_state(theta, x, u):
    step, reward, features, sample, lo, hi = double_integrator(2)
    U = np.array(u).reshape(3, 2)
    q = cafvi.q_function(step, features, theta, x)
    expected = [np.dot(theta, features(step(np.array([x]), U[i : i + 1]))[0]) for i in range(3)]
    np.testing.assert_allclose(q(U), expected, rtol=1e-12, atol=1e-12)


def test_make_policy_equals_the_policy_on_q():
    step, reward, features, sample, lo, hi = double_integrator(2)
    theta = np.array([-3.0, -0.5])
    act = cafvi.make_policy(step, features, theta, "axial_sum", lo, hi)
    x = np.array([0.3, -1.0, 0.2, 0.4])
    np.testing.assert_array_equal(act(x), policies.axial_sum(cafvi.q_function(step, features, theta, x), lo, hi))


@pytest.mark.parametrize("policy", ["convex_sum", "manhattan", "axial_sum", "discrete", "hoot"])
def test_theta_does_not_depend_on_the_block_size_of_the_batched_selection(policy):
    # 151 states: blocks of 7 leave a last one of 4, blocks of 75 would leave one state (merged)
    runs = [learn_di(2, policy, states_per_iteration=151, max_iterations=10, chunk=c) for c in (151, 2, 7, 64, 75, 5000)]
    for r in runs[1:]:
        if policy in ("discrete", "hoot"):  # their grid is split into q calls by block size: rounding may differ
            np.testing.assert_allclose(r.theta, runs[0].theta, rtol=1e-12)
        else:  # every state's rows are evaluated as in one block: the same bits
            np.testing.assert_array_equal(r.theta, runs[0].theta)
        assert r.model_samples == runs[0].model_samples


def test_select_inputs_is_make_policy_at_every_state():
    step, reward, features, sample, lo, hi = double_integrator(2)
    theta = np.array([-3.0, -0.5])
    X = sample(np.random.default_rng(3), 50)
    for policy in ("manhattan", "convex_sum", "axial_sum", "hoot"):
        act = cafvi.make_policy(step, features, theta, policy, lo, hi)
        U = cafvi.select_inputs(step, features, theta, policy, lo, hi, X)
        assert U.shape == (50, 2)
        np.testing.assert_allclose(U, [act(x) for x in X], rtol=1e-12, atol=1e-12)
    with pytest.raises(ValueError, match=r"X has shape \(4,\)"):
        cafvi.select_inputs(step, features, theta, "convex_sum", lo, hi, X[0])


def test_learning_leaves_the_blas_thread_count_as_it_found_it():
    threads = cafvi._openblas_threads()
    if threads is None:
        pytest.skip("numpy's BLAS is not an OpenBLAS this process can reach")
    get, put = threads
    before = get()
    try:
        put(2)
        seen = []
        learn_di(max_iterations=3, progress=lambda record: seen.append(get()))
        assert seen == [1, 1, 1]  # one BLAS thread while learning ...
        assert get() == 2  # ... and the caller's count afterwards
    finally:
        put(before)


def test_quadratic_basis_and_check_stability():
    F = cafvi.quadratic_basis([(0, 1, 2), (3,)])
    np.testing.assert_allclose(F(np.array([[1.0, 2.0, 2.0, -3.0], [0.0, 0.0, 1.0, 0.5]])), [[9.0, 9.0], [1.0, 0.25]])
    assert cafvi.check_stability([-1.0, -0.1])[0]
    ok, text = cafvi.check_stability([-1.0, 0.0])
    assert not ok and "theta[1] = +0" in text
    with pytest.raises(ValueError, match="groups"):
        cafvi.quadratic_basis([])


# --------------------------------------------------------------------------- bad input


def test_bad_arguments_raise_naming_them():
    step, reward, features, sample, lo, hi = double_integrator(1)
    base = dict(step=step, reward=reward, features=features, sample_states=sample, policy="convex_sum",
                lo=lo, hi=hi, gamma=0.9)
    cases = [
        (dict(gamma=1.0), "gamma=1.0"),
        (dict(gamma=0.0), "gamma"),
        (dict(policy="best"), "policy='best'"),
        (dict(lo=[1.0], hi=[0.0]), r"lo\[0\]"),
        (dict(stop="never"), "stop='never'"),
        (dict(tol=0.0), "tol"),
        (dict(states_per_iteration=0), "states_per_iteration"),
        (dict(window=0), "window"),
        (dict(chunk=1), "chunk=1"),
        (dict(step=None), "step is not callable"),
        (dict(sample_states=lambda rng, n: np.zeros(n)), r"sample_states\(rng, 3000\) returned shape \(3000,\)"),
        (dict(step=lambda X, U: X[:, :1]), r"step returned shape \(\d+, 1\): expected \(\d+, 2\)"),
        (dict(reward=lambda X: X), r"reward returned shape \(3000, 2\): expected \(3000,\)"),
        (dict(features=lambda X: X[:, 0]), r"features returned shape \(1,\)"),
        (dict(theta0=[1.0, 2.0, 3.0]), "theta0 has 3 components"),
        (dict(eval_steps=5), "eval_states"),
    ]
    for change, match in cases:
        with pytest.raises(ValueError, match=match):
            cafvi.learn(**{**base, **change}, max_iterations=2)


def test_q_function_and_make_policy_check_their_arguments():
    step, reward, features, sample, lo, hi = double_integrator(1)
    with pytest.raises(ValueError, match="theta"):
        cafvi.q_function(step, features, [np.nan, 1.0], [0.0, 0.0])
    with pytest.raises(ValueError, match=r"x has shape \(1, 2\)"):
        cafvi.q_function(step, features, [-1.0, -1.0], [[0.0, 0.0]])
    q = cafvi.q_function(step, features, [-1.0, -1.0, -1.0], [0.0, 0.0])
    with pytest.raises(ValueError, match=r"features returned shape \(3, 2\): expected \(3, 3\)"):
        q(np.zeros((3, 1)))
    with pytest.raises(ValueError, match=r"hi has shape"):
        cafvi.make_policy(step, features, [-1.0, -1.0], "convex_sum", [-1.0], [1.0, 1.0])


# --------------------------------------------------------------------------- the controller's fast path (cargo)


def _cargo():
    from plant.registry import get_task

    return get_task("cargo")


def _cargo_states(rng, n):
    task = _cargo()
    X = task.sample_states(rng, n)
    X[: n // 4] *= 3.0  # some beyond the learning box (|eta| up to 90 degrees)
    X[n // 4 : n // 3] = 0.0  # the goal, where the axes' samples tie
    X[n // 3 : n // 2, 6:] = -0.0
    return X


CARGO_THETAS = ([-99.46651348941035, -2.1457132517916664, -304.63027333258106, -3.120118350173708],
                [-98.0253641090528, -1.0868229650436827, -272.45426616166, -1.2320520779281456])


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 2**32 - 1))
def test_cargo_next_features_are_the_basis_at_the_model_step_bit_for_bit(seed):
    rng = np.random.default_rng(seed)
    task = _cargo()
    for x in _cargo_states(rng, 8):
        phi_x = task.next_features(x)
        for m in (1, 2, 3, 9, 40):
            U = rng.uniform(-3.0, 3.0, size=(m, 3)) * rng.integers(0, 2, size=(m, 3))  # zero inputs too
            U[rng.random(U.shape) < 0.2] = -0.0
            expected = task.features(task.model_step(np.broadcast_to(x, (m, 10)), U))
            assert phi_x(U).tobytes() == expected.tobytes()


@pytest.mark.parametrize("policy", ["manhattan", "convex_sum", "axial_sum", "axial_composition", "discrete", "hoot"])
def test_make_policy_act_is_the_policy_on_q_function_bit_for_bit(policy):
    # the fast path (policies.prepare, the task's next_features) against the definition
    # u = policy(q_function(...), lo, hi) at random cargo states
    task = _cargo()
    rng = np.random.default_rng(sum(map(ord, policy)))
    n = 40 if policy in ("discrete", "hoot") else 300
    select = policies.POLICIES[policy]
    for theta in CARGO_THETAS + (list(-rng.uniform(0.01, 300.0, 4)),):
        act = cafvi.make_policy(task.model_step, task.features, theta, policy, task.cmd_lo, task.cmd_hi,
                                next_features=task.next_features)
        plain = cafvi.make_policy(task.model_step, task.features, theta, policy, task.cmd_lo, task.cmd_hi)
        for x in _cargo_states(rng, n):
            u = select(cafvi.q_function(task.model_step, task.features, theta, x), task.cmd_lo, task.cmd_hi)
            assert act(x).tobytes() == u.tobytes(), (policy, x.tolist())
            assert plain(x).tobytes() == u.tobytes(), (policy, x.tolist())


def test_make_policy_passes_options_and_checks_next_features():
    task = _cargo()
    theta, w = CARGO_THETAS[0], [0.5, 0.3, 0.2]
    act = cafvi.make_policy(task.model_step, task.features, theta, "convex_sum", task.cmd_lo, task.cmd_hi,
                            next_features=task.next_features, weights=w)
    x = _cargo_states(np.random.default_rng(5), 8)[-1]
    q = cafvi.q_function(task.model_step, task.features, theta, x)
    u = policies.convex_sum(q, task.cmd_lo, task.cmd_hi, weights=w)
    assert act(x).tobytes() == u.tobytes()
    wrong = cafvi.make_policy(task.model_step, task.features, theta, "convex_sum", task.cmd_lo, task.cmd_hi,
                              next_features=lambda x: lambda U: np.zeros((U.shape[0], 3)))
    with pytest.raises(ValueError, match=r"next_features returned shape \(9, 3\): expected \(9, 4\)"):
        wrong(x)
    with pytest.raises(ValueError, match=r"x has shape \(2, 10\)"):
        act(np.zeros((2, 10)))
    with pytest.raises(ValueError, match="weights"):
        cafvi.make_policy(task.model_step, task.features, theta, "convex_sum", task.cmd_lo, task.cmd_hi,
                          next_features=task.next_features, weights=[1.0])


# --------------------------------------------------------------------------- the controller's fast path (rendezvous)


def _rendezvous_states(rng, n):
    from plant.registry import get_task

    X = get_task("rendezvous").sample_states(rng, n)
    X[: n // 4, :10] *= 3.0  # beyond the learning box
    X[n // 4 : n // 3] = 0.0  # the goal's neighbourhood, where the axes' samples tie
    X[n // 3 : n // 2, 6:10] = -0.0
    return X


@pytest.mark.parametrize("policy", ["manhattan", "convex_sum", "axial_sum", "axial_composition", "hoot"])
def test_rendezvous_make_policy_act_is_the_policy_on_q_function_bit_for_bit(policy):
    from plant.registry import get_task

    task = get_task("rendezvous")
    rng = np.random.default_rng(sum(map(ord, policy)) + 16)
    n = 3 if policy == "hoot" else 150  # hoot: 11^5-point grids a state at d = 5 (the numpy path)
    select = policies.POLICIES[policy]
    for theta in (list(-rng.uniform(0.01, 300.0, 5)), [-1.0, -0.1, -5.0, -0.1, -0.1]):
        act = cafvi.make_policy(task.model_step, task.features, theta, policy, task.cmd_lo, task.cmd_hi,
                                next_features=task.next_features)
        for x in _rendezvous_states(rng, n):
            u = select(cafvi.q_function(task.model_step, task.features, theta, x), task.cmd_lo, task.cmd_hi)
            assert act(x).tobytes() == u.tobytes(), (policy, x.tolist())
