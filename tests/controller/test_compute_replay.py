"""The controller loop's replay of its last decisions after a realtime run (cold vs warm compute)."""

from __future__ import annotations

import threading

import numpy as np
import pytest

from controller.api import ZeroController
from controller.process import ControllerLoopConfig, replay_compute, run_controller
from controller.target_cpu import TargetCPU
from transport import State
from transport.inproc import inproc_pair

INFO = {"cmd_names": ["ax", "ay", "az"], "cmd_lo": [-3.0] * 3, "cmd_hi": [3.0] * 3, "obs_names": [f"x{i}" for i in range(4)]}
LO, HI = np.full(3, -3.0), np.full(3, 3.0)


class Recorder:
    """Returns a command from the state and records what it was asked."""

    def __init__(self, fail_after: int | None = None) -> None:
        self.seen: list[tuple[list[float], float]] = []
        self.fail_after = fail_after

    def reset(self, info: dict) -> None:
        pass

    def act(self, observation, t_s):
        if self.fail_after is not None and len(self.seen) >= self.fail_after:
            raise RuntimeError("boom")
        self.seen.append((observation.tolist(), t_s))
        return np.clip(observation[:3], -3, 3)


def test_replay_reruns_the_same_decisions_in_order_and_reports_both_timings():
    ctrl = Recorder()
    states = [((float(k), 0.0, 0.0, 1.0), k * 0.02, 100_000 + k) for k in range(5)]
    r = replay_compute(ctrl, states, 3, LO, HI, budget_s=10.0)
    assert ctrl.seen == [([float(k), 0.0, 0.0, 1.0], k * 0.02) for k in range(5)]
    assert (r["states"], r["of"], r["error"], r["target_cpu_removed"]) == (5, 5, "", False)
    assert r["in_run_us"]["p50"] == pytest.approx(100.002) and r["in_run_us"]["max"] == pytest.approx(100.004)
    assert 0 < r["replayed_us"]["p50"] <= r["replayed_us"]["max"]


def test_replay_stops_at_its_budget_and_at_an_error():
    states = [((1.0, 2.0, 3.0, 4.0), 0.0, 1000)] * 50
    assert replay_compute(Recorder(), states, 3, LO, HI, budget_s=0.0)["states"] == 0
    r = replay_compute(Recorder(fail_after=3), states, 3, LO, HI, budget_s=10.0)
    assert r["states"] == 3 and r["error"] == "RuntimeError: boom" and r["in_run_us"]["p50"] == pytest.approx(1.0)


def test_a_target_cpu_model_is_replayed_without_its_slow_down():
    inner = Recorder()
    r = replay_compute(TargetCPU(inner, 50.0, "realtime"), [((0.0,) * 4, 0.0, 10_000)] * 3, 3, LO, HI, budget_s=10.0)
    assert r["target_cpu_removed"] is True and len(inner.seen) == 3


def _fly(tmp_path, mode: str, n_states: int, replay_states: int = 1000):
    plant_end, ctrl_end = inproc_pair()
    ctrl = Recorder()
    cfg = ControllerLoopConfig(rate_hz=50.0, deadline_s=0.02, mode=mode, max_ticks=n_states, replay_states=replay_states)
    out = {}
    t = threading.Thread(target=lambda: out.update(s=run_controller(ctrl, ZeroController(), ctrl_end, cfg, INFO,
                                                                     tmp_path / f"c-{mode}", {"process": "controller"})))
    t.start()
    for k in range(n_states):
        plant_end.send(State(seq=k, t_mono_ns=k + 1, t_sim_ns=k * 20_000_000, x=(0.1 * k, 0.0, 0.0, 0.0)))
        assert plant_end.recv(timeout_s=5.0) is not None
    t.join(10.0)
    return out["s"], ctrl


def test_a_realtime_run_replays_its_last_states_after_the_run(tmp_path):
    summary, ctrl = _fly(tmp_path, "realtime", 8, replay_states=5)
    r = summary["compute_replay"]
    assert r["states"] == r["of"] == 5
    assert [x[0] for x, _ in ctrl.seen[8:]] == [0.1 * k for k in range(3, 8)]  # the last five, in order


def test_lockstep_does_not_replay(tmp_path):
    summary, ctrl = _fly(tmp_path, "lockstep", 4)
    assert summary["compute_replay"] is None and len(ctrl.seen) == 4
