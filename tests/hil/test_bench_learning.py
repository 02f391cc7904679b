"""``hil bench learn``: the learner against a baseline revision's, and the robustness sweep.
(Structure and consistency only: tests never assert wall-clock speed.)"""

from __future__ import annotations

import json

import numpy as np
import pytest

from controller import cafvi
from hil import cli
from hil.bench.learning import BASELINE_REVISION, load_baseline, stop_on
from plant.registry import get_task


@pytest.fixture(autouse=True)
def own_cache(tmp_path, monkeypatch):
    monkeypatch.setenv("HIL_CACHE", str(tmp_path / "hil-cache"))


def test_same_work_against_the_baseline_is_the_same_bits(tmp_path, capsys):
    try:
        load_baseline(BASELINE_REVISION)
    except ValueError as exc:  # not a git checkout with that history
        pytest.skip(str(exc))
    out = tmp_path / "bench.json"
    assert cli.main(["bench", "learn", "--iterations", "3", "--repeats", "1", "--no-default-learn", "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "the same bits" in printed and "Re-run: hil bench learn" in printed
    sw = json.loads(out.read_text())["results"]["same_work"]
    assert sw["same_theta_bits"] and sw["iterations"] == 3
    assert sw["speedup_cpu"] == pytest.approx(sw["baseline"]["cpu_s"] / sw["today"]["cpu_s"])


def test_a_baseline_that_does_not_exist_is_named(capsys):
    assert cli.main(["bench", "learn", "--baseline", "no-such-revision", "--no-default-learn"]) == 2
    assert "--baseline='no-such-revision'" in capsys.readouterr().out


def test_the_sweeps_stopping_rule_is_the_learners():
    task = get_task("cargo")
    args = (task.model_step, task.reward, task.features, task.sample_states, "convex_sum", task.cmd_lo, task.cmd_hi, 0.99)
    stopped = cafvi.learn(*args, states_per_iteration=200, window=5, tol=0.05, max_iterations=300, rng=4)
    assert stopped.converged
    longer = cafvi.learn(*args, states_per_iteration=200, window=5, max_iterations=stopped.iterations + 20,
                         min_iterations=stopped.iterations + 20, rng=4)
    iterations, theta, converged = stop_on(np.array([r.theta for r in longer.history]), 5, 0.05)
    assert (iterations, converged) == (stopped.iterations, True)
    np.testing.assert_array_equal(theta, stopped.theta)


def test_sweep_rows_and_table(tmp_path, capsys):
    out = tmp_path / "sweep.json"
    argv = ["bench", "learn", "--sweep", "--sweep-states", "200", "--sweep-seeds", "0,1", "--sweep-policies", "convex-sum",
            "--sweep-rules", "2:0.5,3:0.5", "--sweep-iterations", "8", "--sweep-trials", "2", "--sweep-dir",
            str(tmp_path / "it"), "--out", str(out)]
    assert cli.main(argv) == 0
    rows = json.loads(out.read_text())["rows"]
    assert [(r["window"], r["seed"]) for r in rows] == [(2, 0), (3, 0), (2, 1), (3, 1)]
    assert all(0 <= r["completed_pct"] <= 100 and 4 <= r["iterations"] <= 8 for r in rows)
    assert len(list((tmp_path / "it").glob("*.json"))) == 2  # the recorded iterates, once per seed
    assert "| 200 | 2 | 0.5 | convex-sum |" in capsys.readouterr().out
    assert cli.main(argv) == 0  # the second time from the recorded iterates, same rows
    assert json.loads(out.read_text())["rows"] == rows


def test_the_baseline_module_leaves_no_file_behind(tmp_path, monkeypatch):
    import tempfile

    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path / "tmp"))
    (tmp_path / "tmp").mkdir()
    try:
        module = load_baseline(BASELINE_REVISION)
    except ValueError as exc:  # not a git checkout with that history
        pytest.skip(str(exc))
    assert callable(module.learn) and list((tmp_path / "tmp").iterdir()) == []
