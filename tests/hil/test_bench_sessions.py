"""hil bench sessions, small: both arms fly every run and leave the same logs."""

from __future__ import annotations

import json

from hil.cli import main


def test_bench_sessions_flies_both_arms_with_the_same_logs(tmp_path):
    out = tmp_path / "sessions.json"
    assert main(["bench", "sessions", "--trials", "2", "--duration", "0.5", "--out", str(out)]) == 0
    r = json.loads(out.read_text())
    assert r["same_logs"] == 2 and r["trials"] == 2
    assert r["processes_started_by_pair"] == {"plant": 1, "controller": 1}
    assert r["runs_per_min"]["new"] > 0 and r["runs_per_min"]["pair"] > 0
    assert abs(r["ratio_pair_over_new"] - r["runs_per_min"]["pair"] / r["runs_per_min"]["new"]) < 1e-9


def test_a_baseline_revision_flies_the_same_runs_from_its_own_tree(tmp_path):
    # HEAD's launcher, unpacked from git and run from its own worker, is today's code: same logs
    out = tmp_path / "sessions.json"
    assert main(["bench", "sessions", "--trials", "1", "--duration", "0.5", "--baseline-rev", "HEAD",
                 "--out", str(out)]) == 0
    r = json.loads(out.read_text())
    assert r["baseline_rev"] == "HEAD" and r["same_logs_as_baseline"] == 1
    assert r["runs_per_min"]["HEAD"] > 0


def test_a_revision_git_does_not_know_is_refused_before_any_run(tmp_path, capsys):
    assert main(["bench", "sessions", "--trials", "1", "--baseline-rev", "no-such-revision",
                 "--keep", str(tmp_path / "runs")]) == 2
    err = capsys.readouterr().err
    assert "--baseline-rev='no-such-revision'" in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "runs" / "new").exists()


def test_a_revision_that_cannot_fly_the_run_is_refused_in_one_line(tmp_path, capsys):
    import subprocess

    root = subprocess.run(["git", "rev-list", "--max-parents=0", "HEAD"], capture_output=True, text=True,
                          check=True).stdout.split()[0]  # the first commit: its launcher predates the bench's run
    assert main(["bench", "sessions", "--trials", "1", "--duration", "0.5", "--policy", "zero",
                 "--baseline-rev", root, "--keep", str(tmp_path / "runs")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(f"error: --baseline-rev={root!r}: its launcher cannot fly")
    assert not (tmp_path / "runs" / "new").exists()


def test_a_bad_policy_exits_2_in_one_line(capsys):
    assert main(["bench", "sessions", "--trials", "1", "--policy", "bogus"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: policy='bogus'")


def test_sessions_fly_shm_and_a_trial_is_timed_against_a_standalone_command(tmp_path):
    out = tmp_path / "sessions.json"
    assert main(["bench", "sessions", "--trials", "1", "--duration", "0.5", "--vs-command", "1", "--out", str(out)]) == 0
    r = json.loads(out.read_text())
    assert r["link"] == "shm"  # both ends are the bench's own: shared memory unless --link says
    v = r["trial_vs_command"]
    assert v["links"] == {"trial": "shm", "command": "zenoh"}  # a standalone `hil run` shows Zenoh
    assert v["ratio"] == v["median_wall_s"]["trial"] / v["median_wall_s"]["command"] > 0
