"""The generative models of plant.models: eq. (16), the double integrator, their composition."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from plant import models
from plant.models import (cargo_step, cargo_step_at, ground_step, load_angular_acceleration, rendezvous_step,
                          rendezvous_step_at)

G, L = models.G_MPS2, models.TETHER_M


def test_hover_with_the_load_hanging_is_an_equilibrium():
    x = np.zeros(10)
    x[0:3] = [1.0, 2.0, 3.0]
    np.testing.assert_array_equal(cargo_step(x, np.zeros(3)), x)


def test_eq16_body_is_a_second_order_taylor_step():
    x = np.array([1.0, 0, 0, 0.5, -0.2, 0.1, 0, 0, 0, 0])
    u = np.array([1.0, 2.0, -1.0])
    y = cargo_step(x, u, dt_s=0.1)
    np.testing.assert_allclose(y[0:3], x[0:3] + 0.1 * x[3:6] + 0.005 * u)
    np.testing.assert_allclose(y[3:6], x[3:6] + 0.1 * u)


def test_load_lags_the_body_when_it_accelerates():
    # accelerating towards +x swings the load back (θ < 0), towards +y swings φ < 0
    eta_dd = load_angular_acceleration(np.zeros(2), np.zeros(2), np.array([1.0, 2.0, 0.0]))
    np.testing.assert_allclose(eta_dd, [-1.0 / L, -2.0 / L])


def test_small_swing_period_of_the_model():
    x = np.zeros(10)
    x[6] = math.radians(1.0)
    dt = 0.001
    thetas = []
    for _ in range(5000):
        x = cargo_step(x, np.zeros(3), dt_s=dt)
        thetas.append(x[6])
    th = np.array(thetas)
    up = np.flatnonzero((th[:-1] < 0) & (th[1:] >= 0))
    period = np.mean(np.diff(up)) * dt
    assert period == pytest.approx(2 * math.pi * math.sqrt(L / G), rel=0.01)


def test_exact_pendulum_terms_conserve_energy():
    """With the velocity terms the model is the exact pendulum: RK4 keeps its energy."""

    def f(s):
        eta, eta_dot = s[:2], s[2:]
        return np.concatenate([eta_dot, load_angular_acceleration(eta, eta_dot, np.zeros(3), velocity_terms=True)])

    def energy(s):
        theta, phi, td, pd = s
        # per unit mass: ½ L² (cos²φ θ̇² + φ̇²) + g z, z = −L cosθ cosφ
        return 0.5 * L * L * (math.cos(phi) ** 2 * td * td + pd * pd) - G * L * math.cos(theta) * math.cos(phi)

    s = np.array([0.6, 0.4, 1.0, -0.8])
    e0, h = energy(s), 1e-3
    for _ in range(3000):
        k1 = f(s)
        k2 = f(s + h / 2 * k1)
        k3 = f(s + h / 2 * k2)
        k4 = f(s + h * k3)
        s = s + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    assert energy(s) == pytest.approx(e0, rel=1e-8)
    # and without them it is not (the check can fail)
    s2 = np.array([0.6, 0.4, 1.0, -0.8])
    for _ in range(3000):
        eta_dd = load_angular_acceleration(s2[:2], s2[2:], np.zeros(3))
        s2 = s2 + h * np.concatenate([s2[2:], eta_dd])
    assert abs(energy(s2) - e0) > 1e-3 * abs(e0)


@settings(max_examples=40, deadline=None)
@given(
    x=arrays(float, 10, elements=st.floats(-1.2, 1.2)),
    u1=arrays(float, 3, elements=st.floats(-3, 3)),
    u2=arrays(float, 3, elements=st.floats(-3, 3)),
)
def test_cargo_model_is_control_affine(x, u1, u2):
    # f(x, u) = f0(x) + g(x) u  =>  f(x, u1 + u2) - f(x, u2) = f(x, u1) - f(x, 0)
    lhs = cargo_step(x, u1 + u2) - cargo_step(x, u2)
    rhs = cargo_step(x, u1) - cargo_step(x, np.zeros(3))
    np.testing.assert_allclose(lhs, rhs, atol=1e-9)


@settings(max_examples=25, deadline=None)
@given(n=st.integers(1, 5), k=st.integers(1, 4), seed=st.integers(0, 2**31))
def test_batches_broadcast_like_a_loop(n, k, seed):
    rng = np.random.default_rng(seed)
    X = rng.uniform(-1, 1, size=(n, 16))
    U = rng.uniform(-3, 3, size=(k, 5))
    for step, dim, inputs in ((cargo_step, 10, 3), (rendezvous_step, 16, 5)):
        grid = step(X[:, None, :dim], U[None, :, :inputs])
        assert grid.shape == (n, k, dim)
        for i in range(n):
            for j in range(k):
                np.testing.assert_array_equal(grid[i, j], step(X[i, :dim], U[j, :inputs]))
    assert cargo_step(X[:, :10], U[0, :3]).shape == (n, 10)  # many states, one input
    assert ground_step(X[0, :4], U[:, :2]).shape == (k, 4)  # one state, many inputs


def test_ground_model_is_exact_for_a_held_input():
    x0 = np.array([1.0, -1.0, 0.5, 0.2])
    u = np.array([0.3, -0.6])
    x = x0
    for _ in range(50):
        x = ground_step(x, u, dt_s=0.02)
    t = 1.0
    np.testing.assert_allclose(x[:2], x0[:2] + x0[2:] * t + 0.5 * u * t * t, atol=1e-12)
    np.testing.assert_allclose(x[2:], x0[2:] + u * t, atol=1e-12)


def test_rendezvous_is_the_two_models_side_by_side():
    rng = np.random.default_rng(0)
    x = rng.uniform(-1, 1, size=(7, 16))
    x[:, 12], x[:, 15] = 0.0, 0.0
    u = rng.uniform(-3, 3, size=(7, 5))
    y = rendezvous_step(x, u)
    np.testing.assert_array_equal(y[:, :10], cargo_step(x[:, :10], u[:, :3]))
    np.testing.assert_allclose(y[:, [10, 11, 13, 14]], ground_step(x[:, [10, 11, 13, 14]], u[:, 3:]), atol=1e-15)
    np.testing.assert_array_equal(y[:, [12, 15]], 0.0)  # the ground robot stays in its plane


def _states_with_edges(rng, n, dim):
    """Random states with zeros, signed zeros and swings up to 90 degrees among them."""
    X = rng.uniform(-4, 4, size=(n, dim)) * rng.integers(0, 2, size=(n, dim))
    X[:, 6:8] = rng.uniform(-math.pi / 2, math.pi / 2, size=(n, 2))
    X[rng.random(X.shape) < 0.1] = -0.0
    X[0] = 0.0
    return X


@pytest.mark.parametrize("one, batch, dim, inputs", [(cargo_step_at, cargo_step, 10, 3),
                                                     (rendezvous_step_at, rendezvous_step, 16, 5)])
@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 2**32 - 1))
def test_one_state_steps_are_the_batch_steps_bit_for_bit(one, batch, dim, inputs, seed):
    rng = np.random.default_rng(seed)
    for x in _states_with_edges(rng, 6, dim):
        for dt_s, tether_m in ((models.CARGO_DT_S, L), (0.1, 1.5), (np.float32(0.03), np.float32(0.5))):
            steps = one(x, dt_s, tether_m=tether_m)
            for m in (1, 2, 9, 40):
                U = rng.uniform(-3, 3, size=(m, inputs)) * rng.integers(0, 2, size=(m, inputs))
                U[rng.random(U.shape) < 0.2] = -0.0
                expected = batch(np.broadcast_to(x, (m, dim)), U, dt_s, tether_m=tether_m)
                assert np.array(list(steps(U.tolist()))).tobytes() == expected.tobytes()
                assert np.array(list(steps(iter(U)))).tobytes() == expected.tobytes()  # any rows of floats


@pytest.mark.filterwarnings("ignore::RuntimeWarning")
@pytest.mark.parametrize("one, batch, dim, inputs", [(cargo_step_at, cargo_step, 10, 3),
                                                     (rendezvous_step_at, rendezvous_step, 16, 5)])
def test_one_state_steps_divide_by_zero_as_numpy_does(one, batch, dim, inputs):
    # no tether: numpy's inf and NaN where Python's float division would raise
    x = _states_with_edges(np.random.default_rng(1), 1, dim)[0]
    U = np.array([[1.0] * inputs, [0.0] * inputs])
    expected = batch(np.broadcast_to(x, (2, dim)), U, tether_m=0.0)
    assert np.array(list(one(x, tether_m=0.0)(U.tolist()))).tobytes() == expected.tobytes()


def test_one_state_steps_refuse_what_is_not_one_state():
    with pytest.raises(ValueError, match=r"cargo_step_at: x has shape \(2, 10\): expected one state of shape \(10,\)"):
        cargo_step_at(np.zeros((2, 10)))
    with pytest.raises(ValueError, match=r"rendezvous_step_at: x has shape \(10,\): expected one state"):
        rendezvous_step_at(np.zeros(10))
    with pytest.raises(ValueError, match=r"cargo_step_at: dt_s=-0.02: expected a finite step > 0 s"):
        cargo_step_at(np.zeros(10), -0.02)
    with pytest.raises(ValueError, match="dt_s=nan"):
        rendezvous_step_at(np.zeros(16), float("nan"))
    assert len(list(cargo_step_at([0] * 10)([[0.0, 0.0, 1.0]]))[0]) == 10  # a list of ints is one state too


def test_load_position():
    x = np.zeros(10)
    np.testing.assert_allclose(models.load_position(x), [0, 0, -L])
    x[6] = math.pi / 2
    np.testing.assert_allclose(models.load_position(x), [L, 0, 0], atol=1e-15)


@pytest.mark.parametrize(
    "call, match",
    [
        (lambda: cargo_step(np.zeros(9), np.zeros(3)), r"x has shape \(9,\): expected \(\.\.\., 10\)"),
        (lambda: cargo_step(np.zeros(10), np.zeros(2)), r"u has shape \(2,\): expected \(\.\.\., 3\)"),
        (lambda: cargo_step(np.zeros((4, 10)), np.zeros((3, 3))), "do not broadcast"),
        (lambda: ground_step(np.zeros(4), np.zeros(2), dt_s=0.0), "dt_s=0.0"),
        (lambda: rendezvous_step(np.zeros(14), np.zeros(5)), r"expected \(\.\.\., 16\)"),
    ],
)
def test_bad_shapes_are_refused(call, match):
    with pytest.raises(ValueError, match=match):
        call()
