"""CAFVI learning for the experiments: one :class:`LearnJob` per policy and learning seed,
with the learning curve of CAFVI Fig. 5b, its result cached under ``$HIL_CACHE/curves``.

A job's result is a function of its task, policy, learning settings, curve set-up and the
learning code (:func:`hil.learn.code_version`): the cache key hashes all five, so a cached
result is only ever read back for the job that wrote it. :func:`reuse_learned` is the one
deliberate exception: ``--params-from`` reads θ an earlier run learned with the same settings
whatever the code version, and the report names that version.
"""

from __future__ import annotations

import hashlib
import json
import logging
import math
import os
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from hil.experiments.options import non_negative_int, positive_int
from hil.learn import LearnSettings, cache_dir, cache_path, code_version, learn_params, store_params
from plant.registry import get_task

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class LearnJob:
    """Learn θ for one policy and learning seed, with the learning curve of CAFVI Fig. 5b.

    eval_trials start states (``task.sample_start`` with ``eval_seed``) are rolled out for
    ``eval_steps`` model steps every ``eval_every`` iterations.
    """

    task: str
    policy: str
    seed: int
    states_per_iteration: int | None = None  # None: hil.learn.LearnSettings' default, as for the next three
    max_iterations: int | None = None
    gamma: float | None = None
    window: int | None = None
    eval_trials: int = 10
    eval_steps: int = 750
    eval_every: int = 20
    eval_seed: int = 12345
    progress_file: str | None = field(default=None, compare=False)

    def settings(self):
        """The job's :class:`hil.learn.LearnSettings`: the fields given here, LearnSettings'
        defaults for those left None."""
        given = {"gamma": self.gamma, "states_per_iteration": self.states_per_iteration,
                 "max_iterations": self.max_iterations, "window": self.window}
        return LearnSettings(seed=self.seed, **{k: v for k, v in given.items() if v is not None})

    def curve_key(self) -> dict:
        """What the learning curve depends on beyond the learning settings (part of the cache key)."""
        return {"eval_trials": self.eval_trials, "eval_steps": self.eval_steps, "eval_every": self.eval_every,
                "eval_seed": self.eval_seed}


@dataclass(frozen=True)
class LearnOptions:
    """The learning options an experiment gives all its :class:`LearnJob`: CAFVI's states per
    iteration (``--states``), moving-average window (``--window``) and iteration cap
    (``--max-iterations``), and the learning curve's start states (``--eval-trials``, 0: no
    curve), roll-out steps (``--eval-steps``) and spacing in iterations (``--eval-every``).
    Validated on construction; errors name the option."""

    states: int
    window: int
    max_iterations: int
    eval_trials: int
    eval_steps: int
    eval_every: int

    def __post_init__(self) -> None:
        for name in ("states", "window", "max_iterations", "eval_every"):
            positive_int(f"--{name.replace('_', '-')}", getattr(self, name))
        for name in ("eval_trials", "eval_steps"):
            non_negative_int(f"--{name.replace('_', '-')}", getattr(self, name))

    @classmethod
    def from_args(cls, args) -> "LearnOptions":
        """The options as parsed by ``argparse`` (attributes of the same names)."""
        return cls(states=args.states, window=args.window, max_iterations=args.max_iterations,
                   eval_trials=args.eval_trials, eval_steps=args.eval_steps, eval_every=args.eval_every)

    def job(self, task: str, policy: str, seed: int, progress_file: str | None = None) -> LearnJob:
        """The :class:`LearnJob` of ``policy`` and learning ``seed`` on ``task`` with these options."""
        return LearnJob(task=task, policy=policy, seed=seed, states_per_iteration=self.states,
                        max_iterations=self.max_iterations, window=self.window, eval_trials=self.eval_trials,
                        eval_steps=self.eval_steps, eval_every=self.eval_every, progress_file=progress_file)


def learned_path(job: LearnJob) -> Path:
    """The cache file of a :class:`LearnJob`'s result (θ, verdict, history with the curve)."""
    key = json.dumps({"task": job.task, "policy": job.policy, "settings": job.settings().key(),
                      "curve": job.curve_key(), "code": code_version()}, sort_keys=True)
    digest = hashlib.sha256(key.encode()).hexdigest()[:16]
    return cache_dir() / "curves" / f"{job.task}-{job.policy}-seed{job.seed}-{digest}.json"


