"""``hil experiment quadruped``: the quick version end to end, the modes, the bookkeeping."""

from __future__ import annotations

import argparse
import json
import math

import numpy as np
import pandas as pd
import pytest

from controller import lmdp
from controller.lmdp_quadruped import PolicyTerm, WalkerController, WalkerPolicy, decision_arrays, replay
from controller.lmdp_learning import Transitions, importance_ratios, transitions
from hil.experiments import quadruped
from hil.experiments.quadruped import QUICK
from hil.experiments.quadruped.episodes import EpisodeController, TwoProcessRunner, episode_payload
from hil.learn_lmdp.episodes import Episode, EpisodeSpec, ExperimentError, InprocRunner, controller_for, finish_episode, plant_info_dict
from hil.learn_lmdp.settings import POLICIES, ExperimentConfig
from hil.experiments.quadruped.statistics import energy_distance, episodes_before_level, summarise
from plant.quadruped_tasks import composite_task

PNG = b"\x89PNG\r\n\x1a\n"


@pytest.fixture(scope="module")
def quick(tmp_path_factory):
    """One `hil experiment quadruped --quick` run through the CLI (2 runs, a few episodes)."""
    from hil.cli import main

    out = tmp_path_factory.mktemp("quadruped")
    assert main(["experiment", "quadruped", "--quick", "--out", str(out)]) == 0
    return out, json.loads((out / "summary.json").read_text())


def test_quick_run_writes_every_output(quick):
    out, summary = quick
    for name in ("learning_curves.csv", "final_positions.csv", "primitive_curves.csv", "primitive_final_positions.csv",
                 "runs.csv", "summary.json", "quadruped.md", "value_search.csv", "params_run0.json", "results.json"):
        assert (out / name).stat().st_size > 0, name
    for name in summary["figures"]:
        assert (out / name).read_bytes()[:8] == PNG, name
    assert len(summary["figures"]) == 4
    md = (out / "quadruped.md").read_text()
    for label in (p["label"] for p in summary["policies"].values()):
        assert label in md
    assert "## The paper's claims, judged" in md and "Reproduce:" in md
    for claim in summary["claims"]:
        assert claim["claim"] in md and claim["verdict"] in (True, False, None)


def test_quick_learning_curves_are_consistent(quick):
    out, summary = quick
    cfg = ExperimentConfig(**QUICK)
    ep = pd.read_csv(out / "learning_curves.csv")
    # every policy, every run, every episode, once
    assert len(ep) == cfg.runs * len(POLICIES) * cfg.composite_episodes
    assert set(ep.policy) == set(POLICIES)
    for _, grp in ep.groupby(["run", "policy"]):
        assert sorted(grp.episode) == list(range(1, cfg.composite_episodes + 1))
    # the distance is the distance of the logged end position to the composite target
    target = composite_task().target_m
    np.testing.assert_allclose(ep.distance_m, np.hypot(ep.x_m - target[0], ep.y_m - target[1]), rtol=1e-12)
    # reaching the landmark row is the first exit; otherwise the time limit ended the episode
    assert (ep.x_m[ep.reached] >= 1.5).all()
    assert np.allclose(ep.t_end_s[~ep.reached], cfg.max_episode_s - 1 / cfg.rate_hz)
    assert ((ep.fallback_share >= 0) & (ep.fallback_share <= 1)).all()
    # summary numbers are the CSV's numbers
    k = cfg.final_episodes
    for name, p in summary["policies"].items():
        for col in ("distance_m", "cost"):
            per_run = ep[(ep.policy == name) & (ep.episode > cfg.composite_episodes - k)].groupby("run")[col].mean()
            assert p[col]["final"]["mean"] == pytest.approx(per_run.mean())
            assert p[col]["final"]["std"] == pytest.approx(per_run.std(ddof=0))
    # the task cost is its parts, and the terminal part is g' of eq. (14) at the logged end point
    np.testing.assert_allclose(ep.cost, ep.cost_state + ep.cost_control + ep.cost_terminal, rtol=1e-12)
    np.testing.assert_allclose(ep.cost_terminal, composite_task().terminal_cost(ep[["x_m", "y_m"]].to_numpy()), rtol=1e-9)
    assert (ep.cost_control[ep.policy == "scratch"][ep.episode == 1] == 0).all()  # no correction before any learning
    fp = pd.read_csv(out / "final_positions.csv")
    assert len(fp) == cfg.runs * len(POLICIES) * k


