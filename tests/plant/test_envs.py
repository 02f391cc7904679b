"""The Gymnasium environments registered by ``import plant``."""

from __future__ import annotations

import gymnasium
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import plant  # noqa: F401  (registers the envs)
from plant.envs import CargoDeliveryEnv

OURS = ["hil/CargoDelivery-v0", "hil/GroundRobot-v0", "hil/Rendezvous-v0"]


def test_all_four_are_registered():
    for env_id in OURS + ["hil/SpringDog-v0"]:
        assert env_id in gymnasium.registry
    assert gymnasium.registry["hil/SpringDog-v0"].entry_point == "plant.quadruped:SpringDogEnv"
    assert gymnasium.registry["hil/CargoDelivery-v0"].max_episode_steps == 1500


@pytest.mark.filterwarnings("ignore:.*(symmetric and normalized|infinity).*")
@pytest.mark.parametrize("env_id", OURS)
def test_passes_gymnasiums_env_checker(env_id):
    env = gymnasium.make(env_id)
    try:
        check_env(env.unwrapped)  # also re-makes it for every render mode and checks close()
    finally:
        env.close()


def test_cargo_spaces_and_units():
    with CargoDeliveryEnv() as env:
        assert env.observation_space.shape == (10,)
        np.testing.assert_array_equal(env.action_space.low, [-3, -3, -3])
        np.testing.assert_array_equal(env.action_space.high, [3, 3, 3])
        obs, info = env.reset(seed=4)
        assert np.linalg.norm(obs[0:3]) == pytest.approx(3.0) and info["t_sim_s"] == 0.0
        obs2, reward, terminated, truncated, info = env.step(np.array([5.0, 0.0, 0.0]))
        assert info["clipped"] and info["t_sim_s"] == pytest.approx(0.02)
        assert reward == pytest.approx(-np.sum(obs2[0:3] ** 2) - 5.0 * np.sum(obs2[6:8] ** 2))
        assert not terminated and not truncated


def test_reset_is_seeded_and_accepts_a_state():
    with CargoDeliveryEnv() as env:
        a, _ = env.reset(seed=9)
        b, _ = env.reset(seed=9)
        c, _ = env.reset(seed=10)
        assert np.array_equal(a, b) and not np.array_equal(a, c)
        goal, _ = env.reset(options={"state": np.zeros(10)})
        _, reward, terminated, _, _ = env.step(np.zeros(3))
        assert terminated and reward == pytest.approx(0.0, abs=1e-12)


def test_episodes_are_truncated_at_thirty_seconds():
    env = gymnasium.make("hil/GroundRobot-v0")
    try:
        env.reset(seed=0)
        steps, truncated = 0, False
        while not truncated:
            _, _, terminated, truncated, _ = env.step(np.zeros(2))
            steps += 1
            assert not terminated
        assert steps == 1500
    finally:
        env.close()


def test_bad_settings_are_refused():
    with pytest.raises(ValueError, match="physics substeps"):
        CargoDeliveryEnv(physics_hz=240.0)
    with pytest.raises(ValueError, match="render_mode"):
        CargoDeliveryEnv(render_mode="ascii")


def test_rgb_rendering_works_headless():
    with CargoDeliveryEnv(render_mode="rgb_array") as env:
        env.reset(seed=0)
        image = env.render()
    assert image.shape == (240, 320, 3) and image.dtype == np.uint8
    assert image.min() < 200  # something other than the white background is in view
