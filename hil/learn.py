"""``hil learn``: CAFVI (Algorithm 1) on a task's generative model, producing the
parameters a run flies with.

The parameters file (JSON) holds the task, the policy, θ, the stability verdict and
the learning history. Runs that need parameters and were given none use a cache in
``$HIL_CACHE`` (default ``~/.cache/hil``), keyed by task, policy and learning
settings, and learn once when it is empty.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from hil.config import CAFVI_POLICIES  # the one list of the built-in CAFVI policies

HELP = "learn a controller's parameters with CAFVI on the task's generative model"

LEARNABLE_TASKS = ("cargo", "rendezvous")


@dataclass(frozen=True)
class LearnSettings:
    """CAFVI settings, the ones ``hil learn``, ``hil demo`` and ``hil experiment cargo`` use.

    γ = 0.99 (DESIGN.md's cargo recipe), 5,000 fresh states per iteration and the
    moving-average rule over a long window: stop once the mean of the last 150 iterates has
    moved by at most 1% against the 150 before, and return that mean. With fresh states
    every iteration the iterates' velocity weight is noisy (about 10% from one iterate to
    the next even at 10,000 states) and wanders for hundreds of iterations, and the axial
    policies stop holding the load once it drifts about a quarter towards zero. Both the
    states and the window are needed: at 3,000 states no window flew Manhattan on every
    seed, and at 5,000 a 100-iterate window did not either. How this was chosen, and what
    it gives on every learning seed: ``docs/cafvi-defaults.md``.
    """

    gamma: float = 0.99
    states_per_iteration: int = 5000
    max_iterations: int = 2000
    tol: float = 1e-2
    window: int = 150
    seed: int = 0

    def __post_init__(self) -> None:  # refused here, before any learning, naming the setting
        for name, least in (("states_per_iteration", 1), ("max_iterations", 1), ("window", 1), ("seed", 0)):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < least:
                raise ValueError(f"{name}={v!r}: expected an integer >= {least}")
        if not 0.0 < self.gamma < 1.0:
            raise ValueError(f"gamma={self.gamma!r}: expected a discount in (0, 1)")
        if not self.tol > 0.0:
            raise ValueError(f"tol={self.tol!r}: expected a relative change > 0")

    def key(self) -> str:
        return json.dumps(self.__dict__, sort_keys=True)


def policy_name(policy: str) -> str:
    """CLI name (``convex-sum``) to :mod:`controller.policies` name (``convex_sum``)."""
    return policy.replace("-", "_")


M_TRIM_THRESHOLD, M_MMAP_THRESHOLD = -1, -3  # glibc mallopt parameters (malloc.h)
HEAP_KEEP_BYTES = 256 << 20


def keep_freed_memory() -> bool:
    """Ask glibc's malloc to keep freed memory for reuse in this process (up to
    :data:`HEAP_KEEP_BYTES` at the top of the heap, and arrays up to 32 MiB on the heap) instead
    of handing it back to the OS after every large array. A CAFVI iteration makes and frees
    hundreds of arrays of about 1 MB; with the defaults each came back as fresh pages, and the
    page faults cost 6.9 s of system time in a 22 s Convex Sum cargo learn here (0.2 s after).
    Only where allocation happens changes, never a value. Returns False where the C library
    has no ``mallopt`` (not glibc), and then changes nothing."""
    import ctypes

    try:
        mallopt = ctypes.CDLL(None).mallopt
    except (OSError, AttributeError):
        return False
    mallopt.argtypes, mallopt.restype = [ctypes.c_int, ctypes.c_int], ctypes.c_int
    return bool(mallopt(M_MMAP_THRESHOLD, 32 << 20)) and bool(mallopt(M_TRIM_THRESHOLD, HEAP_KEEP_BYTES))


def learn_params(task_name: str, policy: str, settings: LearnSettings = LearnSettings(), progress=None, *,
                 eval_states=None, eval_steps: int = 0, eval_every: int = 1) -> dict:
    """Learn θ for ``policy`` on ``task_name``'s generative model (CAFVI, Algorithm 1).

    ``eval_states`` (m, dx), ``eval_steps`` and ``eval_every`` add the learning curve of
    CAFVI Fig. 5b: every ``eval_every`` iterations the current greedy policy is rolled out
    from ``eval_states`` for ``eval_steps`` steps on the model, and the mean accumulated
    reward is stored in ``history[i]["accumulated_reward"]`` (None where not evaluated).
    The roll-outs draw no random numbers, so θ is the same with or without them.
    """
    from controller.cafvi import learn
    from plant.tasks import get_task

    if task_name not in LEARNABLE_TASKS:
        raise ValueError(f"task={task_name!r}: CAFVI learning is defined for {', '.join(LEARNABLE_TASKS)}")
    if policy not in CAFVI_POLICIES:
        raise ValueError(f"policy={policy!r}: expected one of {', '.join(CAFVI_POLICIES)}")
    task = get_task(task_name)
    keep_freed_memory()  # this process learns: let it reuse its freed arrays (see there)
    t0 = time.perf_counter()
    c0 = time.process_time()
    result = learn(
        task.model_step, task.reward, task.features, task.sample_states, policy_name(policy),
        task.cmd_lo, task.cmd_hi, settings.gamma,
        states_per_iteration=settings.states_per_iteration, max_iterations=settings.max_iterations,
        tol=settings.tol, window=settings.window, rng=settings.seed, progress=progress,
        eval_states=eval_states, eval_steps=eval_steps, eval_every=eval_every,
    )
    return {
        "task": task_name,
        "policy": policy,
        "theta": [float(t) for t in result.theta],
        "feature_names": list(task.feature_names),
        "stable": bool(result.stable),
        "converged": bool(result.converged),
        "verdict": result.verdict,
        "iterations": result.iterations,
        "learn_s": time.perf_counter() - t0,
        "learn_cpu_s": time.process_time() - c0,  # unlike learn_s, not inflated by other processes
        "model_samples": int(result.model_samples),
        "settings": dict(settings.__dict__),
        "history": [
            {"iteration": r.iteration, "delta_theta": r.delta_theta, "elapsed_s": r.elapsed_s,
             "iteration_s": r.iteration_s, "states": r.states, "model_samples": r.model_samples,
             "theta": list(r.theta), "accumulated_reward": r.accumulated_reward}
            for r in result.history
        ],
    }


def cache_dir() -> Path:
    return Path(os.environ.get("HIL_CACHE", Path.home() / ".cache" / "hil"))


def code_version() -> str:
    """A hash of the code learned parameters depend on: the learner, the policies, and the
    task (reward, basis, samplers) and its generative model."""
    from controller import cafvi, policies
    from plant import models, tasks

    blob = b"".join(Path(m.__file__).read_bytes() for m in (cafvi, policies, tasks, models))
    return hashlib.sha256(blob).hexdigest()[:12]


def cache_path(task_name: str, policy: str, settings: LearnSettings = LearnSettings()) -> Path:
    """Where :func:`cached_params` keeps the parameters for these arguments."""
    key = hashlib.sha256(f"{task_name}|{policy}|{settings.key()}|{code_version()}".encode()).hexdigest()[:16]
    return cache_dir() / f"{task_name}-{policy}-{key}.json"


def store_params(path: Path, params: dict) -> None:
    """Write ``params`` to ``path`` atomically (concurrent learners may race for one file)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    tmp.write_text(json.dumps(params) + "\n")
    os.replace(tmp, path)


