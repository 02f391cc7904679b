"""Short versions of `hil experiment cargo` (few trials, few iterations) and its building blocks."""

from __future__ import annotations

import importlib.util
import json
import math

import numpy as np
import pandas as pd
import pytest

from hil.experiments import cargo, executors, learning_cache, statistics, trials
from hil.experiments.cafvi_paper import LABEL


def hil_main(argv: list[str]) -> int:
    """``hil experiment cargo ...`` through the module's own parser (the CLI's other subcommands
    are not needed for it)."""
    import argparse

    assert argv[:2] == ["experiment", "cargo"]
    parser = argparse.ArgumentParser(prog="hil experiment cargo")
    cargo.add_arguments(parser)
    return cargo.main(parser.parse_args(argv[2:]))

# Enough CAFVI for Convex Sum to fly the cargo task, far less than the defaults
# (hil.learn.LearnSettings, which tests/hil/test_cafvi_seed_robustness.py learns with).
SHORT = ["--states", "1000", "--max-iterations", "150", "--window", "20", "--eval-trials", "2", "--eval-steps", "100",
         "--eval-every", "50"]
FIXED_START = (0.0, -3.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)  # 3 m from the goal, at rest, load hanging


def assert_outputs_agree_with_trials(out, trials_each: int) -> pd.DataFrame:
    """Every table of a cargo output folder says what its trials.csv says: one Table III row per
    stage and policy that flew, counted over all its trials; returns Table III."""
    flown = pd.read_csv(out / "trials.csv")
    table = pd.read_csv(out / "table3.csv")
    summary = json.loads((out / "cargo.json").read_text())
    md = (out / "table3.md").read_text()
    assert len(table) == flown.groupby(["plant", "policy"]).ngroups
    for _, row in table.iterrows():
        mine = flown[(flown["plant"] == row["plant"]) & (flown["policy"] == row["policy"])]
        done = mine[mine["completed"]]
        assert row["trials"] == len(mine) == trials_each
        assert row["completed"] == len(done) and 0 <= row["completed_pct"] <= 100
        assert row["completed_pct"] == pytest.approx(100 * len(done) / len(mine))
        if len(done):
            assert row["time_to_goal_s_mean"] == pytest.approx(done["time_to_goal_s"].mean()) and row["time_to_goal_s_mean"] > 0
        else:
            assert math.isnan(row["time_to_goal_s_mean"])  # no time for trials that never arrived
        assert row["final_distance_cm_mean"] == pytest.approx(100 * mine["final_distance_m"].mean())
        assert row["max_swing_deg_mean"] == pytest.approx(mine["max_swing_deg"].mean())
        assert row["compute_s_mean"] > 0
        assert f"| {LABEL[row['policy']]} | {row['completed_pct']:.0f}% of {row['trials']} (" in md
    assert [(r["plant"], r["policy"], r["completed"]) for r in summary["table3"]] == \
        list(zip(table["plant"], table["policy"], table["completed"]))
    assert sorted((f["plant"], f["policy"], f["trial"]) for f in summary["failures"]) == \
        sorted(zip(*(flown.loc[~flown["completed"], k] for k in ("plant", "policy", "trial"))))
    model = flown[flown["plant"] == "model"]
    for policy, d in summary["decision_ms"].items():
        assert d["decisions"] == model.loc[model["policy"] == policy, "decisions"].sum() and d["mean_ms"] > 0
    return table


@pytest.fixture(autouse=True)
def own_cache(tmp_path_factory, monkeypatch):
    monkeypatch.setenv("HIL_CACHE", str(tmp_path_factory.getbasetemp() / "hil-cache"))


@pytest.fixture(scope="module")
def convex_run(tmp_path_factory):
    """The short experiment for Convex Sum on the generative model, plus the results page."""
    mp = pytest.MonkeyPatch()
    mp.setenv("HIL_CACHE", str(tmp_path_factory.getbasetemp() / "hil-cache"))
    out = tmp_path_factory.mktemp("cargo")
    page = out / "docs" / "results.md"
    code = hil_main(["experiment", "cargo", "--out", str(out), "--trials", "3", "--plants", "model",
                     "--policies", "convex-sum", "--learn-seeds", "0,1", "--keep", "1", "--no-progress",
                     "--results-page", str(page), *SHORT])
    mp.undo()
    assert code == 0
    return out, page