def test_quick_primitives_and_model(quick):
    out, summary = quick
    cfg = ExperimentConfig(**QUICK)
    pc = pd.read_csv(out / "primitive_curves.csv")
    passive = pc[pc.source == "passive"]
    assert len(passive) == cfg.runs * cfg.passive_episodes * 3  # every passive episode, scored for every landmark
    evals = pc[pc.source == "policy"]
    assert sorted(evals.passive_episodes.unique()) == list(range(cfg.eval_every, cfg.passive_episodes + 1, cfg.eval_every))
    assert set(summary["primitives"]) == {"1", "2", "3"}
    assert summary["primitive_learning_wall_s"]["max"] < 300  # the target, here on a few episodes
    B = np.array(summary["B_mean"])
    assert B.shape == (3, 1) and np.all(np.isfinite(B))
    # eq. (22) from a few passive walks already sees the turn action turn the walking
    # direction left for a > 0 (about 0.09 rad/s per unit a from 60 episodes)
    assert B[2, 0] > 0.03
    assert math.isfinite(summary["A_condition_max"]) and summary["A_condition_max"] >= 1
    assert summary["composite_peak_exp_minus_g"] == pytest.approx(1.0, abs=1e-3)


# --------------------------------------------------------------------------- modes


def _episode_specs(cfg: ExperimentConfig):
    basis = cfg.basis()
    W = np.abs(np.random.default_rng(0).normal(size=(3, basis.n_features))) + 0.05
    B = np.array([[0.01], [0.0], [0.5]])  # the turn action; large enough that the policy visibly acts
    policy = WalkerPolicy(basis, np.asfortranarray(B), cfg.sigma, base=(PolicyTerm("composite", W, [0.86, 0.86, 0.0]),))
    return [EpisodeSpec(None, 3, 4, cfg.noise_std), EpisodeSpec(policy, 5, 6, cfg.noise_std)]


def test_inprocess_episodes_are_deterministic_and_reset_cleanly():
    cfg = ExperimentConfig(max_episode_s=2.0)
    specs = _episode_specs(cfg)
    runner = InprocRunner(cfg)
    try:
        a = [runner.run(s) for s in specs]
        b = [runner.run(s) for s in reversed(specs)][::-1]  # other order: no state carried over
    finally:
        runner.close()
    for x, y in zip(a, b):
        assert np.array_equal(x.X, y.X) and np.array_equal(x.U, y.U)
    assert not np.array_equal(a[0].U, a[1].U)
    assert np.abs(a[1].decisions["base"]).max() > 0.01  # the policy episode really used the policy


def test_two_process_episodes_match_inprocess_bit_for_bit(tmp_path):
    pytest.importorskip("zenoh")
    pytest.importorskip("transport.links")
    cfg = ExperimentConfig(max_episode_s=2.0)
    specs = _episode_specs(cfg)
    inproc = InprocRunner(cfg)
    try:
        a = [inproc.run(s) for s in specs]
    finally:
        inproc.close()
    two = TwoProcessRunner(cfg, keep_dir=tmp_path)
    b = [two.run(s) for s in specs]
    for x, y in zip(a, b):
        assert x.X.shape == y.X.shape == (20, 6)
        assert np.array_equal(x.X, y.X) and np.array_equal(x.U, y.U)
        for key in x.decisions:
            assert np.array_equal(x.decisions[key], y.decisions[key])
    assert (tmp_path / "ep1" / "controller.parquet").exists()  # it really ran as two processes


# --------------------------------------------------------------------------- bookkeeping


def test_a_log_the_controller_cannot_have_written_is_refused():
    cfg = ExperimentConfig()
    X = np.zeros((12, 6))
    X[:, 0:4] = 0.3
    X[:, 4] = np.linspace(0, 0.5, 12)
    spec = EpisodeSpec(None, 0, 1, cfg.noise_std)
    _, U = replay(controller_for(spec, cfg.spec), X, plant_info_dict())
    ep = finish_episode(cfg, spec, X, U, plant_info_dict(), 1.5, 0.0)
    assert not ep.reached and len(ep.X) == 12
    U_bad = U.copy()
    U_bad[7, 2] += 1e-12
    with pytest.raises(ExperimentError, match="tick 7"):
        finish_episode(cfg, spec, X, U_bad, plant_info_dict(), 1.5, 0.0)
    # the log is cut at the first exit, and the command of the terminal tick is ignored
    X2 = X.copy()
    X2[5:, 4] = 1.6
    U2 = U.copy()
    U2[5:] = 9.0
    ep2 = finish_episode(cfg, spec, X2, U2, plant_info_dict(), 1.5, 0.0)
    assert ep2.reached and len(ep2.X) == 6


