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
