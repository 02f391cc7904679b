"""Pieces of the results page that compute findings from the outputs."""

from __future__ import annotations

from hil.experiments.results import same_theta_groups


def _row(policy, theta, flown=True, seed=0):
    return {"policy": policy, "seed": seed, "flown_in_table3": flown,
            **{f"theta_{i}": t for i, t in enumerate(theta)}}


def test_policies_whose_flown_theta_agree_are_grouped_and_others_are_not():
    learning = [
        _row("discrete", [-96.36, -0.4417, -310.9, -1.351]),
        _row("manhattan", [-96.36, -0.4418, -310.9, -1.352]),
        _row("manhattan", [-97.9, -0.6459, -274.4, -1.564], flown=False, seed=1),
        _row("convex-sum", [-98.93, -1.86, -335.9, -2.548]),
        _row("axial-sum", [-96.36, -0.4417, -310.9, -1.40]),  # one component 3.6% off: not the same
    ]
    assert same_theta_groups(learning) == [["discrete", "manhattan"]]


def test_no_group_without_two_matching_policies_or_with_missing_theta():
    assert same_theta_groups([_row("discrete", [-1.0, -2.0])]) == []
    assert same_theta_groups([_row("discrete", [float("nan"), -2.0]), _row("hoot", [float("nan"), -2.0])]) == []