def test_transitions_and_importance_ratios():
    cfg = ExperimentConfig()
    n = 25
    X = np.zeros((n, 6))
    X[:, 4] = np.arange(n) * 0.015
    X[:, 5] = np.arange(n) * 0.003
    spec = EpisodeSpec(None, 0, 1, cfg.noise_std)
    decisions, _ = replay(controller_for(spec, cfg.spec), X, plant_info_dict())
    ep = Episode(X=X, U=np.zeros((n, 4)), reached=False,
                   decisions=decision_arrays([d for d in decisions if d.tick < n - 1], cfg.spec.n_action), wall_s=0.0)
    tr = transitions(ep, cfg.spec)
    assert tr.S.shape == (4, 3)  # decisions at ticks 0, 10, 20, then the terminal state at tick 24
    np.testing.assert_allclose(tr.dt_s, [1.0, 1.0, 0.4])
    assert tr.full.tolist() == [True, True, False]
    np.testing.assert_allclose(tr.S[-1], [X[24, 4], X[24, 5], math.atan2(0.03, 0.15)])
    assert np.all(importance_ratios(tr, cfg.sigma, cfg.spec.h_s) == 1.0)  # passive: no correction
    corr = Transitions(tr.S, tr.dt_s, tr.applied, tr.base, np.full_like(tr.applied, 0.2), tr.full)
    rho = importance_ratios(corr, cfg.sigma, cfg.spec.h_s)
    expect = lmdp.passive_likelihood_ratio(corr.correction, corr.applied, cfg.sigma, cfg.spec.h_s)
    np.testing.assert_allclose(rho, expect)
    assert np.all(rho > 0) and not np.allclose(rho, 1.0)


def _records(curves: dict[str, np.ndarray], runs: int = 4, noise: float = 0.01, final_episodes: int = 10,
             shift: dict[str, float] | None = None) -> list[dict]:
    """Run records with the given mean learning curves (as cost and as distance), and final
    positions around (1.5, -0.15) m, moved by ``shift[policy]`` m in y."""
    rng = np.random.default_rng(0)
    shift = shift or {}
    results = []
    for r in range(runs):
        episodes, final = [], []
        for name, c in curves.items():
            for e in range(len(c)):
                v = float(c[e] + noise * rng.standard_normal())
                x, y = 1.5 + 0.05 * rng.standard_normal(), -0.15 + shift.get(name, 0.0) + 0.05 * rng.standard_normal()
                row = {"run": r, "policy": name, "episode": e + 1, "cost": v, "cost_terminal": v, "distance_m": v, "x_m": x, "y_m": y,
                       "reached": True, "t_end_s": 10.0, "fallback_share": 0.0, "mean_abs_policy_a": 0.1}
                episodes.append(row)
                if e >= len(c) - final_episodes:
                    final.append({k: row[k] for k in ("run", "policy", "episode", "x_m", "y_m", "distance_m", "cost", "reached")})
        prim = [{"run": r, "primitive": i, "passive_episodes": n, "eval": 0, "distance_m": 0.5 - 0.01 * n, "source": "x"}
                for i in (1, 2, 3) for n in (0, 10)]
        results.append({"episodes": episodes, "final_positions": final, "primitive_curves": prim, "primitive_learning_s": 12.0,
                        "value_weights": [1.0, 1.0, 0.0], "heldout": {"lstd": [0.15] * 4, "regression": [0.13] * 4},
                        "B": [[0.0], [0.0], [0.1]], "B_condition": 3.0, "A_condition": 1e5,
                        "episode_wall_s": 0.5, "episode_count": 100})
    return results


def _verdict(summary: dict, start: str, measure: str = "cost"):
    (c,) = [c for c in summary["claims"] if c["claim"].startswith(start) and c["measure"] == measure]
    return c["verdict"]


