"""Tasks are found through the ``hil.tasks`` entry points (the built-ins too) or as
``package.module:name``; a broken plug-in is refused with one line naming it; every
declaration agrees with its world; a declaration imports without pybullet or gymnasium."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

import plant
from plant.registry import fingerprint, get_task, load_all, task_names
from plant.tasks import Task, TaskError
from tests.user_package import write_user_package

ROBOT = '''
import numpy as np
from plant.tasks import Task

def _dist(x):
    return np.abs(np.asarray(x)[..., 0])

def make(name="slider"):
    return Task(name=name, obs_names=("x", "v"), obs_units=("m", "m/s"), cmd_names=("a",), cmd_units=("m/s^2",),
                cmd_lo=np.array([-1.0]), cmd_hi=np.array([1.0]), world="plant.ground:GroundWorld",
                sample_start=lambda rng, n: np.zeros((n, 2)), success=lambda x: _dist(x) < 0.01, distance_m=_dist)

TASK = make()
NOT_A_TASK = 42
WRONG_NAME = make("other")
'''


@pytest.fixture
def robot_pkg(tmp_path, monkeypatch):
    """A user's package ``myrobot`` in a folder, registered by an entry point of its own
    distribution (a dist-info folder on sys.path, as pip would leave it)."""
    write_user_package(tmp_path, "myrobot", {"__init__.py": ROBOT,
                                             "broken.py": "raise RuntimeError('the URDF is missing')\n"},
                       {"slider": "myrobot:TASK", "slider2": "myrobot:make", "notatask": "myrobot:NOT_A_TASK",
                        "misnamed": "myrobot:WRONG_NAME", "broken": "myrobot.broken:TASK"})
    monkeypatch.syspath_prepend(str(tmp_path))
    from plant import registry

    registry._load.cache_clear()
    yield tmp_path
    registry._load.cache_clear()
    for mod in [m for m in sys.modules if m == "myrobot" or m.startswith("myrobot.")]:
        del sys.modules[mod]


def test_the_built_ins_are_registered_entry_points():
    assert {"cargo", "ground", "rendezvous", "quadruped"} <= set(task_names())
    for name in ("cargo", "ground", "rendezvous", "quadruped"):
        assert isinstance(get_task(name), Task) and get_task(name) is get_task(name)


@pytest.mark.parametrize("name", ["cargo", "ground", "rendezvous", "quadruped"])
def test_every_built_in_world_agrees_with_its_declaration(name):
    t = get_task(name)
    with plant.make_world(name) as world:
        assert tuple(world.obs_names) == t.obs_names and tuple(world.cmd_names) == t.cmd_names
        assert tuple(world.obs_units) == t.obs_units and tuple(world.cmd_units) == t.cmd_units
        assert np.array_equal(world.cmd_lo, t.cmd_lo) and np.array_equal(world.cmd_hi, t.cmd_hi)
        assert world.failsafe_command().tolist() == t.failsafe_input().tolist()


def test_a_users_task_by_entry_point_and_by_module(robot_pkg):
    assert {"slider", "slider2", "broken"} <= set(task_names())
    assert get_task("slider").obs_names == ("x", "v")
    assert get_task("myrobot:TASK").name == "slider"
    with pytest.raises(TaskError, match="declares name='slider'"):
        get_task("slider2")  # a callable returning a Task is taken; its name must be the entry point's


@pytest.mark.parametrize("name, why", [
    ("notatask", r"task 'notatask' \(entry point 'myrobot:NOT_A_TASK' of myrobot\): is a int, expected a plant.tasks.Task"),
    ("misnamed", r"declares name='other'; the entry point and the declaration must agree"),
    ("broken", r"cannot import 'myrobot.broken': RuntimeError: the URDF is missing"),
    ("myrobot:NOPE", r"task 'myrobot:NOPE': module 'myrobot' has no 'NOPE'"),
    ("nomodule:TASK", r"task 'nomodule:TASK': cannot import 'nomodule': ModuleNotFoundError"),
])
def test_a_broken_plug_in_is_refused_with_one_line_naming_it(robot_pkg, name, why):
    with pytest.raises(TaskError, match=why) as exc:
        get_task(name)
    assert "\n" not in str(exc.value)


def test_load_all_keeps_the_good_and_says_why_of_the_others(robot_pkg):
    good, broken = load_all()
    assert {"cargo", "slider"} <= set(good) and {"broken", "notatask", "misnamed"} <= set(broken)


def test_a_world_that_disagrees_with_its_declaration_is_refused(robot_pkg):
    # the slider's declaration names the ground robot's world, which declares 4 states of its own
    with pytest.raises(TaskError, match=r"task 'slider': its world plant.ground:GroundWorld has obs_names="):
        plant.make_world("slider")


@pytest.mark.parametrize("field, value, why", [
    ("obs_units", ("m",), "expected one unit string per name of obs_names"),
    ("cmd_lo", np.array([2.0]), "lo < hi"),
    ("world", "plant.ground.GroundWorld", "expected 'module:Class'"),
    ("learner", "cafvi", "'cafvi' learns on the generative model: declare model_step, reward, features, sample_states"),
    ("failsafe", (5.0,), "inside the command box"),
    ("name", "my robot", "expected an identifier"),
])
def test_a_bad_declaration_is_refused_naming_the_field(field, value, why):
    with pytest.raises(TaskError, match=why) as exc:
        _declare(**{field: value})
    assert field in str(exc.value) or field == "name"


def _declare(**kw) -> Task:
    base = dict(name="slider", obs_names=("x", "v"), obs_units=("m", "m/s"), cmd_names=("a",), cmd_units=("m/s^2",),
                cmd_lo=np.array([-1.0]), cmd_hi=np.array([1.0]), world="plant.ground:GroundWorld",
                sample_start=None, success=lambda x: x[..., 0] == 0, distance_m=lambda x: x[..., 0])
    return Task(**{**base, **kw})


def test_fingerprint_follows_the_declaration():
    a, b = _declare(), _declare(cmd_hi=np.array([2.0]))
    assert fingerprint(a) != fingerprint(b) and fingerprint(a) == fingerprint(_declare())


def test_declarations_import_without_pybullet_or_gymnasium():
    # as on a controller node's host, which has neither (docs/node-requirements.txt): importing them fails
    code = ("import sys; sys.modules['pybullet'] = sys.modules['gymnasium'] = None; "
            "from plant.registry import load_all; good, broken = load_all(); assert not broken, broken; "
            "assert {'cargo', 'ground', 'rendezvous', 'quadruped'} <= set(good)")
    subprocess.run([sys.executable, "-c", code], check=True, timeout=120)