def test_convex_sum_theta_is_all_negative_and_said_so(convex_run):
    out, _ = convex_run
    learning = pd.read_csv(out / "learning.csv")
    assert list(learning["seed"]) == [0, 1]  # every learning seed is reported, not only the flown one
    theta = learning[[c for c in learning.columns if c.startswith("theta_")]].to_numpy()
    assert theta.shape == (2, 4) and np.all(theta < 0)
    assert learning["all_negative"].all() and learning["stable"].all()
    params = json.loads((out / "learning" / "convex-sum-seed0.json").read_text())
    assert params["verdict"].startswith("stable: all 4 components")
    assert params["theta"] == pytest.approx(list(theta[0]))


def test_convex_sum_completes_on_the_model_with_table3_columns(convex_run):
    out, _ = convex_run
    table = assert_outputs_agree_with_trials(out, trials_each=3)
    assert list(table.columns) == list(statistics.SUMMARY_COLUMNS)
    row = table.iloc[0]
    assert (row["plant"], row["policy"], row["trials"]) == ("model", "convex-sum", 3)
    assert row["completed_pct"] == 100.0
    assert row["final_distance_cm_mean"] <= 1.0  # the strict success set: 1 cm
    assert row["final_swing_deg_mean"] <= 1.0
    assert 0 < row["compute_s_mean"] < row["time_to_goal_s_mean"]
    trials = pd.read_csv(out / "trials.csv")
    assert len(trials) == 3 and trials["completed"].all()
    # the trials start 3 m from the goal
    for x0 in trials["x0"]:
        assert np.linalg.norm(json.loads(x0)[:3]) == pytest.approx(3.0)


def test_outputs_plots_and_results_page_are_written_from_the_outputs(convex_run):
    out, page = convex_run
    summary = json.loads((out / "cargo.json").read_text())
    assert summary["plots"] == ["fig5_learning.png", "fig6_model.png"]
    curves = pd.read_csv(out / "learning_curves.csv")
    assert sorted(set(zip(curves["policy"], curves["seed"]))) == [("convex-sum", 0), ("convex-sum", 1)]
    assert set(curves["iteration"]) >= {1, 50, 100, 150}
    assert (curves["accumulated_reward"] < 0).all()
    traj = pd.read_parquet(out / "trajectories.parquet")
    assert set(traj["trial"]) == {0} and {"x_px", "x_theta", "u_ax", "reward"} <= set(traj.columns)
    flown = pd.read_csv(out / "trials.csv").set_index("trial")
    # the kept trajectory is trial 0's: one row per decision plus the last state, ending where the row says
    assert len(traj) == flown.loc[0, "decisions"] + 1
    last = traj.iloc[-1]
    assert math.hypot(last["x_px"], last["x_py"], last["x_pz"]) == pytest.approx(flown.loc[0, "final_distance_m"])
    assert traj["t_s"].iloc[-1] == pytest.approx(flown.loc[0, "time_to_goal_s"])
    # learning.md: one row per learning seed, its θ and completion as learning.csv has them
    learning = pd.read_csv(out / "learning.csv")
    md = (out / "learning.md").read_text()
    for _, r in learning.iterrows():
        assert f"| {r['seed']} | [{r['theta_0']:.4g}, " in md and f"| {r['completed_pct']:.0f}% of {r['model_trials']} |" in md
    assert 0 <= learning["completed_pct"].min() and learning["completed_pct"].max() <= 100
    text = page.read_text()
    cs = summary["table3"][0]
    # the page carries the measured numbers next to the paper's
    assert f"{cs['final_distance_cm_mean']:.2f}" in text and "(0.97 ± 0.07)" in text
    assert f"Cargo, Convex Sum completed: model {cs['completed_pct']:.0f}% of {cs['trials']} trials" in text
    assert "## Differences of method" in text and "HOOT" in text
    assert (page.parent / "results" / "cargo_fig6_model.png").read_bytes() == (out / "fig6_model.png").read_bytes()


def test_a_second_run_resumes_from_the_trials_already_flown(convex_run, monkeypatch, tmp_path_factory):
    out, _ = convex_run
    before = pd.read_csv(out / "table3.csv")
    (out / "trajectories.parquet").unlink()
    monkeypatch.setenv("HIL_CACHE", str(tmp_path_factory.getbasetemp() / "hil-cache"))
    assert hil_main(["experiment", "cargo", "--out", str(out), "--trials", "3", "--plants", "model",
                     "--policies", "convex-sum", "--learn-seeds", "0,1", "--keep", "1", "--no-progress", *SHORT]) == 0
    trials = pd.read_csv(out / "trials.csv")
    assert trials["reused"].eq(True).all() and len(trials) == 3
    pd.testing.assert_frame_equal(pd.read_csv(out / "table3.csv"), before)
    traj = pd.read_parquet(out / "trajectories.parquet")  # the kept trajectory came back from the store too
    assert set(traj["trial"]) == {0} and len(traj) > 100


