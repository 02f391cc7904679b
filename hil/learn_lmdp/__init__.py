"""LMDP learning for the quadruped: what ``hil learn --task quadruped`` and ``hil run --policy lmdp-*`` fly.

One run of the LMDP paper's protocol (Sec. IV; :mod:`hil.learn_lmdp.runs`) without its
measuring episodes: each primitive learned on its own task (eq. 20-21, its first episodes
passive walks, from which B comes, eq. 22); the
exhaustive search of the value-weighted weights (eq. 18); the composite task learned from the
composite (u'*_z) and from scratch (u*_z). Every episode flies through the runtime loops in
this process (:mod:`hil.learn_lmdp.episodes`). The result is every LMDP policy's parameters
in one JSON document (``controller.lmdp_controller.PARAMS_FORMAT``), which
``controller.lmdp_controller.quadruped_controller(policy, params)`` flies. ``hil.learn`` caches
it under ``HIL_CACHE`` like CAFVI's, keyed by the settings and :func:`code_version`.

Modules: ``settings`` (the frozen :class:`ExperimentConfig`), ``episodes`` (one episode through
the runtime loops), ``runs`` (one run of the protocol), ``params`` (the params document); the
numpy that turns episodes into LMDP data is :mod:`controller.lmdp_learning`.
``hil experiment quadruped`` repeats this protocol and measures it.
"""

from __future__ import annotations

import dataclasses
import hashlib
from pathlib import Path

from controller import lmdp, lmdp_controller, lmdp_learning, lmdp_quadruped
from controller.lmdp_controller import LMDP_POLICIES
from hil.learn_lmdp.runs import progress_ticks, run_one
from hil.learn_lmdp.settings import ExperimentConfig
from plant import quadruped, quadruped_tasks

__all__ = ["LMDP_POLICIES", "ExperimentConfig", "learn", "learn_quadruped_params", "learn_settings", "code_version",
           "episodes_flown"]

#: The small budget of ``hil learn --task quadruped --quick`` (seconds instead of a minute, for a try and for tests).
QUICK = dict(primitive_episodes=4, hold_episodes=2, composite_episodes=4, eval_episodes=2, checkpoints=(2, 4),
             value_grid=((0.0, 1.0), (0.0, 1.0), (0.0,)), value_search_episodes=1, heldout_folds=2)


def learn_settings(quick: bool = False, seed: int = 0) -> ExperimentConfig:
    """The settings ``hil learn --task quadruped`` learns with: the experiment's defaults (or the
    :data:`QUICK` budget) for one run with learning seed ``seed``."""
    return dataclasses.replace(ExperimentConfig(), **(QUICK if quick else {}), seed=int(seed), runs=1)


def episodes_flown(cfg: ExperimentConfig) -> int:
    """How many times :func:`learn_quadruped_params` calls its ``progress`` (:func:`hil.learn_lmdp.runs.progress_ticks`)."""
    return progress_ticks(cfg, evaluate=False)


def learn_quadruped_params(settings: ExperimentConfig, seed: int, progress=None) -> dict:
    """Learn every LMDP policy of the quadruped and return the params dict (:func:`hil.learn_lmdp.params.params_dict`).

    ``settings``: an :class:`ExperimentConfig` (its ``primitive_episodes``,
    ``composite_episodes``, ``value_grid`` / ``value_search_episodes`` set the budget; its
    ``seed`` is replaced by ``seed``). ``progress``: called with no argument
    :func:`episodes_flown` times (or None). With the same settings the result equals the
    ``params`` of run 0 of ``hil experiment quadruped --seed seed``. The params also carry
    ``diagnostics``: condition numbers, the held-out error of the desirability fits and the
    value-weight search's scores."""
    if not isinstance(settings, ExperimentConfig):
        raise ValueError(f"settings: expected a hil.learn_lmdp.ExperimentConfig, got {type(settings).__name__}")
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


def learn(seed: int = 0, quick: bool = False, progress=None) -> dict:
    """:func:`learn_quadruped_params` with :func:`learn_settings`."""
    cfg = learn_settings(quick, seed)
    return learn_quadruped_params(cfg, cfg.seed, progress=progress)


def code_version() -> str:
    """A hash of the code the LMDP parameters depend on: the learner and policies, the walker,
    the task and world, and this package (the protocol)."""
    modules = (lmdp, lmdp_learning, lmdp_quadruped, lmdp_controller, quadruped, quadruped_tasks)
    files = [Path(m.__file__) for m in modules] + sorted(Path(__file__).parent.glob("*.py"))
    return hashlib.sha256(b"".join(f.read_bytes() for f in files)).hexdigest()[:12]
