"""``hil learn``: CAFVI (Algorithm 1) on a task's generative model, or LMDP on the quadruped
(:mod:`hil.learn_lmdp`), producing the parameters a run flies with.

The parameters file (JSON) holds the task, the policy, θ, the stability verdict and
the learning history (LMDP: every LMDP policy's parameters in one document). Runs that
need parameters and were given none use a cache in ``$HIL_CACHE`` (default
``~/.cache/hil``), keyed by task, policy, learning settings and the code they depend on,
and learn once when it is empty (:func:`cached_params`, the one way into the cache).

Learning takes seconds to minutes: with ``progress`` the wait says what it does, with a
bar on stderr when stderr is a terminal, otherwise a line when it starts and one when it
ends; a cache hit names the file, task, policy and key it used.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import logging
import os
import sys
import time
from dataclasses import dataclass
from pathlib import Path


from controller import cafvi, policies
from controller.cafvi import learn
from controller.lmdp_controller import LMDP_POLICIES, PARAMS_FORMAT as LMDP_FORMAT
from hil import learn_lmdp
from hil.builtin import policy_controller, policy_name  # noqa: F401  (hil.learn.policy_controller: the API)
from hil.config import CAFVI_POLICIES  # the one list of the built-in CAFVI policies
from plant import models, registry, tasks
from plant.registry import get_task

log = logging.getLogger(__name__)

HELP = "learn a controller's parameters with CAFVI on the task's generative model"

def learner_of(task_name: str) -> str | None:
    """How ``task_name`` learns its built-in policies: its declaration's ``learner`` ("cafvi",
    "lmdp") or None. The LMDP learner is the quadruped's (its primitives, :mod:`hil.learn_lmdp`)."""
    return get_task(task_name).learner


def _is_lmdp(task_name: str) -> bool:
    if learner_of(task_name) != "lmdp":
        return False
    if get_task(task_name).name != "quadruped":
        raise ValueError(f"task={task_name!r}: declares learner='lmdp', which learns the quadruped's primitives "
                         "(hil.learn_lmdp) only; fly it with your own --controller")
    return True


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
    if learner_of(task_name) != "cafvi":
        raise ValueError(f"task={task_name!r}: declares no CAFVI learner (Task.learner='cafvi' with its generative "
                         "model, reward and basis)")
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


def code_version(task_name: str | None = None) -> str:
    """A hash of the code learned parameters depend on: the learner, the policies, and the
    task: its declaration and the code of its reward, basis, samplers and generative model
    (:func:`plant.registry.fingerprint`), so editing a task never reuses stale parameters."""
    blob = b"".join(Path(m.__file__).read_bytes() for m in (cafvi, policies, tasks, models))
    if task_name is not None:
        blob += registry.fingerprint(get_task(task_name)).encode()
    return hashlib.sha256(blob).hexdigest()[:12]


def cache_path(task_name: str, policy: str, settings=LearnSettings()) -> Path:
    """Where :func:`cached_params` keeps the parameters for these arguments: task, policy,
    settings and the version of the code they depend on, hashed. The quadruped learns every
    LMDP policy at once, so its file is the same for every ``lmdp-*`` policy (``settings``: a
    :class:`hil.learn_lmdp.ExperimentConfig`, e.g. :func:`hil.learn_lmdp.learn_settings`)."""
    policy, version = ("lmdp", learn_lmdp.code_version()) if _is_lmdp(task_name) else (policy, code_version(task_name))
    key = hashlib.sha256(f"{task_name}|{policy}|{settings.key()}|{version}".encode()).hexdigest()[:16]
    return cache_dir() / f"{get_task(task_name).name}-{policy}-{key}.json"