def test_convex_sum_completes_from_a_fixed_start():
    params = learning_cache.learn_job(learning_cache.LearnJob(task="cargo", policy="convex-sum", seed=0, states_per_iteration=1000,
                                    max_iterations=150, window=20, eval_trials=0))
    assert all(t < 0 for t in params["theta"])
    row = trials.model_trial(trials.Trial(task="cargo", stage="model", policy="convex-sum", theta=tuple(params["theta"]),
                                trial=0, x0=FIXED_START, seed=0, horizon_s=30.0, keep=True))
    assert row["completed"] and 5.0 < row["time_to_goal_s"] < 30.0
    X = row["trajectory"]["X"]
    assert np.linalg.norm(X[-1, :3]) <= 0.010 and np.linalg.norm(X[0, :3]) == pytest.approx(3.0)
    assert row["decisions"] == len(X) - 1


def test_discrete_stalls_outside_the_strict_set_and_the_table_says_so():
    """The paper's explanation of discrete's 30% failures, on one start: with 13 values per
    axis (steps of 0.5 m/s^2) it comes to rest just outside the 1 cm set, where no grid
    input improves Q, while Convex Sum with the same θ gets in."""
    params = learning_cache.learn_job(learning_cache.LearnJob(task="cargo", policy="convex-sum", seed=0, states_per_iteration=1000,
                                    max_iterations=150, window=20, eval_trials=0))
    rows = [trials.model_trial(trials.Trial(task="cargo", stage="model", policy=pol, theta=tuple(params["theta"]), trial=0,
                                  x0=FIXED_START, seed=0, horizon_s=30.0, keep=True))
            for pol in ("convex-sum", "discrete")]
    convex, disc = rows
    assert convex["completed"] and not disc["completed"]
    X = disc["trajectory"]["X"]
    assert disc["decisions"] == 1500  # it kept trying until the horizon
    assert 0.010 < np.linalg.norm(X[-1, :3]) < 0.05 and np.linalg.norm(X[-1, 3:6]) < 0.025  # at rest, just outside
    table = statistics.summarise(rows).set_index("policy")
    assert table.loc["discrete", "completed_pct"] == 0.0 and table.loc["convex-sum", "completed_pct"] == 100.0
    assert math.isnan(table.loc["discrete", "time_to_goal_s_mean"])


def test_discrete_failures_are_reported_not_hidden(tmp_path):
    """A discrete run that cannot finish (a 2 s horizon) shows up as 0% completed, in every output."""
    out = tmp_path / "d"
    code = hil_main(["experiment", "cargo", "--out", str(out), "--trials", "3", "--plants", "model",
                     "--policies", "discrete", "--grid-learn-seeds", "0", "--states", "200", "--max-iterations", "3",
                     "--eval-trials", "0", "--horizon", "2", "--keep", "0", "--no-progress", "--executor", "serial"])
    assert code == 0
    table = pd.read_csv(out / "table3.csv")
    row = table.iloc[0]
    assert (row["policy"], row["trials"], row["completed"], row["completed_pct"]) == ("discrete", 3, 0, 0.0)
    assert math.isnan(row["time_to_goal_s_mean"])  # no made-up time for trials that never arrived
    assert row["final_distance_cm_mean"] > 100  # where they were at the horizon, not dropped
    trials = pd.read_csv(out / "trials.csv")
    assert len(trials) == 3 and not trials["completed"].any()
    assert_outputs_agree_with_trials(out, trials_each=3)
    md = (out / "cargo.md").read_text()
    assert "0% of 3 (70%)" in md
    assert "model / Discrete: 3 trials" in md
    summary = json.loads((out / "cargo.json").read_text())
    assert len(summary["failures"]) == 3


@pytest.mark.parametrize("engine", ["ray", "dask"])
def test_a_missing_distributed_engine_is_named_with_how_to_install_it(engine, tmp_path, capsys):
    if importlib.util.find_spec(engine) is not None:
        pytest.skip(f"{engine} is installed here")
    with pytest.raises(executors.ExecutorUnavailable, match=f"'{engine}' package is not installed.*pip install"):
        executors.check_executor(engine)
    code = hil_main(["experiment", "cargo", "--out", str(tmp_path), "--executor", engine, "--no-progress"])
    assert code == 2
    assert "not installed" in capsys.readouterr().err


