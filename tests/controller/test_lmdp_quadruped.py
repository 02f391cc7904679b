"""The quadruped LMDP controller: state estimate, turn and stride commands, ramps, policy terms, replay."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from controller import lmdp
from controller.lmdp_quadruped import (
    TURN_PATTERN,
    PolicyTerm,
    WalkerController,
    WalkerPolicy,
    WalkerSpec,
    heading_estimate,
    replay,
    state_from_positions,
    stride_command,
    turn_command,
)

INFO = {
    "obs_names": ["th_fl", "th_fr", "th_hl", "th_hr", "p_x", "p_y"],
    "cmd_names": ["u_fl", "u_fr", "u_hl", "u_hr"],
    "cmd_lo": [-0.35] * 4,
    "cmd_hi": [0.35] * 4,
    "rate_hz": 10.0,
}
BASIS = lmdp.grid_basis([0.0, -0.6, -0.4], [1.5, 0.6, 0.4], np.array([4, 5, 5]))
B = np.array([[0.01, 0.02], [0.003, -0.003], [0.03, -0.02]])  # two stride gains
B_TURN = np.array([[-0.016], [0.012], [0.1]])  # the turn action, about as eq. (22) estimates it
STRIDE = WalkerSpec(decision_ticks=10, heading_window_ticks=10, action="stride_gain", ramp_ticks=1)


def positive_weights(seed: int, n: int = 3) -> np.ndarray:
    return np.abs(np.random.default_rng(seed).normal(size=(n, BASIS.n_features))) + 0.1


def walk(n: int, seed: int = 0) -> np.ndarray:
    """Observations of a robot walking +x at 0.15 m/s with a slow left drift and swinging hips."""
    rng = np.random.default_rng(seed)
    t = np.arange(n) / 10.0
    hips = 0.4 * np.column_stack([np.cos(2 * np.pi * t + ph) for ph in (0, np.pi, np.pi, 0)])
    p = np.column_stack([0.15 * t, 0.01 * t**2]) + rng.normal(scale=1e-3, size=(n, 2))
    return np.hstack([hips, p])


def test_heading_estimate_is_the_walking_direction():
    assert heading_estimate([1.0, 1.0], [0.0, 0.0], 0.3) == pytest.approx(math.pi / 4)
    assert heading_estimate([0.0, 0.0], [0.0, 0.0005], 0.3) == 0.3  # no motion: fallback
    spec = WalkerSpec(heading_window_ticks=10)
    P = np.column_stack([np.arange(30) * 0.1, np.arange(30) * 0.05])
    assert state_from_positions(P, 5, spec)[2] == spec.initial_heading_rad  # window not filled yet
    np.testing.assert_allclose(state_from_positions(P, 20, spec), [2.0, 1.0, math.atan2(0.5, 1.0)])


def test_stride_command_scales_each_side_and_clips():
    th = np.array([0.4, -0.3, -0.3, 0.4])
    np.testing.assert_allclose(stride_command([0.5, -1.0], th, 0.35), [0.2, 0.3, -0.15, -0.35])
    spec = WalkerSpec(action="side_offset", offset_scale_rad=0.2)
    np.testing.assert_allclose(spec.command([1.0, -0.5], th, np.full(4, 0.35)), [0.2, -0.1, 0.2, -0.1])


def test_turn_command_is_the_turn_pattern_and_clips():
    np.testing.assert_allclose(turn_command([0.5], 0.35, 0.35), [0.175, -0.175, -0.175, 0.175])
    np.testing.assert_allclose(turn_command([-2.0], 0.35, 0.35), [-0.35, 0.35, 0.35, -0.35])
    spec = WalkerSpec()
    assert spec.action == "turn" and spec.n_action == 1 and spec.action_names == ("a_turn",)
    np.testing.assert_allclose(spec.command([1.0], np.zeros(4), np.full(4, 0.35)), 0.35 * np.array(TURN_PATTERN))


def test_turn_commands_ramp_from_one_decision_to_the_next():
    """Each decision's change reaches the command linearly over ramp_ticks ticks, then holds."""
    X = walk(35)
    policy = WalkerPolicy(BASIS, B_TURN, 0.8, base=(PolicyTerm("composite", positive_weights(5), [0.86, 0.86, 0.0]),))
    spec = WalkerSpec(decision_ticks=10, heading_window_ticks=10, ramp_ticks=5)
    ctrl = WalkerController(policy, spec, noise_std=0.8, noise_seed=3)
    ctrl.reset(INFO)
    U = np.array([ctrl.act(x, k / 10.0) for k, x in enumerate(X)])
    a = [0.0] + [float(d.applied[0]) for d in ctrl.decisions]
    assert len(set(a)) == len(a)  # distinct decisions, so every ramp is visible
    for k in range(35):
        j = k // 10  # decision j + 1 was taken at tick 10 j
        level = min(1.0, (k - 10 * j + 1) / 5)
        expected = turn_command([a[j] + (a[j + 1] - a[j]) * level], 0.35, 0.35)
        np.testing.assert_allclose(U[k], expected, rtol=1e-12, atol=1e-15)
    assert np.array_equal(U, replay(WalkerController(policy, spec, noise_std=0.8, noise_seed=3), X, INFO)[1])
    with pytest.raises(ValueError, match="ramp_ticks"):
        WalkerSpec(decision_ticks=4, ramp_ticks=5)


