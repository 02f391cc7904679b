"""What the paper experiments share: learning with learning curves, trials on the three
plants, a parallel runner that takes an existing distributed engine by flag, and the
summary statistics of CAFVI Table III.

Plants (``--plants``):

- ``model``: the generative model itself (:attr:`plant.tasks.Task.model_step`), the
  setting of CAFVI Table III: a trajectory is planned on the model, one decision per
  control period, and ends at the first state in the success set or at the horizon;
- ``lockstep``: the PyBullet world in a plant process and the policy in a controller
  process over the transport links, the plant advancing one period per answered state
  (:func:`hil.launch.launch` with ``mode="lockstep"``);
- ``realtime``: the same two processes paced by the wall clock, with link faults
  injected (default :data:`REALTIME_FAULTS`).

Every trial is a self-contained, seeded job (start state, seed, θ are in it), so a trial
gives the same trajectory whichever executor runs it and in whatever order
(``realtime`` trials excepted: their timing is the wall clock's).

Executors (``--executor``): ``process`` (default, :class:`concurrent.futures.ProcessPoolExecutor`),
``serial`` (in this process, for debugging), ``ray`` and ``dask`` (used if installed,
never required: :class:`ExecutorUnavailable` says how to get them).
"""

from __future__ import annotations

import functools
import json
import logging
import math
import os
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np

log = logging.getLogger(__name__)

PLANTS = ("model", "lockstep", "realtime")
EXECUTORS = ("process", "serial", "ray", "dask")
REALTIME_FAULTS = "latency=3ms,jitter=1ms"
"""Default link faults of the realtime plant: a few ms of latency and jitter, as a radio link."""

LABEL = {
    "discrete": "Discrete",
    "hoot": "HOOT",
    "manhattan": "Manhattan",
    "axial-sum": "Axial Sum",
    "convex-sum": "Convex Sum",
}


class ExecutorUnavailable(ValueError):
    """The chosen executor's package is not installed."""


# --------------------------------------------------------------------------- argument parsing


def parse_list(name: str, text: str, allowed: Sequence[str]) -> tuple[str, ...]:
    """``"a,b"`` -> ``("a", "b")``, each checked against ``allowed``; raises ValueError naming ``name``."""
    items = tuple(s.strip() for s in str(text).split(",") if s.strip())
    if not items:
        raise ValueError(f"{name}={text!r}: expected a comma-separated list of {', '.join(allowed)}")
    bad = [s for s in items if s not in allowed]
    if bad:
        raise ValueError(f"{name}={text!r}: {bad[0]!r} is not one of {', '.join(allowed)}")
    if len(set(items)) != len(items):
        raise ValueError(f"{name}={text!r}: lists an entry twice")
    return items


def parse_seeds(name: str, text: str) -> tuple[int, ...]:
    """``"0,1,2"`` or ``"0-3"`` (inclusive) -> seeds; raises ValueError naming ``name``."""
    seeds: list[int] = []
    try:
        for part in str(text).split(","):
            part = part.strip()
            if not part:
                continue
            if "-" in part[1:]:
                a, b = part.split("-", 1)
                lo, hi = int(a), int(b)
                if hi < lo:
                    raise ValueError
                seeds.extend(range(lo, hi + 1))
            else:
                seeds.append(int(part))
    except ValueError:
        raise ValueError(f"{name}={text!r}: expected seeds like '0,1,2' or '0-3'") from None
    if not seeds or any(s < 0 for s in seeds) or len(set(seeds)) != len(seeds):
        raise ValueError(f"{name}={text!r}: expected distinct non-negative seeds like '0,1,2' or '0-3'")
    return tuple(seeds)


def positive_int(name: str, value: Any) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
        raise ValueError(f"{name}={value!r}: expected an integer >= 1")
    return int(value)


# --------------------------------------------------------------------------- the parallel runner


