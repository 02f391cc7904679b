"""One run per folder, from the command line: a file or a folder holding files is refused
(exit 2, one line), ``--overwrite`` removes only the previous run's files, and ``--repeat``
continues with ``--resume``."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from hil import rundir
from hil.config import ConfigError, RunConfig

PD = "examples.pd_hover:PDHover"
ROOT = Path(__file__).resolve().parents[2]  # where the example controller imports from


def hil(*args: str, cwd) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "hil", *args], cwd=cwd, capture_output=True, text=True, timeout=300)


def run(out, *extra, cwd):
    return hil("run", "--task", "cargo", "--controller", PD, "--mode", "lockstep", "--duration", "0.5",
               "--out", str(out), *extra, cwd=ROOT)


def one_error_line(r) -> str:
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert r.returncode == 2 and len(lines) == 1 and lines[0].startswith("error: "), r.stderr
    return lines[0]


@pytest.mark.parametrize("command", [["run", "--task", "cargo", "--policy", "zero"], ["demo"]])
def test_an_out_that_is_a_file_is_refused(tmp_path, command):
    f = tmp_path / "notes.txt"
    f.write_text("mine")
    line = one_error_line(hil(*command, "--out", str(f), cwd=tmp_path))
    assert "is a file" in line and f.read_text() == "mine"


@pytest.mark.parametrize("command", [["run", "--task", "cargo", "--policy", "zero"], ["demo"],
                                     ["run", "--task", "cargo", "--policy", "zero", "--repeat", "2"]])
def test_a_folder_holding_files_is_refused_without_overwrite(tmp_path, command):
    out = tmp_path / "out"
    out.mkdir()
    (out / "bus.log").write_text("(0.0) vcan0 010#00\n")
    line = one_error_line(hil(*command, "--out", str(out), cwd=tmp_path))
    assert "already holds files (bus.log)" in line and "--overwrite" in line
    assert (out / "bus.log").exists()


def test_overwrite_removes_the_previous_run_and_leaves_the_rest(tmp_path):
    out = tmp_path / "out"
    assert run(out, "--link", "both", cwd=tmp_path).returncode == 0
    assert (out / "bus.log").exists()
    (out / "notes.txt").write_text("mine")
    r = run(out, "--link", "zenoh", "--overwrite", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    assert "left in" in r.stdout and "notes.txt" in r.stdout
    assert not (out / "bus.log").exists() and not (out / "vbus.json").exists()  # the CAN run's capture is gone
    assert (out / "notes.txt").read_text() == "mine"
    assert json.loads((out / "config.json").read_text())["link"] == "zenoh"
    assert "bus" not in json.loads((out / "metrics.json").read_text()) or \
        not json.loads((out / "metrics.json").read_text())["bus"]


def test_repeat_resume_keeps_the_finished_runs(tmp_path):
    out = tmp_path / "series"
    assert run(out, "--repeat", "3", cwd=tmp_path).returncode == 0
    kept = {i: (out / f"run-{i:03d}" / "plant.parquet").stat().st_mtime_ns for i in (0, 1)}
    (out / "run-002" / "run.json").unlink()  # as if the series was stopped while run 2 flew
    (out / "run-002" / "stale.png").write_text("")
    r = run(out, "--repeat", "3", "--resume", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    assert r.stdout.count("kept (finished before; --resume)") == 2
    assert {i: (out / f"run-{i:03d}" / "plant.parquet").stat().st_mtime_ns for i in (0, 1)} == kept
    assert (out / "run-002" / "run.json").exists() and not (out / "run-002" / "stale.png").exists()
    assert json.loads((out / "run-002" / "config.json").read_text())["seed"] == 2


def test_resume_of_another_configuration_is_refused(tmp_path):
    out = tmp_path / "series"
    assert run(out, "--repeat", "2", cwd=tmp_path).returncode == 0
    line = one_error_line(run(out, "--repeat", "2", "--resume", "--rate", "25", cwd=tmp_path))
    assert "rate_hz=50.0" in line and "rate_hz=25.0" in line


def test_resume_needs_a_series(tmp_path):
    assert "--resume" in one_error_line(run(tmp_path / "x", "--resume", cwd=tmp_path))


def test_claim_in_the_api(tmp_path):
    out = tmp_path / "out"
    assert rundir.claim(out) == []  # a new folder
    out.mkdir()
    for name in ("plant.parquet", "controller.log", "trajectory.png", "mine.csv"):
        (out / name).write_text("")
    (out / "config.json").write_text(json.dumps(RunConfig(bus_capture="wire.asc").to_dict()))
    (out / "wire.asc").write_text("")
    with pytest.raises(ConfigError, match="already holds files"):
        rundir.claim(out)
    assert [p.name for p in rundir.claim(out, overwrite=True)] == ["mine.csv"]
    with pytest.raises(ConfigError, match="expected one of them"):
        rundir.claim_series(out, 2, RunConfig().to_dict(), overwrite=True, resume=True)
