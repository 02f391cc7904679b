"""The Spring-Dog-like quadruped world (LMDP paper, Sec. IV-A): CPG, walking, turning,
determinism, command refusal and the Gymnasium env."""

from __future__ import annotations

import math

import gymnasium
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from hypothesis import given, settings
from hypothesis import strategies as st

import plant
from plant.quadruped import (
    CMD_NAMES,
    DEFAULT_LANDMARKS_M,
    OBS_NAMES,
    TROT_COUPLING,
    TURN_PATTERN,
    U_MAX_RAD,
    HopfConfig,
    HopfCPG,
    QuadrupedWorld,
    SpringDogConfig,
    SpringDogEnv,
    spring_dog_urdf,
)

# ----------------------------------------------------------------------------- CPG


def _reference_step(x, y, c: HopfConfig, dt: float):
    """The modified Hopf equations of HopfCPG's docstring, written independently in numpy."""
    K = c.coupling * np.array(TROT_COUPLING)
    r2 = x**2 + y**2
    omega = c.omega_stance / (np.exp(-c.b * y) + 1) + c.omega_swing / (np.exp(c.b * y) + 1)
    dx = c.alpha * (1 - r2) * x - omega * y
    dy = c.alpha * (1 - r2) * y + omega * x + K @ y
    return x + dt * dx, y + dt * dy


def _cpg_trace(cpg: HopfCPG, seconds: float) -> np.ndarray:
    return np.array([cpg.step() for _ in range(round(seconds / cpg.dt_s))])


def test_cpg_follows_the_modified_hopf_equations():
    cpg = HopfCPG(HopfConfig(), dt_s=1e-3)
    x, y = cpg.state[:, 0].copy(), cpg.state[:, 1].copy()
    for _ in range(500):
        theta = cpg.step()
        x, y = _reference_step(x, y, cpg.config, cpg.dt_s)
        np.testing.assert_allclose(cpg.state, np.column_stack([x, y]), rtol=0, atol=1e-12)
        np.testing.assert_allclose(theta, cpg.config.amplitude_rad * x, rtol=0, atol=1e-12)


def test_cpg_trots_at_the_configured_frequency_duty_factor_and_amplitude():
    c = HopfConfig()
    cpg = HopfCPG(c, dt_s=1e-3)
    theta = _cpg_trace(cpg, 10.0)
    fl = theta[:, 0]
    falling = np.flatnonzero((fl[:-1] >= 0) & (fl[1:] < 0))  # mid-stance, once per stride
    period = np.mean(np.diff(falling)) * cpg.dt_s
    assert period == pytest.approx(1 / c.gait_hz, rel=0.02)  # the coupling shifts it by < 1 %
    # Stance = the foot moving backwards (θ falling); its share of the stride is β.
    assert np.mean(np.diff(fl) < 0) == pytest.approx(c.duty_factor, abs=0.02)
    assert np.max(np.abs(theta)) == pytest.approx(c.amplitude_rad, rel=0.03)
    # Trot: diagonal legs together, the other diagonal half a stride later.
    np.testing.assert_allclose(theta[:, 0], theta[:, 3], atol=1e-9)
    np.testing.assert_allclose(theta[:, 1], theta[:, 2], atol=1e-9)
    half = round(period / 2 / cpg.dt_s)
    np.testing.assert_allclose(theta[half:, 1], theta[:-half, 0], atol=0.02)


def test_cpg_reset_returns_to_the_same_start():
    cpg = HopfCPG(dt_s=1 / 240)
    start = cpg.state
    _cpg_trace(cpg, 0.7)
    assert not np.array_equal(cpg.state, start)
    cpg.reset()
    np.testing.assert_array_equal(cpg.state, start)


@pytest.mark.parametrize(
    "kwargs, field",
    [
        ({"duty_factor": 1.0}, "duty_factor"),
        ({"gait_hz": 0.0}, "gait_hz"),
        ({"amplitude_rad": float("nan")}, "amplitude_rad"),
        ({"coupling": float("inf")}, "coupling"),
    ],
)
def test_cpg_config_is_validated(kwargs, field):
    with pytest.raises(ValueError, match=field):
        HopfConfig(**kwargs)


def test_cpg_refuses_a_step_too_coarse_for_euler():
    with pytest.raises(ValueError, match="dt_s"):
        HopfCPG(dt_s=0.1)


# ------------------------------------------------------------------------ the robot


