"""Where tasks are found: the ``hil.tasks`` entry-point group, or ``"package.module:name"``.

A package declares its tasks in its ``pyproject.toml``::

    [project.entry-points."hil.tasks"]
    crane = "my_robot.crane:TASK"

and ``hil run --task crane`` flies it once the package is installed. The object an entry
point names is a :class:`plant.tasks.Task`, or a callable that returns one. The built-in
tasks are registered in this project's own ``pyproject.toml`` the same way. A task can also
be named without registering it, as ``"package.module:name"`` importable from the current
folder (the way ``--controller`` names a plug-in).

A task that cannot be loaded (its module fails to import, the object is not a Task, its
declaration does not check, its name differs from its entry point's) is refused with
:class:`~plant.tasks.TaskError`, one line naming it; the other tasks still load.

Loading a task imports its declaration's module, which must not import pybullet (the
controller's host has none): the world is named, not imported (:class:`plant.tasks.Task`).
"""

from __future__ import annotations

import functools
import hashlib
import importlib
import importlib.metadata
import importlib.util
import inspect
import logging
import sys
from pathlib import Path

from plant.tasks import CALLABLES, Task, TaskError

log = logging.getLogger(__name__)

GROUP = "hil.tasks"


def entry_points() -> dict[str, importlib.metadata.EntryPoint]:
    """The registered tasks' entry points by name (loading none of them)."""
    return {ep.name: ep for ep in importlib.metadata.entry_points(group=GROUP)}


def task_names() -> tuple[str, ...]:
    """The registered tasks' names, in name order (loading none of them)."""
    return tuple(sorted(entry_points()))


def _as_task(obj: object, where: str) -> Task:
    if not isinstance(obj, Task) and callable(obj) and not isinstance(obj, type):
        try:
            obj = obj()
        except TaskError as exc:
            raise TaskError(f"{where}: {exc}") from None
        except Exception as exc:
            raise TaskError(f"{where}: building the task failed: {type(exc).__name__}: {exc}") from None
    if not isinstance(obj, Task):
        what = f"the class {obj.__name__}" if isinstance(obj, type) else f"a {type(obj).__name__}"
        raise TaskError(f"{where}: is {what}, expected a plant.tasks.Task (or a callable returning one)")
    return obj


def import_named(spec: str, where: str) -> object:
    """The object ``"package.module:name"`` names (a task, its world, its plot or scene
    function); :class:`~plant.tasks.TaskError` beginning with ``where`` if there is none."""
    module, _, attr = spec.partition(":")
    if not module or not attr:
        raise TaskError(f"{where}: {spec!r}: expected 'package.module:name'")
    if "/" in module or module.endswith(".py"):  # a file's path typed for its module
        dotted = module.removesuffix(".py").strip("/").replace("/", ".")
        raise TaskError(f"{where}: {module!r} is a file path: expected a module name importable from the current "
                        f"folder, e.g. '{dotted}:{attr}'")
    try:
        mod = importlib.import_module(module)
    except TaskError as exc:
        raise TaskError(f"{where}: {exc}") from None
    except Exception as exc:  # a plug-in's import can fail any way
        raise TaskError(f"{where}: cannot import {module!r}: {type(exc).__name__}: {exc}") from None
    try:
        return functools.reduce(getattr, attr.split("."), mod)
    except AttributeError:
        raise TaskError(f"{where}: module {module!r} has no {attr!r}") from None


@functools.cache
def _load(name: str) -> Task:
    if ":" in name:
        # like a --controller plug-in: importable from the current folder
        here = str(Path.cwd())
        added = here not in sys.path
        if added:
            sys.path.insert(0, here)
        try:
            task = _as_task(import_named(name, f"task {name!r}"), f"task {name!r}")
        finally:
            if added:
                sys.path.remove(here)
        return task
    eps = entry_points()
    ep = eps.get(name)
    if ep is None:
        known = ", ".join(sorted(eps)) or "none (is the project installed? pip install -e .)"
        raise TaskError(f"task={name!r}: not a registered task; expected one of {known}, or 'package.module:name'")
    where = f"task {name!r} (entry point {ep.value!r} of {ep.dist.name if ep.dist else 'an installed package'})"
    task = _as_task(import_named(ep.value, where), where)
    if task.name != name:
        raise TaskError(f"{where}: declares name={task.name!r}; the entry point and the declaration must agree")
    return task


def get_task(name: str) -> Task:
    """The task ``name`` names (see the module docstring); :class:`~plant.tasks.TaskError` if none."""
    if not isinstance(name, str) or not name:
        raise TaskError(f"task={name!r}: expected a task name (hil tasks lists them) or 'package.module:name'")
    task = _load(name)
    _register_gym(name, task)
    return task


def load_all() -> tuple[dict[str, Task], dict[str, str]]:
    """Every registered task that loads, and why each other one does not (name -> one line)."""
    good, broken = {}, {}
    for name in task_names():
        try:
            good[name] = get_task(name)
        except TaskError as exc:
            broken[name] = str(exc)
    return good, broken


def fingerprint(task: Task) -> str:
    """A digest of the task's declaration and the source of every module its callables and
    world come from, so that editing a task (its model, basis, reward, samplers, world) changes
    the learning cache's key (:func:`hil.learn.cache_path`)."""
    h = hashlib.sha256()
    files: set[str] = set()
    for field in CALLABLES:
        fn = getattr(task, field)
        while isinstance(fn, functools.partial):
            fn = fn.func
        mod = inspect.getmodule(fn) if fn is not None else None
        if mod is not None and getattr(mod, "__file__", None):
            files.add(mod.__file__)
    world_module = task.world.partition(":")[0]
    spec = importlib.util.find_spec(world_module) if _importable(world_module) else None
    if spec is not None and spec.origin:
        files.add(spec.origin)
    for f in sorted(files):
        h.update(f.rsplit("/", 1)[-1].encode())
        h.update(Path(f).read_bytes())
    h.update(repr((task.name, task.obs_names, task.obs_units, task.cmd_names, task.cmd_units,
                   [float(v) for v in task.cmd_lo], [float(v) for v in task.cmd_hi], task.feature_names,
                   task.control_dt_s, task.learner, task.failsafe)).encode())
    return h.hexdigest()[:16]


def _importable(module: str) -> bool:
    try:
        return importlib.util.find_spec(module) is not None
    except (ImportError, ValueError):
        return False


_REGISTERED_GYM: set[str] = set()


def _register_gym(name: str, task: Task) -> None:
    """Register the task's Gymnasium id (``plant.envs.PlantEnv`` over its world) when the task
    is loaded in a process that uses Gymnasium (:func:`plant.envs.register_tasks` loads all)."""
    if task.gym_id is None or task.gym_id in _REGISTERED_GYM or sys.modules.get("gymnasium") is None:
        return  # a process that has not imported Gymnasium (a controller host may lack it) needs no id
    _REGISTERED_GYM.add(task.gym_id)
    import gymnasium
    if task.gym_id in gymnasium.registry:
        return
    steps = int(round(task.horizon_s / task.control_dt_s))
    gymnasium.register(id=task.gym_id, entry_point="plant.envs:PlantEnv", kwargs={"task_name": name},
                       max_episode_steps=steps)
