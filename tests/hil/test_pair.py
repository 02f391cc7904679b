"""Persistent sessions (hil.lifecycle.pair): one plant process and one controller process fly many runs,
each leaving the run folder a new pair of processes would, bit for bit in lockstep."""

from __future__ import annotations

import json

import pandas as pd
import pytest

from hil import logs
from hil.config import ConfigError, RunConfig
from hil.lifecycle.pair import launch
from hil.lifecycle.pair import ProcessPair
from tests.hil.runfolder import sim

PD = "examples.pd_hover:PDHover"
START = (1.0, -0.5, 0.5, 0, 0, 0, 0, 0, 0, 0)
FAULTS = "drop=0.1,duplicate=0.1,reorder=0.1,corrupt=0.1,latency=3ms,jitter=1ms"


def cfg(**kw) -> RunConfig:
    base = dict(task="cargo", controller=PD, mode="lockstep", rate_hz=50.0, duration_s=2.0, link="zenoh",
                start_state=START, seed=3, realtime_sched=False, faults=FAULTS)
    base.update(kw)
    return RunConfig(**base)


@pytest.fixture(scope="module")
def pair(tmp_path_factory):
    with ProcessPair(tmp_path_factory.mktemp("pair-logs")) as p:
        yield p


def test_runs_through_a_pair_match_a_new_pair_of_processes_bit_for_bit(pair, tmp_path):
    fresh = logs.load(launch(cfg(), tmp_path / "fresh", plots=False).run_dir)
    first = pair.pids()
    a = pair.run(cfg(), tmp_path / "a", plots=False)
    other = pair.run(cfg(seed=4, link="both"), tmp_path / "other", plots=False)  # a different run in between
    b = pair.run(cfg(), tmp_path / "b", plots=False)
    assert pair.pids() == first  # the same two processes flew all three
    assert (a.stopped_by, b.stopped_by, other.stopped_by) == ("duration",) * 3
    want = sim(fresh)
    for r in (a, b):
        got = sim(logs.load(r.run_dir))
        for name in want:
            pd.testing.assert_frame_equal(got[name], want[name], check_exact=True)
        assert json.loads((r.run_dir / "run.json").read_text())["exit"] == {"plant": 0, "controller": 0}
        assert "zenoh link plant" in (r.run_dir / "plant.log").read_text()  # each run's own process output
        assert "zenoh link controller" in (r.run_dir / "controller.log").read_text()
    assert sim(logs.load(other.run_dir))["plant"]["x_px"].iloc[-1] != want["plant"]["x_px"].iloc[-1]
    ma, mb = a.metrics["messages"], b.metrics["messages"]
    for m in (ma, mb):  # how often state 0 was re-sent before the controller was up is the wall clock's
        del m["state"]["handshake_resends"], m["state"]["duplicates"]
    assert ma == mb


def test_a_controller_process_that_dies_is_replaced_for_the_next_run(pair, tmp_path):
    starts = pair.starts["controller"]
    dead = pair.run(cfg(controller="tests.hil.slow_controller:DiesAtTick20", faults="", failsafe_silence_ticks=3),
                    tmp_path / "dead", plots=False)
    assert dead.controller_died and dead.exit_codes["controller"] == 3
    plant = pd.read_parquet(dead.run_dir / "plant.parquet")
    assert len(plant) == 100 and plant["failsafe"].iloc[-1]  # the plant flew to the end, in failsafe
    ok = pair.run(cfg(), tmp_path / "ok", plots=False)
    assert ok.ok and not ok.controller_died
    assert pair.starts["controller"] == starts + 1


def test_a_run_that_cannot_start_is_reported_and_the_pair_flies_on(pair, tmp_path):
    with pytest.raises(ConfigError):
        pair.run(cfg(faults="bogus=1"), tmp_path / "refused")
    assert not (tmp_path / "refused" / "ports.json").exists()
    bad = pair.run(cfg(controller="tests.hil.slow_controller:FailsInReset"), tmp_path / "bad", plots=False)
    assert bad.stopped_by == "controller_failed_to_start" and "no calibration file" in (bad.child_error or "")
    ok = pair.run(cfg(), tmp_path / "ok", plots=False)
    assert ok.ok


@pytest.mark.parametrize("task", ["cargo", "ground", "rendezvous", "quadruped"])
def test_a_world_kept_from_run_to_run_flies_as_a_new_one(pair, tmp_path, task):
    # the plant process keeps its last world for a run that builds the same one: after runs of
    # another start and of another task, a run's logs are still a new world's, bit for bit
    wiggle = dict(task=task, controller="tests.hil.slow_controller:Wiggle", start_state=None, faults="",
                  duration_s=2.0, rate_hz=10.0 if task == "quadruped" else 50.0,
                  physics_hz=500.0 if task == "quadruped" else 1000.0)
    fresh = logs.load(launch(cfg(**wiggle, seed=5), tmp_path / "fresh", plots=False).run_dir)
    other = dict(wiggle, task="ground" if task == "cargo" else "cargo", rate_hz=50.0, physics_hz=1000.0)
    pair.run(cfg(**other), tmp_path / "other-task", plots=False)  # another world, closed when the next is built
    pair.run(cfg(**wiggle, seed=6), tmp_path / "same-task", plots=False)  # the world the next run keeps
    kept = pair.run(cfg(**wiggle, seed=5), tmp_path / "kept", plots=False)
    assert kept.ok
    want, got = sim(fresh), sim(logs.load(kept.run_dir))
    assert want["plant"]["x_" + fresh.obs_names[0]].nunique() > 10  # the bodies moved
    for name in want:
        pd.testing.assert_frame_equal(got[name], want[name], check_exact=True)