def test_summary_judges_the_claims_from_the_curves():
    cfg = ExperimentConfig(runs=4, composite_episodes=40, final_episodes=10, bootstrap_samples=200)
    e = np.arange(40)
    scratch = np.maximum(0.2, 0.6 - 0.02 * e)  # at its final level 0.2 from episode 21 on
    fast = np.maximum(0.15, 0.4 - 0.04 * e)  # its next 10 episodes average <= 0.2 after 2 episodes
    flat = np.full(40, 0.45)
    s = summarise(cfg, _records({"composite": flat, "composite+learning": fast, "scratch": scratch, "value-weighted": flat},
                                   shift={"value-weighted": 0.2}))
    P = s["policies"]
    assert P["scratch"]["cost"]["improved"] and abs(P["composite"]["cost"]["improvement"]["mean"]) < 0.01
    assert P["composite+learning"]["cost"]["episodes_to_level"] == 2
    assert 18 <= P["scratch"]["cost"]["episodes_to_level"] <= 22
    assert _verdict(s, "composite + learning u'*_z learns faster") is True
    assert _verdict(s, "further learning improves") is True
    assert _verdict(s, "the value-weighted composite u'_v performs poorly") is True
    F = s["final_positions"]
    assert F["value-weighted"]["p_permutation"] <= 0.01 < F["composite+learning"]["p_permutation"]
    assert F["value-weighted"]["mean_shift_m"] == pytest.approx(0.2, abs=0.03)
    assert _verdict(s, "u'_v ends quite differently", "final positions") is True
    assert _verdict(s, "u'*_z ends in similar areas", "final positions") is True
    slow = np.maximum(0.15, 0.8 - 0.02 * e)  # gets there only after 26 episodes
    s2 = summarise(cfg, _records({"composite": flat, "composite+learning": slow, "scratch": scratch, "value-weighted": flat}))
    assert _verdict(s2, "composite + learning u'*_z learns faster") is False
    s3 = summarise(cfg, _records({"composite": flat, "composite+learning": flat, "scratch": flat, "value-weighted": flat}))
    c3 = [c for c in s3["claims"] if c["claim"].startswith("composite + learning u'*_z learns faster")][0]
    assert c3["verdict"] is None and "did not improve" in c3["why"]
    assert s["primitives"]["1"]["improvement_m"]["mean"] == pytest.approx(0.1)
    assert s["heldout_error"]["lstd_mean"] == pytest.approx([0.15] * 4)


def test_episodes_before_level_is_not_floored_by_its_window():
    assert episodes_before_level(np.array([4.0, 2.0, 0.0, 2.0]), 1.0, 2) == 1
    assert episodes_before_level(np.array([4.0, 2.0]), 1.0, 2) is None
    assert episodes_before_level(np.array([0.5, 0.5, 3.0]), 1.0, 2) == 0  # at the level from the start
    # one lucky episode does not count: the window looks ahead
    assert episodes_before_level(np.array([0.5, 3.0, 3.0, 0.0, 0.0]), 1.0, 2) == 3


def test_energy_distance():
    d = 0.3
    P = np.array([0.0, 0.0, 0.0, d, d, d])
    D = np.abs(P[:, None] - P[None])
    assert energy_distance(D, np.arange(3), np.arange(3, 6)) == pytest.approx(2 * d)  # two point masses
    rng = np.random.default_rng(0)
    Q = rng.normal(size=(400, 2))
    DQ = np.linalg.norm(Q[:, None] - Q[None], axis=2)
    assert abs(energy_distance(DQ, np.arange(200), np.arange(200, 400))) < 0.02  # one distribution
    # a resample's repeated points do not count as within-sample pairs, nor matched pairs as between-sample ones
    ix = np.array([0, 0, 1, 1, 2, 2])
    assert energy_distance(D, ix, ix + 3, ix, ix) == pytest.approx(2 * d)
    # paired samples whose matched pairs sit together: the matched pairs do not make them look alike
    X = rng.normal(size=(100, 2))
    Y = np.r_[X[:50] + 0.01, X[50:] + 0.01]  # each y_i next to its x_i, but the same distribution
    P = np.vstack([X, Y])
    DP = np.linalg.norm(P[:, None] - P[None], axis=2)
    ids = np.arange(100)
    assert abs(energy_distance(DP, ids, ids + 100, ids, ids)) < 0.05