def check_executor(executor: str) -> None:
    """Raise :class:`ExecutorUnavailable` (or ValueError) unless ``executor`` can run here."""
    if executor not in EXECUTORS:
        raise ValueError(f"executor={executor!r}: expected one of {', '.join(EXECUTORS)}")
    need = {"ray": ("ray", "pip install 'ray[default]'"), "dask": ("dask", "pip install 'dask[distributed]'")}
    if executor in need:
        import importlib.util

        module, how = need[executor]
        if importlib.util.find_spec(module) is None:
            raise ExecutorUnavailable(
                f"executor={executor!r}: the {module!r} package is not installed in this Python "
                f"({sys.executable}); install it with `{how}` or use --executor process (the default). "
                "It is not a dependency of this package: results are identical with any executor."
            )
        if executor == "dask" and importlib.util.find_spec("distributed") is None:
            log.info("dask.distributed not installed: using dask's multiprocessing scheduler")


def default_workers() -> int:
    return max(1, os.cpu_count() or 1)


def run_jobs(fn: Callable[[Any], Any], jobs: Sequence[Any], *, executor: str = "process", workers: int | None = None,
             desc: str = "jobs", progress: bool = True, unit: str = "job",
             status: Callable[[], str] | None = None) -> list[Any]:
    """``[fn(job) for job in jobs]``, in parallel on ``executor``, results in job order.

    ``fn`` and the jobs must be picklable (module-level function, plain data). A tqdm bar on
    stderr shows the jobs done when ``progress``; ``status()``, if given, is polled about
    twice a second for a short text shown beside it (e.g. the iterations of running
    learners). An exception in a job is re-raised here (the other jobs are cancelled where
    the engine allows it).
    """
    check_executor(executor)
    jobs = list(jobs)
    workers = positive_int("workers", workers if workers is not None else default_workers())
    if not jobs:
        return []
    bar = _bar(progress, len(jobs), desc, unit)
    bar.poll = (lambda: bar.set_postfix_str(status(), refresh=True)) if (status and progress) else (lambda: None)
    try:
        if executor == "serial" or (executor == "process" and (workers == 1 or len(jobs) == 1)):
            return _run_here(fn, jobs, bar, live=status is not None and progress)
        if executor == "process":
            return _run_process(fn, jobs, workers, bar)
        if executor == "ray":
            return _run_ray(fn, jobs, workers, bar)
        return _run_dask(fn, jobs, workers, bar)
    finally:
        bar.close()


def _bar(enabled: bool, total: int, desc: str, unit: str):
    from tqdm import tqdm

    return tqdm(total=total, desc=desc, unit=unit, file=sys.stderr, disable=not enabled, dynamic_ncols=True, leave=False,
                mininterval=1.0)


def _run_here(fn, jobs, bar, live: bool) -> list[Any]:
    """In this process, one job after another; with ``live``, each job runs on a helper
    thread so that the bar's status keeps being polled while it works."""
    results = []
    if not live:
        for job in jobs:
            results.append(fn(job))
            bar.update(1)
        return results
    from concurrent.futures import ThreadPoolExecutor, wait

    with ThreadPoolExecutor(max_workers=1) as pool:
        for job in jobs:
            future = pool.submit(fn, job)
            while not wait([future], timeout=0.5).done:
                bar.poll()
            results.append(future.result())
            bar.update(1)
    return results


def _run_process(fn, jobs, workers, bar) -> list[Any]:
    import multiprocessing
    from concurrent.futures import FIRST_EXCEPTION, ProcessPoolExecutor, wait

    results: list[Any] = [None] * len(jobs)
    # "spawn": workers must not inherit this process's threads (zenoh, tqdm) or pybullet clients.
    ctx = multiprocessing.get_context("spawn")
    with ProcessPoolExecutor(max_workers=min(workers, len(jobs)), mp_context=ctx) as pool:
        futures = {pool.submit(fn, job): i for i, job in enumerate(jobs)}
        pending = set(futures)
        while pending:
            done, pending = wait(pending, timeout=0.5, return_when=FIRST_EXCEPTION)
            bar.poll()
            for f in done:
                exc = f.exception()
                if exc is not None:
                    for p in pending:
                        p.cancel()
                    raise exc
                results[futures[f]] = f.result()
                bar.update(1)
    return results


