"""The rendezvous world: both robots in one PyBullet world, 16-D state, 5-D input."""

from __future__ import annotations

import numpy as np
import pytest

import plant
from plant import tasks
from plant.ground import GroundWorld
from plant.quadrotor import QuadrotorWorld
from plant.rendezvous import RendezvousWorld


def test_state_and_input_layout():
    with RendezvousWorld() as world:
        assert len(world.obs_names) == 16 and len(world.obs_units) == 16
        assert world.obs_names[10:] == ("gx", "gy", "gz", "gvx", "gvy", "gvz")
        assert world.cmd_names == ("ax", "ay", "az", "gax", "gay")
        np.testing.assert_array_equal(world.cmd_hi, [3, 3, 3, 1.5, 1.5])
        x = world.reset(seed=0)
        assert x.shape == (16,)
        assert x[12] == tasks.HANDOVER_Z_M and x[15] == 0.0


def test_each_robot_moves_as_it_does_alone():
    rng = np.random.default_rng(2)
    x0 = tasks.rendezvous.sample_states(rng, 1)[0]
    inputs = rng.uniform(-4, 4, size=(40, 5))
    with RendezvousWorld() as both, QuadrotorWorld() as quad, GroundWorld() as ground:
        both.reset(x0)
        quad.reset(x0[:10])
        ground.reset(x0[[10, 11, 13, 14]])
        for u in inputs:
            r = both.step(u, 0.02)
            quad.step(u[:3], 0.02)
            ground.step(u[3:], 0.02)
        assert r.clipped
        x = both.observe()
        np.testing.assert_allclose(x[:10], quad.observe(), rtol=0, atol=1e-12)
        np.testing.assert_allclose(x[[10, 11, 13, 14]], ground.observe(), rtol=0, atol=1e-12)
        assert x[12] == tasks.HANDOVER_Z_M and x[15] == 0.0


def test_refuses_states_off_the_ground_plane_and_bad_commands():
    with plant.make_world("rendezvous") as world:
        x = world.reset(seed=1)
        off = x.copy()
        off[12] = 0.5
        with pytest.raises(ValueError, match="gz"):
            world.reset(off)
        lifting = x.copy()
        lifting[15] = 0.1
        with pytest.raises(ValueError, match="gvz"):
            world.reset(lifting)
        with pytest.raises(ValueError, match="command"):
            world.step([0.0] * 3, 0.02)
        with pytest.raises(ValueError, match="command"):
            world.step([0.0, 0.0, 0.0, np.nan, 0.0], 0.02)
        assert np.array_equal(world.observe(), x)


def test_deterministic():
    def run(world):
        world.reset(seed=8)
        rng = np.random.default_rng(1)
        for _ in range(50):
            world.step(rng.uniform(-3, 3, size=5), 0.02)
        return world.observe()

    with RendezvousWorld() as a, RendezvousWorld() as b:
        assert np.array_equal(run(a), run(b))
