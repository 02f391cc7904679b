"""Trials: one seeded trajectory of a policy with a learned θ, flown on one of three stages.

Stages (``--plants``; rows and output tables name a trial's stage in their ``plant`` column):

- ``model``: the generative model itself (:attr:`plant.tasks.Task.model_step`), the
  setting of CAFVI Table III: a trajectory is planned on the model, one decision per
  control period, and ends at the first state in the success set or at the horizon;
- ``lockstep``: the PyBullet world in a plant process and the policy in a controller
  process over the transport links, the plant advancing one period per answered state
  (:func:`hil.lifecycle.pair.launch` with ``mode="lockstep"``);
- ``realtime``: the same two processes paced by the wall clock, with link faults
  injected (default :data:`REALTIME_FAULTS`).

Every trial is a self-contained, seeded job (start state, seed, θ are in it), so a trial
gives the same trajectory whichever executor (:mod:`hil.experiments.executors`) runs it and
in whatever order (``realtime`` trials excepted: their timing is the wall clock's).
"""

from __future__ import annotations

import functools
import json
import logging
import math
import os
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from hil.experiments.executors import run_jobs
from hil.experiments.options import positive_int

log = logging.getLogger(__name__)

STAGES = ("model", "lockstep", "realtime")
"""Where a trial flies: on the generative model, or on the PyBullet plant through the harness
in one of its timing modes (:data:`hil.config.MODES`)."""
REALTIME_FAULTS = "latency=3ms,jitter=1ms"
"""Default link faults of the realtime plant: a few ms of latency and jitter, as a radio link."""


@dataclass(frozen=True)
class Trial:
    """One trajectory: ``policy`` with ``theta`` from ``x0`` on ``stage`` (one of :data:`STAGES`).

    ``seed`` seeds the plant's link faults (lockstep/realtime). ``run_dir`` is where a
    lockstep/realtime run folder goes. ``keep`` keeps the trajectory arrays in the result.
    ``store``: the folder where the finished row is kept, so that a run resumes (:func:`run_trials`).
    """

    task: str
    stage: str
    policy: str
    theta: tuple[float, ...]
    trial: int
    x0: tuple[float, ...]
    seed: int
    horizon_s: float
    keep: bool = False
    run_dir: str | None = None
    faults: str = ""
    params: dict | None = field(default=None, compare=False)
    physics_hz: float = 1000.0
    realtime_sched: bool = True
    store: str | None = field(default=None, compare=False)
    controller_at: str | None = field(default=None, compare=False)  # its controller on a node elsewhere (the same
    key_file: str | None = field(default=None, compare=False)  # lockstep outcome: not part of key())

    def key(self) -> str:
        """What determines the trial's outcome (not where it is written): a short hash.

        The stage is hashed under the name ``plant``, as the rows stored by earlier runs were,
        so that a run resumes from them."""
        import hashlib

        what = {"task": self.task, "plant": self.stage, "policy": self.policy, "theta": list(self.theta),
                "x0": list(self.x0), "seed": self.seed, "horizon_s": self.horizon_s, "faults": self.faults,
                "physics_hz": self.physics_hz, "keep": self.keep}
        return hashlib.sha256(json.dumps(what, sort_keys=True).encode()).hexdigest()[:12]

    def store_path(self) -> Path | None:
        """Where the finished trial's row is kept, under ``store`` (None: not kept)."""
        if self.store is None:
            return None
        return Path(self.store) / self.stage / self.policy / f"trial-{self.trial:03d}-{self.key()}.json"


def start_states(task_name: str, n: int, seed: int) -> np.ndarray:
    """The ``n`` trial start states of an experiment: ``task.sample_start`` with ``seed``
    (for cargo: 3 m from the goal in a uniform random direction, at rest)."""
    from plant.registry import get_task

    return get_task(task_name).sample_start(np.random.default_rng(seed), positive_int("trials", n))


@functools.lru_cache(maxsize=16)
def _policy(task_name: str, policy: str, theta: tuple[float, ...]):
    from controller.cafvi import make_policy
    from hil.learn import policy_name
    from plant.registry import get_task

    task = get_task(task_name)
    return make_policy(task.model_step, task.features, np.asarray(theta), policy_name(policy), task.cmd_lo, task.cmd_hi,
                       next_features=task.next_features)  # the same inputs, bit for bit, with less work per decision


