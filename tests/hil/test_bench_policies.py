"""``hil bench policies`` measures every policy in one run and reports ratios to discrete.
(Structure and consistency only: tests never assert wall-clock speed.)"""

from __future__ import annotations

import json

from controller.policies import POLICIES
from hil import cli
from hil.bench import policies as bench_policies


def test_bench_reports_every_policy_with_ratios_to_discrete():
    results = bench_policies.bench([2, 3], rounds=2, block_s=0.001, seed=0)
    assert sorted(results) == [2, 3]
    for d, rows in results.items():
        assert set(POLICIES) <= set(rows)
        assert rows["discrete"]["ratio_to_discrete"] == 1.0
        for r in rows.values():
            assert r["median_us"] > 0 and r["decisions_timed"] >= 2
            assert abs(r["ratio_to_discrete"] * r["speedup_vs_discrete"] - 1) < 1e-9
    table = bench_policies.format_table(results)
    assert "convex_sum" in table and "d=3 us" in table


def test_cli_prints_the_table_and_writes_json(tmp_path, capsys):
    out = tmp_path / "bench.json"
    assert cli.main(["bench", "policies", "--dims", "3", "--rounds", "2", "--block-s", "0.001", "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "target convex_sum at d=3" in printed and "Re-run: hil bench policies" in printed
    payload = json.loads(out.read_text())
    assert payload["benchmark"] == "policies" and set(payload["results"]) == {"3"}
    assert payload["results"]["3"]["convex_sum"]["median_us"] > 0


def test_cli_refuses_bad_dims(capsys):
    assert cli.main(["bench", "policies", "--dims", "3,x"]) == 2
    assert cli.main(["bench", "policies", "--dims", "9"]) == 2
    assert "--dims" in capsys.readouterr().out
