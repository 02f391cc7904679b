"""``hil tasks`` lists what is registered (a user's installed package too) and what each task
declares; a broken plug-in is named with one line, by ``hil tasks`` and at the edge of ``hil
run`` / ``hil learn``; a task named by module flies like a built-in."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

from tests.hil.test_refused_at_the_edge import error_lines
from tests.user_package import write_user_package

PLUGIN = '''
import dataclasses
from plant.tasks import ground

TASK = dataclasses.replace(ground, name="skid", description="the ground robot, registered by another package", gym_id=None)
'''


@pytest.fixture
def user_site(tmp_path):
    """A folder on PYTHONPATH holding a user's package ``skidbot`` and its distribution's entry
    points (as pip leaves them): one good task and one whose module fails to import."""
    return write_user_package(tmp_path / "site", "skidbot", {"__init__.py": PLUGIN, "broken.py": "import no_such_dependency\n"},
                              {"skid": "skidbot:TASK", "wreck": "skidbot.broken:TASK"})


def hil_with(site, *args, cwd):
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(site), os.environ.get("PYTHONPATH", "")])}
    return subprocess.run([sys.executable, "-m", "hil", *args], cwd=cwd, env=env, capture_output=True, text=True,
                          timeout=180)


def test_hil_tasks_lists_the_built_ins_and_a_users_and_names_the_broken_one(user_site, tmp_path):
    r = hil_with(user_site, "tasks", cwd=tmp_path)
    names = [line.split()[0] for line in r.stdout.splitlines()]
    assert names == ["cargo", "ground", "quadruped", "rendezvous", "skid", "wreck"], r.stdout
    wreck = [line for line in r.stdout.splitlines() if line.startswith("wreck")]
    assert "cannot be loaded" in wreck[0] and "cannot import 'skidbot.broken': ModuleNotFoundError" in wreck[0]
    assert r.returncode == 1  # one registered task does not load
    r = hil_with(user_site, "tasks", "skid", cwd=tmp_path)
    assert r.returncode == 0 and "task skid: the ground robot, registered by another package" in r.stdout
    assert "skidbot:TASK (skidbot)" in r.stdout and "px [m], py [m], vx [m/s], vy [m/s]" in r.stdout


@pytest.mark.parametrize("command", [["tasks", "wreck"], ["run", "--task", "wreck", "--out", "OUT"],
                                     ["learn", "--task", "wreck"]])
def test_a_broken_plug_in_is_refused_at_the_edge_with_one_line(user_site, tmp_path, command):
    command = [str(tmp_path / "out") if a == "OUT" else a for a in command]
    r = hil_with(user_site, *command, cwd=tmp_path)
    lines = error_lines(r)
    assert r.returncode == 2 and len(lines) == 1, r.stderr
    assert "task 'wreck' (entry point 'skidbot.broken:TASK' of skidbot)" in lines[0] and "no_such_dependency" in lines[0]
    assert not (tmp_path / "out").exists()


def test_a_registered_plug_in_task_flies_and_is_reported_like_a_built_in(user_site, tmp_path):
    out = tmp_path / "run"
    r = hil_with(user_site, "run", "--task", "skid", "--policy", "zero", "--mode", "lockstep", "--duration", "1",
                 "--link", "can", "--out", str(out), cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    m = json.loads((out / "metrics.json").read_text())
    assert m["task"] == "skid" and m["ticks"] == 50 and m["completed"] is False
    assert m["final_distance_m"] == pytest.approx(3.0, abs=1e-6)  # the ground robot's start, 3 m out, and no input
    assert m["plots"] == ["trajectory.png", "path.png", "latency.png", "compute.png"]  # its declaration's plots
    assert json.loads((out / "plant_info.json").read_text())["obs_names"] == ["px", "py", "vx", "vy"]