def store_params(path: Path, params: dict) -> None:
    """Write ``params`` to ``path`` atomically (concurrent learners may race for one file)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    tmp.write_text(json.dumps(params) + "\n")
    os.replace(tmp, path)


def cached_params(task_name: str, policy: str, settings=LearnSettings(), progress: bool = False, announce=None) -> dict:
    """Parameters from the cache, learning them (once) when the cache has none.

    ``task_name`` "quadruped": every LMDP policy (``policy`` one of them or "lmdp", ``settings``
    a :class:`hil.learn_lmdp.ExperimentConfig`); otherwise CAFVI's θ for ``policy`` with
    :class:`LearnSettings`. ``announce(line)`` hears what happens: the cache file used (with
    task, policy and key), or that learning starts and how it ended; ``progress`` shows a bar
    on stderr while learning when stderr is a terminal. Every line is logged too."""
    path = cache_path(task_name, policy, settings)
    say = _teller(announce)
    key = path.stem.rsplit("-", 1)[1]
    what = "every LMDP policy (lmdp-*)" if _is_lmdp(task_name) else policy
    if path.exists():
        params = json.loads(path.read_text())
        say(f"using cached parameters: task {task_name}, policy {what}, key {key}: {path}")
        return params
    params = _learn(task_name, policy, settings, progress, say, f"cached afterwards as {path}")
    store_params(path, params)
    return params


def _learn(task_name: str, policy: str, settings, progress: bool, say, where: str) -> dict:
    """Learn (LMDP for the quadruped, CAFVI otherwise), saying so before and after, with a bar when asked."""
    if _is_lmdp(task_name):
        total = learn_lmdp.episodes_flown(settings)
        say(f"learning every LMDP policy (lmdp-*) for quadruped: {total} episodes through the runtime loops "
            f"({where})...")
        t0 = time.perf_counter()
        with _Progress(progress, total, "LMDP", "episode") as bar:
            params = learn_lmdp.learn_quadruped_params(settings, settings.seed, progress=bar.tick)
        params["learn_s"] = time.perf_counter() - t0
        say(f"learned in {params['learn_s']:.1f} s from {params['diagnostics']['learning_episodes']} episodes")
        return params
    say(f"learning {policy} parameters for {task_name} with CAFVI, at most {settings.max_iterations} iterations ({where})...")
    with _Progress(progress, settings.max_iterations, "CAFVI", "it") as bar:
        params = learn_params(task_name, policy, settings, progress=bar.record)
    say(f"learned in {params['learn_s']:.1f} s, {params['iterations']} iterations; {params['verdict']}")
    return params


def _teller(announce):
    """``announce`` and the log: every line :func:`cached_params` says is logged at INFO too."""
    def say(line: str) -> None:
        log.info("%s", line)
        if announce is not None:
            announce(line)

    return say


def stderr_line(line: str) -> None:
    """Print one line on stderr (what a run says about its parameters, beside its own output)."""
    print(line, file=sys.stderr, flush=True)


def params_for(cfg, progress: bool = False, announce=None) -> dict | None:
    """The parameters a run's config needs: its ``params`` file, the cache, or none.

    ``progress``: the wait says on the terminal what it does (:func:`cached_params`); its
    lines go to ``announce``, or to stderr when none is given."""
    if progress and announce is None:
        announce = stderr_line
    if cfg.controller:  # a plug-in's parameters are its own: passed through as given
        return _read_json(cfg.params) if cfg.params else None
    if cfg.policy == "zero":
        return None
    if cfg.policy in LMDP_POLICIES:  # the quadruped's LMDP policies, learned together (hil.learn_lmdp)
        if cfg.params:
            return load_lmdp_params(cfg.params)
        return cached_params("quadruped", cfg.policy, learn_lmdp.learn_settings(), progress=progress, announce=announce)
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


def load_lmdp_params(path: str | Path) -> dict:
    """A params file written by ``hil learn --task quadruped``; ValueError if it is not one."""
    params = _read_json(path)
    if params.get("format") != LMDP_FORMAT:
        raise ValueError(f"params file {str(path)!r}: not LMDP quadruped parameters (format {LMDP_FORMAT!r}; "
                         "write them with `hil learn --task quadruped`)")
    return params


class _Progress:
    """A tqdm bar on stderr while learning, when ``enabled`` and stderr is a terminal (a log
    file gets the start and end lines instead). ``tick()`` counts one step, ``record(r)`` one
    CAFVI iteration (:class:`controller.cafvi.IterationRecord`, its change shown beside the bar)."""

    def __init__(self, enabled: bool, total: int, desc: str, unit: str) -> None:
        self._bar = None
        if enabled and sys.stderr.isatty():
            from tqdm import tqdm

            self._bar = tqdm(total=total, unit=unit, desc=desc, leave=False, file=sys.stderr, dynamic_ncols=True)

    def __enter__(self) -> "_Progress":
        return self

    def __exit__(self, *exc) -> None:
        if self._bar is not None:
            self._bar.close()

    def tick(self) -> None:
        if self._bar is not None:
            self._bar.update(1)

    def record(self, record) -> None:
        if self._bar is not None:
            self._bar.update(1)
            if record.average_change == record.average_change:  # not NaN
                self._bar.set_postfix(change=f"{record.average_change:.2%}")


def add_arguments(parser) -> None:
    parser.add_argument("--task", default="cargo", metavar="TASK",
                        help="a task that declares a learner (hil tasks lists them) or package.module:name: CAFVI for "
                             "--policy (cargo, rendezvous, ...); quadruped: every LMDP policy at once (hil.learn_lmdp)")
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
    from plant.tasks import TaskError

    try:
        learner = learner_of(args.task)
        if learner == "lmdp":
            _is_lmdp(args.task)
    except (TaskError, ValueError) as exc:
        print(f"error: --task {args.task}: {exc}", file=sys.stderr)
        return 2
    if learner is None:
        print(f"error: --task {args.task}: declares no learner (plant.tasks.Task.learner); nothing to learn: fly it "
              "with your own --controller", file=sys.stderr)
        return 2
    if learner == "lmdp":
        given = list(getattr(args, "given", ()))
        if given:  # the quadruped learns with LMDP: a CAFVI option would be silently ignored
            print(f"error: {', '.join(given)}: CAFVI options; --task quadruped learns every LMDP policy "
                  "(its options: --out, --seed, --quick)", file=sys.stderr)
            return 2
        return _main_lmdp(args)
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
        params = _learn(args.task, args.policy, settings, True, _teller(print), f"written to {args.out} afterwards")
        Path(args.out).write_text(json.dumps(params, indent=1) + "\n")
        where = args.out
    else:
        params = cached_params(args.task, args.policy, settings, progress=True, announce=print)
        where = "the cache"
    print(f"{args.task} / {args.policy}: theta = {params['theta']}")
    print(params["verdict"])
    print(f"{params['iterations']} iterations in {params['learn_s']:.1f} s; written to {where}")
    return 0 if params["stable"] else 1


def _main_lmdp(args) -> int:
    """``hil learn --task quadruped [--out FILE] [--seed N] [--quick]``: every LMDP policy at once."""
    if args.seed < 0:
        print(f"error: --seed {args.seed}: expected an integer >= 0", file=sys.stderr)
        return 2
    settings = learn_lmdp.learn_settings(args.quick, args.seed)
    if args.out:
        out = Path(args.out)
        params = _learn("quadruped", "lmdp", settings, True, _teller(print), f"written to {out} afterwards")
        store_params(out, params)
    else:
        out = cache_path("quadruped", "lmdp", settings)
        params = cached_params("quadruped", "lmdp", settings, progress=True, announce=print)
    d = params.get("diagnostics", {})
    print(f"the quadruped's LMDP policies ({', '.join(LMDP_POLICIES)}): value-weighted weights {params['value_weights']}; "
          f"held-out error of the fits {d.get('heldout_error')}")
    print(f"written to {out}; fly one with `hil run --task quadruped --policy lmdp-composite --params {out}`")
    return 0
