"""hil experiment hardware --quick: Table IV through the harness, short enough for CI."""

from __future__ import annotations

import csv
import re

import pytest

from hil.cli import main


def test_quick_table_iv_stage_flies_both_setups_and_writes_the_table(tmp_path, capsys):
    assert main(["experiment", "hardware", "--quick", "--out", str(tmp_path)]) == 0
    printed = capsys.readouterr().out
    rows = list(csv.DictReader(open(tmp_path / "hardware.csv")))
    assert [(r["policy"], r["setup"]) for r in rows] == [("convex-sum", "hardware"), ("convex-sum", "simulation")]
    hw, sim = rows
    for r in rows:
        assert float(r["energy_mean_j"]) > 0 and float(r["max_swing_deg"]) > 0 and r["lost_messages"] == "0"
    # the hardware flight saw the sensor and the actuator, the simulation flight neither
    from hil import logs

    hw_run, sim_run = logs.load(hw["run_dir"]), logs.load(sim["run_dir"])
    assert "xm_px" in hw_run.plant and "ur_ax" in hw_run.plant and "xm_px" not in sim_run.plant
    assert hw_run.plant["x_px"].iloc[0] == sim_run.plant["x_px"].iloc[0]  # the same start state
    md = (tmp_path / "hardware.md").read_text()
    assert "| convex-sum | hardware | 1 |" in md and "12.36 | 0.0031 |" in md  # beside the paper's Table IV
    for r, run in ((hw, hw_run), (sim, sim_run)):  # one flight per setup: the table's cells are that flight's numbers
        done = int(r["completed"] == "True")
        assert (f"| convex-sum | {r['setup']} | 1 | {done} / 1 | {float(r['max_swing_deg']):.4g} | "
                f"{float(r['energy_mean_j']):.4g} |") in md
        assert float(r["energy_max_j"]) >= float(r["energy_mean_j"])  # the load's energy over the flight
        # the table's misses are the ticks this flight's controller logged as late
        assert int(r["deadline_misses"]) == int((~run.controller["deadline_met"]).sum())
        # the terminal's line of the flight: the energy with an SI prefix (a few mJ), never "0.0000 J"
        line = next(x for x in printed.splitlines() if x.startswith(f"convex-sum {r['setup']}"))
        energy = re.search(r"energy ([0-9.e+-]+) (µJ|mJ|J)$", line)
        assert energy, line
        scale = {"µJ": 1e-6, "mJ": 1e-3, "J": 1.0}[energy[2]]
        assert float(energy[1]) * scale == pytest.approx(float(r["energy_mean_j"]), rel=5e-3)


def test_bad_options_are_refused(tmp_path, capsys):
    assert main(["experiment", "hardware", "--policies", "nope", "--out", str(tmp_path)]) == 2
    assert "--policies='nope': 'nope' is not one of discrete, hoot, manhattan, axial-sum, convex-sum" in capsys.readouterr().out
    assert main(["experiment", "hardware", "--sensor", "preset=bogus", "--out", str(tmp_path)]) == 2


def test_the_results_page_takes_the_table_iv_stage_under_its_own_heading(tmp_path):
    from hil.experiments.results import hardware_section

    assert main(["experiment", "hardware", "--quick", "--no-simulation", "--out", str(tmp_path)]) == 0
    lines = hardware_section(tmp_path)
    assert lines[0] == "## Hardware experiment (CAFVI Table IV) through the harness"
    assert any(ln.startswith("| convex-sum | hardware | 1 |") for ln in lines)
    with pytest.raises(ValueError, match="no hardware.md"):
        hardware_section(tmp_path / "runs")


def test_the_flights_can_fly_their_controller_on_a_node(tmp_path):
    """--controller-at: every flight's controller on a controller node (here on this host)."""
    import json
    from pathlib import Path

    from hil.lifecycle.session import new_key
    from tests.hil.nodes import NodeProc

    key = new_key(tmp_path / "k")
    node = NodeProc("controller", "tcp/127.0.0.1:0", key, tmp_path / "home")
    at = node.at
    try:
        assert main(["experiment", "hardware", "--quick", "--no-simulation", "--out", str(tmp_path / "out"),
                     "--controller-at", at, "--key", str(key)]) == 0
    finally:
        log = node.stop()
    rows = list(csv.DictReader((tmp_path / "out" / "hardware.csv").open()))
    assert len(rows) == 1 and "paired with the launcher" in log
    assert json.loads((Path(rows[0]["run_dir"]) / "config.json").read_text())["controller_at"] == at