def run_trial(trial: Trial) -> dict:
    """Fly one :class:`Trial`; returns its row (Table III's quantities and run figures) and,
    with ``keep``, the trajectory under ``"trajectory"`` (t_s, X, U, reward). With ``store``
    set, the row is also written there (see :func:`run_trials`)."""
    if trial.stage == "model":
        row = model_trial(trial)
    elif trial.stage in ("lockstep", "realtime"):
        if trial.run_dir is None:
            raise ValueError(f"trial {trial.trial} on {trial.stage!r}: run_dir is required")
        remote = {"controller_at": trial.controller_at, "key_file": trial.key_file} if trial.controller_at else {}
        row = fly_two_process(trial, Path(trial.run_dir), **remote)
    else:
        raise ValueError(f"stage={trial.stage!r}: expected one of {', '.join(STAGES)}")
    path = trial.store_path()
    if path is not None:
        from hil.learn import code_version

        row["code_version"] = code_version()
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(f".{path.name}.tmp")
        tmp.write_text(json.dumps(row, default=_plain))
        os.replace(tmp, path)
    return row


def _plain(o: Any) -> Any:
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, np.generic):
        return o.item()
    raise TypeError(f"cannot store {type(o).__name__}")


def load_stored(trial: Trial) -> dict | None:
    """The stored row of ``trial`` (same :meth:`Trial.key`), or None."""
    path = trial.store_path()
    if path is None or not path.exists():
        return None
    row = json.loads(path.read_text())
    if trial.keep and row.get("trajectory") is None:
        return None  # stored without its trajectory, which is wanted now: fly it again
    if not trial.keep:
        row.pop("trajectory", None)
    for k, v in row.items():
        if v is None and k in ("time_to_goal_s", "final_distance_m", "final_swing_deg", "max_swing_deg", "compute_s",
                               "compute_cpu_s"):
            row[k] = math.nan
    tr = row.get("trajectory")
    if tr is not None:
        row["trajectory"] = {k: np.asarray(v, dtype=float) for k, v in tr.items()}
    row["reused"] = True
    return row


def run_trials(jobs: Sequence[Trial], reuse: bool = True, **kwargs) -> tuple[list[dict], int]:
    """:func:`run_jobs` of :func:`run_trial` that skips the trials already stored (a long
    experiment resumes where it stopped) unless ``reuse`` is False. Returns the rows in job
    order and how many were reused."""
    rows: list[dict | None] = [load_stored(j) if reuse else None for j in jobs]
    todo = [i for i, r in enumerate(rows) if r is None]
    fresh = run_jobs(run_trial, [jobs[i] for i in todo], **kwargs)
    for i, r in zip(todo, fresh):
        rows[i] = r
    return rows, len(jobs) - len(todo)  # type: ignore[return-value]


def model_trial(trial: Trial) -> dict:
    """A trajectory planned on the generative model: at each period the policy decides on
    the current state and the model advances; stop at the first state in the success set
    or after ``horizon_s``. ``compute_s`` is the summed decision time (the paper's
    "time to compute the trajectory"), wall clock; ``compute_cpu_s`` the same in CPU time of
    the deciding thread, which neighbours on a shared machine do not inflate."""
    from plant.registry import get_task

    task = get_task(trial.task)
    act = _policy(trial.task, trial.policy, tuple(trial.theta))
    dt = task.control_dt_s
    n_steps = int(round(trial.horizon_s / dt))
    x = np.asarray(trial.x0, dtype=float)
    X = [x]
    U = []
    compute_s = 0.0
    cpu_s = 0.0
    worst_s = 0.0
    for _ in range(n_steps):
        if task.success(x):
            break
        c0 = time.thread_time()
        t0 = time.perf_counter()
        u = act(x)
        took = time.perf_counter() - t0
        cpu_s += time.thread_time() - c0
        compute_s += took
        worst_s = max(worst_s, took)
        U.append(u)
        x = task.model_step(x, u)
        X.append(x)
        if not np.all(np.isfinite(x)):
            break
    Xa = np.asarray(X)
    t_s = dt * np.arange(len(Xa))
    row = _row(trial, task, t_s, Xa)
    row.update(compute_s=compute_s, compute_cpu_s=cpu_s, decisions=len(U), decision_max_ms=worst_s * 1e3,
               decision_mean_ms=(compute_s / len(U) * 1e3) if U else math.nan)
    if trial.keep:
        Ua = np.asarray(U).reshape(-1, task.cmd_dim)
        row["trajectory"] = _trajectory(task, t_s, Xa, np.vstack([Ua, np.full((1, task.cmd_dim), np.nan)]))
    return row


