"""The plant and controller loops, joined in one process by the in-process link (hil.runtime).

The world here is an exact 1-D double integrator (numpy, no physics engine), so every
effect of the loop (when a command takes effect, the zero-order hold, the failsafe,
lockstep latency in simulated time) can be checked exactly. Two-process runs over the
real links are tested in tests/hil.
"""

from __future__ import annotations

import time

import numpy as np
import pandas as pd
import pytest

from controller.process import ControllerLoopConfig
from hil.runtime import fly_in_process
from plant.process import PlantLoopConfig
from plant.world import World
from transport.faults import ChannelFaults, FaultConfig


class DoubleIntegrator(World):
    """x = [p, v]; u = [a]; exact per-substep integration (a held constant)."""

    obs_names = ("p", "v")
    obs_units = ("m", "m/s")
    cmd_names = ("a",)
    cmd_units = ("m/s^2",)
    cmd_lo = np.array([-1.0])
    cmd_hi = np.array([1.0])

    def __init__(self, physics_hz: float = 100.0) -> None:
        super().__init__(physics_hz=physics_hz)
        self.x = np.zeros(2)
        self.u = np.zeros(1)
        self.applied: list[float] = []  # the input of every substep

    def _sample_start(self, rng):
        return np.zeros(2)

    def _write(self, x):
        self.x = x.copy()

    def _read(self):
        return self.x.copy()

    def _apply(self, u):
        self.u = u.copy()

    def _advance(self, n):
        dt = 1.0 / self.physics_hz
        for _ in range(n):
            a = self.u[0]
            self.x = np.array([self.x[0] + self.x[1] * dt + 0.5 * a * dt * dt, self.x[1] + a * dt])
            self.applied.append(a)


class Echo:
    """Commands the state sequence number / 1000, so the plant log shows which state a held input answers."""

    def __init__(self, slow_every: int = 0, slow_s: float = 0.0, stop_after: int | None = None) -> None:
        self.slow_every, self.slow_s, self.stop_after = slow_every, slow_s, stop_after
        self.calls = 0

    def reset(self, info):
        pass

    def act(self, obs, t_s):
        k = round(t_s * 10)  # rate 10 Hz below
        self.calls += 1
        if self.slow_every and k % self.slow_every == 0 and k > 0:
            time.sleep(self.slow_s)
        return np.array([k / 1000.0])


INFO = {"cmd_names": ["a"], "cmd_lo": [-1.0], "cmd_hi": [1.0], "obs_names": ["p", "v"], "rate_hz": 10.0, "task": "test"}


def run_pair(tmp_path, ctrl, plant_cfg, ctrl_cfg, kill_controller_at_tick=None):
    world = DoubleIntegrator()
    world.reset(state=[0.0, 0.0])
    run = fly_in_process(world, ctrl, plant_cfg, ctrl_cfg, INFO, tmp_path, progress=lambda k, n: None,
                         stop_controller_at_state=kill_controller_at_tick)
    results = {"plant": run.plant, "controller": run.controller}
    plant = pd.read_parquet(tmp_path / "plant.parquet")
    rx = pd.read_parquet(tmp_path / "plant_rx.parquet")
    ctl = pd.read_parquet(tmp_path / "controller.parquet")
    return world, plant, rx, ctl, results


def lockstep(**kw):
    return PlantLoopConfig(rate_hz=10.0, duration_s=3.0, mode="lockstep", **kw)


def ctrl_lockstep(**kw):
    return ControllerLoopConfig(rate_hz=10.0, deadline_s=0.1, mode="lockstep", **kw)


def test_lockstep_applies_each_answer_at_its_own_tick(tmp_path):
    world, plant, rx, ctl, _ = run_pair(tmp_path, Echo(), lockstep(), ctrl_lockstep())
    assert len(plant) == 30 and len(ctl) == 30
    # zero latency: the command answering state k is in force during period k
    assert (plant["cmd_state_seq"] == plant["tick"]).all()
    np.testing.assert_allclose(plant["u_a"], plant["tick"] / 1000.0)
    assert not plant["failsafe"].any()
    assert (rx["status"] == "applied").all() and len(rx) == 30
    # every substep of period k applied k/1000 (10 substeps per period)
    np.testing.assert_allclose(world.applied, np.repeat(np.arange(30) / 1000.0, 10))


def test_lockstep_latency_in_simulated_time(tmp_path):
    # 0.25 s = 2.5 periods: the answer to state k takes effect 25 substeps after t_k
    world, plant, rx, ctl, _ = run_pair(tmp_path, Echo(), lockstep(faults=ChannelFaults(command=FaultConfig(latency_s=0.25))), ctrl_lockstep())
    applied = np.asarray(world.applied)
    assert np.all(applied[:25] == 0.0)  # failsafe (zero) until the first answer lands
    np.testing.assert_allclose(applied[25:], np.repeat(np.arange(28) / 1000.0, 10)[: len(applied) - 25])
    first = rx[rx["status"] == "applied"].iloc[0]
    assert first["t_applied_sim_s"] == pytest.approx(0.25)