def cached_params(task_name: str, policy: str, settings: LearnSettings = LearnSettings(), progress: bool = False, announce=None) -> dict:
    """Parameters from the cache, learning them (once) when the cache has none."""
    path = cache_path(task_name, policy, settings)
    if path.exists():
        if announce:
            announce(f"using cached {policy} parameters for {task_name}: {path}")
        return json.loads(path.read_text())
    if announce:
        announce(f"learning {policy} parameters for {task_name} with CAFVI (cached afterwards in {path.parent})...")
    params = learn_params(task_name, policy, settings, progress=_bar(progress, settings.max_iterations))
    store_params(path, params)
    if announce:
        announce(f"learned in {params['learn_s']:.1f} s, {params['iterations']} iterations; {params['verdict']}")
    return params


def params_for(cfg, progress: bool = False, announce=None) -> dict | None:
    """The parameters a run's config needs: its ``params`` file, the cache, or none."""
    if cfg.controller:  # a plug-in's parameters are its own: passed through as given
        return _read_json(cfg.params) if cfg.params else None
    if cfg.policy == "zero":
        return None
    if cfg.policy.startswith("lmdp-"):  # the quadruped's LMDP policies (hil.learn_lmdp)
        from hil import learn_lmdp

        return learn_lmdp.params_for(cfg, announce=announce)
    if cfg.params:
        return load_params(cfg.params, cfg.task, cfg.policy)
    return cached_params(cfg.task, cfg.policy, LearnSettings(), progress=progress, announce=announce)


def _read_json(path: str | Path) -> dict:
    path = Path(path)
    try:
        params = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise ValueError(f"params file {str(path)!r}: cannot read it as JSON ({exc})") from None
    if not isinstance(params, dict):
        raise ValueError(f"params file {str(path)!r}: expected a JSON object, got {type(params).__name__}")
    return params


