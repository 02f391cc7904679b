"""The PyBullet quadrotor-load world: physics checks, determinism, the command port."""

from __future__ import annotations

import math

import numpy as np
import pytest

import plant
from plant import models
from plant.quadrotor import QuadrotorWorld

G = models.G_MPS2
L = models.TETHER_M


def swing_period_s(world: QuadrotorWorld, theta0_rad: float, seconds: float) -> float:
    """Mean period of θ(t) from upward zero crossings (linear interpolation) while hovering."""
    x0 = np.zeros(10)
    x0[6] = theta0_rad
    world.reset(x0)
    dt = 1.0 / world.physics_hz
    thetas = np.empty(int(round(seconds * world.physics_hz)))
    for k in range(thetas.size):
        world.step([0.0, 0.0, 0.0], dt)
        thetas[k] = world.observe()[6]
    t = np.arange(1, thetas.size + 1) * dt
    up = np.flatnonzero((thetas[:-1] < 0) & (thetas[1:] >= 0))
    crossings = t[up] - thetas[up] * dt / (thetas[up + 1] - thetas[up])
    assert crossings.size >= 3, "too few swings to measure a period"
    return float(np.mean(np.diff(crossings)))


def test_fixed_pivot_small_angle_period_is_that_of_a_simple_pendulum():
    # A 10^6 kg body does not move under the load's pull: a fixed pivot.
    with QuadrotorWorld(body_kg=1e6) as world:
        period = swing_period_s(world, math.radians(2.0), 5.0)
    expected = 2 * math.pi * math.sqrt(L / G)
    assert period == pytest.approx(expected, rel=0.01)


def test_hovering_body_swings_faster_as_a_pendulum_on_a_free_cart():
    # The body moves against the load, so the period is 2π·sqrt(L m_body / (g M)),
    # about 4 % below the fixed-pivot value for a 45 g load under a 0.5 kg body.
    with QuadrotorWorld() as world:
        period = swing_period_s(world, math.radians(2.0), 5.0)
        m, M = world.params.body_kg, world.params.total_kg
    assert period == pytest.approx(2 * math.pi * math.sqrt(L * m / (G * M)), rel=0.01)
    assert period < 0.97 * 2 * math.pi * math.sqrt(L / G)


def test_hover_at_rest_stays_at_rest():
    with QuadrotorWorld() as world:
        x0 = np.zeros(10)
        x0[0:3] = [1.0, -2.0, 3.0]
        world.reset(x0)
        world.step([0.0, 0.0, 0.0], 2.0)
        x = world.observe()
    np.testing.assert_allclose(x, x0, atol=1e-6)


def test_system_centre_of_mass_realises_the_commanded_acceleration():
    u = np.array([1.0, -0.5, 0.8])
    with QuadrotorWorld() as world:
        world.reset(np.zeros(10))
        world.step(u, 1.0)
        link = world.quad
        from plant._bullet import pybullet as p

        v_body = np.array(p.getBaseVelocity(link.body, physicsClientId=link.cid)[0])
        v_load = np.array(p.getLinkState(link.body, 1, computeLinkVelocity=1, physicsClientId=link.cid)[6])
        m, ml, M = world.params.body_kg, world.params.load_kg, world.params.total_kg
    v_com = (m * v_body + ml * v_load) / (m + ml)
    np.testing.assert_allclose(v_com, u * 1.0, rtol=1e-3, atol=1e-4)
    assert M > m + ml  # the joint link's mass is counted in the feed-forward


def test_load_angles_follow_the_model_convention():
    from plant._bullet import pybullet as p

    x = np.zeros(10)
    x[0:3] = [0.5, 0.2, 1.0]
    x[6:8] = [0.3, -0.2]
    with QuadrotorWorld() as world:
        world.reset(x)
        load = np.array(p.getLinkState(world.quad.body, 1, physicsClientId=world.quad.cid)[0])
    np.testing.assert_allclose(load, models.load_position(x), atol=1e-9)


def test_body_stays_level_under_hard_manoeuvres():
    rng = np.random.default_rng(4)
    with QuadrotorWorld() as world:
        world.reset(np.zeros(10))
        swing = 0.0
        for _ in range(250):
            world.step(rng.uniform(-3, 3, size=3), 0.02)
            swing = max(swing, float(np.linalg.norm(world.observe()[6:8])))
        assert world.quad.tilt_rad() < 1e-6
    assert swing > math.radians(5)  # the load did swing hard


def run(world: QuadrotorWorld, seed: int, n: int = 100) -> np.ndarray:
    rng = np.random.default_rng(seed)
    world.reset(seed=seed)
    out = [world.observe()]
    for _ in range(n):
        world.step(rng.uniform(-4, 4, size=3), 0.02)
        out.append(world.observe())
    return np.array(out)


def test_same_seed_and_inputs_give_bit_identical_states():
    with QuadrotorWorld() as a, QuadrotorWorld() as b:
        xa = run(a, seed=11)
        xb = run(b, seed=11)
        again = run(a, seed=11)  # the same world after a reset
    assert np.array_equal(xa, xb)
    assert np.array_equal(xa, again)
    assert not np.array_equal(xa[-1], xa[0])


