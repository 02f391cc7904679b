"""hil bench plants: runs each world both ways at both rates and reports counts, not speed."""

from __future__ import annotations

import json

import pytest

from hil.cli import main


def test_bench_plants_reports_every_case(tmp_path, capsys):
    out = tmp_path / "bench.json"
    code = main(["bench", "plants", "--seconds", "0.05", "--repeat", "1", "--worlds", "cargo", "rendezvous", "--json", str(out)])
    assert code == 0
    results = json.loads(out.read_text())
    assert set(results["baseline"]) == {"240", "1000"} and all(v > 0 for v in results["baseline"].values())
    for task in ("cargo", "rendezvous"):
        for hz, substeps in (("240", 5), ("1000", 20)):
            case = results["worlds"][task][hz]
            assert case["substeps_per_period"] == substeps
            for mode in ("per-step", "per-period"):
                assert case[mode]["steps_per_s"] > 0
                assert case[mode]["real_time_factor"] == case[mode]["steps_per_s"] / float(hz)
    printed = capsys.readouterr().out
    assert "target cargo" in printed and "re-run: hil bench plants" in printed


@pytest.mark.parametrize("args, named", [(["--worlds", "nope"], "--worlds: task='nope': not a registered task"),
                                         (["--seconds", "0"], "--seconds=0.0: expected a duration > 0"),
                                         (["--repeat", "0"], "--repeat=0: expected >= 1")])
def test_a_bad_option_exits_2_with_one_line_before_anything_is_measured(args, named, capsys):
    assert main(["bench", "plants", *args]) == 2
    got = capsys.readouterr()
    lines = got.err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"error: {named}") and not got.out
