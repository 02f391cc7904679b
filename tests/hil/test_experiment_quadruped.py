"""``hil experiment quadruped``: the quick version end to end, the modes, the bookkeeping."""

from __future__ import annotations

import argparse
import dataclasses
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
from hil.learn_lmdp.settings import LABEL, LEARNING, ExperimentConfig
from hil.experiments.quadruped.statistics import EVALUATED, energy_distance, summarise
from plant.quadruped_tasks import CPG_MEAN_END_Y_M, HEADROOM_SHIFT_M, LAYOUTS, composite_task, headroom_shift

PNG = b"\x89PNG\r\n\x1a\n"


@pytest.fixture(scope="module")
def quick(tmp_path_factory):
    """One `hil experiment quadruped --quick` run through the CLI (2 runs per layout, a few episodes)."""
    from hil.cli import main

    out = tmp_path_factory.mktemp("quadruped")
    assert main(["experiment", "quadruped", "--quick", "--out", str(out)]) == 0
    return out, json.loads((out / "summary.json").read_text())


def test_quick_run_writes_every_output(quick):
    out, summary = quick
    for name in ("curves.csv", "paired_episodes.csv", "learning_episodes.csv", "primitive_curves.csv", "runs.csv",
                 "summary.json", "quadruped.md", "value_search.csv", "params_run0.json", "results.json"):
        assert (out / name).stat().st_size > 0, name
    assert set(summary["layouts"]) == set(LAYOUTS)
    md = (out / "quadruped.md").read_text()
    assert "## The paper's claims, judged" in md and "Reproduce:" in md
    for layout, s in summary["layouts"].items():
        assert len(s["figures"]) == 4 and all(layout in f for f in s["figures"])
        for name in s["figures"]:
            assert (out / name).read_bytes()[:8] == PNG, name
            assert f"]({name})" in md
        assert f"## {layout} layout" in md
        for claim in s["claims"]:
            assert claim["claim"] in md and claim["verdict"] in (True, False, None)
    for label in (LABEL[n] for n in EVALUATED):
        assert label in md
    # the partial records of every finished run are kept (an interrupted experiment can still be reported)
    assert sorted(p.name for p in (out / "partial").glob("*_run*.json")) == sorted(
        f"{layout}_run{r}.json" for layout in LAYOUTS for r in range(QUICK["runs"]))


def test_an_interrupted_run_is_reported_from_the_runs_it_finished(quick, tmp_path):
    """--report-only without results.json reads DIR/partial: the runs finished for every layout, said so."""
    import shutil

    from hil.cli import main

    out, summary = quick
    shutil.copytree(out / "partial", tmp_path / "partial")
    (tmp_path / "partial" / "headroom_run1.json").unlink()  # the second headroom run never finished
    assert main(["experiment", "quadruped", "--out", str(tmp_path), "--report-only"]) == 0
    again = json.loads((tmp_path / "summary.json").read_text())
    assert {k: s["runs"] for k, s in again["layouts"].items()} == {"paper": 1, "headroom": 1}
    assert "1 of 2 runs per layout" in again["note"] and "an interrupted run" in (tmp_path / "quadruped.md").read_text()
    assert main(["experiment", "quadruped", "--out", str(tmp_path / "nothing"), "--report-only"]) == 2


def test_quick_paired_set_is_paired_and_consistent(quick):
    out, summary = quick
    cfg = ExperimentConfig(**QUICK)
    pr = pd.read_csv(out / "paired_episodes.csv")
    checks = cfg.eval_checkpoints()
    for (layout, run), grp in pr.groupby(["layout", "run"]):
        expect = {(n, 0) for n in ("cpg", "composite", "value-weighted", "value-weighted-eq14")}
        expect |= {(n, c) for n in LEARNING for c in checks}
        assert set(zip(grp.policy, grp.checkpoint)) == expect
        for _, pts in grp.groupby(["policy", "checkpoint"]):
            assert sorted(pts["eval"]) == list(range(cfg.paired_episodes))
        # a learner at 0 is its base: the same episodes, copied
        for name, base in (("scratch", "cpg"), ("composite+learning", "composite")):
            a = grp[(grp.policy == name) & (grp.checkpoint == 0)].sort_values("eval")
            b = grp[(grp.policy == base) & (grp.checkpoint == 0)].sort_values("eval")
            assert a.copied.all() and not b.copied.any()
            np.testing.assert_array_equal(a[["x_m", "y_m", "cost"]].to_numpy(), b[["x_m", "y_m", "cost"]].to_numpy())
        comp = dataclasses.replace(cfg, layout=layout).tasks()[1]
        np.testing.assert_allclose(grp.distance_m, comp.distance_m(grp[["x_m", "y_m"]].to_numpy()), rtol=1e-12)
        np.testing.assert_allclose(grp.cost_terminal, comp.terminal_cost(grp[["x_m", "y_m"]].to_numpy()), rtol=1e-9)
    np.testing.assert_allclose(pr.cost, pr.cost_state + pr.cost_control + pr.cost_terminal, rtol=1e-12)
    assert (pr.x_m[pr.reached] >= 1.5).all()
    # the curves are the per-run means of the paired episodes, averaged over runs
    cv = pd.read_csv(out / "curves.csv")
    for _, row in cv.iterrows():
        sel = pr[(pr.layout == row.layout) & (pr.policy == row.policy) & (pr.checkpoint == row.checkpoint)]
        assert row.distance_m_mean == pytest.approx(sel.groupby("run").distance_m.mean().mean())
        s = summary["layouts"][row.layout]["curves"][row.policy][str(row.checkpoint)]
        assert s["cost"]["mean"] == pytest.approx(row.cost_mean)
    # the learning episodes: the two learners only, every episode once, held ones fly the base
    ep = pd.read_csv(out / "learning_episodes.csv")
    assert set(ep.policy) == set(LEARNING)
    for _, grp in ep.groupby(["layout", "run", "policy"]):
        assert sorted(grp.episode) == list(range(1, cfg.composite_episodes + 1))
        assert (grp.held == (grp.episode <= cfg.hold_episodes)).all()
    assert (ep.cost_control[(ep.policy == "scratch") & ep.held] == 0).all()  # the CPG alone: no action