@pytest.mark.parametrize("argv, needle", [
    (["--plants", "model,moon"], "--plants='model,moon': 'moon' is not one of model, lockstep, realtime"),
    (["--policies", "convex-sum,convex-sum"], "--policies='convex-sum,convex-sum': lists an entry twice"),
    (["--trials", "0"], "--trials=0: expected an integer >= 1"),
    (["--learn-seeds", "3-1"], "--learn-seeds='3-1'"),
    (["--horizon", "-1"], "--horizon=-1.0"),
    (["--shared-theta", "convex-sum,moon"], "--shared-theta='convex-sum,moon': 'moon' is not one of discrete"),
    (["--keep", "-1"], "--keep=-1: expected an integer >= 0"),
    (["--eval-every", "0"], "--eval-every=0: expected an integer >= 1"),
    (["--faults", "latency=soon"], "--faults='latency=soon'"),
    (["--lockstep-faults", "drop=2"], "--lockstep-faults='drop=2'"),
    (["--controller-at", "10.254.0.2:7447", "--key", "k"], "--controller-at '10.254.0.2:7447': no scheme; expected tcp/ADDR:PORT"),
    (["--controller-at", "tcp/127.0.0.1:7447"], "--key: a remote end needs the pairing key file"),
])
def test_bad_options_are_named(argv, needle, tmp_path, capsys):
    assert hil_main(["experiment", "cargo", "--out", str(tmp_path), "--no-progress", *argv]) == 2
    assert needle in capsys.readouterr().err


def test_every_policy_flies_each_shared_theta_and_its_own_matches_table3(tmp_path):
    """--shared-theta A,B: every policy also flies A's θ and B's θ on the model; a policy
    flying its own θ there is the same trial as its Table III row."""
    out = tmp_path / "cargo"
    code = hil_main(["experiment", "cargo", "--out", str(out), "--trials", "2", "--plants", "model",
                     "--policies", "manhattan,convex-sum", "--learn-seeds", "0", "--shared-theta", "convex-sum,manhattan",
                     "--keep", "0", "--no-progress", *SHORT])
    assert code == 0
    assert_outputs_agree_with_trials(out, trials_each=2)
    shared = pd.read_csv(out / "table3_shared_theta.csv")
    assert sorted(zip(shared["theta_of"], shared["policy"])) == [
        ("convex-sum", "convex-sum"), ("convex-sum", "manhattan"), ("manhattan", "convex-sum"), ("manhattan", "manhattan")]
    assert (shared["trials"] == 2).all() and (shared["plant"] == "model").all()
    own = pd.read_csv(out / "table3.csv").set_index("policy")
    for policy in ("manhattan", "convex-sum"):
        mine = shared[(shared["theta_of"] == policy) & (shared["policy"] == policy)].iloc[0]
        assert mine["completed_pct"] == own.loc[policy, "completed_pct"]
        assert mine["final_distance_cm_mean"] == pytest.approx(own.loc[policy, "final_distance_cm_mean"])
    md = (out / "table3_shared_theta.md").read_text()
    assert "Every policy flying Convex Sum's θ" in md and "Every policy flying Manhattan's θ" in md
    summary = json.loads((out / "cargo.json").read_text())
    assert {r["theta_of"] for r in summary["table3_shared_theta"]} == {"convex-sum", "manhattan"}


def test_the_lockstep_trials_fly_their_controllers_on_a_node(tmp_path, monkeypatch):
    """--controller-at: the two-process trials' controllers on a controller node (here on this host)."""
    from hil.lifecycle.session import new_key
    from tests.hil.nodes import NodeProc

    monkeypatch.setenv("HIL_CACHE", str(tmp_path / "cache"))
    key = new_key(tmp_path / "k")
    node = NodeProc("controller", "tcp/127.0.0.1:0", key, tmp_path / "home")
    try:
        code = hil_main(["experiment", "cargo", "--out", str(tmp_path / "out"), "--trials", "1", "--plants", "lockstep",
                         "--policies", "convex-sum", "--learn-seeds", "0", "--no-progress", "--controller-at", node.at,
                         "--key", str(key), *SHORT])
    finally:
        log = node.stop()
    assert code == 0 and "paired with the launcher" in log
    run = next((tmp_path / "out" / "runs" / "lockstep" / "convex-sum").glob("trial-*"))
    assert json.loads((run / "config.json").read_text())["controller_at"] == node.at


def test_a_node_flies_one_trial_at_a_time(tmp_path, capsys):
    from hil.lifecycle.session import new_key

    key = new_key(tmp_path / "k")
    assert hil_main(["experiment", "cargo", "--out", str(tmp_path / "out"), "--no-progress", "--controller-at",
                     "tcp/127.0.0.1:7447", "--key", str(key), "--workers", "2"]) == 2
    assert "--workers 2: a controller node flies one run at a time" in capsys.readouterr().err