def model_completion(task_name: str, policy: str, theta, starts, horizon_s: float | None = None) -> np.ndarray:
    """Time to goal (s) of model trials from every row of ``starts`` at once, NaN where a
    trial did not reach the success set within ``horizon_s`` (default the task's) or diverged.

    The same trajectories as :func:`model_trial` (one decision per control period on the
    current state, stop at the first state in the success set), flown side by side with the
    policies' batch mode (:func:`controller.cafvi.select_inputs`): hundreds of trials cost
    about what one does, so a learning setting can be judged on many seeds. The decisions
    equal :func:`model_trial`'s up to the rounding of the batched matrix products; no
    decision times are measured here.
    """
    from controller.cafvi import select_inputs
    from controller.policies import NonFiniteValueError
    from hil.learn import policy_name
    from plant.registry import get_task

    task = get_task(task_name)
    X = np.array(starts, dtype=float, ndmin=2)
    horizon = task.horizon_s if horizon_s is None else horizon_s
    steps = int(round(horizon / task.control_dt_s))
    reached = np.full(X.shape[0], np.nan)
    active = np.ones(X.shape[0], dtype=bool)
    for k in range(steps + 1):
        arrived = active & task.success(X)
        reached[arrived] = k * task.control_dt_s
        active &= ~arrived & np.all(np.isfinite(X), axis=1)
        if k == steps or not active.any():
            break
        rows = np.flatnonzero(active)
        try:
            with np.errstate(over="ignore", invalid="ignore"):
                U = select_inputs(task.model_step, task.features, theta, policy_name(policy), task.cmd_lo, task.cmd_hi,
                                  X[rows])
                X[rows] = task.model_step(X[rows], U)
        except NonFiniteValueError:  # a trajectory left the range where Q is finite: it failed
            break
    return reached


def _row(trial: Trial, task, t_s: np.ndarray, X: np.ndarray) -> dict:
    finite = bool(np.all(np.isfinite(X)))
    if finite:
        m = task.metrics(t_s, X)
    else:  # a diverged trajectory: metrics of its finite part, and it did not complete
        ok = np.all(np.isfinite(X), axis=1)
        last = int(np.argmin(ok)) if not ok.all() else len(ok)
        m = task.metrics(t_s[:max(1, last)], X[:max(1, last)])
        m["completed"] = False
        m["time_to_goal_s"] = math.nan
    reward = task.reward(X[np.all(np.isfinite(X), axis=1)])
    return {
        "plant": trial.stage,
        "policy": trial.policy,
        "trial": trial.trial,
        "seed": trial.seed,
        "completed": bool(m["completed"]),
        "time_to_goal_s": m["time_to_goal_s"],
        "final_distance_m": m["final_distance_m"],
        "final_swing_deg": m["final_swing_deg"],
        "max_swing_deg": m["max_swing_deg"],
        "duration_s": float(t_s[-1] - t_s[0]) if len(t_s) else 0.0,
        "accumulated_reward": float(np.sum(reward)),
        "diverged": not finite,
        "x0": list(trial.x0),
    }


def _trajectory(task, t_s, X, U) -> dict:
    finite = np.all(np.isfinite(X), axis=1)
    r = np.full(len(X), np.nan)
    r[finite] = task.reward(X[finite])
    return {"t_s": np.asarray(t_s, dtype=float), "X": np.asarray(X, dtype=float), "U": np.asarray(U, dtype=float),
            "reward": r}


