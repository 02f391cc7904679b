"""The action selectors on known quadratics: admissibility, consistency, optimality where
the theory says so, agreement with brute force, the box, and bad input."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from controller import policies as P

AXIAL = ("manhattan", "convex_sum", "axial_sum")
ALL = tuple(P.POLICIES)


def quadratic(H, g, c=0.0):
    """Vectorised q(U) = u^T H u + g^T u + c for U of shape (n, d)."""

    def q(U):
        return ((U @ H) * U).sum(-1) + U @ g + c

    return q


def value(H, g, u):
    return float(u @ H @ u + g @ u)


def random_box(rng, d, strict=True):
    lo = -rng.uniform(0.1 if strict else 0.0, 5.0, d)
    hi = rng.uniform(0.1 if strict else 0.0, 5.0, d)
    return lo, hi


def random_concave(rng, d):
    A = rng.normal(size=(d, d))
    H = -(A @ A.T / d + rng.uniform(0.05, 2.0) * np.eye(d))
    g = rng.normal(size=d)
    g *= rng.uniform(0.2, 5.0) / np.linalg.norm(g)  # the origin is not optimal
    return H, g


seeds = st.integers(0, 2**32 - 1)
dims = st.integers(1, 8)


# --------------------------------------------------------------------------- admissibility


@settings(max_examples=60, deadline=None)
@given(seed=seeds, d=dims)
def test_axial_policies_gain_value_on_concave_quadratics(seed, d):
    rng = np.random.default_rng(seed)
    H, g = random_concave(rng, d)
    lo, hi = random_box(rng, d)
    q = quadratic(H, g)
    for name in AXIAL:
        u = P.POLICIES[name](q, lo, hi)
        assert value(H, g, u) > 0.0, f"{name} lost value: dQ = {value(H, g, u)}"


def test_manhattan_never_loses_value_even_without_concavity():
    rng = np.random.default_rng(3)
    for _ in range(200):
        d = int(rng.integers(1, 6))
        H = rng.normal(size=(d, d))
        H = (H + H.T) / 2
        g = rng.normal(size=d)
        lo, hi = random_box(rng, d, strict=False)
        u = P.manhattan(quadratic(H, g), lo, hi)
        assert value(H, g, u) >= -1e-12


def test_axial_composition_can_lose_value_where_axial_sum_does_not():
    # Strongly coupled, not concave: the axis maxima are (1, 1) but together they cost value.
    H = np.array([[-1.0, -1.5], [-1.5, -1.0]])
    g = np.array([2.0, 2.0])
    q = quadratic(H, g)
    lo, hi = np.full(2, -3.0), np.full(2, 3.0)
    comp = P.axial_composition(q, lo, hi)
    np.testing.assert_allclose(comp, [1.0, 1.0])
    assert value(H, g, comp) < 0
    assert value(H, g, P.axial_sum(q, lo, hi)) > 0
    np.testing.assert_allclose(P.axial_sum(q, lo, hi), P.convex_sum(q, lo, hi))


# --------------------------------------------------------------------------- consistency

fractions = (
    st.lists(st.floats(0.0, 1.0), min_size=3, max_size=3)
    .map(sorted)
    .filter(lambda f: f[1] - f[0] > 0.05 and f[2] - f[1] > 0.05)
    .map(tuple)
)


@settings(max_examples=50, deadline=None)
@given(seed=seeds, d=dims, samples=fractions)
def test_same_decision_from_different_sample_triples(seed, d, samples):
    rng = np.random.default_rng(seed)
    H, g = random_concave(rng, d)
    lo, hi = random_box(rng, d)
    q = quadratic(H, g)
    for name in AXIAL + ("axial_composition",):
        policy = P.POLICIES[name]
        np.testing.assert_allclose(policy(q, lo, hi, samples=samples), policy(q, lo, hi), atol=1e-7, err_msg=name)


# --------------------------------------------------------------------------- optimality for separable Q


@settings(max_examples=50, deadline=None)
@given(seed=seeds, d=dims, spread=st.floats(0.1, 10.0))
def test_axial_sum_is_the_true_maximiser_for_separable_q(seed, d, spread):
    rng = np.random.default_rng(seed)
    h = -rng.uniform(0.1, 3.0, d)
    centre = rng.uniform(-spread, spread, d)  # the unconstrained optimum: inside or outside the box
    g = -2 * h * centre
    lo, hi = random_box(rng, d)
    best = np.clip(centre, lo, hi)  # separable: the box maximiser clips each axis
    q = quadratic(np.diag(h), g)
    for name in ("axial_sum", "manhattan", "axial_composition"):
        np.testing.assert_allclose(P.POLICIES[name](q, lo, hi), best, atol=1e-9, err_msg=name)


def test_separable_maximiser_inside_and_outside_the_box():
    lo, hi = np.array([-1.0, -2.0, -3.0]), np.array([1.0, 2.0, 3.0])
    h = np.array([-1.0, -2.0, -0.5])
    for centre, expected in (([0.5, -1.0, 2.0], [0.5, -1.0, 2.0]), ([4.0, -9.0, 3.5], [1.0, -2.0, 3.0])):
        q = quadratic(np.diag(h), -2 * h * np.array(centre))
        np.testing.assert_allclose(P.axial_sum(q, lo, hi), expected, atol=1e-12)


# --------------------------------------------------------------------------- restrictions that are not concave


def test_non_concave_restrictions_take_the_better_endpoint_and_flat_ones_the_origin():
    lo, hi = np.array([-1.0, -2.0, -3.0, -1.0]), np.array([2.0, 1.0, 3.0, 1.0])

    def q(U):  # axis 0 convex (ends 4 vs 1), axis 1 linear decreasing, axis 2 symmetric convex, axis 3 flat
        return U[:, 0] ** 2 - U[:, 1] + U[:, 2] ** 2 + 0.0 * U[:, 3]

    u = P.axial_composition(q, lo, hi)
    assert u[0] == 2.0 and u[1] == -2.0 and abs(u[2]) == 3.0 and u[3] == 0.0
    np.testing.assert_array_equal(P.manhattan(q, lo, hi), u)


# --------------------------------------------------------------------------- the grid baselines


@settings(max_examples=40, deadline=None)
@given(seed=seeds, d=st.integers(1, 3), points=st.integers(2, 6), max_rows=st.sampled_from([1, 5, 17, P.MAX_ROWS]))
def test_discrete_equals_brute_force(seed, d, points, max_rows):
    rng = np.random.default_rng(seed)
    H = rng.normal(size=(d, d))
    H = (H + H.T) / 2  # any curvature
    g = rng.normal(size=d)
    lo, hi = random_box(rng, d, strict=False)
    axes = [np.linspace(lo[i], hi[i], points) for i in range(d)]
    brute = max((np.array(u) for u in itertools.product(*axes)), key=lambda u: value(H, g, u))
    u = P.discrete(quadratic(H, g), lo, hi, points=points, max_rows=max_rows)
    np.testing.assert_allclose(u, brute)


def test_discrete_uses_13_values_per_axis_by_default():
    seen = []

    def q(U):
        seen.append(U.copy())
        return -np.sum(U**2, axis=1)

    P.discrete(q, [-3.0, -1.0], [3.0, 1.0])
    U = np.concatenate(seen)
    assert U.shape == (169, 2)
    np.testing.assert_allclose(np.unique(U[:, 0]), np.linspace(-3, 3, 13))
    np.testing.assert_allclose(np.unique(U[:, 1]), np.linspace(-1, 1, 13))


def test_hoot_refines_to_a_thousandth_of_the_box_on_a_round_bowl():
    lo, hi = np.array([-3.0, -2.0, -1.0]), np.array([3.0, 2.0, 1.0])
    centre = np.array([0.4321, -1.2345, 0.777])
    q = quadratic(-np.eye(3), 2 * centre)
    u = P.hoot(q, lo, hi)
    assert np.all(np.abs(u - centre) <= (hi - lo) / 1000)


def test_hoot_evaluates_three_levels_of_the_same_size_each_a_tenth_as_wide():
    grids = []

    def q(U):
        grids.append(U.copy())
        return -np.sum((U - 0.3) ** 2, axis=1)

    P.hoot(q, [-3.0, -3.0], [3.0, 3.0])
    assert [len(U) for U in grids] == [121, 121, 121]
    widths = [float(np.ptp(U[:, 0])) for U in grids]
    np.testing.assert_allclose(widths, [6.0, 0.6, 0.06])


# --------------------------------------------------------------------------- every output inside the box, batch mode


@settings(max_examples=40, deadline=None)
@given(seed=seeds, d=st.integers(1, 4))
def test_every_output_is_inside_the_box(seed, d):
    rng = np.random.default_rng(seed)
    H = rng.normal(size=(d, d)) * rng.uniform(0.1, 10.0)
    H = (H + H.T) / 2
    g = rng.normal(size=d) * rng.uniform(0.1, 50.0)
    lo, hi = random_box(rng, d, strict=False)
    q = quadratic(H, g)
    for name in ALL:
        u = P.POLICIES[name](q, lo, hi)
        assert u.shape == (d,)
        assert np.all(lo <= u) and np.all(u <= hi), name


@pytest.mark.parametrize("name", ALL)
def test_batch_mode_decides_each_problem_as_alone(name):
    rng = np.random.default_rng(11)
    S, d = 6, 3
    Hs = np.stack([random_concave(rng, d)[0] for _ in range(S)])
    gs = rng.normal(size=(S, d)) * 3
    lo, hi = np.array([-3.0, -2.0, -1.0]), np.array([3.0, 1.0, 2.0])

    def qb(U):  # (S, n, d) -> (S, n)
        return np.einsum("snj,sjk,snk->sn", U, Hs, U) + np.einsum("snj,sj->sn", U, gs)

    policy = P.POLICIES[name]
    batched = policy(qb, lo, hi, batch=S)
    assert batched.shape == (S, d)
    for s in range(S):
        np.testing.assert_allclose(batched[s], policy(quadratic(Hs[s], gs[s]), lo, hi), atol=1e-12)


@pytest.mark.parametrize("name,d,calls", [
    ("convex_sum", 5, 1), ("axial_composition", 5, 1), ("axial_sum", 5, 2), ("manhattan", 5, 5),
    ("discrete", 3, 1), ("hoot", 3, 3),
])
def test_number_of_batched_q_calls(name, d, calls):
    count = [0]
    q0 = quadratic(-np.eye(d), np.ones(d))

    def q(U):
        count[0] += 1
        return q0(U)

    P.POLICIES[name](q, -np.ones(d), np.ones(d))
    assert count[0] == calls


def test_convex_sum_weights():
    q = quadratic(-np.eye(3), np.array([2.0, 4.0, -6.0]))  # axis maxima (1, 2, -3)
    lo, hi = np.full(3, -5.0), np.full(3, 5.0)
    np.testing.assert_allclose(P.convex_sum(q, lo, hi), [1 / 3, 2 / 3, -1.0])
    np.testing.assert_allclose(P.convex_sum(q, lo, hi, weights=[0.5, 0.5, 0.0]), [0.5, 1.0, 0.0])
    for bad in ([0.5, 0.5], [0.6, 0.6, -0.2], [0.2, 0.2, 0.2]):
        with pytest.raises(ValueError, match="weights"):
            P.convex_sum(q, lo, hi, weights=bad)


# --------------------------------------------------------------------------- bad input

good_q = quadratic(-np.eye(2), np.ones(2))


@pytest.mark.parametrize("name", ALL)
@pytest.mark.parametrize("lo,hi,match", [
    ([1.0, 0.0], [0.0, 1.0], r"lo\[0\]=.*> hi\[0\]"),
    ([[-1.0, -1.0]], [[1.0, 1.0]], r"lo has shape \(1, 2\)"),
    ([-1.0, -1.0], [1.0, 1.0, 1.0], r"hi has shape \(3,\)"),
    ([], [], r"lo has shape \(0,\)"),
    ([-1.0, np.nan], [1.0, 1.0], r"lo\[1\]=.*nan"),
    ([-1.0, -1.0], [1.0, np.inf], r"hi\[1\]=.*inf"),
    (["a", "b"], [1.0, 1.0], r"lo=.*expected numeric"),
])
def test_bad_box_raises_naming_the_problem(name, lo, hi, match):
    with pytest.raises(ValueError, match=match):
        P.POLICIES[name](good_q, lo, hi)


@pytest.mark.parametrize("name", AXIAL + ("axial_composition",))
def test_axial_policies_refuse_a_box_without_the_origin(name):
    with pytest.raises(ValueError, match=r"excludes 0"):
        P.POLICIES[name](good_q, [0.5, -1.0], [1.0, 1.0])


@pytest.mark.parametrize("name", ALL)
@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_non_finite_q_raises_naming_the_input(name, bad):
    def q(U):
        v = good_q(U)
        v[len(v) // 2] = bad
        return v

    with pytest.raises(P.NonFiniteValueError, match=r"q returned .*(nan|inf).* for input \["):
        P.POLICIES[name](q, [-1.0, -1.0], [1.0, 1.0])


@pytest.mark.parametrize("name", ALL)
def test_q_of_the_wrong_shape_raises(name):
    with pytest.raises(ValueError, match=r"q returned shape \(\d+, 1\) for inputs of shape .*expected \(\d+,\)"):
        P.POLICIES[name](lambda U: good_q(U)[:, None], [-1.0, -1.0], [1.0, 1.0])


@pytest.mark.parametrize("kwargs,match", [
    ({"samples": (0.5, 0.2, 1.0)}, "samples"),
    ({"samples": (0.0, 0.5)}, "samples"),
    ({"samples": (-0.1, 0.5, 1.0)}, "samples"),
    ({"batch": 0}, "batch"),
    ({"batch": 2.5}, "batch"),
])
def test_bad_options_raise(kwargs, match):
    with pytest.raises(ValueError, match=match):
        P.convex_sum(good_q, [-1.0, -1.0], [1.0, 1.0], **kwargs)


@pytest.mark.parametrize("kwargs,match", [({"points": 1}, "points"), ({"max_rows": 0}, "max_rows")])
def test_bad_grid_options_raise(kwargs, match):
    with pytest.raises(ValueError, match=match):
        P.discrete(good_q, [-1.0, -1.0], [1.0, 1.0], **kwargs)
    with pytest.raises(ValueError, match=match):
        P.hoot(good_q, [-1.0, -1.0], [1.0, 1.0], **kwargs)


def test_get_policy():
    assert P.get_policy("convex_sum") is P.convex_sum
    assert P.get_policy(P.hoot) is P.hoot
    with pytest.raises(ValueError, match="policy='nope'"):
        P.get_policy("nope")


# --------------------------------------------------------------------------- one state after another (prepare)

special = st.sampled_from([0.0, -0.0, 1.0, -1.0, 1.5, -1.5, 3.0, -3.0, 2.0, 0.5,
                           np.nan, np.inf, -np.inf, 1e308, 5e-324])
r_values = st.one_of(special, st.floats(allow_nan=True, allow_infinity=True))


@settings(max_examples=300, deadline=None)
@given(d=st.integers(1, 4), data=st.data(),
       lo0=st.sampled_from([-0.0, 0.0, -1.5, -3.0]), hi0=st.sampled_from([0.0, -0.0, 1.5, 3.0]))
def test_axis_maxima_in_floats_are_the_array_versions_bits(d, data, lo0, hi0):
    # eq. 12 at one state in Python floats against numpy's arrays, on values that make the
    # maximiser tie a bound (at zeros of either sign too), overflow or turn NaN
    lo, hi = np.full(d, lo0), np.full(d, hi0)
    lo[0], hi[-1] = -1.5, 1.5  # one axis with a proper box
    plan = P._axial_plan(lo, hi, P.SAMPLES)
    r = data.draw(st.lists(r_values, min_size=3 * d, max_size=3 * d))
    ra = np.array(r)
    with np.errstate(all="ignore"):
        expected = P._axis_argmax(ra[:d], ra[d : 2 * d], ra[2 * d :], plan.lo, plan.hi, plan.reach)
    floats = P._axis_argmax_floats(r, plan)
    if floats is not None:  # None: the caller takes the array version itself
        assert np.array(floats).tobytes() == expected.tobytes()
    finite = st.one_of(special.filter(np.isfinite), st.floats(-1e6, 1e6))
    v = data.draw(st.lists(finite, min_size=3 * d, max_size=3 * d))
    va = np.array(v)
    with np.errstate(all="ignore"):
        rv = va @ plan.M
        expected = P._axis_argmax(rv[:d], rv[d : 2 * d], rv[2 * d :], plan.lo, plan.hi, plan.reach)
        assert np.array(P._axis_maxima_1(lambda U: va.copy(), plan)).tobytes() == expected.tobytes()


def _options(name, rng, d):
    if name in ("convex_sum", "axial_sum") and rng.random() < 0.5:
        w = rng.uniform(0.0, 1.0, d)
        return {"weights": w / w.sum()}
    if name in AXIAL + ("axial_composition",) and rng.random() < 0.3:
        return {"samples": (0.0, 0.25, 1.0)}
    if name == "discrete" and rng.random() < 0.5:
        return {"points": int(rng.integers(2, 8)), "max_rows": int(rng.choice([5, P.MAX_ROWS]))}
    if name == "hoot" and rng.random() < 0.5:
        return {"levels": 2, "points": 5}
    return {}


@settings(max_examples=40, deadline=None)
@given(seed=seeds, d=st.integers(1, 4))
def test_prepared_policy_is_the_policy_bit_for_bit(seed, d):
    rng = np.random.default_rng(seed)
    for name in ALL:
        H, g = random_concave(rng, d)
        if rng.random() < 0.3:  # not concave, or flat along some axes
            H = rng.normal(size=(d, d)) * rng.integers(0, 2, size=(d, 1))
        lo, hi = random_box(rng, d, strict=False)
        opts = _options(name, rng, d)
        q = quadratic(H, g * rng.integers(0, 2, size=d))
        u = P.prepare(name, lo, hi, **opts)(q)
        assert u.tobytes() == P.POLICIES[name](q, lo, hi, **opts).tobytes(), (name, opts)


def test_prepare_checks_everything_once():
    calls = []

    def mine(q, low, high, *, scale=1.0):
        calls.append(scale)
        return scale * np.asarray(low)

    assert P.prepare(mine, [-1.0], [1.0], scale=2.0)(good_q).tolist() == [-2.0] and calls == [2.0]
    with pytest.raises(ValueError, match="excludes 0"):
        P.prepare("convex_sum", [0.5, -1.0], [1.0, 1.0])
    with pytest.raises(ValueError, match="weights"):
        P.prepare("axial_sum", [-1.0, -1.0], [1.0, 1.0], weights=[1.0, 1.0])
    with pytest.raises(ValueError, match="points"):
        P.prepare("discrete", [-1.0, -1.0], [1.0, 1.0], points=1)
    with pytest.raises(ValueError, match="batch"):
        P.prepare("manhattan", [-1.0, -1.0], [1.0, 1.0], batch=3)
    with pytest.raises(TypeError):
        P.prepare("convex_sum", [-1.0, -1.0], [1.0, 1.0], points=3)
    with pytest.raises(ValueError, match="policy='nope'"):
        P.prepare("nope", [-1.0], [1.0])


@pytest.mark.parametrize("name", ALL)
def test_prepared_policy_still_checks_what_q_returns(name):
    select = P.prepare(name, [-1.0, -1.0], [1.0, 1.0])
    with pytest.raises(P.NonFiniteValueError):
        select(lambda U: np.full(U.shape[0], np.nan))
    with pytest.raises(ValueError, match=r"q returned shape"):
        select(lambda U: good_q(U)[:, None])
