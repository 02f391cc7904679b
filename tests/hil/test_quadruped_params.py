"""learn_quadruped_params on a tiny budget, and every LMDP policy flown in lockstep through the runtime loops."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

from controller.lmdp_controller import LMDP_POLICIES, PARAMS_FORMAT, quadruped_controller
from hil.learn_lmdp import learn_quadruped_params
from hil.learn_lmdp.episodes import InprocRunner
from hil.learn_lmdp.runs import run_one
from hil.learn_lmdp.settings import ExperimentConfig

TINY = ExperimentConfig(runs=1, primitive_episodes=3, hold_episodes=2, eval_episodes=1, composite_episodes=2,
                        checkpoints=(2,), paired_episodes=1,
                        value_grid=((0.5, 1.0), (1.0,), (0.0,)), value_search_episodes=1, bootstrap_samples=10)


@pytest.fixture(scope="module")
def params():
    return learn_quadruped_params(TINY, seed=3)


def test_learned_params_are_plain_json_and_complete(params):
    d = json.loads(json.dumps(params))  # JSON-able, nothing lost
    assert d == params
    assert d["format"] == PARAMS_FORMAT and d["task"] == "quadruped" and d["seed"] == 3
    W = np.array(d["W"])
    assert W.shape == (3, len(d["basis"]["centres"])) and np.all(np.isfinite(W))
    assert tuple(d["value_weights"]) in TINY.value_candidates()
    for key in ("composite_learning_w", "scratch_w"):
        assert np.array(d[key]).shape == (W.shape[1],)
    assert np.array(d["B"])[2, 0] > 0  # the turn action turns the walking direction left for a > 0
    held = d["diagnostics"]["heldout_error"]
    assert len(held["lstd"]) == len(held["regression"]) == 4 and all(v >= 0 for v in held["lstd"])
    assert len(d["diagnostics"]["value_search"]) == len(TINY.value_candidates())


def test_the_experiment_learns_the_same_params(params):
    """learn_quadruped_params(settings, seed) is run 0 of the experiment with that seed minus its
    measuring episodes: the measuring phases draw from their own seeds."""
    out = run_one(dataclasses.replace(TINY, seed=3), 0)
    assert out["params"] == {k: v for k, v in params.items() if k != "diagnostics"}
    assert len(out["episodes"]) == 2 * TINY.composite_episodes  # the two learners' learning episodes
    # and it flew the paired evaluation: CPG, composite, both value-weighted, the learners at 0 (copied) and 2
    assert len(out["paired"]) == TINY.paired_episodes * 8 and sum(r["copied"] for r in out["paired"]) == 2


def test_every_lmdp_policy_flies_in_lockstep(params):
    cfg = ExperimentConfig(max_episode_s=3.0)
    runner = InprocRunner(cfg)
    try:
        flown = {}
        for name in LMDP_POLICIES:
            ctrl = quadruped_controller(name, params, noise_seed=5)
            X, U = runner.fly(ctrl, start_seed=2)
            flown[name] = U
            assert X.shape == (30, 6) and U.shape == (30, 4), name
            assert np.all(np.isfinite(U)) and np.all(np.abs(U) <= 0.35 + 1e-12), name
            assert [d.tick for d in ctrl.decisions] == [0, 10, 20], name  # one decision per 1 s LMDP step
            assert X[-1, 4] > X[0, 4] + 0.1, name  # it walked
            # lockstep: a fresh controller fed the logged observations answers the logged commands
            again = quadruped_controller(name, params, noise_seed=5)
            again.reset(runner.info)
            replayed = np.array([again.act(x, k / cfg.rate_hz) for k, x in enumerate(X)])
            assert np.array_equal(replayed[:-1], U[:-1]), name
        # the policies differ (same start, same noise): each flies its own desirability
        assert not np.array_equal(flown["lmdp-primitive-1"], flown["lmdp-primitive-3"])
        assert not np.array_equal(flown["lmdp-composite"], flown["lmdp-value-weighted"])
    finally:
        runner.close()
