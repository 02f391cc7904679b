"""Tasks: reward, basis, samplers, the strict success set and Table III's metrics."""

from __future__ import annotations

import math
import subprocess
import sys

import numpy as np
import pytest

from plant import models, tasks
from plant.registry import get_task

DEG = math.pi / 180


def test_names_and_bad_name():
    from plant.registry import task_names

    assert task_names() == ("cargo", "ground", "quadruped", "rendezvous")
    for name in task_names():
        task = get_task(name)
        assert task.name == name and len(task.obs_names) == len(task.obs_units) == task.obs_dim
        assert task.cmd_lo.shape == task.cmd_hi.shape == (task.cmd_dim,)
        assert task.control_dt_s == 0.02
    with pytest.raises(tasks.TaskError, match="task='boat': not a registered task; expected one of cargo, ground, quadruped, "
                                              "rendezvous"):
        get_task("boat")
    with pytest.raises(ValueError, match="task="):
        get_task(["cargo"])


def test_importable_without_pybullet():
    code = "import sys, plant, plant.tasks, plant.models; assert 'pybullet' not in sys.modules, 'pybullet imported'"
    subprocess.run([sys.executable, "-c", code], check=True)


def test_cargo_model_step_is_eq16_at_50_hz():
    task = get_task("cargo")
    rng = np.random.default_rng(0)
    x, u = task.sample_states(rng, 5), rng.uniform(-3, 3, size=(5, 3))
    np.testing.assert_array_equal(task.model_step(x, u), models.cargo_step(x, u, dt_s=0.02))
    assert task.obs_names == ("px", "py", "pz", "vx", "vy", "vz", "theta", "phi", "dtheta", "dphi")
    np.testing.assert_array_equal(task.cmd_hi, [3, 3, 3])


def test_cargo_reward_and_features():
    task = get_task("cargo")
    x = np.array([[1.0, 2.0, 2.0, 0.0, 3.0, 4.0, 0.1, 0.2, 0.0, 0.5]])
    np.testing.assert_allclose(task.features(x), [[9.0, 25.0, 0.05, 0.25]])
    np.testing.assert_allclose(task.reward(x), [-9.0 - tasks.SWING_WEIGHT * 0.05])
    assert task.reward(np.zeros(10)) == 0.0
    assert task.features(np.zeros((2, 3, 10))).shape == (2, 3, 4)


@pytest.mark.parametrize("name", ["cargo", "rendezvous"])
def test_next_features_are_the_basis_at_the_model_step_bit_for_bit(name):
    task = get_task(name)
    n, d = task.obs_dim, task.cmd_dim
    rng = np.random.default_rng(sum(map(ord, name)))
    X = task.sample_states(rng, 60)
    X[:15] *= 3.0  # beyond the learning box
    X[15:20] = 0.0
    X[20:30, 6:] = -0.0
    X[30:40] = rng.uniform(-4, 4, size=(10, n)) * rng.integers(0, 2, size=(10, n))  # g_z, g_vz off their plane too
    for x in X:
        phi_x = task.next_features(x)
        for m in (1, 2, 3, 3 * d, tasks.FEW_INPUTS, tasks.FEW_INPUTS + 1):  # the last through numpy
            U = rng.uniform(-3.0, 3.0, size=(m, d)) * rng.integers(0, 2, size=(m, d))
            U[rng.random(U.shape) < 0.2] = -0.0
            expected = task.features(task.model_step(np.broadcast_to(x, (m, n)), U))
            assert phi_x(U).tobytes() == expected.tobytes(), (x.tolist(), U.tolist())
        U32 = rng.uniform(-3.0, 3.0, size=(4, d)).astype(np.float32)  # not float64: through numpy
        assert phi_x(U32).tobytes() == task.features(task.model_step(np.broadcast_to(x, (4, n)), U32)).tobytes()


def test_next_features_are_for_one_state():
    assert get_task("ground").next_features is None
    with pytest.raises(ValueError, match=r"x has shape \(2, 16\): expected one state of shape \(16,\)"):
        get_task("rendezvous").next_features(np.zeros((2, 16)))
    with pytest.raises(ValueError, match=r"x has shape \(16,\): expected one state of shape \(10,\)"):
        get_task("cargo").next_features(np.zeros(16))


def test_cargo_success_set_is_the_papers_strict_one():
    task = get_task("cargo")
    edge = np.zeros(10)
    edge[0], edge[3], edge[6], edge[8] = 0.010, 0.025, 1.0 * DEG, 5.0 * DEG
    assert task.success(edge)
    for i, limit in ((0, 0.010), (4, 0.025), (7, 1.0 * DEG), (9, 5.0 * DEG)):
        x = np.zeros(10)
        x[i] = limit * 1.001
        assert not task.success(x), task.obs_names[i]
    # the norms, not the components, are bounded
    x = np.zeros(10)
    x[0:3] = 0.009
    assert not task.success(x)
    assert task.success(np.zeros((3, 10))).shape == (3,)


