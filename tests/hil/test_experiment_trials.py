"""The experiments' shared trial machinery: trials on the model and through the harness, the
executors that run them, and the summary statistics of their rows."""

from __future__ import annotations

import json
import math

import pytest

from hil.experiments import executors, statistics, trials

THETA = (-98.9, -1.86, -335.9, -2.55)
FIXED_START = (0.0, -3.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)


class _Result:
    stopped_by = "plant exited"
    controller_died = False


@pytest.mark.parametrize("error", [ValueError("metrics: no ticks"), KeyError("t_sim_s"), OSError("disk full")])
def test_a_logless_trial_names_the_error_it_met(error, tmp_path, monkeypatch):
    """The row of a run whose logs could not be read names the exception's own type."""
    import hil.lifecycle.pair
    import hil.report

    monkeypatch.setenv("HIL_FRESH_PROCESSES", "1")  # through hil.lifecycle.pair.launch, which this test stands in for
    monkeypatch.setattr(hil.lifecycle.pair, "launch", lambda cfg, run_dir, **kw: _Result())

    def build(run_dir, plots=False):
        raise error

    monkeypatch.setattr(hil.report, "build", build)
    (tmp_path / "run").mkdir()
    (tmp_path / "run" / "plant.log").write_text("starting\nplant: boom\n")
    row = trials.run_trial(trials.Trial(task="cargo", stage="lockstep", policy="convex-sum", theta=THETA, trial=0,
                                        x0=FIXED_START, seed=0, horizon_s=1.0, run_dir=str(tmp_path / "run"),
                                        params={"theta": list(THETA)}))
    assert row["error"].startswith(f"{type(error).__name__}: ")
    assert "plant.log ends: plant: boom" in row["error"]
    assert not row["completed"] and row["stopped_by"] == "plant exited"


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


def test_lockstep_trial_flies_through_the_harness(tmp_path):
    """One Convex Sum trial on the PyBullet plant in lockstep through the transport links: its row
    says what the run's own report says."""
    theta = (-98.9, -1.86, -335.9, -2.55)
    params = {"task": "cargo", "policy": "convex-sum", "theta": list(theta)}
    row = trials.run_trial(trials.Trial(task="cargo", stage="lockstep", policy="convex-sum", theta=theta, trial=0,
                                        x0=FIXED_START, seed=0, horizon_s=20.0, run_dir=str(tmp_path / "run"), params=params))
    assert row["error"] == "", row["error"]
    assert row["stopped_by"] == "success" and row["plant"] == "lockstep"
    assert row["completed"], f"did not reach the goal: ended {100 * row['final_distance_m']:.1f} cm away"
    metrics = json.loads((tmp_path / "run" / "metrics.json").read_text())
    assert row["decisions"] == metrics["controller_ticks"] > 100
    assert row["deadline_misses"] == metrics["deadline_misses"] and row["lost_messages"] == metrics["lost_messages"] == 0
    assert 0 < row["compute_s"] and 0 < row["latency_p50_us"] <= row["latency_p99_us"]
    assert 0 < row["time_to_goal_s"] <= row["duration_s"] <= 20.0 and row["final_distance_m"] <= 0.010


def test_a_trials_store_key_is_the_one_earlier_runs_wrote():
    """The stage is hashed under its old name, so a run resumes from the rows earlier runs stored."""
    trial = trials.Trial(task="cargo", stage="lockstep", policy="convex-sum", theta=(-98.9, -1.86, -335.9, -2.55), trial=2,
                         x0=FIXED_START, seed=7, horizon_s=30.0, faults="latency=1ms", store="S")
    assert str(trial.store_path()) == "S/lockstep/convex-sum/trial-002-5947f6f59d76.json"


def test_a_stage_whose_trials_were_read_says_so_beside_its_time():
    from hil.experiments.outputs import REUSED_NOTE, wall_time_line

    line = wall_time_line({"learning_s": 1.2, "model_s": 0.4, "realtime_s": 1338.0}, {"model"})
    assert line == f"wall time: learning 1 s, model 0 s{REUSED_NOTE}, realtime 1338 s"
    assert REUSED_NOTE not in wall_time_line({"model_s": 12.0})
