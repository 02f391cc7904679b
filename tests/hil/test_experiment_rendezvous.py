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
from hil.experiments.cafvi_paper import LABEL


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


def assert_outputs_agree_with_trials(out) -> pd.DataFrame:
    """table.csv, table.md and rendezvous.json of an output folder say what its trials.csv says; returns the table."""
    flown = pd.read_csv(out / "trials.csv")
    table = pd.read_csv(out / "table.csv")
    summary = json.loads((out / "rendezvous.json").read_text())
    md = (out / "table.md").read_text()
    assert len(table) == flown.groupby(["plant", "policy"]).ngroups
    for _, row in table.iterrows():
        mine = flown[(flown["plant"] == row["plant"]) & (flown["policy"] == row["policy"])]
        done = mine[mine["completed"]]
        assert row["trials"] == len(mine) and row["completed"] == len(done) and 0 <= row["completed_pct"] <= 100
        assert row["compute_s_mean"] == pytest.approx(mine["compute_s"].mean()) and row["compute_s_mean"] > 0
        if len(done):
            assert row["time_to_goal_s_mean"] == pytest.approx(done["time_to_goal_s"].mean())
        assert f"| {row['plant']} | {LABEL[row['policy']]} | {row['completed']} of {row['trials']} |" in md
    assert [(r["policy"], r["trial"], r["completed"]) for r in summary["trials"]] == \
        list(zip(flown["policy"], flown["trial"], flown["completed"]))
    return table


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
    assert_outputs_agree_with_trials(short_run / "cs")
    traj = pd.read_parquet(short_run / "cs" / "trajectories.parquet")
    assert len(traj) == row["decisions"] + 1 and traj["t_s"].iloc[-1] == pytest.approx(row["time_to_goal_s"])
    last = traj.iloc[-1]
    # the ground robot moved towards the rendezvous and the load ended above it
    assert math.hypot(last["x_gx"], last["x_gy"]) > 0.1
    summary = json.loads((short_run / "cs" / "rendezvous.json").read_text())
    assert summary["plots"] == ["fig9_model.png"] and summary["settings"]["plants"] == ["model"]
    assert summary["learning"][0]["iterations"] == learning["iterations"].iloc[0] and summary["learning"][0]["all_negative"]


def test_a_policy_that_runs_out_of_time_is_reported_as_not_solved(short_run):
    table = assert_outputs_agree_with_trials(short_run / "hoot")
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
