"""plant: PyBullet worlds, simplified generative models and the plant process's loop.

    import plant
    with plant.make_world("cargo", physics_hz=1000.0) as world:
        x = world.reset(seed=0)
        result = world.step([0.5, 0.0, 0.0], 0.02)   # hold 20 ms = 20 physics steps
        x = world.observe()

A task's declaration (:class:`plant.tasks.Task`, found by :mod:`plant.registry` through the
``hil.tasks`` entry points) names its world (all follow :class:`plant.world.World`): the
built-ins ``"cargo"`` (quadrotor with a suspended load, :mod:`plant.quadrotor`),
``"ground"`` (:mod:`plant.ground`), ``"rendezvous"`` (:mod:`plant.rendezvous`) and
``"quadruped"`` (:mod:`plant.quadruped`). Models and tasks for learning:
:mod:`plant.models`, :mod:`plant.tasks` (numpy only).

Importing ``plant`` registers the Gymnasium environments ``hil/CargoDelivery-v0``,
``hil/GroundRobot-v0``, ``hil/Rendezvous-v0`` and ``hil/SpringDog-v0`` (lazily, by
entry-point string: pybullet is imported only when a world or env is made).
"""

from __future__ import annotations

from plant.world import StepResult, World, readonly

__all__ = ["StepResult", "World", "make_world"]

# Gymnasium ids whose env is not a plant.envs.PlantEnv over a task (the tasks' own ids are
# declared with them, plant.tasks.Task.gym_id)
ENVS: dict[str, tuple[str, int | None]] = {  # id -> (entry point, max_episode_steps)
    "hil/SpringDog-v0": ("plant.quadruped:SpringDogEnv", None),
}

_INTERFACE = ("obs_names", "obs_units", "cmd_names", "cmd_units", "cmd_lo", "cmd_hi")


def world_class(task: str) -> type[World]:
    """The World subclass ``task``'s declaration names (imports its module: pybullet)."""
    from plant.registry import get_task

    return _world_class(get_task(task))


def _world_class(decl) -> type[World]:
    from plant.registry import import_named
    from plant.tasks import TaskError

    cls = import_named(decl.world, f"task {decl.name!r}: world={decl.world!r}")
    if not (isinstance(cls, type) and issubclass(cls, World)):
        raise TaskError(f"task {decl.name!r}: world={decl.world!r} is not a plant.world.World subclass")
    return cls


def make_world(task: str, *, physics_hz: float = 1000.0, gui: bool = False, **options) -> World:
    """A new world for ``task`` with its own physics client (DIRECT unless ``gui``).

    ``options`` go to the world's constructor (e.g. ``body_kg`` for "cargo"); an
    unknown option raises TypeError naming it. A world that leaves its interface
    (``obs_names`` ... ``cmd_hi``) empty gets it from the task's declaration; one that
    declares it must agree with the declaration (:class:`~plant.tasks.TaskError` otherwise).
    """
    from plant.registry import get_task
    from plant.tasks import TaskError

    decl = get_task(task)
    world = _world_class(decl)(physics_hz=physics_hz, gui=gui, **options)
    for field in _INTERFACE:
        declared, has = getattr(decl, field), getattr(world, field, ())
        if field in ("cmd_lo", "cmd_hi"):
            declared, has = [float(v) for v in declared], [float(v) for v in has]
        else:
            declared, has = tuple(declared), tuple(has)
        if not has:
            setattr(world, field, readonly(declared) if field in ("cmd_lo", "cmd_hi") else declared)
        elif has != declared:
            world.close()
            raise TaskError(f"task {decl.name!r}: its world {decl.world} has {field}={list(has)}, "
                            f"the declaration {list(declared)}")
    if decl.failsafe is not None:
        world.failsafe = decl.failsafe_input()
    return world


def _register_envs() -> None:
    try:
        import gymnasium
    except ImportError:  # pragma: no cover - gymnasium is a dependency
        return
    for env_id, (entry_point, max_steps) in ENVS.items():
        if env_id not in gymnasium.registry:
            gymnasium.register(id=env_id, entry_point=entry_point, max_episode_steps=max_steps)
    from plant import registry, tasks

    for task in (tasks.cargo, tasks.ground, tasks.rendezvous):  # the built-ins' ids, without scanning entry points
        registry._register_gym(task.name, task)


_register_envs()
