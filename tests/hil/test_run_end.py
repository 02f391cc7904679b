"""Every way a run ends leaves a complete folder, no process, and a line that names what
happened: SIGTERM and SIGHUP as Ctrl-C is, a launcher killed -9, a child killed by a signal.
Real `hil run` commands and real child processes throughout."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import pandas as pd
import pytest

from hil.config import RunConfig
from hil.lifecycle.pair import launch
from tests.transport.peers import sigint_as_from_a_terminal, wait_for

PD = "examples.pd_hover:PDHover"
START = (1.0, -0.5, 0.5, 0, 0, 0, 0, 0, 0, 0)


def run_cmd(out: Path, *extra: str, duration: str = "60", link: str = "zenoh") -> list[str]:
    return [sys.executable, "-m", "hil", "run", "--task", "cargo", "--controller", PD, "--mode", "realtime",
            "--rate", "50", "--duration", duration, "--link", link, "--out", str(out), *extra]


def children_of_run(launcher: int) -> list[int]:
    """The pids of the nodes the launcher ``launcher`` started (by their parent and command line)."""
    pids = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            cmd = (entry / "cmdline").read_bytes().split(b"\0")
            ppid = int((entry / "stat").read_text().rsplit(") ", 1)[1].split()[1])
        except (OSError, ValueError, IndexError):
            continue
        if b"hil.lifecycle.node" in cmd and ppid == launcher:
            pids.append(int(entry.name))
    return pids


def ticks(out: Path) -> int:
    try:
        return int((out / "progress").read_text().split()[0])
    except (OSError, ValueError, IndexError):
        return 0


def alive(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().split(") ", 1)[1][0] != "Z"  # a zombie has ended
    except OSError:
        return False


@pytest.fixture
def started():
    """Start a `hil run` and wait until its plant ticks; stops whatever is left at the end."""
    procs = []

    def start(out: Path, *extra: str, **kw) -> subprocess.Popen:
        proc = subprocess.Popen(run_cmd(out, *extra, **kw), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                                preexec_fn=sigint_as_from_a_terminal)
        assert wait_for(lambda: (out / "progress").exists() or proc.poll() is not None, timeout_s=90), "never ticked"
        procs.append((proc, children_of_run(proc.pid)))
        assert proc.poll() is None, proc.communicate()
        proc.kids = procs[-1][1]
        return proc

    yield start
    for proc, kids in procs:
        for pid in kids:
            if alive(pid):
                os.kill(pid, signal.SIGKILL)
        if proc.poll() is None:
            proc.kill()
            proc.wait()


@pytest.mark.parametrize("sig, code, ending", [(signal.SIGTERM, 143, "terminated"), (signal.SIGHUP, 129, "hangup"),
                                               (signal.SIGINT, 130, "interrupted")])
def test_a_signal_stops_both_processes_and_completes_the_folder(tmp_path, started, sig, code, ending):
    out = tmp_path / "run"
    proc = started(out)
    kids = proc.kids
    assert len(kids) == 2
    proc.send_signal(sig)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == code, err
    assert not any(alive(pid) for pid in kids)
    info = json.loads((out / "run.json").read_text())
    assert info["stopped_by"] == ending and "hil report" in info["report"]
    for name in ("plant.parquet", "plant_rx.parquet", "controller.parquet"):
        assert len(pd.read_parquet(out / name)) > 0  # closed by its own process, not recovered
    assert not list(out.glob("*.arrows"))


def test_timeout_5_leaves_a_complete_folder(tmp_path):
    out = tmp_path / "run"
    proc = subprocess.Popen(["timeout", "5", *run_cmd(out)], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        assert wait_for(lambda: (out / "progress").exists() or proc.poll() is not None, timeout_s=90)
        launcher = next(p for p in _children(proc.pid))
        kids = children_of_run(launcher)
        proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 124  # timeout's own code once it had to send SIGTERM
    assert len(kids) == 2 and not any(alive(p) for p in kids)
    assert json.loads((out / "run.json").read_text())["stopped_by"] == "terminated"


def _children(parent: int) -> list[int]:
    out = []
    for entry in Path("/proc").iterdir():
        try:
            if entry.name.isdigit() and int((entry / "stat").read_text().rsplit(") ", 1)[1].split()[1]) == parent:
                out.append(int(entry.name))
        except (OSError, ValueError, IndexError):
            continue
    return out


def test_a_launcher_killed_9_takes_its_children_with_it(tmp_path, started):
    out = tmp_path / "run"
    proc = started(out)
    kids = proc.kids
    assert len(kids) == 2
    proc.kill()
    proc.wait()
    assert wait_for(lambda: not any(alive(pid) for pid in kids), timeout_s=30), "a child ran on without its launcher"
    # each flushed and closed its log on the way out
    assert len(pd.read_parquet(out / "plant.parquet")) > 0 and len(pd.read_parquet(out / "controller.parquet")) > 0


@pytest.mark.parametrize("victim", ["controller", "plant"])
def test_a_child_killed_by_a_signal_is_named(tmp_path, started, victim):
    out = tmp_path / "run"
    proc = started(out, duration="8")
    wait_for(lambda: ticks(out) >= 30, timeout_s=30)
    pid = next(p for p in proc.kids if victim.encode() in Path(f"/proc/{p}/cmdline").read_bytes())
    os.kill(pid, signal.SIGKILL)
    stdout, stderr = proc.communicate(timeout=120)
    info = json.loads((out / "run.json").read_text())
    died = info["died"][victim]
    assert died["signal"] == "SIGKILL" and died["exit"] == -9 and died["tick"] > 0
    line = f"the {victim} process was killed by SIGKILL at tick {died['tick']}"
    assert line in stderr and line in info["child_error"]
    if victim == "plant":
        assert info["stopped_by"] == "plant_died" and proc.returncode == 1
        assert not any(alive(p) for p in proc.kids)
    else:  # the plant flies on in failsafe to the run's end
        assert info["stopped_by"] == "duration" and info["controller_died"] and proc.returncode == 0
        plant = pd.read_parquet(out / "plant.parquet")
        assert len(plant) == 400 and plant["failsafe"].iloc[-1]


def test_the_killed_controller_is_named_at_the_last_state_it_answered(tmp_path):
    c = RunConfig(task="cargo", controller=PD, mode="realtime", rate_hz=50.0, duration_s=3.0, link="zenoh",
                  start_state=START, seed=3, realtime_sched=False)
    r = launch(c, tmp_path, kill_controller_after_s=1.0)
    rx = pd.read_parquet(tmp_path / "plant_rx.parquet")
    info = json.loads((tmp_path / "run.json").read_text())
    assert info["died"]["controller"]["tick"] == int(rx["state_seq"].max())
    assert r.child_error.startswith("the controller process was killed by SIGKILL at tick ")
    assert r.ok and r.stopped_by == "duration"  # the run itself went on to its end


def test_ending_and_task_outcome_are_different_words(tmp_path):
    """The terminal says how the run ended and, apart from it, whether the task was completed."""
    out = tmp_path / "run"
    r = subprocess.run([sys.executable, "-m", "hil", "run", "--task", "cargo", "--controller", PD, "--mode", "lockstep",
                        "--duration", "1", "--out", str(out)], capture_output=True, text=True, timeout=180)
    assert r.returncode == 0, r.stderr
    assert "ended: ran its full duration" in r.stdout
    assert "task: not completed" in r.stdout and "stopped by" not in r.stdout
    assert "ended: ran its full duration" in (out / "report.md").read_text()