def learn_job(job: LearnJob) -> dict:
    """Run (or read from the cache) one :class:`LearnJob`; returns :func:`hil.learn.learn_params`'s dict
    plus ``cached`` (bool) and ``code_version``. Also fills ``hil learn``'s own cache for this
    policy and seed (same θ: the curve's roll-outs draw no random numbers). A cached result
    also names its file (``cache_file``), and the log says which it used."""
    path = learned_path(job)
    if path.exists():
        params = json.loads(path.read_text())
        params["cached"] = True
        params["cache_file"] = str(path)
        log.info("using cached parameters: task %s, policy %s, learning seed %d, key %s: %s",
                 job.task, job.policy, job.seed, path.stem.rsplit("-", 1)[1], path)
        return params
    task = get_task(job.task)
    eval_states = None
    if job.eval_steps and job.eval_trials:
        eval_states = task.sample_start(np.random.default_rng(job.eval_seed), job.eval_trials)
    params = learn_params(job.task, job.policy, job.settings(), progress=_progress_writer(job.progress_file),
                          eval_states=eval_states, eval_steps=job.eval_steps if eval_states is not None else 0,
                          eval_every=job.eval_every)
    if job.progress_file:
        Path(job.progress_file).unlink(missing_ok=True)
    params["code_version"] = code_version()
    params["curve"] = job.curve_key()
    store_params(path, params)
    plain = cache_path(job.task, job.policy, job.settings())
    if not plain.exists():
        store_params(plain, params)
    params["cached"] = False
    return params


class CannotReuse(ValueError):
    """``--params-from`` names θ learned with other settings than this run's (a bad option:
    the experiment stops with this message and exit status 2)."""


def reuse_learned(folder: str | Path, job: LearnJob) -> dict | None:
    """``folder/learning/<policy>-seed<k>.json`` from an earlier experiment run, if it was learned
    with the same settings and learning-curve set-up as ``job`` (whatever the code version,
    which stays in the file as ``code_version``); None when there is no such file.
    Raises :class:`CannotReuse` when the file exists but was learned with other settings."""
    f = Path(folder) / "learning" / f"{job.policy}-seed{job.seed}.json"
    if not f.exists():
        return None
    p = json.loads(f.read_text())
    want = dict(job.settings().__dict__)
    if p.get("task") != job.task or p.get("settings") != want or p.get("curve") != job.curve_key():
        raise CannotReuse(f"--params-from {str(folder)!r}: {f.name} was learned with task {p.get('task')!r}, settings "
                          f"{p.get('settings')} and curve {p.get('curve')}, not {job.task!r}, {want} and "
                          f"{job.curve_key()} (the learning-curve options --eval-trials / --eval-steps / --eval-every "
                          "must match too): cannot reuse it")
    p["reused_from"] = str(f)
    return p


def _progress_writer(path: str | None):
    """A CAFVI ``progress`` callback writing ``iteration change`` to ``path`` about once a second."""
    if not path:
        return None
    last = [0.0]

    def progress(record) -> None:
        now = time.monotonic()
        if now - last[0] < 1.0:
            return
        last[0] = now
        tmp = f"{path}.tmp"
        Path(tmp).write_text(f"{record.iteration} {record.average_change}\n")
        os.replace(tmp, path)

    return progress


def read_progress(paths: dict[str, str]) -> str:
    """``name:iteration`` for every learner whose progress file exists (see :class:`LearnJob`)."""
    parts = []
    for name, path in paths.items():
        try:
            it, change = Path(path).read_text().split()
        except (OSError, ValueError):
            continue
        change_f = float(change)
        parts.append(f"{name} it {it}" + (f" ({change_f:.1%})" if math.isfinite(change_f) else ""))
    return ", ".join(parts)


def learning_curve(params: dict) -> tuple[np.ndarray, np.ndarray]:
    """(iterations, mean accumulated reward) of the evaluated iterations of ``params['history']``."""
    pts = [(h["iteration"], h["accumulated_reward"]) for h in params["history"] if h.get("accumulated_reward") is not None]
    if not pts:
        return np.zeros(0), np.zeros(0)
    it, r = zip(*pts)
    return np.asarray(it, dtype=float), np.asarray(r, dtype=float)