def _run_ray(fn, jobs, workers, bar) -> list[Any]:
    import ray

    started = not ray.is_initialized()
    if started:
        # A local, loopback-only Ray instance without the dashboard; an existing cluster
        # is used as is when RAY_ADDRESS is set.
        kwargs = {"include_dashboard": False, "log_to_driver": False}
        if not os.environ.get("RAY_ADDRESS"):
            kwargs.update(num_cpus=workers, _node_ip_address="127.0.0.1")
        ray.init(**kwargs)
    try:
        remote = ray.remote(fn)
        refs = [remote.remote(job) for job in jobs]
        index = {ref: i for i, ref in enumerate(refs)}
        results: list[Any] = [None] * len(jobs)
        pending = list(refs)
        while pending:
            done, pending = ray.wait(pending, num_returns=1, timeout=0.5)
            bar.poll()
            for ref in done:
                results[index[ref]] = ray.get(ref)
                bar.update(1)
        return results
    finally:
        if started:
            ray.shutdown()


def _run_dask(fn, jobs, workers, bar) -> list[Any]:
    try:
        from distributed import Client, LocalCluster, as_completed
    except ImportError:
        import dask

        # no dask.distributed: dask's own multiprocessing scheduler (progress at the end only)
        results = dask.compute(*[dask.delayed(fn)(job) for job in jobs], scheduler="processes", num_workers=workers)
        bar.update(len(jobs))
        return list(results)
    address = os.environ.get("DASK_SCHEDULER_ADDRESS")
    cluster = None
    if address:
        client = Client(address)
    else:
        # loopback only: the scheduler, the workers and the diagnostics server (any free port)
        cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True, host="127.0.0.1",
                               dashboard_address="127.0.0.1:0")
        client = Client(cluster)
    try:
        futures = client.map(fn, jobs, pure=False)
        index = {f.key: i for i, f in enumerate(futures)}
        results: list[Any] = [None] * len(jobs)
        for f in as_completed(futures):
            results[index[f.key]] = f.result()
            bar.update(1)
        return results
    finally:
        client.close()
        if cluster is not None:
            cluster.close()


# --------------------------------------------------------------------------- learning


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
        from hil.learn import LearnSettings

        given = {"gamma": self.gamma, "states_per_iteration": self.states_per_iteration,
                 "max_iterations": self.max_iterations, "window": self.window}
        return LearnSettings(seed=self.seed, **{k: v for k, v in given.items() if v is not None})

    def curve_key(self) -> dict:
        return {"eval_trials": self.eval_trials, "eval_steps": self.eval_steps, "eval_every": self.eval_every,
                "eval_seed": self.eval_seed}


def learned_path(job: LearnJob) -> Path:
    """The cache file of a :class:`LearnJob`'s result (θ, verdict, history with the curve)."""
    import hashlib

    from hil.learn import cache_dir, code_version

    key = json.dumps({"task": job.task, "policy": job.policy, "settings": job.settings().key(),
                      "curve": job.curve_key(), "code": code_version()}, sort_keys=True)
    digest = hashlib.sha256(key.encode()).hexdigest()[:16]
    return cache_dir() / "curves" / f"{job.task}-{job.policy}-seed{job.seed}-{digest}.json"


def learn_job(job: LearnJob) -> dict:
    """Run (or read from the cache) one :class:`LearnJob`; returns :func:`hil.learn.learn_params`'s dict
    plus ``cached`` (bool) and ``code_version``. Also fills ``hil learn``'s own cache for this
    policy and seed (same θ: the curve's roll-outs draw no random numbers)."""
    from hil.learn import cache_path, code_version, learn_params, store_params
    from plant.tasks import get_task

    path = learned_path(job)
    if path.exists():
        params = json.loads(path.read_text())
        params["cached"] = True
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


def reuse_learned(folder: str | Path, job: LearnJob) -> dict | None:
    """``folder/learning/<policy>-seed<k>.json`` from an earlier experiment run, if it was learned
    with the same settings and learning-curve set-up as ``job`` (whatever the code version,
    which stays in the file as ``code_version``); None when there is no such file.
    Raises ValueError when the file exists but was learned with other settings."""
    f = Path(folder) / "learning" / f"{job.policy}-seed{job.seed}.json"
    if not f.exists():
        return None
    p = json.loads(f.read_text())
    want = dict(job.settings().__dict__)
    if p.get("task") != job.task or p.get("settings") != want or p.get("curve") != job.curve_key():
        raise ValueError(f"{f}: learned with task {p.get('task')!r}, settings {p.get('settings')} and curve "
                         f"{p.get('curve')}, not {job.task!r}, {want} and {job.curve_key()}: cannot reuse it")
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


