"""controller.lmdp_controller: the LMDP policies as harness controllers, built from a params dict."""

from __future__ import annotations

import json

import numpy as np
import pytest

from controller import lmdp
from controller.lmdp_controller import (
    LMDP_POLICIES,
    PARAMS_FORMAT,
    LMDPParamsController,
    policy_from_params,
    quadruped_controller,
    rescaled_spec,
)
from controller.lmdp_quadruped import WalkerSpec

INFO_10HZ = {
    "task": "quadruped",
    "obs_names": ["hip_fl", "hip_fr", "hip_hl", "hip_hr", "p_x", "p_y"],
    "cmd_names": ["u_fl", "u_fr", "u_hl", "u_hr"],
    "cmd_lo": [-0.35] * 4,
    "cmd_hi": [0.35] * 4,
    "rate_hz": 10.0,
}


def _params() -> dict:
    """A params dict as learn_quadruped_params writes it, with made-up but valid numbers."""
    basis = lmdp.grid_basis((0.0, -0.45, -0.4), (1.5, 0.45, 0.4), np.array([3, 5, 3]))
    rng = np.random.default_rng(1)
    W = np.abs(rng.normal(size=(3, basis.n_features))) + 0.05
    return json.loads(json.dumps({
        "format": PARAMS_FORMAT, "task": "quadruped", "policy": "lmdp-composite",
        "walker": WalkerSpec().to_dict(),
        "basis": {"centres": basis.centres.tolist(), "precisions": basis.precisions.tolist()},
        "B": [[0.01], [0.0], [0.5]], "sigma": 0.8, "noise_std": 0.8,
        "W": W.tolist(), "composite_weights": [0.86, 0.86, 0.0], "value_weights": [1.0, 0.5, 0.0],
        "composite_learning_w": (0.1 * W[0]).tolist(), "scratch_w": W[1].tolist(), "z_floor": 1e-12,
    }))


def _obs(k: int, y: float = -0.05) -> np.ndarray:
    """A robot walking straight along x at 0.14 m/s, a little right of the start line."""
    return np.array([0.3, -0.3, 0.3, -0.3, 0.014 * k, y])


def test_every_policy_builds_and_the_composite_is_eq_16():
    params = _params()
    s = np.array([0.7, -0.05, 0.1])
    for name in LMDP_POLICIES:
        pol = policy_from_params(name, params)
        assert np.all(np.isfinite(pol(s))), name
    basis = policy_from_params("lmdp-composite", params).basis
    W, B = np.array(params["W"]), np.array(params["B"])
    expect = lmdp.composite_policy(basis, W, params["composite_weights"], B, params["sigma"], s)
    np.testing.assert_allclose(policy_from_params("lmdp-composite", params)(s), expect, rtol=1e-12)
    # composite + learning = the composite plus the learned correction (a primitive term)
    corr = lmdp.primitive_policy(basis, params["composite_learning_w"], B, params["sigma"], s)
    np.testing.assert_allclose(policy_from_params("lmdp-composite-learning", params)(s), expect + corr, rtol=1e-12)
    expect_v = lmdp.value_weighted_policy(basis, W, params["value_weights"], B, params["sigma"], s)
    np.testing.assert_allclose(policy_from_params("lmdp-value-weighted", params)(s), expect_v, rtol=1e-12)
    prim = lmdp.primitive_policy(basis, W[2], B, params["sigma"], s)
    np.testing.assert_allclose(policy_from_params("lmdp-primitive-3", params)(s), prim, rtol=1e-12)


def test_bad_params_and_policies_are_refused_with_what_was_expected():
    params = _params()
    with pytest.raises(ValueError, match="lmdp-composite"):
        quadruped_controller("convex-sum", params)
    with pytest.raises(ValueError, match="format"):
        quadruped_controller("lmdp-composite", dict(params, format="cafvi"))
    with pytest.raises(ValueError, match="missing W"):
        quadruped_controller("lmdp-composite", {k: v for k, v in params.items() if k != "W"})
    with pytest.raises(ValueError, match="scratch_w"):
        quadruped_controller("lmdp-scratch", dict(params, scratch_w=None))
    with pytest.raises(ValueError, match="noise_std"):
        quadruped_controller("lmdp-composite", params, noise_std=-1.0)


def test_decisions_keep_their_period_in_seconds_at_any_control_rate():
    params = _params()
    for rate, per_step in ((10.0, 10), (50.0, 50)):
        ctrl = quadruped_controller("lmdp-composite", params, noise_std=0.0)
        ctrl.reset(dict(INFO_10HZ, rate_hz=rate))
        assert ctrl.active_spec.decision_ticks == per_step and ctrl.active_spec.h_s == pytest.approx(1.0)
        U = np.array([ctrl.act(_obs(k * 10 / rate), k / rate) for k in range(3 * per_step)])
        assert [d.tick for d in ctrl.decisions] == [0, per_step, 2 * per_step]
        ramp = ctrl.active_spec.ramp_ticks
        assert ramp == per_step // 2
        # between decisions the command is held once the ramp is done
        for start in (0, per_step, 2 * per_step):
            held = U[start + ramp - 1: start + per_step]
            assert np.all(held == held[0])
        assert np.abs(U).max() > 0.01  # the policy acts
    with pytest.raises(ValueError, match="whole number"):
        rescaled_spec(WalkerSpec(), 15.0)  # the ramp would be 7.5 ticks


def test_the_same_params_and_seed_give_the_same_commands_and_noise_is_the_learned_one():
    params = _params()
    a = quadruped_controller("lmdp-value-weighted", params, noise_seed=4)
    b = quadruped_controller("lmdp-value-weighted", json.loads(json.dumps(params)), noise_seed=4)
    assert a.noise_std == params["noise_std"]
    a.reset(INFO_10HZ)
    b.reset(INFO_10HZ)
    Ua = [a.act(_obs(k), k / 10) for k in range(25)]
    Ub = [b.act(_obs(k), k / 10) for k in range(25)]
    assert np.array_equal(np.array(Ua), np.array(Ub))
    mean = quadruped_controller("lmdp-value-weighted", params, noise_std=0.0)
    mean.reset(INFO_10HZ)
    U0 = [mean.act(_obs(k), k / 10) for k in range(25)]
    assert not np.array_equal(np.array(Ua), np.array(U0))  # the noise is part of the learned policy


def test_the_plug_in_reads_its_params_from_info():
    params = dict(_params(), policy="lmdp-primitive-1", run_noise_std=0.0)
    plug = LMDPParamsController()
    with pytest.raises(ValueError, match="--params"):
        plug.reset(INFO_10HZ)
    plug.reset(dict(INFO_10HZ, params=params))
    ref = quadruped_controller("lmdp-primitive-1", params, noise_std=0.0)
    ref.reset(INFO_10HZ)
    for k in range(12):
        assert np.array_equal(plug.act(_obs(k), k / 10), ref.act(_obs(k), k / 10))