def test_lockstep_is_deterministic_with_drops(tmp_path):
    cfg = lockstep(faults=ChannelFaults(command=FaultConfig(drop=0.3, latency_s=0.05, jitter_s=0.04, seed=7)))
    a = run_pair(tmp_path / "a", Echo(), cfg, ctrl_lockstep())
    b = run_pair(tmp_path / "b", Echo(), cfg, ctrl_lockstep())
    assert a[0].applied == b[0].applied
    cols = [c for c in a[1].columns if not c.startswith("t_") or c == "t_sim_s"]
    pd.testing.assert_frame_equal(a[1][cols], b[1][cols])
    dropped = (a[2]["status"] == "dropped").sum()
    assert 0 < dropped < 30
    assert (a[2]["status"] == "dropped").tolist() == (b[2]["status"] == "dropped").tolist()


def test_slow_policy_misses_exactly_the_slow_ticks(tmp_path):
    # ticks 5, 10, ..., 25 sleep 3x the deadline; the rest take microseconds
    _, plant, rx, ctl, res = run_pair(tmp_path, Echo(slow_every=5, slow_s=0.3), lockstep(), ctrl_lockstep(overrun="skip"))
    missed = ctl.loc[~ctl["deadline_met"], "state_seq"].tolist()
    assert missed == [5, 10, 15, 20, 25]
    assert (ctl.loc[~ctl["deadline_met"], "action"] == "skip").all()
    assert res["controller"]["deadline_misses"] == 5
    # a skipped tick is an explicit empty answer; the plant holds the previous input
    assert set(rx.loc[rx["state_seq"].isin(missed), "status"]) == {"withheld"}
    held = plant.set_index("tick").loc[missed, "cmd_state_seq"].tolist()
    assert held == [m - 1 for m in missed]


def test_failsafe_after_controller_stops(tmp_path):
    cfg = lockstep(lockstep_timeout_s=0.3, lost_wait_s=0.01, failsafe_silence_ticks=3)
    _, plant, rx, ctl, res = run_pair(tmp_path, Echo(), cfg, ctrl_lockstep(), kill_controller_at_tick=10)
    assert len(plant) == 30  # the plant keeps running
    assert ctl["state_seq"].max() < 11
    last_answer = int(ctl["state_seq"].max())
    fs = plant.loc[plant["failsafe"], "tick"]
    # the last command took effect at t_last; failsafe starts 3 periods later
    assert fs.min() == last_answer + 3
    assert (plant.loc[plant["tick"] >= last_answer + 3, "failsafe"]).all()
    assert res["plant"]["failsafe_ticks"] == 30 - (last_answer + 3)
    assert res["plant"]["controller_lost"]


def test_plugin_errors_are_logged_not_fatal(tmp_path):
    class Bad:
        def reset(self, info):
            pass

        def act(self, obs, t_s):
            k = round(t_s * 10)
            if k == 3:
                raise RuntimeError("boom")
            if k == 4:
                return np.array([np.nan])
            if k == 5:
                return np.array([1.0, 2.0])
            if k == 6:
                return np.array([5.0])  # out of range: clamped
            return np.array([0.0])

    _, plant, rx, ctl, _ = run_pair(tmp_path, Bad(), lockstep(), ctrl_lockstep())
    by = ctl.set_index("state_seq")
    assert by.loc[3, "action"] == "error" and "boom" in by.loc[3, "error"]
    assert by.loc[4, "action"] == "error" and "non-finite" in by.loc[4, "error"]
    assert by.loc[5, "action"] == "error" and "shape" in by.loc[5, "error"]
    assert by.loc[6, "action"] == "policy" and "clamped" in by.loc[6, "error"] and by.loc[6, "u_a"] == 1.0
    assert len(plant) == 30


def test_a_state_that_cannot_be_sent_ends_the_run_cleanly(tmp_path):
    class Diverging(DoubleIntegrator):
        def _read(self):
            x = self.x.copy()
            if self.t_sim_s >= 1.0:
                x[0] = np.nan  # physics blew up
            return x

    world = Diverging()
    world.reset(state=[0.0, 0.0])
    summary = fly_in_process(world, Echo(), lockstep(), ctrl_lockstep(), INFO, tmp_path).plant
    assert summary["stopped_by"] == "state_unsendable" and "x[0]=nan" in summary["unsendable"]
    plant = pd.read_parquet(tmp_path / "plant.parquet")
    assert len(plant) == 10  # ticks 0..9 completed and logged
