"""Gymnasium environments over the PyBullet worlds, so any RL library can use the plants.

Registered on ``import plant`` (max 1500 steps = 30 s at 50 Hz):

=====================  ====================  =======================================
id                     world                 observation / action
=====================  ====================  =======================================
hil/CargoDelivery-v0   "cargo"               [p (3), v (3), η (2), η̇ (2)] in m, m/s,
                                             rad, rad/s, goal at the origin /
                                             body acceleration (3) in m/s^2, |a_i| <= 3
hil/GroundRobot-v0     "ground"              [p (2), v (2)] / acceleration (2), <= 1.5
hil/Rendezvous-v0      "rendezvous"          16-D joint state / 5-D (see plant.rendezvous)
=====================  ====================  =======================================

Each step holds the action for the task's control period (20 ms) of simulated time;
the reward is the task's ρ(x) at the new state (:mod:`plant.tasks`), and the episode
terminates when the state enters the task's success set. ``reset(seed=...)`` draws
the task's start state (cargo: 3 m from the goal at rest, load hanging);
``reset(options={"state": x})`` starts from ``x`` instead. ``info`` carries
``clipped`` (the action was outside the box and was clipped) and ``t_sim_s``.
``render_mode="rgb_array"`` renders pictures headless (PyBullet's TinyRenderer);
``render_mode="human"`` opens the PyBullet GUI (needs a display).
"""

from __future__ import annotations

import os
from typing import Any

import gymnasium
import numpy as np
from gymnasium import spaces

from plant import make_world
from plant.registry import get_task
from plant.world import World, substeps_for

# "human" (the PyBullet GUI) needs a display; declaring it only when there is one lets
# gymnasium's check_env, which opens every declared mode, pass on headless machines.
RENDER_MODES = ["rgb_array"] + (["human"] if os.environ.get("DISPLAY") else [])


class WorldEnv(gymnasium.Env):
    """What every env over a :class:`plant.world.World` shares: its render mode and its world.

    A subclass calls ``super().__init__(render_mode)`` first (it refuses an unknown mode
    before anything is built), then builds ``self.world`` with ``gui=self.render_mode ==
    "human"``. ``render`` and ``close`` are the world's.
    """

    metadata = {"render_modes": RENDER_MODES, "render_fps": 50}
    world: World

    def __init__(self, render_mode: str | None = None) -> None:
        if render_mode not in (None, "rgb_array", "human"):
            raise ValueError(f"render_mode={render_mode!r}: expected None, 'rgb_array' or 'human'")
        self.render_mode = render_mode

    def render(self) -> np.ndarray | None:
        """``rgb_array``: a (240, 320, 3) uint8 picture; ``human``: the GUI draws itself."""
        if self.render_mode == "rgb_array":
            return self.world.render_rgb()
        return None

    def close(self) -> None:
        self.world.close()


class PlantEnv(WorldEnv):
    """A :class:`plant.world.World` and its :class:`plant.tasks.Task` as a Gymnasium env."""

    task_name: str = ""

    def __init__(self, *, task_name: str | None = None, physics_hz: float = 1000.0, render_mode: str | None = None,
                 **world_options: Any) -> None:
        super().__init__(render_mode)
        if task_name is not None:  # a registered task's env (plant.registry registers its gym_id with it)
            self.task_name = task_name
        self.task = get_task(self.task_name)
        self.dt_s = self.task.control_dt_s
        substeps_for(self.dt_s, physics_hz)  # whole physics steps, checked before the world is built
        self.world = make_world(self.task_name, physics_hz=physics_hz, gui=render_mode == "human", **world_options)
        n, d = self.task.obs_dim, self.task.cmd_dim
        self.observation_space = spaces.Box(-np.inf, np.inf, shape=(n,), dtype=np.float64)
        self.action_space = spaces.Box(self.task.cmd_lo, self.task.cmd_hi, shape=(d,), dtype=np.float64)

    def reset(self, *, seed: int | None = None, options: dict | None = None) -> tuple[np.ndarray, dict]:
        super().reset(seed=seed)
        state = (options or {}).get("state")
        if state is None:
            state = self.task.sample_start(self.np_random, 1)[0]
        obs = self.world.reset(state)
        return obs, {"t_sim_s": self.world.t_sim_s}

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict]:
        result = self.world.step(action, self.dt_s)
        obs = self.world.observe()
        # a task without a reward (no CAFVI learner) is scored by its distance to the goal
        reward = float(self.task.reward(obs)) if self.task.reward is not None else -float(self.task.distance_m(obs))
        terminated = bool(self.task.success(obs))
        return obs, reward, terminated, False, {"clipped": result.clipped, "t_sim_s": result.t_sim_s}


class CargoDeliveryEnv(PlantEnv):
    """Quadrotor with a suspended load to deliver swing-free to the origin (CAFVI IV-B)."""

    task_name = "cargo"


class GroundRobotEnv(PlantEnv):
    """Planar ground robot to bring to rest at the origin."""

    task_name = "ground"


class RendezvousEnv(PlantEnv):
    """Quadrotor-load and ground robot meeting to hand the load over (CAFVI IV-C)."""

    task_name = "rendezvous"


def register_tasks() -> dict[str, str]:
    """Load every registered task, registering the Gymnasium id each declares; returns the
    tasks that did not load (name -> why), which are left out."""
    from plant.registry import load_all

    return load_all()[1]
