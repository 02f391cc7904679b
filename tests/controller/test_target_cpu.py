"""Running a controller as if on a slower CPU (controller/target_cpu.py). No wall-clock
assertions: the timing tests drive the wrapper with a fake clock."""

from __future__ import annotations

import math
import os

import numpy as np
import pytest

from controller.policies import convex_sum
from controller.target_cpu import TargetCPU, TargetCpuConfig, pin_to_cpu


class FakeClock:
    """A ns clock that advances ``tick_ns`` per read (a spin loop makes progress)."""

    def __init__(self, start_ns: int = 10**12, tick_ns: int = 1_000) -> None:
        self.now, self.tick, self.reads = start_ns, tick_ns, 0

    def __call__(self) -> int:
        self.reads += 1
        t = self.now
        self.now += self.tick
        return t


class Busy:
    """A controller whose act 'computes' for compute_ns on the fake clock."""

    def __init__(self, clock: FakeClock, compute_ns: int) -> None:
        self.clock, self.compute_ns, self.info = clock, compute_ns, None

    def reset(self, info: dict) -> None:
        self.info = info

    def act(self, observation, t_s):
        self.clock.now += self.compute_ns
        return np.array([observation[0], t_s])


class QuadraticPolicy:
    """A real action selection (Convex Sum on a coupled quadratic) to check nothing changes."""

    def reset(self, info: dict) -> None:
        pass

    def act(self, observation, t_s):
        x = np.asarray(observation)

        def q(U):
            return -((U - x[:3]) ** 2).sum(axis=1) - 0.3 * U[:, 0] * U[:, 1]

        return convex_sum(q, -np.full(3, 3.0), np.full(3, 3.0))


@pytest.mark.parametrize("mode, scale", [("lockstep", 4.0), ("lockstep", 0.5), ("realtime", 1.0), ("realtime", 1.5)])
def test_the_wrapper_returns_the_inner_controllers_commands_unchanged(mode: str, scale: float) -> None:
    inner, wrapped = QuadraticPolicy(), TargetCPU(QuadraticPolicy(), scale, mode)
    rng = np.random.default_rng(0)
    for k in range(50):
        obs = rng.uniform(-4, 4, 10)
        expected = inner.act(obs, k * 0.02)
        got = wrapped.act(obs, k * 0.02)
        assert got.tobytes() == expected.tobytes()
        t = wrapped.last  # the inner act was timed, the target's time scaled from it, and waited for only in realtime
        assert t.host_ns > 0 and t.target_ns == round(scale * t.host_ns)
        if mode == "realtime" and scale > 1.0:
            assert t.waited_ns >= t.target_ns - t.host_ns > 0
        else:
            assert t.waited_ns == 0


def test_the_returned_object_is_the_inner_controllers_own() -> None:
    clock = FakeClock()
    sentinel = object()

    class Inner:
        def reset(self, info):
            pass

        def act(self, observation, t_s):
            return sentinel

    assert TargetCPU(Inner(), 3.0, "realtime", clock=clock).act(np.zeros(1), 0.0) is sentinel


def test_lockstep_reports_the_scaled_compute_and_does_not_wait() -> None:
    clock = FakeClock()
    wrapped = TargetCPU(Busy(clock, 200_000), 4.0, "lockstep", clock=clock)
    wrapped.reset({"task": "cargo"})
    assert wrapped.controller.info == {"task": "cargo"}
    u = wrapped.act(np.array([1.5]), 0.25)
    assert u.tolist() == [1.5, 0.25]
    host = 200_000 + 1_000  # the compute plus one tick of the clock between the two reads
    assert wrapped.last.host_ns == host
    assert wrapped.last.target_ns == 4 * host and wrapped.last.waited_ns == 0
    assert clock.reads == 2  # no spinning


def test_realtime_busy_waits_until_the_target_would_have_finished() -> None:
    clock = FakeClock(tick_ns=1_000)
    wrapped = TargetCPU(Busy(clock, 100_000), 3.0, "realtime", clock=clock)
    t0 = clock.now
    wrapped.act(np.zeros(1), 0.0)
    last = wrapped.last
    host = 101_000
    assert last.host_ns == host and last.target_ns == 3 * host
    # it returns at the first clock read at or after t0 + target: waited (scale - 1) x host, to a tick
    assert 2 * host <= last.waited_ns < 2 * host + 1_000
    assert clock.now - t0 >= 3 * host


def test_realtime_at_scale_one_adds_nothing() -> None:
    clock = FakeClock()
    wrapped = TargetCPU(Busy(clock, 50_000), 1.0, "realtime", clock=clock)
    wrapped.act(np.zeros(1), 0.0)
    assert wrapped.last.waited_ns == 0 and clock.reads == 2


def test_refusals_name_the_value_and_what_was_expected() -> None:
    with pytest.raises(ValueError, match=r"scale=0.5 in realtime: expected >= 1"):
        TargetCPU(QuadraticPolicy(), 0.5, "realtime")
    with pytest.raises(ValueError, match=r"mode='sim': expected one of lockstep, realtime"):
        TargetCPU(QuadraticPolicy(), 2.0, "sim")
    with pytest.raises(ValueError, match=r"scale=nan: expected a finite factor"):
        TargetCPU(QuadraticPolicy(), math.nan, "lockstep")


def test_config_spec() -> None:
    cfg = TargetCpuConfig.from_spec("scale=4x,cpu=1")
    assert cfg == TargetCpuConfig(scale=4.0, cpu=1)
    assert TargetCpuConfig.from_spec(cfg.to_spec()) == cfg
    assert TargetCpuConfig.from_spec("") == TargetCpuConfig() and TargetCpuConfig().ideal
    with pytest.raises(ValueError, match=r"scale='fast': expected a factor"):
        TargetCpuConfig.from_spec("scale=fast")
    with pytest.raises(ValueError, match=r"scale=0.0: expected a finite factor in \(0, 1000\]"):
        TargetCpuConfig.from_spec("scale=0")
    with pytest.raises(ValueError, match=r"unknown key 'quota'"):
        TargetCpuConfig.from_spec("quota=25%")


@pytest.mark.skipif(not hasattr(os, "sched_setaffinity"), reason="Linux only")
def test_pin_to_cpu_pins_and_returns_the_previous_set() -> None:
    before = os.sched_getaffinity(0)
    cpu = min(before)
    try:
        assert pin_to_cpu(cpu) == before
        assert os.sched_getaffinity(0) == {cpu}
    finally:
        os.sched_setaffinity(0, before)
    with pytest.raises(ValueError, match=r"cpu=100000: expected one of the cores"):
        pin_to_cpu(100_000)