# --------------------------------------------------------------------------- trials


@dataclass(frozen=True)
class Trial:
    """One trajectory: ``policy`` with ``theta`` from ``x0`` on ``plant``.

    ``seed`` seeds the plant's link faults (lockstep/realtime). ``run_dir`` is where a
    lockstep/realtime run folder goes. ``keep`` keeps the trajectory arrays in the result.
    """

    task: str
    plant: str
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

    def key(self) -> str:
        """What determines the trial's outcome (not where it is written): a short hash."""
        import hashlib

        what = {"task": self.task, "plant": self.plant, "policy": self.policy, "theta": list(self.theta),
                "x0": list(self.x0), "seed": self.seed, "horizon_s": self.horizon_s, "faults": self.faults,
                "physics_hz": self.physics_hz, "keep": self.keep}
        return hashlib.sha256(json.dumps(what, sort_keys=True).encode()).hexdigest()[:12]

    def store_path(self) -> Path | None:
        """Where the finished trial's row is kept, under ``store`` (None: not kept)."""
        if self.store is None:
            return None
        return Path(self.store) / self.plant / self.policy / f"trial-{self.trial:03d}-{self.key()}.json"


def start_states(task_name: str, n: int, seed: int) -> np.ndarray:
    """The ``n`` trial start states of an experiment: ``task.sample_start`` with ``seed``
    (for cargo: 3 m from the goal in a uniform random direction, at rest)."""
    from plant.tasks import get_task

    return get_task(task_name).sample_start(np.random.default_rng(seed), positive_int("trials", n))


@functools.lru_cache(maxsize=16)
def _policy(task_name: str, policy: str, theta: tuple[float, ...]):
    from controller.cafvi import make_policy
    from hil.learn import policy_name
    from plant.tasks import get_task

    task = get_task(task_name)
    return make_policy(task.model_step, task.features, np.asarray(theta), policy_name(policy), task.cmd_lo, task.cmd_hi)


def run_trial(trial: Trial) -> dict:
    """Fly one :class:`Trial`; returns its row (Table III's quantities and run figures) and,
    with ``keep``, the trajectory under ``"trajectory"`` (t_s, X, U, reward). With ``store``
    set, the row is also written there (see :func:`run_trials`)."""
    if trial.plant == "model":
        row = model_trial(trial)
    elif trial.plant in ("lockstep", "realtime"):
        row = plant_trial(trial)
    else:
        raise ValueError(f"plant={trial.plant!r}: expected one of {', '.join(PLANTS)}")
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
    from plant.tasks import get_task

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
    from plant.tasks import get_task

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
        "plant": trial.plant,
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


def run_config(trial: Trial):
    """The :class:`hil.config.RunConfig` of a lockstep/realtime trial."""
    from hil.config import RunConfig
    from plant.tasks import get_task

    task = get_task(trial.task)
    return RunConfig(
        task=trial.task,
        policy=trial.policy,
        mode=trial.plant,
        rate_hz=1.0 / task.control_dt_s,
        duration_s=trial.horizon_s,
        faults=trial.faults,
        seed=trial.seed,
        start_state=tuple(trial.x0),
        stop_on_success=True,
        physics_hz=trial.physics_hz,
        realtime_sched=trial.realtime_sched,
    )