def test_quick_primitives_and_model(quick):
    out, summary = quick
    cfg = ExperimentConfig(**QUICK)
    pc = pd.read_csv(out / "primitive_curves.csv")
    n = cfg.runs * len(LAYOUTS) * 3
    assert (pc.source == "held").sum() == n * cfg.hold_episodes
    assert (pc.source == "learning").sum() == n * (cfg.primitive_episodes - cfg.hold_episodes)
    for layout, s in summary["layouts"].items():
        assert set(s["primitives"]) == {"1", "2", "3"}
        assert s["primitive_learning_wall_s"]["max"] < 300  # the target, here on a few episodes
        B = np.array(s["B_mean"])
        assert B.shape == (3, 1) and np.all(np.isfinite(B))
        assert B[2, 0] > 0  # the turn action turns the walking direction left for a > 0
        assert math.isfinite(s["A_condition_max"]) and s["A_condition_max"] >= 1
        assert s["composite_peak_exp_minus_g"] == pytest.approx(1.0, abs=1e-3)
        assert s["landmarks_m"] == [list(v) for v in LAYOUTS[layout]]
    H = {k: s["headroom"] for k, s in summary["layouts"].items()}
    # the same CPG episodes (same seeds), scored against each layout's target: more headroom when moved
    assert H["headroom"]["cpg_mean_end_m"] == H["paper"]["cpg_mean_end_m"]
    assert H["headroom"]["exp_minus_g_at_cpg_mean_end"] < H["paper"]["exp_minus_g_at_cpg_mean_end"]


def test_the_headroom_layout_follows_its_rule():
    assert headroom_shift() == pytest.approx(HEADROOM_SHIFT_M)
    np.testing.assert_allclose(LAYOUTS["headroom"], [(x, y - HEADROOM_SHIFT_M) for x, y in LAYOUTS["paper"]], atol=1e-12)
    comp = {k: composite_task(landmarks_m=L) for k, L in LAYOUTS.items()}
    cpg = np.array([1.5, CPG_MEAN_END_Y_M])
    assert math.exp(-comp["headroom"].terminal_cost(cpg)) <= 0.5 < math.exp(-comp["paper"].terminal_cost(cpg))
    assert headroom_shift(level=0.99) == 0.0  # the paper's layout already meets a loose rule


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


def _records(levels: dict[str, dict[int, float]], runs: int = 6, noise: float = 0.005, episodes: int = 8,
             shift: dict[str, float] | None = None) -> list[dict]:
    """Run records whose paired set has the given mean distance per policy and checkpoint
    ({policy: {checkpoint: level}}; the fixed policies at 0), and end points around
    (1.5, -0.15) m moved by ``shift[policy]`` m in y."""
    rng = np.random.default_rng(0)
    shift = shift or {}
    results = []
    for r in range(runs):
        common = rng.normal(size=(episodes, 2)) * 0.05  # the paired set: the same start and noise for all
        paired = []
        for name, by_c in levels.items():
            for c, lv in by_c.items():
                for e in range(episodes):
                    v = float(lv + noise * rng.standard_normal())
                    x, y = 1.5 + common[e, 0], -0.15 + shift.get(name, 0.0) + common[e, 1] + 0.01 * rng.standard_normal()
                    paired.append({"run": r, "policy": name, "checkpoint": c, "eval": e, "copied": False, "cost": v,
                                   "cost_terminal": v, "distance_m": v, "x_m": x, "y_m": y, "reached": True})
        prim = [{"run": r, "primitive": i, "episode": n, "distance_m": 0.5 - 0.01 * n, "source": src}
                for i in (1, 2, 3) for n, src in ((1, "held"), (10, "eval"))]
        results.append({"paired": paired, "episodes": [], "primitive_curves": prim, "primitive_learning_s": 12.0,
                        "value_weights": [1.0, 1.0, 0.0], "heldout": {"lstd": [0.15] * 4, "regression": [0.13] * 4},
                        "B": [[0.0], [0.0], [0.1]], "B_condition": 3.0, "A_condition": 1e5,
                        "episode_wall_s": 0.5, "episode_count": 100})
    return results