def load_params(path: str | Path, task_name: str, policy: str) -> dict:
    path = Path(path)
    params = _read_json(path)
    for key in ("task", "theta"):
        if key not in params:
            raise ValueError(f"params file {str(path)!r}: missing {key!r} (is it `hil learn` output?)")
    if params["task"] != task_name:
        raise ValueError(f"params file {str(path)!r} was learned for task {params['task']!r}, not {task_name!r}")
    return params


def policy_controller(task_name: str, policy: str, params: dict):
    """The built-in controller: ``policy`` on Q(x, u) = θᵀF(model(x, u)), as a controller.api.Controller,
    with the policy prepared once and Q through the task's ``next_features`` where it has them
    (:func:`controller.cafvi.make_policy`: the same inputs, chosen faster)."""
    from controller.api import CallableController
    from controller.cafvi import make_policy
    from plant.tasks import get_task

    task = get_task(task_name)
    act = make_policy(task.model_step, task.features, np.asarray(params["theta"], dtype=float), policy_name(policy),
                      task.cmd_lo, task.cmd_hi, next_features=task.next_features)
    return CallableController(lambda obs, t_s: act(obs))  # act takes x as a float array (converted if it must)


def _bar(enabled: bool, total: int):
    if not enabled or not sys.stderr.isatty():
        return None
    from tqdm import tqdm

    bar = tqdm(total=total, unit="it", desc="CAFVI", leave=False, file=sys.stderr)

    def progress(record) -> None:
        bar.update(1)
        if record.average_change == record.average_change:  # not NaN
            bar.set_postfix(change=f"{record.average_change:.2%}")

    return progress


def add_arguments(parser) -> None:
    parser.add_argument("--task", default="cargo", choices=LEARNABLE_TASKS + ("quadruped",),
                        help="cargo / rendezvous: CAFVI for --policy; quadruped: every LMDP policy at once (hil.learn_lmdp)")
    parser.add_argument("--policy", default="convex-sum", choices=CAFVI_POLICIES, action=_Given)
    parser.add_argument("--quick", action="store_true", help="quadruped: a small learning budget (seconds, for a try)")
    parser.add_argument("--out", help="parameters file to write (default: the cache)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--gamma", type=float, default=LearnSettings.gamma, action=_Given)
    parser.add_argument("--states", type=int, default=LearnSettings.states_per_iteration, action=_Given,
                        help="fresh states per iteration")
    parser.add_argument("--max-iterations", type=int, default=LearnSettings.max_iterations, action=_Given)
    parser.add_argument("--window", type=int, default=LearnSettings.window, action=_Given,
                        help="moving-average window: stop when the mean of the last WINDOW iterates moves <= --tol")
    parser.add_argument("--tol", type=float, default=LearnSettings.tol, action=_Given, help="relative change that stops learning")


class _Given(argparse.Action):
    """Store the value and remember that the option was given (``args.given``): the CAFVI
    options must be refused, not ignored, when the task learns with LMDP."""

    def __call__(self, parser, namespace, values, option_string=None):
        setattr(namespace, self.dest, values)
        namespace.given = getattr(namespace, "given", ()) + (option_string,)



def main(args) -> int:
    if args.task == "quadruped":
        given = list(getattr(args, "given", ()))
        if given:  # the quadruped learns with LMDP: a CAFVI option would be silently ignored
            print(f"error: {', '.join(given)}: CAFVI options; --task quadruped learns every LMDP policy "
                  "(its options: --out, --seed, --quick)", file=sys.stderr)
            return 2
        from hil import learn_lmdp

        return learn_lmdp.main(args)
    if args.quick:
        print(f"error: --quick: the quadruped's small LMDP budget; --task {args.task} learns with CAFVI "
              "(set --states / --max-iterations instead)", file=sys.stderr)
        return 2
    try:
        settings = LearnSettings(gamma=args.gamma, states_per_iteration=args.states, max_iterations=args.max_iterations,
                                 tol=args.tol, window=args.window, seed=args.seed)
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    if args.out:
        params = learn_params(args.task, args.policy, settings, progress=_bar(True, settings.max_iterations))
        Path(args.out).write_text(json.dumps(params, indent=1) + "\n")
        where = args.out
    else:
        params = cached_params(args.task, args.policy, settings, progress=True, announce=print)
        where = "the cache"
    print(f"{args.task} / {args.policy}: theta = {params['theta']}")
    print(params["verdict"])
    print(f"{params['iterations']} iterations in {params['learn_s']:.1f} s; written to {where}")
    return 0 if params["stable"] else 1