def test_urdf_has_the_papers_joints():
    text = spring_dog_urdf()
    for leg in ("fl", "fr", "hl", "hr"):
        assert f'<joint name="hip_{leg}" type="revolute">' in text
        assert f'<joint name="knee_{leg}" type="revolute">' in text
    assert '<joint name="head_pan"' in text and '<joint name="head_tilt"' in text
    assert text.count('<limit lower="0"') == 4  # the knees' straight-leg stop


def test_interface_names_units_and_bounds():
    with plant.make_world("quadruped", physics_hz=240.0) as world:
        assert isinstance(world, QuadrupedWorld) and isinstance(world, plant.World)
        assert world.obs_names == OBS_NAMES and len(world.obs_units) == 6
        assert world.obs_units == ("rad",) * 4 + ("m", "m")
        assert world.cmd_names == CMD_NAMES and world.cmd_units == ("rad",) * 4
        np.testing.assert_array_equal(world.cmd_hi, [U_MAX_RAD] * 4)
        np.testing.assert_array_equal(world.cmd_lo, [-U_MAX_RAD] * 4)
        np.testing.assert_array_equal(world.failsafe_command(), np.zeros(4))
        np.testing.assert_array_equal(world.landmarks_m, DEFAULT_LANDMARKS_M)
        assert world.observe().shape == (6,) and world.t_sim_s == 0.0
        assert set(world.info()) >= {"heading_rad", "upright", "theta_cpg_rad", "theta_knee_rad", "velocity_mps"}


def test_the_landmarks_are_bodies_in_the_world():
    from plant._bullet import pybullet as p

    marks = ((1.0, 0.3), (2.0, -0.4))
    with QuadrupedWorld(physics_hz=240.0, landmarks_m=marks) as world:
        cid = world._cid
        positions = []
        for i in range(p.getNumBodies(physicsClientId=cid)):
            body = p.getBodyUniqueId(i, physicsClientId=cid)
            if body not in (world._ground, world._body):
                positions.append(p.getBasePositionAndOrientation(body, physicsClientId=cid)[0][:2])
        np.testing.assert_allclose(sorted(positions), sorted(marks))


@pytest.mark.parametrize("marks", [[], [[1.0]], [[1.0, float("nan")]], "left"])
def test_bad_landmarks_are_refused(marks):
    with pytest.raises(ValueError, match="landmarks_m"):
        QuadrupedWorld(physics_hz=240.0, landmarks_m=marks)


def test_a_physics_rate_too_low_for_the_springs_is_refused():
    lowest = QuadrupedWorld.min_physics_hz()
    assert 100 < lowest < 240  # 240 Hz and 1 kHz (the benchmark rates) are fine
    with pytest.raises(ValueError, match="physics_hz"):
        QuadrupedWorld(physics_hz=100.0)


# -------------------------------------------------------------------- walking


def _walk(world: QuadrupedWorld, u, seconds: float, dt_s: float = 0.1):
    x0, h0 = world.observe(), world.info()["heading_rad"]
    for _ in range(round(seconds / dt_s)):
        world.step(u, dt_s)
    x1, info = world.observe(), world.info()
    dpsi = (info["heading_rad"] - h0 + math.pi) % (2 * math.pi) - math.pi
    return x1[4:] - x0[4:], dpsi, info


def no_slip_trot_speed_mps(robot: SpringDogConfig, cpg: HopfConfig) -> float:
    """Body speed of a trot whose stance feet do not slip.

    A stance leg of length L + r (hip to the ground under the foot sphere), sweeping
    ±A about its splay a, moves the body by 2 (L + r) cos(a) sin(A) in the stance
    time β/f, and in a trot with β > 1/2 one diagonal is always in stance, so the body
    moves at that sweep speed the whole stride: v = 2 (L + r) cos(a) sin(A) f / β.
    Defaults: 2 · 0.11 · cos 0.45 · sin 0.4 · 1 / 0.6 = 0.128 m/s (the foot spheres
    rolling add about 0.01 m/s).
    """
    reach = robot.leg_m + robot.foot_radius_m
    return 2 * reach * math.cos(robot.hip_splay_rad) * math.sin(cpg.amplitude_rad) * cpg.gait_hz / cpg.duty_factor


