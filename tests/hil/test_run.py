"""Two-process runs through the real links: the plant and controller processes started by the
launcher, exactly as `hil run` does. Lockstep where the outcome must be exact."""

from __future__ import annotations

import json
import os

import numpy as np
import pandas as pd
import pytest

from hil.config import ConfigError, RunConfig
from hil.lifecycle.pair import launch
from tests.transport.peers import sigint_as_from_a_terminal
from transport.tick_log import read_header

PD = "examples.pd_hover:PDHover"
START = (1.0, -0.5, 0.5, 0, 0, 0, 0, 0, 0, 0)


def cfg(**kw) -> RunConfig:
    base = dict(task="cargo", controller=PD, mode="lockstep", rate_hz=50.0, duration_s=2.0, link="zenoh",
                start_state=START, seed=3, realtime_sched=False)
    base.update(kw)
    return RunConfig(**base)


def pids_gone(run_dir) -> None:
    for name in ("plant", "controller"):
        pid = read_header(run_dir / f"{name}.parquet")["pid"]
        with pytest.raises(ProcessLookupError):
            os.kill(pid, 0)


def sim_columns(df: pd.DataFrame) -> list[str]:
    """Columns that depend on simulated time only (not wall-clock stamps)."""
    return [c for c in df.columns if not c.endswith("_ns")]


@pytest.mark.parametrize("link", ["zenoh", "can", "both"])
def test_lockstep_runs_over_each_link_and_repeats_exactly(tmp_path, link):
    a = launch(cfg(link=link), tmp_path / "a")
    b = launch(cfg(link=link), tmp_path / "b")
    for r in (a, b):
        assert r.ok and not r.controller_died
        assert r.exit_codes == {"plant": 0, "controller": 0}
        pids_gone(r.run_dir)
    pa, pb = (pd.read_parquet(r.run_dir / "plant.parquet") for r in (a, b))
    assert len(pa) == 100
    pd.testing.assert_frame_equal(pa[sim_columns(pa)], pb[sim_columns(pb)])
    ca, cb = (pd.read_parquet(r.run_dir / "controller.parquet") for r in (a, b))
    np.testing.assert_array_equal(ca["u_ax"], cb["u_ax"])
    assert (pa["cmd_state_seq"] == pa["tick"]).all()  # every tick ran on the answer to its own state
    assert a.metrics["lost_messages"] == 0 and a.metrics["failsafe_ticks"] == 0


def test_slow_policy_misses_exactly_the_slow_ticks(tmp_path):
    r = launch(cfg(controller="tests.hil.slow_controller:SlowEveryFifth", overrun="skip", duration_s=1.0), tmp_path)
    ctl = pd.read_parquet(r.run_dir / "controller.parquet")
    assert ctl.loc[~ctl["deadline_met"], "state_seq"].tolist() == [5, 10, 15, 20, 25, 30, 35, 40, 45]
    assert r.metrics["deadline_misses"] == 9
    pids_gone(r.run_dir)


def test_killed_controller_sends_plant_to_failsafe(tmp_path):
    c = cfg(mode="realtime", duration_s=3.0, failsafe_silence_ticks=3)
    r = launch(c, tmp_path, kill_controller_after_s=1.0)
    assert r.controller_died
    plant = pd.read_parquet(r.run_dir / "plant.parquet")  # both logs readable
    ctl = pd.read_parquet(r.run_dir / "controller.parquet")
    assert len(plant) == 150  # the plant ran to the end
    last = int(plant.loc[plant["new_cmds"] > 0, "tick"].max())
    fs = plant.loc[plant["failsafe"], "tick"]
    # failsafe within the configured silence after the last command took effect, and from then on
    assert last < 149 and fs.min() <= last + 3 + 1
    assert plant.loc[plant["tick"] > last + 4, "failsafe"].all()
    assert ctl["state_seq"].max() <= last + 1
    pids_gone(r.run_dir)


