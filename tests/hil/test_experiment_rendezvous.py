"""A short version of `hil experiment rendezvous`: Convex Sum solves the 16-D / 5-D task on
the model; a policy that cannot finish in time is reported as not solved."""

from __future__ import annotations

import argparse
import json
import math

import numpy as np
import pandas as pd
import pytest

from hil.experiments import rendezvous


def run_cli(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(prog="hil experiment rendezvous")
    rendezvous.add_arguments(parser)
    return rendezvous.main(parser.parse_args(argv))


@pytest.fixture(scope="module")
def short_run(tmp_path_factory):
    """Convex Sum learned briefly (300 iterations of 2,000 states: a few seconds), flown for
    30 s; HOOT flown for 0.2 s only (each 5-D HOOT decision evaluates 3 x 11^5 inputs)."""
    mp = pytest.MonkeyPatch()
    mp.setenv("HIL_CACHE", str(tmp_path_factory.getbasetemp() / "hil-cache"))
    out = tmp_path_factory.mktemp("rdv")
    common = ["--states", "2000", "--max-iterations", "300", "--window", "20", "--eval-trials", "2", "--eval-steps", "50",
              "--eval-every", "100", "--no-progress", "--executor", "serial"]
    assert run_cli(["--out", str(out / "cs"), "--policies", "convex-sum", *common]) == 0
    assert run_cli(["--out", str(out / "hoot"), "--policies", "hoot", "--horizon", "0.2", *common]) == 0
    mp.undo()
    return out


def test_convex_sum_learns_an_all_negative_theta_and_solves_the_rendezvous(short_run):
    learning = pd.read_csv(short_run / "cs" / "learning.csv")
    theta = learning[[c for c in learning.columns if c.startswith("theta_")]].to_numpy()
    assert theta.shape == (1, 5) and np.all(theta < 0)
    trials = pd.read_csv(short_run / "cs" / "trials.csv")
    row = trials.iloc[0]
    assert row["policy"] == "convex-sum" and row["completed"]
    assert 3.0 < row["time_to_goal_s"] < 30.0
    assert row["final_distance_m"] <= 0.010
    assert 0 < row["compute_s"] < row["time_to_goal_s"]
    traj = pd.read_parquet(short_run / "cs" / "trajectories.parquet")
    last = traj.iloc[-1]
    # the ground robot moved towards the rendezvous and the load ended above it
    assert math.hypot(last["x_gx"], last["x_gy"]) > 0.1
    assert (short_run / "cs" / "fig9_model.png").exists()


def test_a_policy_that_runs_out_of_time_is_reported_as_not_solved(short_run):
    table = pd.read_csv(short_run / "hoot" / "table.csv")
    row = table.iloc[0]
    assert (row["policy"], row["trials"], row["completed"]) == ("hoot", 1, 0)
    assert math.isnan(row["time_to_goal_s_mean"])
    md = (short_run / "hoot" / "table.md").read_text()
    assert "| model | HOOT | 0 of 1 |" in md and "fails" in md
    summary = json.loads((short_run / "hoot" / "rendezvous.json").read_text())
    assert summary["trials"][0]["decisions"] == 10  # 0.2 s at 50 Hz: every decision is accounted for


def test_bad_options_are_named(tmp_path, capsys):
    assert run_cli(["--out", str(tmp_path), "--policies", "manhattan", "--no-progress"]) == 2
    assert "--policies='manhattan': 'manhattan' is not one of convex-sum, hoot, discrete" in capsys.readouterr().err