@pytest.mark.parametrize("physics_hz", [1000.0, 240.0])
def test_walks_forward_under_the_cpg_alone(physics_hz):
    """10 s of u = 0 must cover at least half the no-slip trot distance (1.28 m), along
    the start heading: a gait that only shuffles, slides in place or falls gets ~0."""
    with plant.make_world("quadruped", physics_hz=physics_hz) as world:
        world.reset(seed=0)
        heading0 = world.info()["heading_rad"]
        dp, dpsi, info = _walk(world, world.failsafe_command(), 10.0)
        expected_m = 10.0 * no_slip_trot_speed_mps(world.robot, world.cpg.config)
        along = dp @ [math.cos(heading0), math.sin(heading0)]
        assert 0.5 * expected_m < along < 1.5 * expected_m, (along, expected_m)
        assert abs(dpsi) < 0.1  # straight on: the drift in 10 s is a few hundredths of a rad
        assert info["upright"]


def test_hips_track_the_cpg_plus_the_offset():
    """eq. (23): θ_hip follows u + θ_CPG (position servos, a few degrees of lag)."""
    u = np.array([0.2, -0.1, 0.0, 0.15])
    with QuadrupedWorld(physics_hz=1000.0) as world:
        world.step(u, 1.0)
        errors = []
        for _ in range(200):
            world.step(u, 0.005)
            errors.append(world.observe()[:4] - (u + world.cpg.theta_rad))
        errors = np.abs(np.array(errors))
        assert np.mean(errors) < 0.05 and np.max(errors) < 0.2


@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_turns_when_the_offsets_bias_the_hips(sign):
    """u = s·TURN_PATTERN turns left for s > 0 and right for s < 0 (about 0.07 rad/s
    at |s| = 0.35, 0.06 rad/s at 0.3): more than 0.25 rad in 10 s at |s| = 0.3."""
    with QuadrupedWorld(physics_hz=1000.0) as world:
        world.reset(seed=1)
        _, dpsi, info = _walk(world, sign * 0.3 * np.array(TURN_PATTERN), 10.0)
        assert sign * dpsi > 0.25, dpsi
        assert info["upright"]


# ---------------------------------------------------------------- determinism


def _run(world: QuadrupedWorld, seed: int, commands: np.ndarray) -> np.ndarray:
    world.reset(seed=seed)
    trace = []
    for u in commands:
        world.step(u, 0.02)
        trace.append(np.concatenate([world.observe(), [world.info()["heading_rad"]]]))
    return np.array(trace)


def test_same_seed_and_inputs_give_bit_identical_runs():
    commands = np.random.default_rng(5).uniform(-0.4, 0.4, (100, 4))  # 2 s, some clipped
    with QuadrupedWorld(physics_hz=1000.0) as a, QuadrupedWorld(physics_hz=1000.0) as b:
        first = _run(a, 7, commands)
        np.testing.assert_array_equal(first, _run(b, 7, commands))  # another client
        np.testing.assert_array_equal(first, _run(a, 7, commands))  # the same client, reset
        assert not np.array_equal(first, _run(b, 8, commands))  # another start


def test_reset_to_a_state():
    x = np.array([0.1, -0.2, 0.3, 0.0, 0.5, -0.25])
    with QuadrupedWorld(physics_hz=240.0) as world:
        obs = world.reset(x)
        np.testing.assert_allclose(obs, x, atol=1e-9)
        assert world.info()["heading_rad"] == pytest.approx(0.0, abs=1e-9)
        before = world.observe()
        with pytest.raises(ValueError, match="theta_hip_hl_rad"):
            world.reset([0.0, 0.0, 2.0, 0.0, 0.0, 0.0])  # beyond the hip limit
        np.testing.assert_array_equal(world.observe(), before)


# -------------------------------------------------------------- bad commands


BAD_COMMANDS = [
    [0.0, 0.0, float("nan"), 0.0],
    [0.0, float("inf"), 0.0, 0.0],
    [0.0, 0.0, 0.0],
    [0.0] * 5,
    np.zeros((2, 2)),
    "fast",
    None,
]


@pytest.mark.parametrize("command", BAD_COMMANDS, ids=repr)
def test_bad_commands_are_refused_and_the_world_is_unchanged(command):
    good = np.array([0.1, -0.1, -0.1, 0.1])
    with QuadrupedWorld(physics_hz=240.0) as world, QuadrupedWorld(physics_hz=240.0) as twin:
        for w in (world, twin):
            w.step(good, 0.25)
        before, t_before = world.observe(), world.t_sim_s
        with pytest.raises(ValueError, match="command"):
            world.step(command, 0.25)
        np.testing.assert_array_equal(world.observe(), before)
        assert world.t_sim_s == t_before
        # Nothing hidden moved either (CPG, latched command, physics): the world goes
        # on exactly like a twin that never saw the bad command.
        world.step(good, 0.25)
        twin.step(good, 0.25)
        np.testing.assert_array_equal(world.observe(), twin.observe())


