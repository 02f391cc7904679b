"""The learned LMDP policies of the quadruped as a plain params dict, and the function that learns them.

``learn_quadruped_params(settings, seed)`` runs the learning phases of one experiment run
(``runs.run_one`` with ``evaluate=False``): passive walks -> the three primitives (eq. 20-21)
and B (eq. 22); the exhaustive search of the value-weighted weights (eq. 18); the composite
task learned from the composite (u'*_z) and from scratch (u*_z). The dict it returns is what
``controller.lmdp_controller.quadruped_controller(policy, params)`` flies, and is JSON-able.
With the same settings, ``learn_quadruped_params(settings, seed)`` equals the ``params`` of run
0 of ``hil experiment quadruped --seed seed``.
"""

from __future__ import annotations

import json

import numpy as np

from controller import lmdp
from controller.lmdp_controller import PARAMS_FORMAT
from hil.experiments.quadruped.settings import ExperimentConfig

__all__ = ["params_dict", "learn_quadruped_params"]


def _list(a) -> list | None:
    return None if a is None else np.asarray(a, dtype=float).tolist()


def params_dict(cfg: ExperimentConfig, basis: lmdp.GaussianBasis, B, W, value_weights, composite_learning_w, scratch_w, *,
                seed: int, run: int = 0) -> dict:
    """The params of ``controller.lmdp_controller`` (format ``lmdp-quadruped/1``), JSON-able.

    ``W`` (3, N_z): primitive desirability weights; ``B`` (3, N_u): eq. (22);
    ``value_weights``: the chosen weights of eq. (18); ``composite_learning_w`` / ``scratch_w``
    (N_z,) or None: the learned corrections of u'*_z and u*_z."""
    return {
        "format": PARAMS_FORMAT,
        "task": "quadruped",
        "policy": "lmdp-composite",
        "walker": cfg.spec.to_dict(),
        "basis": {"centres": basis.centres.tolist(), "precisions": basis.precisions.tolist()},
        "B": _list(B),
        "sigma": cfg.sigma,
        "noise_std": cfg.noise_std,
        "W": _list(W),
        "composite_weights": [float(v) for v in cfg.weights],
        "value_weights": _list(value_weights),
        "composite_learning_w": _list(composite_learning_w),
        "scratch_w": _list(scratch_w),
        "z_floor": 1e-12,
        "state_names": ["p_x_m", "p_y_m", "psi_hat_rad"],
        "seed": int(seed),
        "run": int(run),
        "settings": json.loads(json.dumps(cfg.to_dict())),  # tuples as lists: the dict equals its JSON
    }


def learn_quadruped_params(settings: ExperimentConfig, seed: int, progress=None) -> dict:
    """Learn every LMDP policy of the quadruped and return the params dict (see :func:`params_dict`).

    ``settings``: an :class:`ExperimentConfig` (its ``passive_episodes``,
    ``composite_episodes``, ``value_grid`` / ``value_search_episodes`` set the budget; its
    ``seed`` is replaced by ``seed``). ``progress``: called once per episode flown (or None).
    The params also carry ``diagnostics``: condition numbers, the held-out error of the
    desirability fits and the value-weight search's scores."""
    import dataclasses

    from hil.experiments.quadruped.runs import run_one

    if not isinstance(settings, ExperimentConfig):
        raise ValueError(f"settings: expected a hil.experiments.quadruped.settings.ExperimentConfig, got {type(settings).__name__}")
    cfg = dataclasses.replace(settings, seed=int(seed), runs=1)
    out = run_one(cfg, 0, progress=progress, evaluate=False)
    params = out["params"]
    params["diagnostics"] = {
        "A_condition": out["A_condition"],
        "B_condition": out["B_condition"],
        "heldout_error": out["heldout"],
        "value_search": out["value_search"],
        "learning_episodes": out["episode_count"],
        "composite_learning_failed_solves": out["composite+learning_failed_solves"],
        "scratch_failed_solves": out["scratch_failed_solves"],
    }
    return params
