"""hil.runtime: both loops in one process, and what it reports when the controller's fails."""

from __future__ import annotations

import time

import pytest

from controller.process import ControllerLoopConfig
from hil.runtime import ControllerLoopFailed, fly_in_process
from plant import make_world
from plant.process import PlantLoopConfig
from transport.inproc import inproc_pair

INFO = {"obs_names": ["px"], "cmd_names": ["ax", "ay", "az"], "cmd_lo": [-1.0] * 3, "cmd_hi": [1.0] * 3, "rate_hz": 50.0}


class Broken:
    def reset(self, info):
        raise RuntimeError("no calibration file")

    def act(self, x, t):
        return [0.0, 0.0, 0.0]


def test_a_controller_loop_that_raises_is_reported_not_hidden(tmp_path):
    world = make_world("cargo")
    try:
        with pytest.raises(ControllerLoopFailed, match="no calibration file"):
            fly_in_process(world, Broken(), PlantLoopConfig(rate_hz=50.0, duration_s=0.2, mode="lockstep",
                                                            lockstep_timeout_s=0.2, handshake_timeout_s=0.5),
                           ControllerLoopConfig(rate_hz=50.0, deadline_s=0.5, mode="lockstep"), INFO, tmp_path)
    finally:
        world.close()


def test_interrupt_ends_a_waiting_recv_at_once():
    _, ctrl_end = inproc_pair()
    ctrl_end.interrupt()
    t0 = time.monotonic()
    assert ctrl_end.recv(timeout_s=5.0) is None
    assert time.monotonic() - t0 < 1.0 and ctrl_end.stats()["received"] == 0