@pytest.mark.parametrize("dt_s", [0.0101, 0.0, -0.1, float("nan")])
def test_a_duration_that_is_not_whole_physics_steps_is_refused(dt_s):
    with QuadrupedWorld(physics_hz=1000.0) as world:
        before = world.observe()
        with pytest.raises(ValueError, match="dt_s"):
            world.step(np.zeros(4), dt_s)
        np.testing.assert_array_equal(world.observe(), before)
        assert world.t_sim_s == 0.0


@settings(max_examples=15, deadline=None)
@given(st.lists(st.floats(-2.0, 2.0), min_size=4, max_size=4))
def test_commands_are_clipped_and_flagged(u):
    u = np.array(u)
    with QuadrupedWorld(physics_hz=240.0) as world:
        result = world.step(u, 1 / 240)
        np.testing.assert_array_equal(result.command, np.clip(u, -U_MAX_RAD, U_MAX_RAD))
        assert result.clipped == bool(np.any(np.abs(u) > U_MAX_RAD))
        assert result.substeps == 1 and world.t_sim_s == pytest.approx(1 / 240)


def test_a_clipped_command_acts_like_the_bound():
    with QuadrupedWorld(physics_hz=240.0) as a, QuadrupedWorld(physics_hz=240.0) as b:
        assert a.step([1.0, -1.0, 0.0, 0.0], 0.5).clipped
        assert not b.step([U_MAX_RAD, -U_MAX_RAD, 0.0, 0.0], 0.5).clipped
        np.testing.assert_array_equal(a.observe(), b.observe())


# --------------------------------------------------------------------- the env


@pytest.mark.filterwarnings("ignore:.*(symmetric and normalized|infinity).*")
def test_env_passes_gymnasiums_env_checker():
    env = gymnasium.make("hil/SpringDog-v0", physics_hz=240.0)
    try:
        assert isinstance(env.unwrapped, SpringDogEnv)
        check_env(env.unwrapped)  # also re-makes it for every render mode and checks close()
        env.unwrapped.render_mode = "rgb_array"
        picture = env.unwrapped.render()
        assert picture.shape == (240, 320, 3) and picture.dtype == np.uint8 and picture.std() > 0
    finally:
        env.close()


def test_env_rewards_progress_and_truncates():
    with SpringDogEnv(physics_hz=240.0, episode_s=1.0) as env:
        obs, info = env.reset(seed=3)
        assert obs.shape == (6,) and env.observation_space.contains(obs)
        start = info["distance_m"]
        total, steps = 0.0, 0
        while True:
            obs, reward, terminated, truncated, info = env.step(np.zeros(4))
            total += reward
            steps += 1
            if terminated or truncated:
                break
        assert truncated and not terminated and steps == 10 and info["t_sim_s"] == pytest.approx(1.0)
        assert total == pytest.approx(start - info["distance_m"])
        assert 0.05 < total < 0.3  # walking at about 0.15 m/s towards landmark 2, straight ahead
        _, _, _, _, info = env.step(np.full(4, 1.0))
        assert info["clipped"]


def test_env_terminates_at_the_landmark():
    near = np.array([0.0, 0.0, 0.0, 0.0, DEFAULT_LANDMARKS_M[0][0] - 0.1, DEFAULT_LANDMARKS_M[0][1]])
    with SpringDogEnv(physics_hz=240.0, target=1) as env:
        env.reset(options={"state": near})
        _, _, terminated, truncated, info = env.step(np.zeros(4))
        assert terminated and not truncated and info["distance_m"] <= env.reach_radius_m


@pytest.mark.parametrize("kwargs, field", [({"target": 4}, "target"), ({"control_hz": 7.0}, "dt_s")])
def test_env_options_are_validated(kwargs, field):
    with pytest.raises(ValueError, match=field):
        SpringDogEnv(physics_hz=240.0, **kwargs)


def test_a_world_leaves_no_urdf_in_the_temp_dir(tmp_path, monkeypatch):
    import tempfile

    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path))
    with QuadrupedWorld(physics_hz=250.0) as world:
        world.reset(seed=0)
        world.reset(seed=1)  # every reset loads the robot's file again
        assert len(list(tmp_path.iterdir())) == 1
    assert list(tmp_path.iterdir()) == []
