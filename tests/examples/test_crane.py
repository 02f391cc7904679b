"""The bring-your-own-robot example (examples/crane.py): declared in one file, loaded like a
built-in, its model against its PyBullet world, learned with CAFVI and flown over Zenoh and CAN."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from examples import crane as example
from hil import logs
from hil.config import RunConfig
from hil.lifecycle.pair import launch
from hil.learn import LearnSettings, learn_params
from plant import make_world
from plant.registry import fingerprint, get_task

TASK = "examples.crane:crane"
ROOT = Path(__file__).resolve().parents[2]


def test_the_declaration_and_the_controller_side_load_without_pybullet_or_gymnasium():
    code = (
        "import sys; sys.modules['pybullet'] = sys.modules['gymnasium'] = None\n"
        "import numpy as np\n"
        "from plant.registry import get_task\n"
        f"t = get_task({TASK!r})\n"
        "from hil.builtin import policy_controller\n"
        f"c = policy_controller({TASK!r}, 'convex-sum', {{'theta': [-98.0, -1.5, -280.0, -1.8]}})\n"
        "u = c.act(np.array([1.0, 0.0, 0.0, 0.0]), 0.0)\n"
        "print(t.name, t.obs_names, float(u[0]), sorted(m for m, v in sys.modules.items() if m.startswith('pybullet') and v is not None))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    name, rest = out.stdout.split(" ", 1)
    assert name == "crane"
    assert "('x', 'xdot', 'phi', 'phidot')" in rest
    u = float(rest.split(")")[1].split()[0])
    assert -1.0 <= u < 0.0  # 1 m to the right of the goal: the trolley starts towards it
    assert rest.rstrip().endswith("[]")  # no pybullet module was imported (pybullet_data neither)


def test_it_is_found_by_module_name():
    t = get_task(TASK)
    assert t is example.crane and t.name == "crane" and t.learner == "cafvi"
    assert t.plots == ("examples.crane:swing_plot",) and t.gym_id == "hil/Crane-v0"
    assert len(fingerprint(t)) == 16


def test_the_world_is_the_urdf_as_the_model_reads_it_and_agrees_with_the_declaration():
    t = get_task(TASK)
    with make_world(TASK) as w:
        assert (w.obs_names, w.obs_units, w.cmd_names, w.cmd_units) == (t.obs_names, t.obs_units, t.cmd_names, t.cmd_units)
        assert w.cmd_lo.tolist() == [-example.ACCEL_MPS2] and w.cmd_hi.tolist() == [example.ACCEL_MPS2]
        p = w._p
        cart, pole = (p.getDynamicsInfo(w.body, j, physicsClientId=w._cid) for j in (example.SLIDER, example.HINGE))
        assert cart[0] == example.CART_KG and pole[0] == example.POLE_KG
        assert pole[3] == (0.0, 0.0, example.POLE_COM_M)  # the centre of mass along the pole
        assert pole[2][1] == pytest.approx(example.POLE_INERTIA_KGM2, rel=1e-12)  # recomputed from the box, not the file's 1.0
        x = np.array([0.3, -0.2, 0.25, -0.4])
        assert np.allclose(w.reset(x), x, rtol=0, atol=1e-12)
        x0 = w.reset(seed=3)
        assert np.allclose(x0, t.sample_start(np.random.default_rng(3), 1)[0])
        r = w.step([2.5], 0.02)
        assert r.clipped and r.command.tolist() == [1.0]
        assert w.observe()[1] == pytest.approx(0.02, abs=1e-12)  # the trolley realises the commanded acceleration
        with pytest.raises(ValueError, match="rail"):
            w.reset([15.0, 0, 0, 0])


def test_the_model_predicts_the_world_one_step_within_what_was_measured():
    """The tolerances are about twice the largest one-step errors measured (docs/byo-robot.md):
    x by the world's semi-implicit Euler, φ and φ̇ by the model's single midpoint step. eq. (16)'s
    Taylor step (φ̈ at φ) misses φ̇ by more than this bound and would fail it."""
    t = get_task(TASK)
    rng = np.random.default_rng(7)
    X = t.sample_states(rng, 60)
    U = rng.uniform(t.cmd_lo, t.cmd_hi, size=(60, 1))
    errors = []
    with make_world(TASK) as w:
        for x, u in zip(X, U):
            w.reset(x)
            w.step(u, t.control_dt_s)
            errors.append(np.abs(w.observe() - t.model_step(x, u)))
    worst = np.max(errors, axis=0)
    assert np.all(worst <= [2e-5, 1e-9, 2e-4, 8e-4]), worst


def _learn(tmp_path) -> Path:
    params = learn_params(TASK, "convex-sum", LearnSettings(max_iterations=1000))
    path = tmp_path / "crane-params.json"
    path.write_text(json.dumps(params))
    return path


@pytest.fixture(scope="module")
def params_file(tmp_path_factory) -> Path:
    return _learn(tmp_path_factory.mktemp("crane"))


def test_a_short_cafvi_learn_is_stable_and_delivers_on_the_model(params_file):
    params = json.loads(params_file.read_text())
    assert params["stable"] and all(v < 0 for v in params["theta"]), params["verdict"]
    assert params["feature_names"] == ["x^2", "xdot^2", "phi^2", "phidot^2"]
    t = get_task(TASK)
    from hil.builtin import policy_controller

    c = policy_controller(TASK, "convex-sum", params)
    x, X = np.array([1.0, 0, 0, 0]), []
    for _ in range(1000):
        X.append(x)
        x = t.model_step(x, c.act(x, 0.0))
    m = t.metrics(np.arange(len(X)) * t.control_dt_s, np.array(X))
    assert m["completed"], m


@pytest.mark.parametrize("link", ["zenoh", "can"])
def test_it_flies_in_lockstep_and_the_report_has_its_metrics_and_its_plot(tmp_path, params_file, link, monkeypatch):
    run_dir = tmp_path / link
    cfg = RunConfig(task=TASK, policy="convex-sum", params=str(params_file), mode="lockstep", link=link,
                    duration_s=20.0, stop_on_success=True, seed=0, realtime_sched=False)
    r = launch(cfg, run_dir, plots=True)  # the params file the config names, as `hil run --params FILE`
    assert r.ok, r
    m = json.loads((run_dir / "metrics.json").read_text())
    assert m["task"] == TASK and m["link"] == link
    assert m["completed"] is True, m
    assert 0.0 < m["time_to_goal_s"] < 20.0
    assert m["stopped_by"] == "success"  # --stop-on-success ended it
    assert m["final_distance_m"] <= example.GOAL_POSITION_M and m["final_swing_deg"] <= 1.0
    assert 1.0 < m["max_swing_deg"] < 10.0  # it swings on the way, and is stopped swing-free
    assert "swing_plot.png" in m["plots"] and (run_dir / "swing_plot.png").stat().st_size > 0
    run = logs.load(run_dir)
    assert list(run.obs_names) == ["x", "xdot", "phi", "phidot"]
    assert math.isclose(run.plant["x_x"].iloc[0], 1.0, abs_tol=1e-3)
    if link == "zenoh":
        _its_own_scene_is_exported(run_dir, run, monkeypatch)


def _its_own_scene_is_exported(run_dir, run, monkeypatch):
    """The declaration's ``scene`` draws the MCAP's 3-D scene: one update per plant tick, the
    trolley's frame where the plant says the trolley was. A scene that draws a shape the
    exporter does not know costs the scene, not the export, and the export says why."""
    from hil.export import export_mcap
    from tests.hil.test_export import read_mcap

    messages = read_mcap(export_mcap(run_dir))["messages"]
    scenes = [m for _, m in messages["/scene"]]
    frames = [m for _, m in messages["/tf"]]
    assert len(scenes) == len(frames) == len(run.plant)
    assert {e.id for e in scenes[0].entities} == {"rail", "trolley", "pole", "load", "goal"}
    trolley = [t for t in frames[-1].transforms if t.child_frame_id == "trolley"][0]
    assert math.isclose(trolley.translation.x, run.plant["x_x"].iloc[-1], abs_tol=1e-9)
    monkeypatch.setattr(example, "scene", lambda x: [{"id": "hook", "kind": "blob"}])
    out = read_mcap(export_mcap(run_dir, out_path=run_dir / "broken.mcap"))
    assert "/scene" not in out["messages"]
    note = out["messages"]["/run/info"][0][1]["scene_note"]
    assert note == ("task 'examples.crane:crane': its scene examples.crane:scene failed: ValueError: scene shape 'hook' "
                    "(blob): kind='blob': expected one of cube, sphere, line, text")


def test_registered_as_an_entry_point_it_is_found_by_its_name(monkeypatch):
    from importlib.metadata import EntryPoint

    from plant import registry

    eps = {**registry.entry_points(), "crane": EntryPoint("crane", TASK, registry.GROUP)}
    monkeypatch.setattr(registry, "entry_points", lambda: eps)
    registry._load.cache_clear()
    try:
        assert registry.get_task("crane") is example.crane
        assert "crane" in registry.task_names()
        eps["grue"] = EntryPoint("grue", TASK, registry.GROUP)  # the entry point's name and the declaration's differ
        with pytest.raises(registry.TaskError, match="declares name='crane'"):
            registry.get_task("grue")
    finally:
        registry._load.cache_clear()


@pytest.mark.parametrize("name, match", [
    ("examples/crane.py:crane", r"is a file path: expected a module name importable from the current folder, "
                                r"e.g. 'examples.crane:crane'"),
    ("examples.crane:CraneWorld", r"is the class CraneWorld, expected a plant.tasks.Task"),
    ("examples.crane:nope", r"module 'examples.crane' has no 'nope'"),
])
def test_a_task_named_wrong_is_refused_with_one_line_naming_it(name, match):
    from plant.tasks import TaskError

    with pytest.raises(TaskError, match=match):
        get_task(name)
