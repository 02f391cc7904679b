"""The PyBullet ground robot: a planar double integrator with a lower acceleration limit."""

from __future__ import annotations

import numpy as np
import pytest

import plant
from plant import models, tasks
from plant.ground import GroundWorld


def test_it_is_a_double_integrator_like_the_model():
    x0 = np.array([1.0, -2.0, 0.3, -0.1])
    u = np.array([0.7, -1.2])
    with GroundWorld() as world:
        world.reset(x0)
        world.step(u, 1.0)
        x = world.observe()
    exact = models.ground_step(x0, u, dt_s=1.0)
    # PyBullet's semi-implicit Euler at 1 kHz: velocity exact, position off by a·h·t/2.
    np.testing.assert_allclose(x[2:], exact[2:], atol=1e-9)
    np.testing.assert_allclose(x[:2], exact[:2], atol=np.abs(u).max() * 1e-3 * 1.0 / 2 + 1e-9)


def test_acceleration_limit_is_lower_than_the_quadrotors_and_clipped():
    assert tasks.GROUND_ACCEL_MPS2 == 1.5 < tasks.QUADROTOR_ACCEL_MPS2
    with GroundWorld() as world:
        np.testing.assert_array_equal(world.cmd_hi, [1.5, 1.5])
        np.testing.assert_array_equal(world.cmd_lo, [-1.5, -1.5])
        world.reset(np.zeros(4))
        result = world.step([3.0, -0.5], 0.5)
        assert result.clipped
        np.testing.assert_array_equal(result.command, [1.5, -0.5])
        np.testing.assert_allclose(world.observe()[2:], [0.75, -0.25], atol=1e-9)


def test_deterministic_and_refuses_bad_commands():
    def run(world):
        world.reset(seed=5)
        rng = np.random.default_rng(0)
        for _ in range(50):
            world.step(rng.uniform(-2, 2, size=2), 0.02)
        return world.observe()

    with GroundWorld() as a, GroundWorld() as b:
        xa, xb = run(a), run(b)
        assert np.array_equal(xa, xb)
        for bad in ([np.nan, 0.0], [0.0, 0.0, 0.0], [1.0]):
            with pytest.raises(ValueError, match="command"):
                a.step(bad, 0.02)
        assert np.array_equal(a.observe(), xa)
        with pytest.raises(ValueError, match="physics substeps"):
            a.step([0.0, 0.0], 0.0125)


def test_ports_and_start_state():
    with plant.make_world("ground", physics_hz=240.0) as world:
        assert world.obs_names == ("px", "py", "vx", "vy")
        assert world.cmd_names == ("ax", "ay")
        x = world.reset(seed=3)
        assert np.hypot(x[0], x[1]) == pytest.approx(3.0)
        assert np.all(x[2:] == 0)
        assert world.step([0.0, 0.0], 1 / 24).substeps == 10
