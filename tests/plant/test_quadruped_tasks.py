"""The quadruped navigation tasks: terminal costs of eq. (14), targets, first exit."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from controller import lmdp
from plant.quadruped import DEFAULT_LANDMARKS_M
from plant.quadruped_tasks import (
    COMPOSITE_WEIGHTS,
    TERMINAL_WIDTH_M,
    NavigationTask,
    composite_peak,
    composite_task,
    primitive_terminal_costs,
    primitive_tasks,
)

L = np.array(DEFAULT_LANDMARKS_M)
positions = st.tuples(st.floats(-2, 3), st.floats(-2, 2)).map(np.array)


def test_primitive_costs_are_zero_on_their_landmark_and_grow_quadratically():
    for i, task in enumerate(primitive_tasks()):
        assert task.terminal_cost(L[i]) == pytest.approx(0.0, abs=1e-12)
        assert np.allclose(task.target_m, L[i])
        p = L[i] + np.array([0.0, 0.3])
        assert task.terminal_cost(p) == pytest.approx(0.3**2 / (2 * TERMINAL_WIDTH_M**2))


@settings(max_examples=40, deadline=None)
@given(positions)
def test_composite_cost_is_eq_14(p):
    """exp(-g') = Σ w_i exp(-g_i), computed directly where it does not underflow."""
    task = composite_task()
    G = primitive_terminal_costs(p)
    direct = float(np.asarray(COMPOSITE_WEIGHTS) @ np.exp(-G))
    g = task.terminal_cost(p)
    if direct > 1e-300:
        assert math.exp(-g) == pytest.approx(direct, rel=1e-9)
    assert math.isfinite(g)  # the log-sum-exp form stays finite far from every landmark


def test_the_default_width_makes_the_composite_peak_one_between_landmarks_1_and_2():
    task = composite_task()
    assert np.allclose(task.target_m, (L[0] + L[1]) / 2)
    assert composite_peak(task) == pytest.approx(1.0, abs=1e-3)
    # a different width breaks that (the width was chosen for w = 0.86)
    assert composite_peak(composite_task(width_m=0.09)) < 0.5


def test_eq_14_fit_recovers_weights_of_a_composite_built_from_the_primitives():
    P = np.column_stack([np.full(41, 1.5), np.linspace(-1, 1, 41)])
    G = primitive_terminal_costs(P)
    w = np.array([0.86, 0.86, 0.0])
    fit = lmdp.fit_composite_weights(G, composite_task(w).terminal_cost(P))
    np.testing.assert_allclose(fit.w, w, atol=1e-9)


def test_distance_and_first_exit():
    task = composite_task()
    assert task.distance_m(task.target_m) == pytest.approx(0.0)
    assert task.distance_m(np.array([[1.5, -0.15], [1.5, 0.35]])) == pytest.approx([0.0, 0.5])
    assert task.goal_line_x_m == 1.5
    assert task.reached([1.5, 0.0]) and not task.reached([1.49, 0.0])
    assert task.q_step(0.5) == pytest.approx(0.5 * task.q_per_s)


@pytest.mark.parametrize(
    "kwargs, field",
    [
        ({"weights": (1.0, 0.0)}, "weights"),
        ({"weights": (0.0, 0.0, 0.0)}, "weights"),
        ({"weights": (1.0, -1.0, 0.0)}, "weights"),
        ({"weights": (1.0, 0.0, 0.0), "width_m": 0.0}, "width_m"),
        ({"weights": (1.0, 0.0, 0.0), "q_per_s": -1.0}, "q_per_s"),
        ({"weights": (1.0,), "landmarks_m": ((1.0, 2.0, 3.0),)}, "landmarks_m"),
    ],
)
def test_bad_task_definitions_name_the_field(kwargs, field):
    with pytest.raises(ValueError, match=field):
        NavigationTask("bad", **kwargs)


def test_bad_positions_are_refused():
    with pytest.raises(ValueError, match="P"):
        primitive_terminal_costs(np.array([[np.nan, 0.0]]))
    with pytest.raises(ValueError, match="width_m"):
        primitive_terminal_costs(np.zeros(2), width_m=-1)