@settings(max_examples=25, deadline=None)
@given(st.integers(0, 2**31 - 1), st.tuples(st.floats(0.1, 1.4), st.floats(-0.4, 0.4), st.floats(-0.3, 0.3)))
def test_composite_with_one_zero_weight_is_the_other_primitive(seed, s):
    W = positive_weights(seed, 2)
    s = np.array(s)
    comp = PolicyTerm("composite", W, np.array([0.0, 2.5])).action(BASIS, B, 0.5, s, 0.0)
    prim = PolicyTerm("primitive", W[1]).action(BASIS, B, 0.5, s, 0.0)
    np.testing.assert_allclose(comp, prim, rtol=1e-9, atol=1e-15)
    vw = PolicyTerm("value_weighted", W, np.array([0.0, 1.0])).action(BASIS, B, 0.5, s, 0.0)
    np.testing.assert_allclose(vw, prim, rtol=1e-9, atol=1e-15)


def test_terms_fall_back_to_zero_where_desirability_is_not_positive():
    W = -positive_weights(1, 1)  # z < 0 everywhere
    policy = WalkerPolicy(BASIS, B, 0.5, base=(PolicyTerm("primitive", W[0]),))
    base, corr, fallbacks = policy.parts(np.array([0.5, 0.0, 0.0]))
    assert np.all(base == 0) and np.all(corr == 0) and fallbacks == 1
    ok = WalkerPolicy(BASIS, B, 0.5, base=(PolicyTerm("primitive", -W[0]),), correction=PolicyTerm("primitive", W[0]))
    base, corr, fallbacks = ok.parts(np.array([0.5, 0.0, 0.0]))
    assert np.any(base != 0) and np.all(corr == 0) and fallbacks == 1


def test_policy_survives_json_bit_for_bit_even_from_odd_layouts():
    W = positive_weights(2)
    B_fortran = np.asfortranarray(B)  # e.g. the transposed slice estimate_linear_dynamics returns
    policy = WalkerPolicy(BASIS, B_fortran, 0.5, base=(PolicyTerm("composite", W, [0.86, 0.86, 0.0]),),
                          correction=PolicyTerm("primitive", W[0][None, :]))
    again = WalkerPolicy.from_dict(json.loads(json.dumps(policy.to_dict())))
    S = np.random.default_rng(3).uniform([0, -0.5, -0.4], [1.5, 0.5, 0.4], size=(300, 3))
    for s in S:
        assert np.array_equal(policy(s), again(s))


def test_controller_decides_once_per_step_and_replays_exactly():
    X = walk(45)
    policy = WalkerPolicy(BASIS, B, 0.5, base=(PolicyTerm("composite", positive_weights(4), [0.86, 0.86, 0.0]),))
    ctrl = WalkerController(policy, STRIDE, noise_std=0.5, noise_seed=7)
    ctrl.reset(INFO)
    U = np.array([ctrl.act(x, k / 10.0) for k, x in enumerate(X)])
    assert [d.tick for d in ctrl.decisions] == [0, 10, 20, 30, 40]
    # the command holds its gains for a step: u = a·θ with the same a within ticks 10..19
    a = ctrl.decisions[1].applied
    np.testing.assert_allclose(U[10:20], np.clip(X[10:20, :4] * np.array([a[0], a[1], a[0], a[1]]), -0.35, 0.35))
    decisions, U2 = replay(WalkerController(policy, ctrl.spec, noise_std=0.5, noise_seed=7), X, INFO)
    assert np.array_equal(U, U2)
    assert all(np.array_equal(d1.applied, d2.applied) for d1, d2 in zip(ctrl.decisions, decisions))
    _, U3 = replay(WalkerController(policy, ctrl.spec, noise_std=0.5, noise_seed=8), X, INFO)
    assert not np.array_equal(U, U3)  # the seed is the noise


def test_passive_controller_applies_only_noise_within_bounds():
    ctrl = WalkerController(None, WalkerSpec(a_max=0.3), noise_std=5.0, noise_seed=0)
    ctrl.reset(INFO)
    for k, x in enumerate(walk(40)):
        ctrl.act(x, k / 10.0)
    A = np.array([d.applied for d in ctrl.decisions])
    assert np.all(np.abs(A) <= 0.3) and np.any(np.abs(A) == 0.3)
    assert all(np.all(d.base == 0) and np.all(d.correction == 0) for d in ctrl.decisions)


def test_bad_inputs_raise_clear_errors():
    ctrl = WalkerController(None)
    with pytest.raises(ValueError, match="obs_names"):
        ctrl.reset({**INFO, "obs_names": ["a"]})
    with pytest.raises(ValueError, match="rate_hz"):
        ctrl.reset({**INFO, "rate_hz": 50.0})
    ctrl.reset(INFO)
    with pytest.raises(ValueError, match="observation"):
        ctrl.act(np.zeros(5), 0.0)
    with pytest.raises(ValueError, match="noise_std"):
        WalkerController(None, noise_std=-1.0)
    with pytest.raises(ValueError, match="action"):
        WalkerSpec(action="jump")
    with pytest.raises(ValueError, match="kind"):
        PolicyTerm("mystery", np.ones((1, BASIS.n_features)))
    with pytest.raises(ValueError, match="w_mix"):
        PolicyTerm("composite", np.ones((3, BASIS.n_features)))
    with pytest.raises(ValueError, match="B"):
        WalkerPolicy(BASIS, np.ones((2, 2)), 0.5)
    with pytest.raises(ValueError, match="action columns"):  # a stride-gain policy on the turn action
        WalkerController(WalkerPolicy(BASIS, B, 0.5), WalkerSpec(action="turn"))
    with pytest.raises(ValueError, match="columns"):
        WalkerPolicy(BASIS, B, 0.5, base=(PolicyTerm("primitive", np.ones(7)),))
    with pytest.raises(ValueError, match="X_obs"):
        replay(WalkerController(None), np.zeros((3, 4)), INFO)