def _verdict(summary: dict, start: str):
    (c,) = [c for c in summary["claims"] if c["claim"].startswith(start)]
    return c["verdict"]


def _levels(cl: dict, sc: dict, composite=0.15, cpg=0.25, vw=0.2) -> dict:
    return {"cpg": {0: cpg}, "composite": {0: composite}, "value-weighted": {0: vw}, "value-weighted-eq14": {0: vw},
            "composite+learning": cl, "scratch": sc}


def test_summary_judges_the_claims_by_the_named_statistics():
    cfg = ExperimentConfig(runs=6, composite_episodes=40, paired_episodes=8, bootstrap_samples=200)
    fast = {0: 0.15, 5: 0.14, 10: 0.12, 20: 0.10, 40: 0.10}
    slow = {0: 0.25, 5: 0.24, 10: 0.20, 20: 0.14, 40: 0.10}
    s = summarise(cfg, _records(_levels(fast, slow), shift={"value-weighted": 0.2, "value-weighted-eq14": 0.2}))
    d = s["differences"]["distance_m"]
    assert d["scratch - composite+learning @5"]["mean"] == pytest.approx(0.10, abs=0.005)
    assert _verdict(s, "composite + learning u'*_z learns faster") is True
    assert _verdict(s, "u'*_z and u*_z eventually perform the same") is True
    assert _verdict(s, "further learning improves") is True
    assert _verdict(s, "the value-weighted composite u'_v (searched weights) performs poorly") is True
    F = s["final_positions"]
    assert F["value-weighted"]["p_permutation"] <= 0.01 < F["composite+learning"]["p_permutation"]
    assert F["value-weighted"]["mean_shift_m"] == pytest.approx(0.2, abs=0.03)
    assert _verdict(s, "u'_v (searched weights) ends quite differently") is True
    assert _verdict(s, "u'_v (eq. 14's weights) ends quite differently") is True
    assert s["curves"]["scratch"]["10"]["distance_m"]["mean"] == pytest.approx(0.20, abs=0.005)
    # reversed: from scratch ahead of composite + learning at 5 and 10 episodes
    s2 = summarise(cfg, _records(_levels(slow, fast, composite=0.25, cpg=0.15)))
    assert _verdict(s2, "composite + learning u'*_z learns faster") is False
    # no difference at all: both within ±EQUIVALENCE_M, so "faster" is not supported either
    same = {0: 0.2, 5: 0.2, 10: 0.2, 20: 0.2, 40: 0.2}
    s3 = summarise(cfg, _records(_levels(same, same, composite=0.2, cpg=0.2)))
    assert _verdict(s3, "composite + learning u'*_z learns faster") is False
    assert _verdict(s3, "further learning improves") is None  # the interval contains 0
    # apart at the end: not the same performance
    s4 = summarise(cfg, _records(_levels(fast, {**slow, 40: 0.16})))
    assert _verdict(s4, "u'*_z and u*_z eventually perform the same") is False
    assert s["primitives"]["1"]["improvement_m"]["mean"] == pytest.approx(0.09)
    assert s["heldout_error"]["lstd_mean"] == pytest.approx([0.15] * 4)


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
    with pytest.raises(ValueError, match="hold_episodes"):
        ExperimentConfig(primitive_episodes=4, hold_episodes=5)
    with pytest.raises(ValueError, match="checkpoints"):
        ExperimentConfig(checkpoints=(0, 5))
    with pytest.raises(ValueError, match="layout"):
        ExperimentConfig(layout="moon")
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
    assert cfg.runs == 3 and cfg.primitive_episodes == QUICK["primitive_episodes"] and cfg.two_process
    assert quadruped.command_line(args) == "hil experiment quadruped --out x --quick --runs 3 --two-process"
    args = parser.parse_args(["--out", "x", "--composite-episodes", "8", "--checkpoints", "2,4", "--layouts", "headroom"])
    cfg = quadruped.config_from_args(args)
    assert cfg.composite_episodes == 8 and cfg.eval_checkpoints() == [0, 2, 4, 8]
    assert quadruped.layouts_from_args(args) == ("headroom",)
    assert quadruped.layouts_from_args(parser.parse_args(["--out", "x"])) == tuple(LAYOUTS)
    assert "--layouts headroom --checkpoints 2,4 --composite-episodes 8" in quadruped.command_line(args)
    for bad in (["--runs", "0"], ["--checkpoints", "5,x"], ["--checkpoints", "0"], ["--layouts", "paper,moon"],
                ["--layouts", "paper,paper"], ["--hold-episodes", "30"]):
        assert quadruped.main(parser.parse_args(["--out", "x", *bad])) == 2, bad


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
