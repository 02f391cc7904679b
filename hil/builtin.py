"""The built-in CAFVI controllers as the controller side builds them, from learned θ.

The controller end (a node on the robot's computer) imports this and nothing that pulls
in pybullet: the policy evaluates Q(x, u) = θᵀF(model(x, u)) on the task's generative model
(:mod:`plant.tasks`, numpy only), never on a PyBullet world.
"""

from __future__ import annotations

import numpy as np

from controller.api import CallableController
from controller.cafvi import make_policy
from plant.registry import get_task


def policy_name(policy: str) -> str:
    """CLI name (``convex-sum``) to :mod:`controller.policies` name (``convex_sum``)."""
    return policy.replace("-", "_")


def policy_controller(task_name: str, policy: str, params: dict):
    """The built-in controller: ``policy`` on Q(x, u) = θᵀF(model(x, u)), as a controller.api.Controller,
    with the policy prepared once and Q through the task's ``next_features`` where it has them
    (:func:`controller.cafvi.make_policy`: the same inputs, chosen faster)."""
    task = get_task(task_name)
    act = make_policy(task.model_step, task.features, np.asarray(params["theta"], dtype=float), policy_name(policy),
                      task.cmd_lo, task.cmd_hi, next_features=task.next_features)
    return CallableController(lambda obs, t_s: act(obs))  # act takes x as a float array (converted if it must)
