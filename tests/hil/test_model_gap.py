"""hil experiment model-gap: writes CSV, PNG and a summary with the divergence over time."""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest

from hil.cli import main


def test_model_gap_writes_csv_png_and_summary(tmp_path, capsys):
    out = tmp_path / "gap"
    assert main(["experiment", "model-gap", "--out", str(out), "--seconds", "3"]) == 0
    frame = pd.read_csv(out / "model_gap.csv")
    assert set(frame["profile"]) == {"manoeuvre", "random"}
    assert len(frame) == 2 * (150 + 1)
    for col in ("t_s", "u_ax", "sim_px", "model_dphi", "pos_gap_m", "swing_gap_deg", "onestep_pos_err_m"):
        assert col in frame.columns
    start = frame[frame["t_s"] == 0.0]
    assert np.all(start["pos_gap_m"] == 0.0) and np.all(start["swing_gap_deg"] == 0.0)
    summary = json.loads((out / "summary.json").read_text())
    # the summary is the CSV's: maxima over the ticks, and the value at each reported time
    for profile, s in summary["profiles"].items():
        rows = frame[frame["profile"] == profile]
        assert s["position_gap_m"]["max"] == pytest.approx(rows["pos_gap_m"].max())
        assert s["swing_gap_deg"]["max"] == pytest.approx(rows["swing_gap_deg"].max())
        assert s["max_swing_sim_deg"] == pytest.approx(rows["swing_sim_deg"].max())
        assert s["one_step_position_error_m"]["median"] == pytest.approx(rows["onestep_pos_err_m"].median())
        for t in (1.0, 2.0):
            at = rows.loc[np.isclose(rows["t_s"], t)]
            assert s["position_gap_m"][f"{t:g}s"] == pytest.approx(at["pos_gap_m"].iloc[0])
        assert "5s" not in s["position_gap_m"]  # past the end of a 3 s run: not reported
    manoeuvre = summary["profiles"]["manoeuvre"]
    # the model and the world really differ, but not wildly, over a 3 m transfer
    assert 1e-4 < manoeuvre["position_gap_m"]["max"] < 0.05
    assert 0.05 < manoeuvre["swing_gap_deg"]["max"] < 5.0
    # one step from the true state is far closer than the open-loop drift
    assert manoeuvre["one_step_position_error_m"]["max"] < manoeuvre["position_gap_m"]["max"]
    assert "position gap (m)" in capsys.readouterr().out


def test_model_gap_refuses_a_physics_rate_that_does_not_divide_the_control_period(tmp_path):
    with pytest.raises(SystemExit, match="physics-hz"):
        main(["experiment", "model-gap", "--out", str(tmp_path), "--physics-hz", "240"])
