"""Lockstep applies every fault kind, in each direction, in simulated time: each shows in the
logs with exactly the count its seed implies, and one seed gives one run.

Two real processes over Zenoh and over shared memory (as `hil run --mode lockstep` starts them);
the shm link draws the Zenoh link's fault streams, so the same expectations hold on both, and a
run over one equals the same run over the other. The expected
counts come from replaying the fault stream's own decisions (transport.faults.FaultModel,
seeded like the run), not from the run.
"""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from hil import logs
from hil.config import RunConfig
from hil.lifecycle.pair import launch
from transport.faults import FaultConfig, FaultModel

PD = "examples.pd_hover:PDHover"
START = (1.0, -0.5, 0.5, 0, 0, 0, 0, 0, 0, 0)
TICKS = 100  # 2 s at 50 Hz
PERIOD = 0.02
SEED = 11
PROB = {"drop": 0.2, "duplicate": 0.2, "reorder": 0.2, "corrupt": 0.2}


LINKS = ("zenoh", "shm")


def fly(run_dir, faults: str, link: str = "zenoh"):
    cfg = RunConfig(task="cargo", controller=PD, mode="lockstep", rate_hz=50.0, duration_s=TICKS * PERIOD, link=link,
                    start_state=START, seed=SEED, realtime_sched=False, faults=faults)
    r = launch(cfg, run_dir, plots=False)
    assert r.ok, r
    run = logs.load(run_dir)
    # the plant never waited in vain: it waits exactly for the answers the channel lets through
    assert run.meta["plant_header"]["summary"]["lockstep_timeouts"] == 0
    return r, run


def decisions(kind: str, value, stream: str, n: int):
    model = FaultModel(FaultConfig(seed=SEED, **{kind: value}), stream=stream)
    return [model.decide() for _ in range(n)]


def held(ds) -> list[int]:
    """Indices a reorder holds back: drawn while nothing is held (each is released by the next)."""
    out, holding = [], False
    for i, d in enumerate(ds):
        if holding:
            holding = False
        elif d.reorder:
            out.append(i)
            holding = True
    return out


@pytest.mark.parametrize("link", LINKS)
@pytest.mark.parametrize("kind", sorted(PROB))
def test_each_state_fault_shows_with_the_count_its_seed_implies(tmp_path, kind, link):
    r, run = fly(tmp_path / kind, link=link, faults=f"state.{kind}={PROB[kind]}")
    ds = decisions(kind, PROB[kind], "plant/zenoh", TICKS - 1)  # states 1..99 (state 0 is the start-up handshake)
    ch = run.meta["plant_header"]["summary"]["channel"]["state"]
    ctrl_link = run.meta["controller_header"]["link_stats"]
    acted = set(run.controller["state_seq"])
    if kind == "drop":
        dropped = {i + 1 for i, d in enumerate(ds) if d.drop}
        assert ch["fault_dropped"] == len(dropped) > 0
        assert acted == set(range(TICKS)) - dropped  # the controller never saw exactly those
        assert r.metrics["messages"]["state"]["lost"] == len(dropped)
    elif kind == "corrupt":
        corrupted = {i + 1 for i, d in enumerate(ds) if d.corrupt is not None}
        assert ch["fault_corrupted"] == len(corrupted) > 0
        assert ctrl_link["rejected"] == {"bad_crc": len(corrupted)}  # refused by the controller's own decoder
        assert acted == set(range(TICKS)) - corrupted
        assert r.metrics["messages"]["state"]["rejected"] == {"bad_crc": len(corrupted)}
    elif kind == "duplicate":
        n = sum(d.duplicate for d in ds)
        assert ch["fault_duplicated"] == n > 0
        # and the start-up re-sends of state 0 that reached the controller (how many is the wall clock's)
        resends = run.meta["plant_header"]["summary"]["handshake_resends"]
        assert n <= ctrl_link["duplicates"] <= n + resends and acted == set(range(TICKS))
    else:  # reorder: held back, sent after the next state, so the controller finds it old
        swapped = {i + 1 for i in held(ds) if i + 1 < TICKS - 1}  # the last one held is never followed
        assert ch["fault_reordered"] == len(swapped) > 0
        assert run.meta["controller_header"]["summary"]["old_states_ignored"] == len(swapped)
        assert acted.isdisjoint(swapped) and ctrl_link["reordered"] == len(swapped)
    assert r.metrics["deadline_misses"] == 0 and r.metrics["rejected_by_reason"].keys() <= {"bad_crc"}