def plant_trial(trial: Trial) -> dict:
    """A trial on the PyBullet plant through the harness: :func:`hil.launch.launch` runs the
    plant and controller processes over the transport links, the run stops at the first
    state in the success set (or after ``horizon_s``), and its logs give the row."""
    from hil import logs
    from hil.launch import launch
    from hil.report import build
    from plant.tasks import get_task

    if trial.run_dir is None:
        raise ValueError(f"trial {trial.trial} on plant {trial.plant!r}: run_dir is required")
    if trial.params is None:
        raise ValueError(f"trial {trial.trial} on plant {trial.plant!r}: params (learned θ) are required")
    task = get_task(trial.task)
    cfg = run_config(trial)
    t0 = time.perf_counter()
    result = launch(cfg, Path(trial.run_dir), params=trial.params, report=False)
    wall_s = time.perf_counter() - t0
    base = {"plant": trial.plant, "policy": trial.policy, "trial": trial.trial, "seed": trial.seed,
            "x0": list(trial.x0), "run_dir": str(trial.run_dir), "stopped_by": result.stopped_by,
            "controller_died": bool(result.controller_died), "wall_s": wall_s}
    try:
        m = build(trial.run_dir, plots=trial.keep)  # hil report: metrics.json (+ plots for kept trials)
        run = logs.load(trial.run_dir)
    except Exception as exc:  # a run that left no usable logs still gets a row saying so
        why = f"{exc}; {_log_tail(Path(trial.run_dir))}"
        log.error("trial %d on %s: no usable logs in %s (%s)", trial.trial, trial.plant, trial.run_dir, why)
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


# --------------------------------------------------------------------------- summaries

SUMMARY_COLUMNS = (
    "plant", "policy", "trials", "completed", "completed_pct",
    "time_to_goal_s_mean", "time_to_goal_s_std",
    "final_distance_cm_mean", "final_distance_cm_std",
    "final_swing_deg_mean", "final_swing_deg_std",
    "max_swing_deg_mean", "max_swing_deg_std",
    "compute_s_mean", "compute_s_std", "compute_cpu_s_mean", "compute_cpu_s_std",
)


def summarise(rows: Sequence[dict], keys: Sequence[str] = ("plant", "policy")):
    """Table III's columns per group of trials (a pandas DataFrame, one row per group).

    time to goal: over the completed trials (NaN when none completed); final distance,
    final swing, maximum swing and compute time: over all trials. ``completed_pct`` counts
    every trial that was run, so failures lower it and are never dropped. Standard
    deviations are sample standard deviations (ddof=1; NaN for one trial).
    """
    import pandas as pd

    df = pd.DataFrame([{k: v for k, v in r.items() if k != "trajectory"} for r in rows])
    out = []
    for key, g in df.groupby(list(keys), sort=False):
        key = key if isinstance(key, tuple) else (key,)
        done = g[g["completed"]]
        rec = dict(zip(keys, key))
        rec.update(
            trials=len(g),
            completed=int(g["completed"].sum()),
            completed_pct=100.0 * g["completed"].mean(),
            time_to_goal_s_mean=done["time_to_goal_s"].mean() if len(done) else math.nan,
            time_to_goal_s_std=done["time_to_goal_s"].std() if len(done) > 1 else math.nan,
            final_distance_cm_mean=100.0 * g["final_distance_m"].mean(),
            final_distance_cm_std=100.0 * g["final_distance_m"].std(),
            final_swing_deg_mean=g["final_swing_deg"].mean(),
            final_swing_deg_std=g["final_swing_deg"].std(),
            max_swing_deg_mean=g["max_swing_deg"].mean(),
            max_swing_deg_std=g["max_swing_deg"].std(),
            compute_s_mean=g["compute_s"].mean(),
            compute_s_std=g["compute_s"].std(),
            compute_cpu_s_mean=g["compute_cpu_s"].mean() if "compute_cpu_s" in g else math.nan,
            compute_cpu_s_std=g["compute_cpu_s"].std() if "compute_cpu_s" in g else math.nan,
        )
        out.append(rec)
    return pd.DataFrame(out, columns=list(keys) + [c for c in SUMMARY_COLUMNS if c not in keys])


def compute_time_s(row: dict) -> float:
    """A summary row's compute time to compare: the CPU time where it was measured (which
    neighbours on a shared machine do not inflate), else the wall time."""
    cpu = row.get("compute_cpu_s_mean")
    return cpu if cpu is not None and math.isfinite(cpu) else row.get("compute_s_mean", math.nan)