def test_configuration_errors_name_the_option():
    with pytest.raises(ValueError, match="runs"):
        ExperimentConfig(runs=0)
    with pytest.raises(ValueError, match="final_episodes"):
        ExperimentConfig(composite_episodes=4, final_episodes=5)
    with pytest.raises(ValueError, match="physics_hz"):
        ExperimentConfig(physics_hz=255.0)
    with pytest.raises(ValueError, match="noise_std"):
        ExperimentConfig(noise_std=0.0)
    with pytest.raises(ValueError, match="action"):
        ExperimentConfig(action="hop")
    parser = argparse.ArgumentParser()
    quadruped.add_arguments(parser)
    args = parser.parse_args(["--out", "x", "--quick", "--runs", "3", "--two-process"])
    cfg = quadruped.config_from_args(args)
    assert cfg.runs == 3 and cfg.passive_episodes == QUICK["passive_episodes"] and cfg.two_process
    assert quadruped.command_line(args) == "hil experiment quadruped --out x --quick --runs 3 --two-process"
    cfg = quadruped.config_from_args(parser.parse_args(["--out", "x", "--composite-episodes", "8"]))
    assert cfg.composite_episodes == 8 and cfg.final_episodes == 2
    assert quadruped.main(parser.parse_args(["--out", "x", "--runs", "0"])) == 2


def test_the_plug_in_flies_the_episode_its_run_params_carry_and_refuses_a_run_without_one():
    plug = EpisodeController()
    with pytest.raises(ValueError, match="params must be an episode"):
        plug.reset(plant_info_dict())  # a run with no params
    with pytest.raises(ValueError, match="params must be an episode"):
        plug.reset(dict(plant_info_dict(), params={"theta": [1.0]}))  # a CAFVI θ, not an episode
    cfg = ExperimentConfig()
    spec = _episode_specs(cfg)[1]
    params = json.loads(json.dumps(episode_payload(spec, cfg.spec)))  # as params.json carries it
    plug.reset(dict(plant_info_dict(), params=params))
    X = np.zeros((3, 6))
    X[:, :4] = 0.3
    ref = WalkerController(spec.policy, cfg.spec, noise_std=spec.noise_std, noise_seed=spec.noise_seed)
    ref.reset(plant_info_dict())
    for k, x in enumerate(X):
        assert np.array_equal(plug.act(x, k / 10.0), ref.act(x, k / 10.0))


# --------------------------------------------------------------------------- the turn action on the robot


def _heading_after_pulse(world, a: float, start_tick: int, ramp_ticks: int, seconds: float = 8.0) -> float:
    """Heading change after a one-stride pulse of the turn action a (ramped in and out over
    ramp_ticks ticks, as WalkerController does at 10 Hz), from world.reset(seed=0)."""
    from controller.lmdp_quadruped import turn_command

    world.reset(seed=0)
    h0 = world.info()["heading_rad"]
    for k in range(round(seconds * 10)):
        up = min(1.0, max(0.0, (k - start_tick + 1) / ramp_ticks))
        down = min(1.0, max(0.0, (start_tick + 10 + ramp_ticks - k - 1) / ramp_ticks))
        world.step(turn_command([a * min(up, down)], 0.35, 0.35), 0.1)
    return (world.info()["heading_rad"] - h0 + math.pi) % (2 * math.pi) - math.pi


def test_the_ramped_turn_action_is_odd_on_the_robot():
    """Why the action is the ramped turn pattern (controller.lmdp_quadruped): a pulse a = ±1
    turns the robot by equal and opposite amounts (measured ±0.08 rad) at any gait phase,
    which eq. (22)'s linear B can describe; switched at once, the response depends on the
    phase (measured +0.19 / -0.07 rad when started 0.2 s into a stride)."""
    from plant.quadruped import QuadrupedWorld

    with QuadrupedWorld(physics_hz=250.0) as world:
        base = _heading_after_pulse(world, 0.0, 30, 5)
        for start in (30, 35):
            up = _heading_after_pulse(world, 1.0, start, 5) - base
            down = _heading_after_pulse(world, -1.0, start, 5) - base
            assert up > 0.04 and down < -0.04, (start, up, down)
            assert 0.7 < -up / down < 1.4, (start, up, down)
        up = _heading_after_pulse(world, 1.0, 32, 1) - base
        down = _heading_after_pulse(world, -1.0, 32, 1) - base
        assert -up / down > 1.8, (up, down)  # the unramped step: a phase-dependent kick