@pytest.mark.parametrize("link", LINKS)
@pytest.mark.parametrize("kind", sorted(PROB))
def test_each_command_fault_shows_with_the_count_its_seed_implies(tmp_path, kind, link):
    r, run = fly(tmp_path / kind, link=link, faults=f"cmd.{kind}={PROB[kind]}")
    ds = decisions(kind, PROB[kind], "controller/zenoh", TICKS)  # one per command: answers to states 0..99
    ch = run.meta["plant_header"]["summary"]["channel"]["command"]
    status = run.plant_rx.set_index("state_seq")["status"]
    if kind in ("drop", "corrupt"):
        hit = {i for i, d in enumerate(ds) if (d.drop if kind == "drop" else d.corrupt is not None)}
        assert ch[f"fault_{kind}ped" if kind == "drop" else "fault_corrupted"] == len(hit) > 0
        label = "dropped" if kind == "drop" else "corrupted"
        assert set(run.plant_rx.loc[run.plant_rx["status"] == label, "state_seq"]) == hit
        assert r.metrics["messages"]["command"]["lost" if kind == "drop" else "rejected_total"] == len(hit)
    elif kind == "duplicate":
        dup = {i for i, d in enumerate(ds) if d.duplicate}
        assert ch["fault_duplicated"] == len(dup) > 0
        assert set(run.plant_rx.loc[run.plant_rx["status"] == "duplicate", "state_seq"]) == dup
        assert r.metrics["lost_messages"] == 0
    else:  # reorder: arrives right after the next command, which wins (the start-up answer: only late)
        swapped = {i + 1 for i in held(ds[1:]) if i + 1 < TICKS - 1}  # the last one held is never followed
        assert ch["fault_reordered"] == len(swapped) > 0
        assert all(status[s] == "stale" for s in swapped)  # it arrives after the newer one took effect
        applied = set(run.plant_rx.loc[run.plant_rx["status"] == "applied", "state_seq"])
        # all others took effect, but the late start-up answer (overtaken by answer 1 or 2) and a last one still held
        assert applied.isdisjoint(swapped) and set(range(TICKS)) - applied - swapped <= {0, TICKS - 1}


@pytest.mark.parametrize("link", LINKS)
def test_latency_and_jitter_in_both_directions_add_up_in_simulated_time(tmp_path, link):
    r, run = fly(tmp_path / "lat", link=link, faults="state.latency=7ms,cmd.latency=5ms,cmd.jitter=2ms")
    ds = decisions("latency_s", 0.005, "controller/zenoh", TICKS)
    jit = FaultModel(FaultConfig(seed=SEED, latency_s=0.005, jitter_s=0.002), stream="controller/zenoh")
    delays = [jit.decide().delay_s for _ in range(TICKS)]
    assert len(ds) == TICKS
    rx = run.plant_rx[run.plant_rx["status"] == "applied"].set_index("state_seq")
    # state k (k >= 1) reaches the controller at t_k + 7 ms; its answer at the plant 5 +- 2 ms later,
    # never before the previous one (jitter does not reorder), from the first substep (1 ms) at or after that
    due = []
    last = -np.inf
    for k in range(TICKS):
        t = k * PERIOD + (0.007 if k else 0.0) + delays[k]
        last = max(last, t)
        due.append(last)
    for k, row in rx.iterrows():
        assert row["t_applied_sim_s"] == pytest.approx(np.ceil(due[k] * 1000 - 1e-9) / 1000, abs=1e-9)
    assert r.metrics["sim_latency_us"]["p50"] > 10_000


def test_all_faults_at_once_one_seed_one_run_over_zenoh_or_shm(tmp_path):
    """One seed, one run, whichever link carries the bytes: over shm bit for bit what it is over Zenoh."""
    spec = "drop=0.1,duplicate=0.1,reorder=0.1,corrupt=0.1,latency=3ms,jitter=1ms"
    a, run_a = fly(tmp_path / "a", spec, link="zenoh")
    b, run_b = fly(tmp_path / "b", spec, link="shm")
    assert (run_a.config["link"], run_b.config["link"]) == ("zenoh", "shm")  # config.json: the link flown
    cols = [c for c in run_a.plant.columns if not c.startswith("t_") or c == "t_sim_s"]
    pd.testing.assert_frame_equal(run_a.plant[cols], run_b.plant[cols])
    rx_cols = ["cmd_seq", "state_seq", "t_applied_sim_s", "status", "reason"]
    pd.testing.assert_frame_equal(run_a.plant_rx[rx_cols], run_b.plant_rx[rx_cols])
    ma, mb = a.metrics["messages"], b.metrics["messages"]
    for m in (ma, mb):  # how often state 0 was re-sent before the controller was up is the wall clock's
        del m["state"]["handshake_resends"], m["state"]["duplicates"]
    assert ma == mb
    faults = a.metrics["messages"]
    for direction in ("state", "command"):
        assert set(faults[direction]["faults"]) == {"fault_dropped", "fault_duplicated", "fault_reordered",
                                                    "fault_corrupted", "fault_delayed"}
