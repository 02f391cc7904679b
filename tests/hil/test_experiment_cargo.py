"""Short versions of `hil experiment cargo` (few trials, few iterations) and its building blocks."""

from __future__ import annotations

import importlib.util
import json
import math

import numpy as np
import pandas as pd
import pytest

from hil.experiments import cargo, executors, learning_cache, statistics, trials


def hil_main(argv: list[str]) -> int:
    """``hil experiment cargo ...`` through the module's own parser (the CLI's other subcommands
    are not needed for it)."""
    import argparse

    assert argv[:2] == ["experiment", "cargo"]
    parser = argparse.ArgumentParser(prog="hil experiment cargo")
    cargo.add_arguments(parser)
    return cargo.main(parser.parse_args(argv[2:]))

# Enough CAFVI for Convex Sum to fly the cargo task (about a second of learning; the
# defaults, hil.learn.LearnSettings, take several seconds: tests/hil/test_cafvi_seed_robustness.py).
SHORT = ["--states", "1000", "--max-iterations", "150", "--window", "20", "--eval-trials", "2", "--eval-steps", "100",
         "--eval-every", "50"]
FIXED_START = (0.0, -3.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)  # 3 m from the goal, at rest, load hanging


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
    table = pd.read_csv(out / "table3.csv")
    for col in ("plant", "policy", "trials", "completed_pct", "time_to_goal_s_mean", "time_to_goal_s_std",
                "final_distance_cm_mean", "final_swing_deg_mean", "max_swing_deg_mean", "compute_s_mean"):
        assert col in table.columns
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
    for name in ("table3.md", "learning.md", "cargo.md", "cargo.json", "fig5_learning.png", "fig6_model.png",
                 "trajectories.parquet", "learning_curves.csv"):
        assert (out / name).exists(), name
    curves = pd.read_csv(out / "learning_curves.csv")
    assert set(curves["iteration"]) >= {1, 50, 100, 150}
    assert (curves["accumulated_reward"] < 0).all()
    traj = pd.read_parquet(out / "trajectories.parquet")
    assert set(traj["trial"]) == {0} and {"x_px", "x_theta", "u_ax", "reward"} <= set(traj.columns)
    text = page.read_text()
    summary = json.loads((out / "cargo.json").read_text())
    cs = summary["table3"][0]
    # the page carries the measured numbers next to the paper's
    assert f"{cs['final_distance_cm_mean']:.2f}" in text and "(0.97 ± 0.07)" in text
    assert "## Differences of method" in text and "HOOT" in text
    assert (page.parent / "results" / "cargo_fig6_model.png").exists()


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
    md = (out / "cargo.md").read_text()
    assert "0% of 3 (70%)" in md
    assert "model / Discrete: 3 trials" in md
    summary = json.loads((out / "cargo.json").read_text())
    assert len(summary["failures"]) == 3


def test_summary_counts_failures_and_averages_time_over_completed_trials():
    rows = [
        {"plant": "model", "policy": "p", "completed": True, "time_to_goal_s": 8.0, "final_distance_m": 0.009,
         "final_swing_deg": 0.1, "max_swing_deg": 5.0, "compute_s": 0.1},
        {"plant": "model", "policy": "p", "completed": True, "time_to_goal_s": 10.0, "final_distance_m": 0.007,
         "final_swing_deg": 0.3, "max_swing_deg": 7.0, "compute_s": 0.3},
        {"plant": "model", "policy": "p", "completed": False, "time_to_goal_s": math.nan, "final_distance_m": 0.5,
         "final_swing_deg": 2.0, "max_swing_deg": 9.0, "compute_s": 0.2},
    ]
    s = statistics.summarise(rows).iloc[0]
    assert s["trials"] == 3 and s["completed"] == 2
    assert s["completed_pct"] == pytest.approx(200 / 3)
    assert s["time_to_goal_s_mean"] == pytest.approx(9.0)
    assert s["time_to_goal_s_std"] == pytest.approx(math.sqrt(2.0))
    assert s["final_distance_cm_mean"] == pytest.approx(100 * (0.009 + 0.007 + 0.5) / 3)
    assert s["max_swing_deg_mean"] == pytest.approx(7.0)


def test_results_are_identical_whichever_executor_runs_them():
    theta = (-98.9, -1.86, -335.9, -2.55)
    starts = trials.start_states("cargo", 4, seed=3)
    jobs = [trials.Trial(task="cargo", stage="model", policy=pol, theta=theta, trial=i, x0=tuple(x), seed=i, horizon_s=4.0)
            for pol in ("convex-sum", "manhattan") for i, x in enumerate(starts)]
    serial = executors.run_jobs(trials.run_trial, jobs, executor="serial", progress=False)
    parallel = executors.run_jobs(trials.run_trial, jobs, executor="process", workers=2, progress=False)
    timing = {"compute_s", "compute_cpu_s", "decision_max_ms", "decision_mean_ms"}
    assert len(serial) == len(parallel) == 8
    def same(row):  # NaN equals NaN here: json writes both as NaN
        return json.dumps({k: v for k, v in row.items() if k not in timing}, sort_keys=True)

    for a, b in zip(serial, parallel):
        assert same(a) == same(b)
    assert [r["policy"] for r in parallel] == [j.policy for j in jobs]  # results come back in job order


@pytest.mark.parametrize("engine", ["ray", "dask"])
def test_an_installed_distributed_engine_gives_the_same_trials(engine):
    pytest.importorskip(engine)
    theta = (-98.9, -1.86, -335.9, -2.55)
    starts = trials.start_states("cargo", 3, seed=4)
    jobs = [trials.Trial(task="cargo", stage="model", policy="convex-sum", theta=theta, trial=i, x0=tuple(x), seed=i,
                    horizon_s=3.0) for i, x in enumerate(starts)]
    timing = {"compute_s", "compute_cpu_s", "decision_max_ms", "decision_mean_ms"}

    def same(rows):
        return [json.dumps({k: v for k, v in r.items() if k not in timing}, sort_keys=True) for r in rows]

    assert same(executors.run_jobs(trials.run_trial, jobs, executor=engine, workers=2, progress=False)) == \
        same(executors.run_jobs(trials.run_trial, jobs, executor="serial", progress=False))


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


def test_lockstep_trial_flies_through_the_harness(tmp_path):
    """One Convex Sum trial on the PyBullet plant in lockstep through the transport links."""
    theta = (-98.9, -1.86, -335.9, -2.55)
    params = {"task": "cargo", "policy": "convex-sum", "theta": list(theta)}
    row = trials.run_trial(trials.Trial(task="cargo", stage="lockstep", policy="convex-sum", theta=theta, trial=0,
                              x0=FIXED_START, seed=0, horizon_s=20.0, run_dir=str(tmp_path / "run"), params=params))
    assert row["error"] == "", row["error"]
    assert row["stopped_by"] == "completed"
    assert row["decisions"] > 100 and row["compute_s"] > 0
    assert (tmp_path / "run" / "metrics.json").exists()
    assert row["completed"], f"did not reach the goal: ended {100 * row['final_distance_m']:.1f} cm away"