def test_cargo_samplers():
    task = get_task("cargo")
    starts = task.sample_start(np.random.default_rng(1), 200)
    np.testing.assert_allclose(np.linalg.norm(starts[:, 0:3], axis=1), 3.0)
    assert np.all(starts[:, 3:] == 0.0)
    assert np.min(starts[:, 2]) < -1 and np.max(starts[:, 2]) > 1  # all directions
    assert np.array_equal(starts, task.sample_start(np.random.default_rng(1), 200))
    states = task.sample_states(np.random.default_rng(2), 5000)
    bounds = np.array([4.0] * 3 + [3.0] * 3 + [30 * DEG] * 2 + [120 * DEG] * 2)
    assert states.shape == (5000, 10)
    assert np.all(np.abs(states) <= bounds)
    assert np.all(np.abs(states).max(axis=0) > 0.95 * bounds)
    with pytest.raises(ValueError, match="count"):
        task.sample_states(np.random.default_rng(0), -1)


def trajectory(dt=0.02, seconds=4.0, reach_at=2.0):
    t = np.arange(0, seconds + dt / 2, dt)
    X = np.zeros((t.size, 10))
    decay = np.clip(1 - t / reach_at, 0, None)
    X[:, 0] = 3.0 * decay
    X[:, 6] = 10 * DEG * np.sin(2 * math.pi * t) * decay
    return t, X


def test_metrics_of_a_trajectory_that_arrives():
    task = get_task("cargo")
    t, X = trajectory()
    m = task.metrics(t, X)
    assert set(m) == {"completed", "time_to_goal_s", "final_distance_m", "final_swing_deg", "max_swing_deg"}
    assert m["completed"] is True
    first = np.flatnonzero(task.success(X))[0]
    assert m["time_to_goal_s"] == pytest.approx(t[first])
    assert 1.95 < m["time_to_goal_s"] <= 2.0
    assert m["final_distance_m"] == 0.0 and m["final_swing_deg"] == 0.0
    assert m["max_swing_deg"] == pytest.approx(np.max(np.abs(X[:, 6])) / DEG)
    m_late = task.metrics(t + 5.0, X)  # measured from the first sample
    assert m_late["time_to_goal_s"] == pytest.approx(m["time_to_goal_s"])


def test_metrics_of_a_trajectory_that_never_arrives():
    task = get_task("cargo")
    t, X = trajectory(reach_at=10.0)
    m = task.metrics(t, X)
    assert m["completed"] is False and math.isnan(m["time_to_goal_s"])
    assert m["final_distance_m"] == pytest.approx(3.0 * (1 - 4.0 / 10.0))


def test_metrics_refuse_mismatched_input():
    task = get_task("cargo")
    t, X = trajectory()
    with pytest.raises(ValueError, match="X has shape"):
        task.metrics(t, X[:-1])
    with pytest.raises(ValueError, match="increasing"):
        task.metrics(t[::-1], X)
    with pytest.raises(ValueError, match="t_s has shape"):
        task.metrics(np.array([]), X[:0])


def test_ground_task():
    task = get_task("ground")
    np.testing.assert_array_equal(task.cmd_hi, [1.5, 1.5])
    starts = task.sample_start(np.random.default_rng(0), 50)
    np.testing.assert_allclose(np.hypot(starts[:, 0], starts[:, 1]), 3.0)
    assert task.success(np.array([0.01, 0, 0, 0.025])) and not task.success(np.array([0.0, 0, 0.03, 0]))
    t = np.arange(3) * 0.02
    m = task.metrics(t, np.array([[1.0, 0, 0, 0], [0.5, 0, 0, 0], [0.0, 0, 0, 0]]))
    assert m["completed"] and m["time_to_goal_s"] == pytest.approx(0.04)
    assert math.isnan(m["final_swing_deg"]) and math.isnan(m["max_swing_deg"])  # no load


def test_rendezvous_task():
    task = get_task("rendezvous")
    assert task.obs_dim == 16 and task.cmd_dim == 5
    np.testing.assert_array_equal(task.cmd_hi, [3, 3, 3, 1.5, 1.5])
    goal = np.zeros(16)
    goal[10:12] = [2.0, -1.0]
    goal[0:3] = goal[10:13] + [0, 0, models.TETHER_M]  # load resting on the hand-over point
    assert task.success(goal)
    assert task.reward(goal) == pytest.approx(0.0, abs=1e-12)
    np.testing.assert_allclose(task.features(goal), np.zeros(5), atol=1e-24)
    moving = goal.copy()
    moving[13] = 0.03  # the ground robot must be at rest too
    assert not task.success(moving) and task.reward(moving) < 0
    starts = task.sample_start(np.random.default_rng(3), 100)
    np.testing.assert_allclose(np.linalg.norm(tasks.handover_offset(starts), axis=1), 3.0)
    assert np.all(tasks.handover_offset(starts)[:, 2] >= 0)  # the load starts above the deck
    states = task.sample_states(np.random.default_rng(4), 1000)
    assert np.all(states[:, 12] == tasks.HANDOVER_Z_M) and np.all(states[:, 15] == 0)
    step = task.model_step(states, np.zeros((1000, 5)))
    assert np.all(step[:, 12] == tasks.HANDOVER_Z_M) and np.all(step[:, 15] == 0)
    m = task.metrics(np.array([0.0, 0.02]), np.stack([starts[0], goal]))
    assert m["completed"] and m["time_to_goal_s"] == pytest.approx(0.02) and m["final_distance_m"] == 0.0