def test_interleaved_worlds_do_not_interfere():
    with QuadrotorWorld() as solo:
        alone = run(solo, seed=3, n=30)
    with QuadrotorWorld() as a, QuadrotorWorld() as b:
        a.reset(seed=3)
        b.reset(seed=99)
        rng_a, rng_b = np.random.default_rng(3), np.random.default_rng(5)
        xs = [a.observe()]
        for _ in range(30):
            b.step(rng_b.uniform(-3, 3, size=3), 0.02)
            a.step(rng_a.uniform(-4, 4, size=3), 0.02)
            xs.append(a.observe())
    assert np.array_equal(np.array(xs), alone)


def test_commands_outside_the_box_are_clipped_and_flagged():
    with QuadrotorWorld() as a, QuadrotorWorld() as b:
        a.reset(np.zeros(10))
        b.reset(np.zeros(10))
        result = a.step([5.0, -4.0, 0.5], 0.02)
        reference = b.step([3.0, -3.0, 0.5], 0.02)
        assert result.clipped and not reference.clipped
        np.testing.assert_array_equal(result.command, [3.0, -3.0, 0.5])
        assert np.array_equal(a.observe(), b.observe())
        assert not a.step([3.0, -3.0, 0.0], 0.02).clipped  # on the boundary is inside


@pytest.mark.parametrize(
    "command",
    [
        [np.nan, 0.0, 0.0],
        [0.0, np.inf, 0.0],
        [0.0, 0.0],
        [0.0, 0.0, 0.0, 0.0],
        [[0.0, 0.0, 0.0]],
        "abc",
        "1.0",
        None,
        [0.0, "x", 0.0],
    ],
)
def test_bad_commands_are_refused_and_leave_the_world_unchanged(command):
    with QuadrotorWorld() as world, QuadrotorWorld() as twin:
        world.reset(seed=1)
        twin.reset(seed=1)
        world.step([1.0, 0.0, 0.0], 0.02)
        twin.step([1.0, 0.0, 0.0], 0.02)
        before, t_before = world.observe(), world.t_sim_s
        with pytest.raises(ValueError, match="command"):
            world.step(command, 0.02)
        assert np.array_equal(world.observe(), before)
        assert world.t_sim_s == t_before
        world.step([0.0, 1.0, 0.0], 0.02)  # and it carries on exactly like its twin
        twin.step([0.0, 1.0, 0.0], 0.02)
        assert np.array_equal(world.observe(), twin.observe())


def test_non_integer_substep_ratio_is_refused():
    with QuadrotorWorld(physics_hz=240.0) as world:
        before = world.observe()
        with pytest.raises(ValueError, match=r"dt_s=0.02 at physics_hz=240 is 4.8 physics substeps"):
            world.step([0.0, 0.0, 0.0], 0.02)
        assert np.array_equal(world.observe(), before) and world.t_sim_s == 0.0
        result = world.step([0.0, 0.0, 0.0], 1 / 48)
        assert result.substeps == 5
        assert world.t_sim_s == pytest.approx(1 / 48)
        for bad in (0.0, -0.01, math.nan, "soon"):
            with pytest.raises(ValueError, match="dt_s"):
                world.step([0.0, 0.0, 0.0], bad)


def test_substeps_and_simulated_time():
    with QuadrotorWorld() as world:
        world.reset(np.zeros(10))
        assert world.step([0, 0, 0], 0.02).substeps == 20
        assert world.step([0, 0, 0], 7 * 0.001).substeps == 7  # 7.000000000000001 physics steps
        assert world.t_sim_s == pytest.approx(0.027)
        world.reset(np.zeros(10))
        assert world.t_sim_s == 0.0


def test_reset_refuses_bad_states_and_keeps_the_old_one():
    with QuadrotorWorld() as world:
        world.reset(seed=2)
        before = world.observe()
        for bad in ([0.0] * 9, [0.0] * 9 + [np.nan], "state"):
            with pytest.raises(ValueError, match="state"):
                world.reset(bad)
        assert np.array_equal(world.observe(), before)


def test_reset_with_a_seed_starts_three_metres_out_at_rest():
    with QuadrotorWorld() as world:
        x = world.reset(seed=7)
        assert np.linalg.norm(x[0:3]) == pytest.approx(3.0)
        np.testing.assert_allclose(x[3:], 0.0, atol=1e-12)
        assert np.array_equal(world.reset(seed=7), x)


def test_ports_are_declared():
    with plant.make_world("cargo") as world:
        assert world.obs_names == ("px", "py", "pz", "vx", "vy", "vz", "theta", "phi", "dtheta", "dphi")
        assert world.obs_units == ("m",) * 3 + ("m/s",) * 3 + ("rad",) * 2 + ("rad/s",) * 2
        assert world.cmd_names == ("ax", "ay", "az") and world.cmd_units == ("m/s^2",) * 3
        np.testing.assert_array_equal(world.cmd_lo, [-3, -3, -3])
        np.testing.assert_array_equal(world.cmd_hi, [3, 3, 3])
        np.testing.assert_array_equal(world.failsafe_command(), [0, 0, 0])
        assert world.physics_hz == 1000.0
        assert world.observe().shape == (10,)
    with pytest.raises(RuntimeError, match="closed"):
        world.observe()
    world.close()  # idempotent


def test_make_world_validates_its_arguments():
    with pytest.raises(ValueError, match="task='boat'"):
        plant.make_world("boat")
    with pytest.raises(ValueError, match="physics_hz"):
        plant.make_world("cargo", physics_hz=0)
    with pytest.raises(ValueError, match="tether_m"):
        plant.make_world("cargo", tether_m=-1.0)
    with pytest.raises(TypeError, match="wings"):
        plant.make_world("cargo", wings=2)