def run_config(trial: Trial, **options):
    """The :class:`hil.config.RunConfig` of a lockstep/realtime trial; ``options`` are further
    RunConfig fields (``link``, ``sensor``, ``controller_at``, ...). When both processes are the
    harness's own on this host, a trial goes through shared memory unless ``link`` is given."""
    from hil.config import RunConfig, resolve_link
    from plant.registry import get_task

    task = get_task(trial.task)
    return resolve_link(RunConfig(
        task=trial.task,
        policy=trial.policy,
        mode=trial.stage,
        rate_hz=1.0 / task.control_dt_s,
        duration_s=trial.horizon_s,
        faults=trial.faults,
        seed=trial.seed,
        start_state=tuple(trial.x0),
        stop_on_success=True,
        physics_hz=trial.physics_hz,
        realtime_sched=trial.realtime_sched,
        **options,
    ), same_host_harness=not (options.get("controller_at") or options.get("plant_at")))


def fly_two_process(trial: Trial, run_dir: Path, **options) -> dict:
    """A trial on the PyBullet plant through the harness, its run folder in ``run_dir``; returns its row.

    The one place the experiments fly a plant process and a controller process: each worker
    process keeps one persistent pair for all its trials (:func:`hil.lifecycle.pair.shared`; the same
    logs as new processes per trial, bit for bit in lockstep), or starts new ones per trial
    with ``HIL_FRESH_PROCESSES=1`` in the environment (:func:`hil.lifecycle.pair.launch`). They talk
    over the transport links, the run stops at the
    first state in the success set (or after ``horizon_s``), ``hil report`` writes the run's
    ``metrics.json`` (and its plots for kept trials), and the logs give the row. ``options``
    are further :class:`hil.config.RunConfig` fields (``link``, ``sensor``, ``actuator``).
    A run that left no usable logs still gets a row: not completed, with ``error`` naming the
    exception and the processes' last log lines.
    """
    from hil import logs
    from hil.lifecycle.pair import fly
    from hil.report import build
    from plant.registry import get_task

    if trial.params is None:
        raise ValueError(f"trial {trial.trial} on {trial.stage!r}: params (learned θ) are required")
    task = get_task(trial.task)
    cfg = run_config(trial, **options)
    t0 = time.perf_counter()
    result = fly(cfg, run_dir, params=trial.params, report=False)
    wall_s = time.perf_counter() - t0
    base = {"plant": trial.stage, "policy": trial.policy, "trial": trial.trial, "seed": trial.seed,
            "x0": list(trial.x0), "run_dir": str(run_dir), "stopped_by": result.stopped_by,
            "controller_died": bool(result.controller_died), "wall_s": wall_s}
    try:
        m = build(run_dir, plots=trial.keep)  # hil report: metrics.json (+ plots for kept trials)
        run = logs.load(run_dir)
    except Exception as exc:  # a run that left no usable logs still gets a row saying so
        why = f"{exc}; {_log_tail(run_dir)}"
        log.error("trial %d on %s: no usable logs in %s (%s)", trial.trial, trial.stage, run_dir, why)
        return {**base, "completed": False, "time_to_goal_s": math.nan, "final_distance_m": math.nan,
                "final_swing_deg": math.nan, "max_swing_deg": math.nan, "duration_s": 0.0,
                "accumulated_reward": math.nan, "diverged": False, "compute_s": math.nan,
                "error": f"{type(exc).__name__}: {why}"}
    t_s = run.plant["t_sim_s"].to_numpy(dtype=float)
    X = np.asarray(run.X, dtype=float)
    row = _row(trial, task, t_s, X)
    row.update(base)
    lat = m.get("latency_us") or {}
    row.update(
        compute_s=m.get("compute_s", math.nan),
        decisions=m.get("controller_ticks"),
        deadline_misses=m.get("deadline_misses"),
        failsafe_ticks=m.get("failsafe_ticks"),
        lost_messages=m.get("lost_messages"),
        latency_p50_us=lat.get("p50"),
        latency_p99_us=lat.get("p99"),
        error="",
    )
    if trial.keep:
        U = np.column_stack([run.plant[f"u_{n}"].to_numpy(dtype=float) for n in run.cmd_names])
        row["trajectory"] = _trajectory(task, t_s, X, U)
    return row


def _log_tail(run_dir: Path) -> str:
    """The last line of each process's log: why a run left no logs, usually."""
    parts = []
    for role in ("plant", "controller"):
        try:
            lines = [ln for ln in (run_dir / f"{role}.log").read_text(errors="replace").splitlines() if ln.strip()]
        except OSError:
            continue
        if lines:
            parts.append(f"{role}.log ends: {lines[-1].strip()}")
    return "; ".join(parts) or "no process logs"