def harness_summary(rows: Sequence[dict]):
    """Per plant and policy, what the harness itself did in the lockstep/realtime trials: latency
    (state sent -> command applied), deadline misses, failsafe ticks, lost messages, errors."""
    import pandas as pd

    df = pd.DataFrame([{k: v for k, v in r.items() if k != "trajectory"} for r in rows if r["plant"] != "model"])
    cols = ["plant", "policy", "trials", "latency_p50_us_median", "latency_p99_us_max", "deadline_misses",
            "decisions", "failsafe_ticks", "trials_with_failsafe", "lost_messages", "errors"]
    if df.empty:
        return pd.DataFrame(columns=cols)
    out = []
    for (plant, policy), g in df.groupby(["plant", "policy"], sort=False):
        num = lambda c: pd.to_numeric(g.get(c), errors="coerce")  # noqa: E731
        out.append({
            "plant": plant, "policy": policy, "trials": len(g),
            "latency_p50_us_median": num("latency_p50_us").median(),
            "latency_p99_us_max": num("latency_p99_us").max(),
            "deadline_misses": int(num("deadline_misses").fillna(0).sum()),
            "decisions": int(num("decisions").fillna(0).sum()),
            "failsafe_ticks": int(num("failsafe_ticks").fillna(0).sum()),
            "trials_with_failsafe": int((num("failsafe_ticks").fillna(0) > 0).sum()),
            "lost_messages": int(num("lost_messages").fillna(0).sum()),
            "errors": int((g.get("error", pd.Series([""] * len(g))).fillna("") != "").sum()),
        })
    return pd.DataFrame(out, columns=cols)


def trials_frame(rows: Sequence[dict]):
    """All trial rows as a DataFrame (trajectories left out)."""
    import pandas as pd

    df = pd.DataFrame([{k: v for k, v in r.items() if k != "trajectory"} for r in rows])
    if "x0" in df:
        df["x0"] = df["x0"].map(lambda v: json.dumps([round(float(a), 9) for a in v]))
    return df


def trajectories_frame(rows: Sequence[dict], obs_names: Sequence[str], cmd_names: Sequence[str]):
    """The kept trajectories as one long DataFrame: plant, policy, trial, t_s, x_*, u_*, reward."""
    import pandas as pd

    parts = []
    for r in rows:
        tr = r.get("trajectory")
        if tr is None:
            continue
        d = {"plant": r["plant"], "policy": r["policy"], "trial": r["trial"], "t_s": tr["t_s"]}
        d.update({f"x_{n}": tr["X"][:, i] for i, n in enumerate(obs_names)})
        d.update({f"u_{n}": tr["U"][:, i] for i, n in enumerate(cmd_names)})
        d["reward"] = tr["reward"]
        parts.append(pd.DataFrame(d))
    if not parts:
        return pd.DataFrame()
    return pd.concat(parts, ignore_index=True)


def fmt(value: Any, spec: str = ".2f") -> str:
    """A number for a table: ``n/a`` for None/NaN."""
    if value is None:
        return "n/a"
    try:
        v = float(value)
    except (TypeError, ValueError):
        return str(value)
    return "n/a" if not math.isfinite(v) else format(v, spec)


def mean_std(mean: Any, std: Any, spec: str = ".2f") -> str:
    if fmt(mean) == "n/a":
        return "n/a"
    return f"{fmt(mean, spec)} ± {fmt(std, spec)}" if fmt(std) != "n/a" else fmt(mean, spec)


def markdown_table(header: Sequence[str], rows: Sequence[Sequence[Any]]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    lines += ["| " + " | ".join(str(c) for c in r) + " |" for r in rows]
    return "\n".join(lines)


def machine_note() -> str:
    """A line about where the numbers were measured."""
    import platform

    try:
        load = ", ".join(f"{v:.2f}" for v in os.getloadavg())
    except OSError:
        load = "n/a"
    return (f"{platform.python_implementation()} {platform.python_version()} on {platform.machine()}, "
            f"{os.cpu_count()} cores, load average {load} at the end (the machine was shared: absolute times are noisy)")


def write_json(path: Path, data: Any) -> None:
    from hil.report import _jsonable

    Path(path).write_text(json.dumps(_jsonable(data), indent=2, allow_nan=False) + "\n")
