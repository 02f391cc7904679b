"""The learned LMDP policies of the quadruped as a plain params dict: what
``controller.lmdp_controller.quadruped_controller(policy, params)`` flies, JSON-able."""

from __future__ import annotations

import json

import numpy as np

from controller import lmdp
from controller.lmdp_controller import PARAMS_FORMAT
from hil.learn_lmdp.settings import ExperimentConfig

__all__ = ["params_dict"]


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