def test_injected_drop_shows_in_lost_messages(tmp_path):
    r = launch(cfg(mode="realtime", duration_s=3.0, faults="drop=0.1"), tmp_path)
    m = r.metrics
    # what the logs say was lost must be what each receiver's sequence tracking saw missing
    plant_link = read_header(r.run_dir / "plant.parquet")["link_stats"]
    ctrl_link = read_header(r.run_dir / "controller.parquet")["link_stats"]
    assert ctrl_link["missing"] > 0 and plant_link["missing"] > 0
    assert m["lost_messages"] == ctrl_link["missing"] + plant_link["missing"]
    # and the senders' fault injectors dropped at least that many (state 0's start-up re-sends can be dropped too)
    assert plant_link["fault_dropped"] + ctrl_link["fault_dropped"] >= m["lost_messages"]
    pids_gone(r.run_dir)


def test_ctrl_c_stops_both_processes_and_leaves_a_complete_folder(tmp_path):
    import json
    import signal
    import subprocess
    import sys
    import time

    out = tmp_path / "run"
    proc = subprocess.Popen(
        [sys.executable, "-m", "hil", "run", "--task", "cargo", "--controller", PD, "--mode", "realtime",
         "--duration", "60", "--link", "both", "--out", str(out)],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
        preexec_fn=sigint_as_from_a_terminal,  # as a user's Ctrl-C: a background pytest starts children with SIGINT ignored
    )
    try:
        deadline = time.monotonic() + 60
        while not (out / "progress").exists() and time.monotonic() < deadline:
            time.sleep(0.1)
        assert (out / "progress").exists(), "the run never started ticking"
        proc.send_signal(signal.SIGINT)
        proc.wait(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 130
    info = json.loads((out / "run.json").read_text())
    assert info["stopped_by"] == "interrupted" and "hil report" in info["report"]
    plant = pd.read_parquet(out / "plant.parquet")
    ctl = pd.read_parquet(out / "controller.parquet")
    assert 0 < len(plant) < 3000 and len(ctl) > 0
    assert not (out / "metrics.json").exists()  # left for `hil report`, as run.json says
    pids_gone(out)
    assert subprocess.run([sys.executable, "-m", "hil", "report", str(out)], capture_output=True).returncode == 0
    assert json.loads((out / "metrics.json").read_text())["stopped_by"] == "interrupted"


def test_plugin_receives_its_params_file(tmp_path):
    import json

    from hil.learn import params_for

    path = tmp_path / "p.json"
    path.write_text(json.dumps({"ax": 0.25}))
    c = cfg(controller="tests.hil.slow_controller:ParamHold", params=str(path), duration_s=0.2)
    r = launch(c, tmp_path / "run", params=params_for(c), plots=False)
    ctl = pd.read_parquet(r.run_dir / "controller.parquet")
    assert len(ctl) == 10 and (ctl["u_ax"] == 0.25).all() and (ctl["action"] == "policy").all()


def test_controller_by_file_path_and_a_controller_that_cannot_load(tmp_path):
    from pathlib import Path

    example = Path(__file__).resolve().parents[2] / "examples" / "pd_hover.py"
    r = launch(cfg(controller=f"{example}:PDHover", duration_s=0.2), tmp_path / "ok", plots=False)
    assert r.ok and r.metrics["controller_ticks"] == 10
    with pytest.raises(ConfigError, match="controller='no_such_module:X': cannot import module 'no_such_module'"):
        launch(cfg(controller="no_such_module:X", duration_s=0.2), tmp_path / "bad", plots=False, timeout_s=60)
    assert not (tmp_path / "bad").exists()  # refused before anything started


def test_a_child_that_fails_later_is_named_by_its_own_error_line(tmp_path):
    plugin = tmp_path / "fussy.py"
    plugin.write_text("class Fussy:\n    def reset(self, info):\n        raise RuntimeError('no calibration file')\n"
                      "    def act(self, x, t):\n        return [0.0, 0.0, 0.0]\n")
    r = launch(cfg(controller=f"{plugin}:Fussy", duration_s=0.2), tmp_path / "run", plots=False, timeout_s=60)
    assert r.stopped_by == "controller_failed_to_start" and r.controller_died
    assert r.child_error == ("the controller process exited with code 1 before the run started "
                             "(controller: RuntimeError: no calibration file)")
    assert json.loads((r.run_dir / "run.json").read_text())["child_error"] == r.child_error
