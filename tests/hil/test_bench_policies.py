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


def test_a_policy_slower_than_discrete_reads_as_a_fraction_not_zero():
    # HOOT at d = 3 is about 2x slower than discrete: "0 x faster" read as no speed at all
    def row(median_us, base_us=200.0):
        return {"median_us": median_us, "p90_us": median_us, "decisions_timed": 2,
                "ratio_to_discrete": median_us / base_us, "speedup_vs_discrete": base_us / median_us}

    results = {3: {"hoot": row(480.0), "discrete": row(200.0), "convex_sum": row(0.0123)},
               5: {"hoot": row(5e6, 5e4), "discrete": row(5e4, 5e4), "convex_sum": row(15.0, 5e4)}}
    table = bench_policies.format_table(results)
    hoot = next(line for line in table.splitlines() if line.startswith("hoot")).split()
    assert hoot[1:] == ["480", "2.40", "0.417", "5000000", "100", "0.0100", "10417"]
    convex = next(line for line in table.splitlines() if line.startswith("convex_sum")).split()
    assert convex[1:4] == ["0.0123", "6.15e-05", "16260"] and convex[5:7] == ["3.00e-04", "3333"]
    assert all(cell != "0" for line in table.splitlines()[2:] for cell in line.split()[1:])
