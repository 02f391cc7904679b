"""``hil experiment policies --quick`` writes its tables and figures, and they say what the
papers and the theory predict; plus the exact 2-D box maximiser the study relies on."""

from __future__ import annotations

import itertools

import numpy as np
import pandas as pd
import pytest
from matplotlib.image import imread

from controller.policies import POLICIES
from hil import cli
from hil.experiments.policy_comparison.quadratics import ASAP_A, BOX, box_maximiser_2d, quadratic_values
from hil.experiments.policy_comparison.studies import TABLE2_POLICIES


@pytest.fixture(scope="module")
def out(tmp_path_factory):
    path = tmp_path_factory.mktemp("policies")
    assert cli.main(["experiment", "policies", "--quick", "--out", str(path)]) == 0
    return path


def test_the_markdown_says_what_the_tables_say(out):
    table = pd.read_csv(out / "table2.csv")
    md = (out / "table2.md").read_text()
    assert md.count("\n") == len(table) + 2  # header, rule, one row per policy
    for _, r in table.iterrows():
        assert f"| {r['policy']} | {r['functions']} | {r['min_dQ']:.4g} | {r['max_dQ']:.4g} |" in md
    timing = pd.read_csv(out / "decision_time.csv")
    wide = (out / "decision_time.md").read_text().splitlines()
    assert wide[0] == "| d | " + " | ".join(POLICIES) + " |" and len(wide) == 2 + timing["d"].nunique()
    summary = pd.read_csv(out / "asap_summary.csv")
    selections = 6  # the four axial ones and the two grids
    assert len(summary) == sum(selections * (2 if a < 0 else 1) for a in ASAP_A)  # concave cells exist only for a < 0
    report = (out / "policies.md").read_text()
    axial = table[table.policy.isin(["manhattan", "axial_sum", "convex_sum"])]
    assert f"gain value on every function (min dQ {axial.min_dQ.min():.3g} > 0)" in report
    assert f"{table.functions.iloc[0]} functions Q = a u1^2" in report
    for name in ("fig3_gain_ratio.png", "fig4_decision_time.png", "asap_maps.png"):
        image = imread(out / name)
        assert image.shape[0] > 300 and image.shape[1] > 500 and image.std() > 0.05, name  # drawn, not blank


def test_table2_axial_policies_are_admissible_and_no_policy_beats_the_optimum(out):
    table = pd.read_csv(out / "table2.csv").set_index("policy")
    assert set(table.index) == set(TABLE2_POLICIES)
    for name in ("manhattan", "axial_sum", "convex_sum"):
        assert table.loc[name, "min_dQ"] > 0
        assert table.loc[name, "share_dQ_le_0"] == 0
    assert table.loc["discrete", "min_dQ"] >= 0  # the grid contains the origin
    long = pd.read_csv(out / "gain_ratio.csv")
    assert (long.gain_ratio <= 1 + 1e-9).all()  # u* really is the box maximiser
    assert ((long.u1.abs() <= BOX) & (long.u2.abs() <= BOX)).all()
    # CAFVI: Manhattan and Axial Sum are optimal on round paraboloids (eccentricity 0)
    round_ = long[(long.eccentricity == 0) & long.policy.isin(["manhattan", "axial_sum"])]
    np.testing.assert_allclose(round_.du, 0, atol=1e-9)
    assert "| policy |" in (out / "table2.md").read_text()


def test_decision_time_covers_all_policies_and_dimensions(out):
    df = pd.read_csv(out / "decision_time.csv")
    assert set(df.policy) == set(POLICIES)
    assert sorted(df.d.unique()) == [1, 2, 3, 4]
    assert (df.median_us > 0).all()
    calls = df.set_index(["policy", "d"]).q_calls_per_decision
    assert calls["convex_sum", 4] == 1 and calls["axial_sum", 4] == 2 and calls["manhattan", 4] == 4
    # the grids grow as 13**d: more decisions' worth of work at d = 4 than at d = 1
    med = df.set_index(["policy", "d"]).median_us
    assert med["discrete", 4] > med["discrete", 1]


def test_asap_maps_grid_never_loses_value_and_summary_has_a_sentence_per_a(out):
    maps = pd.read_csv(out / "asap_maps.csv")
    assert sorted(maps.a.unique()) == sorted(ASAP_A)
    grids = maps[maps.policy.isin(["discrete", "discrete_fine"])]
    assert (grids.dQ >= -1e-9).all()
    assert not maps[maps.a > 0].concave.any()  # a > 0 is never concave
    concave = maps[maps.concave & maps.policy.isin(["convex_sum", "axial_sum", "manhattan"])]
    assert len(concave) > 0 and (concave.dQ > 0).all()
    assert (maps.dM >= 0).all()
    text = (out / "asap_summary.md").read_text()
    for a in ASAP_A:
        assert f"a = {a:+g}:" in text
    report = (out / "policies.md").read_text()
    assert "fig3_gain_ratio.png" in report and "asap_maps.png" in report


def test_box_maximiser_2d_matches_a_fine_search():
    rng = np.random.default_rng(5)
    S = 200
    H = rng.normal(size=(S, 2, 2)) * 3
    H = (H + H.transpose(0, 2, 1)) / 2  # any curvature
    g = rng.normal(size=(S, 2)) * 5
    u = box_maximiser_2d(H, g, -3.0, 3.0)
    grid = np.array(list(itertools.product(np.linspace(-3, 3, 241), repeat=2)))
    values = np.einsum("nj,sjk,nk->sn", grid, H, grid) + g @ grid.T
    best = quadratic_values(H, g, 0.0, u)
    assert np.all(best >= values.max(axis=1) - 1e-9)
    assert np.all(np.abs(u) <= 3.0)


def test_bad_arguments_are_refused(tmp_path, capsys):
    assert cli.main(["experiment", "policies", "--out", str(tmp_path), "--max-d", "0"]) == 2
    assert "--max-d=0" in capsys.readouterr().out
