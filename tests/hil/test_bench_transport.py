"""hil bench transport, small: the rows it measures and the options it refuses."""

from __future__ import annotations

import json

import pytest

from hil.cli import main


def test_zenoh_rows_after_an_idle_gap_each_measure_n_round_trips(tmp_path):
    out = tmp_path / "transport.json"
    assert main(["bench", "transport", "--rows", "zenoh", "--n", "20", "--warmup", "2", "--block", "10",
                 "--gap-ms", "2", "--out", str(out)]) == 0
    r = json.loads(out.read_text())
    assert r["gap_ms"] == 2.0
    assert set(r["rows"]) == {"zenoh raw", "zenoh raw+codec", "zenoh link"}
    for row in r["rows"].values():
        assert row["n"] == 20 and 0 < row["min_us"] <= row["p50_us"] <= row["p99_us"] <= row["max_us"]
    # a round trip after a 2 ms sleep cannot be shorter than the sleep is long: the sleep is not timed
    assert r["rows"]["zenoh raw"]["min_us"] < 2000


def test_shm_rows_stand_beside_the_floor(tmp_path):
    out = tmp_path / "transport.json"
    assert main(["bench", "transport", "--rows", "shm", "--n", "30", "--warmup", "5", "--block", "10",
                 "--out", str(out)]) == 0
    rows = json.loads(out.read_text())["rows"]
    assert set(rows) == {"shm floor", "shm raw", "shm link"}
    for name, row in rows.items():
        assert row["n"] == 30 and 0 < row["min_us"] <= row["p50_us"] <= row["max_us"]
        assert row["x_floor_p50"] == row["p50_us"] / rows["shm floor"]["p50_us"]
    assert rows["shm link"]["baseline"] == "shm floor" and rows["shm link"]["link_rejected"] == 0
    import os

    assert not [f for f in os.listdir("/dev/shm") if f.startswith(f"hil-bench-floor-{os.getpid()}")]  # unlinked


@pytest.mark.parametrize("argv", [["--gap-ms", "-1"], ["--gap-ms", "5000"], ["--n", "3"], ["--rows", "bogus"],
                                  ["--rows", "codec", "--gap-ms", "20"]])
def test_bad_options_exit_2_with_one_line(argv, capsys):
    assert main(["bench", "transport", *argv]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("hil bench transport:")
