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


def _table3_row(policy, completed, trials, t, max_swing, compute):
    return {"plant": "model", "policy": policy, "trials": trials, "completed": completed,
            "completed_pct": 100.0 * completed / trials, "time_to_goal_s_mean": t, "time_to_goal_s_std": 0.5,
            "final_distance_cm_mean": 0.99, "final_distance_cm_std": 0.01, "final_swing_deg_mean": 0.02,
            "final_swing_deg_std": 0.01, "max_swing_deg_mean": max_swing, "max_swing_deg_std": 1.0,
            "compute_s_mean": compute * 1.5, "compute_s_std": 0.01, "compute_cpu_s_mean": compute, "compute_cpu_s_std": 0.01}


def test_the_page_computes_its_findings_from_the_outputs(tmp_path):
    """A page from output folders as the experiments write them: its sentences carry their numbers."""
    import json

    from hil.experiments.cafvi_paper import RENDEZVOUS, TABLE3
    from hil.experiments.results import write_page

    cargo, rdv = tmp_path / "cargo", tmp_path / "rdv"
    cargo.mkdir()
    rdv.mkdir()
    table3 = [_table3_row("manhattan", 9, 10, 7.5, 14.2, 0.12), _table3_row("convex-sum", 10, 10, 13.0, 7.1, 0.05)]
    learning = [_row("manhattan", [-97.0, -1.0, -270.0, -1.1], seed=s) | {"completed_pct": pct, "all_negative": True}
                for s, pct in ((0, 90.0), (1, 40.0))]
    (cargo / "cargo.json").write_text(json.dumps({
        "settings": {"plants": ["model"], "states": 5000, "window": 150, "command": "hil experiment cargo --out X"},
        "machine": "a machine", "timings_s": {"learning_s": 3.0, "model_s": 2.0}, "table3": table3, "learning": learning,
        "decision_ms": {}, "checks": [], "plots": [], "failures": [], "paper": TABLE3, "table3_shared_theta": []}))
    for name in ("table3.md", "learning.md"):
        (cargo / name).write_text(f"({name})\n")
    (rdv / "rendezvous.json").write_text(json.dumps({
        "settings": {"plants": ["model"]}, "machine": "a machine", "timings_s": {"model_s": 1.0},
        "table": [_table3_row("convex-sum", 1, 1, 16.1, 1.45, 0.2)], "learning": [], "plots": [], "paper": RENDEZVOUS}))
    (rdv / "table.md").write_text("(table.md)\n")
    text = write_page(tmp_path / "page.md", cargo_dir=cargo, rendezvous_dir=rdv).read_text()
    assert "Cargo, Convex Sum completed: model 100% of 10 trials (paper: 100% on its model); on the model 13.00 s" in text
    assert "Model, Manhattan: completed 90% vs 100% (**fewer**); time to goal 7.50 s vs 8.66 s (0.87x, within one paper σ)" in text
    assert "compute 0.050 s vs 0.14 s (2.8x faster)" in text  # the CPU time where it was measured
    assert "Manhattan 40-90% over 2 seed(s) (worst: seed 1)" in text
    assert "Ordering of maximum swing on the model: Convex Sum < Manhattan" in text
    assert "- model, Convex Sum: solved every trajectory, trajectory 16.10 s" in text and "(agrees)" in text
