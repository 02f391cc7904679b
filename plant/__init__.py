"""plant: PyBullet worlds, simplified generative models and the plant process's loop.

    import plant
    with plant.make_world("cargo", physics_hz=1000.0) as world:
        x = world.reset(seed=0)
        result = world.step([0.5, 0.0, 0.0], 0.02)   # hold 20 ms = 20 physics steps
        x = world.observe()

Worlds (all follow :class:`plant.world.World`): ``"cargo"`` (quadrotor with a suspended
load, :mod:`plant.quadrotor`), ``"ground"`` (:mod:`plant.ground`), ``"rendezvous"``
(:mod:`plant.rendezvous`), ``"quadruped"`` (:mod:`plant.quadruped`). Models and tasks
for learning: :mod:`plant.models`, :mod:`plant.tasks` (numpy only).

Importing ``plant`` registers the Gymnasium environments ``hil/CargoDelivery-v0``,
``hil/GroundRobot-v0``, ``hil/Rendezvous-v0`` and ``hil/SpringDog-v0`` (lazily, by
entry-point string: pybullet is imported only when a world or env is made).
"""

from __future__ import annotations

import importlib

from plant.world import StepResult, World

__all__ = ["WORLDS", "StepResult", "World", "make_world"]

# task -> "module:class"; modules are imported on first use (they import pybullet).
WORLDS: dict[str, str] = {
    "cargo": "plant.quadrotor:QuadrotorWorld",
    "ground": "plant.ground:GroundWorld",
    "rendezvous": "plant.rendezvous:RendezvousWorld",
    "quadruped": "plant.quadruped:QuadrupedWorld",
}

ENVS: dict[str, tuple[str, int | None]] = {  # id -> (entry point, max_episode_steps)
    "hil/CargoDelivery-v0": ("plant.envs:CargoDeliveryEnv", 1500),  # 30 s at 50 Hz
    "hil/GroundRobot-v0": ("plant.envs:GroundRobotEnv", 1500),
    "hil/Rendezvous-v0": ("plant.envs:RendezvousEnv", 1500),
    "hil/SpringDog-v0": ("plant.quadruped:SpringDogEnv", None),
}


def world_class(task: str) -> type[World]:
    """The World subclass for ``task`` (imports its module)."""
    if not isinstance(task, str) or task not in WORLDS:
        raise ValueError(f"task={task!r}: expected one of {', '.join(WORLDS)}")
    module, _, name = WORLDS[task].partition(":")
    return getattr(importlib.import_module(module), name)


def make_world(task: str, *, physics_hz: float = 1000.0, gui: bool = False, **options) -> World:
    """A new world for ``task`` with its own physics client (DIRECT unless ``gui``).

    ``options`` go to the world's constructor (e.g. ``body_kg`` for "cargo"); an
    unknown option raises TypeError naming it.
    """
    return world_class(task)(physics_hz=physics_hz, gui=gui, **options)


def _register_envs() -> None:
    try:
        import gymnasium
    except ImportError:  # pragma: no cover - gymnasium is a dependency
        return
    for env_id, (entry_point, max_steps) in ENVS.items():
        if env_id not in gymnasium.registry:
            gymnasium.register(id=env_id, entry_point=entry_point, max_episode_steps=max_steps)


_register_envs()
