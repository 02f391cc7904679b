"""``hil bench decide``: the cargo controllers against the bare policies and the reference's
choices. (Structure and the same-bits check only: tests never assert wall-clock speed.)"""

from __future__ import annotations

import json
import re

import pytest

from hil import cli
from hil.bench import decisions as B


@pytest.fixture(autouse=True)
def own_cache(tmp_path, monkeypatch):
    monkeypatch.setenv("HIL_CACHE", str(tmp_path / "hil-cache"))  # empty: the bench's fixed θ, nothing learned


def test_quick_bench_chooses_the_references_bits_and_writes_its_fields(tmp_path, capsys):
    try:
        B.load_reference(B.REFERENCE_REVISION)
    except ValueError as exc:  # not a git checkout with that history
        pytest.skip(str(exc))
    out = tmp_path / "decide.json"
    assert cli.main(["bench", "decide", "--quick", "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    same = re.search(r"^same bits: (\d+) of (\d+)", printed, re.M)
    assert same and same.group(1) == same.group(2) and int(same.group(1)) > 0
    assert "load average" in printed and "Re-run: hil bench decide" in printed
    payload = json.loads(out.read_text())
    assert payload["benchmark"] == "decide" and payload["machine"]["load_average_before"]
    results = payload["results"]
    assert results["reference"] == B.REFERENCE_REVISION
    total = results["same_bits_total"]
    assert total["same"] == total["of"] == int(same.group(1))
    assert total["of"] == len(B.POLICIES) * (results["steps"] + results["states"])
    for policy in B.POLICIES:
        row = results["timing"][policy]
        for entry in ("bare", "act", "reference_bare", "reference_act"):
            assert 0 < row[entry]["p50_us"] <= row[entry]["p99_us"]
            assert row[entry]["decisions"] == results["rounds"] * results["block"]
        assert row["act_over_bare"] == pytest.approx(row["act"]["p50_us"] / row["bare"]["p50_us"])
        checks = results["same_bits"][policy]
        assert checks["trajectory"]["same"] == checks["trajectory"]["of"] == results["steps"]
        assert checks["random_states"]["first_difference"] is None
        assert results["theta"][policy]["theta"] == list(B.FIXED_THETA[policy])
        assert "FIXED_THETA" in results["theta"][policy]["source"]
    target = results["target"]
    assert target["ratio"] == B.TARGET_RATIO and set(target) == {"ratio", "convex_sum_act_over_bare", "met"}
    assert payload["report"][-len(B.POLICIES) - 1].startswith("target convex-sum act")


def test_a_reference_that_does_not_exist_is_named(capsys):
    assert cli.main(["bench", "decide", "--quick", "--reference", "no-such-revision"]) == 2
    assert "--reference='no-such-revision'" in capsys.readouterr().out


def test_a_difference_from_the_reference_is_counted_and_shown():
    import numpy as np

    X = np.zeros((4, 10))
    act = lambda x, t_s: np.array([1.0, 0.0, 0.0])  # noqa: E731
    ref = lambda x, t_s: np.array([1.0, -0.0, 0.0])  # noqa: E731 (equal values, other bits)
    check = B.same_bits(act, ref, X)
    assert check["same"] == 0 and check["of"] == 4 and check["first_difference"]["index"] == 0


def test_the_reference_modules_leave_no_file_behind(tmp_path, monkeypatch):
    import tempfile

    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path / "tmp"))
    (tmp_path / "tmp").mkdir()
    try:
        ref = B.load_reference(B.REFERENCE_REVISION)
    except ValueError as exc:  # not a git checkout with that history
        pytest.skip(str(exc))
    assert ref.task.name == "cargo" and list((tmp_path / "tmp").iterdir()) == []
