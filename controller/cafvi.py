"""Continuous action fitted value iteration (CAFVI, Algorithm 1).

CAFVI learns a state-value function ``V(x) = theta^T F(x)`` (eq. 7) whose features
``F`` are quadratic forms of state subspaces (eq. 6), from a *generative model*: a
black box ``step(x, u) -> x'``, never its equations. At each iteration it

1. samples fresh states ``x_i`` and observes their rewards ``rho(x_i)`` (line 5);
2. at each state, selects an input with an axial policy on the action value
   ``Q(x, u) = V(D(x, u)) = theta^T F(step(x, u))`` (eq. 4; lines 6-8: three
   input samples per axis, Lagrange interpolation, eq. 12);
3. applies it, ``x'_i = step(x_i, u_i)``, and forms the target
   ``v_i = rho(x_i) + gamma theta^T F(x'_i)`` (lines 9-10, the Bellman equation 3);
4. fits the new ``theta`` by least squares, ``argmin sum_i (v_i - theta^T F(x_i))^2``
   (line 12),

until ``theta`` stops changing. A controller is then ``u = policy(Q(x, .))`` at each
state (:func:`make_policy`). Theorem III.2 needs every component of ``theta``
negative: :func:`learn` checks that and says so plainly in ``CafviResult.verdict``.

Stopping rules (``stop=``):

- ``"moving_average"`` (default): stop once the mean of the last ``window`` iterates
  has moved by at most ``tol`` (relative) over the last ``window`` iterations;
  return that mean. With fresh states every iteration the iterates are noisy and
  approach the fixed point slowly (a contraction by about ``gamma`` per iteration),
  so a small step does not mean a small distance to the fixed point: on the cargo
  task the paper's rule stops well short of it (the measurement that chose this rule
  and its window: ``docs/cafvi-defaults.md``).
- ``"paper"``: Algorithm 1's rule, stop once ``||theta_l - theta_(l-1)|| <= eps``
  with ``eps = tol * ||theta_l||`` (relative, so that ``tol`` means the same for both
  rules); return the last iterate.

Array conventions (all batched, so one call handles thousands of states):

- ``step(X, U) -> X'``: ``X`` of shape (n, dx), ``U`` of shape (n, du), returns
  (n, dx). It must not write to its arguments (they may be read-only views).
- ``reward(X) -> (n,)`` and ``features(X) -> (n, k)``.
- ``sample_states(rng, n) -> (n, dx)`` with ``rng`` a ``numpy.random.Generator``.
- optionally, for :func:`make_policy`, ``next_features(x) -> phi_x``: the basis at the
  model's next state for one state x (dx,), ``phi_x(U) = features(step(x, U))`` for
  inputs U (n, du), the same bits, with what depends on x alone computed once.

The numeric core neither prints nor sleeps; pass ``progress`` to watch it.

Why one module: Algorithm 1, the Q function it selects on and the controller it yields
read top to bottom in the paper's order (as CleanRL keeps one algorithm per file).
"""

from __future__ import annotations

import contextlib
import ctypes
import functools
import math
import time
from dataclasses import dataclass
from typing import Callable, Iterator, Sequence

import numpy as np

from controller import policies as _policies

__all__ = [
    "CafviResult",
    "IterationRecord",
    "check_stability",
    "learn",
    "make_policy",
    "q_function",
    "quadratic_basis",
    "select_inputs",
    "uniform_states",
]

Step = Callable[[np.ndarray, np.ndarray], np.ndarray]
Reward = Callable[[np.ndarray], np.ndarray]
Features = Callable[[np.ndarray], np.ndarray]
Sampler = Callable[[np.random.Generator, int], np.ndarray]

STOP_RULES = ("moving_average", "paper")
DIVERGED = 1e100  # |theta| beyond this is divergence, long before floats overflow


@dataclass(frozen=True)
class IterationRecord:
    """One CAFVI iteration.

    iteration:        1-based iteration number l.
    theta:            theta_l after this iteration's regression.
    delta_theta:      ||theta_l - theta_(l-1)|| (Euclidean).
    average_change:   relative change of the moving average of the iterates over the
                      last ``window`` iterations (NaN until 2 windows exist).
    elapsed_s:        wall time since learning started.
    iteration_s:      wall time of this iteration.
    states:           states sampled this iteration.
    model_samples:    generative-model transitions (rows through ``step``) this iteration.
    accumulated_reward: mean undiscounted reward summed along the evaluation rollouts,
                      or None when not evaluated at this iteration.
    """

    iteration: int
    theta: tuple[float, ...]
    delta_theta: float
    average_change: float
    elapsed_s: float
    iteration_s: float
    states: int
    model_samples: int
    accumulated_reward: float | None = None


@dataclass(frozen=True)
class CafviResult:
    """What :func:`learn` found.

    theta:       the learned parametrisation (read-only array of shape (k,)).
    history:     one :class:`IterationRecord` per iteration.
    stable:      True when every component of theta is negative (Theorem III.2).
    converged:   True when the stopping rule was met before ``max_iterations``.
    verdict:     the two findings above in plain words.
    stop_rule:   "moving_average" or "paper".
    policy:      name of the action selector used while learning.
    gamma:       the discount.
    elapsed_s:   total wall time.
    model_samples: total generative-model transitions used.
    """

    theta: np.ndarray
    history: tuple[IterationRecord, ...]
    stable: bool
    converged: bool
    verdict: str
    stop_rule: str
    policy: str
    gamma: float
    elapsed_s: float
    model_samples: int

    @property
    def iterations(self) -> int:
        return len(self.history)


def _count(name: str, value: object, least: int) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < least:
        raise ValueError(f"{name}={value!r}: expected an integer >= {least}")
    return int(value)


# --------------------------------------------------------------------------- bases and samplers


def quadratic_basis(groups: Sequence[Sequence[int]]) -> Features:
    """The basis of eq. 6 with A selecting state subspaces: ``F_j(x) = ||x[groups[j]]||^2``.

    For the cargo task, ``quadratic_basis([(0, 1, 2), (3, 4, 5), (6, 7), (8, 9)])`` gives
    ``F(x) = [||p||^2, ||v||^2, ||eta||^2, ||eta_dot||^2]``.
    """
    try:
        idx = [np.asarray(g, dtype=np.intp).reshape(-1) for g in groups]
    except (TypeError, ValueError):
        raise ValueError(f"groups={groups!r}: expected a sequence of sequences of state indices") from None
    if not idx or any(g.size == 0 for g in idx):
        raise ValueError(f"groups={groups!r}: expected at least one non-empty group of state indices")
    if any((g < 0).any() for g in idx):
        raise ValueError(f"groups={groups!r}: expected non-negative state indices")
    width = int(max(g.max() for g in idx)) + 1
    selector = np.zeros((width, len(idx)))
    for j, g in enumerate(idx):
        selector[g, j] = 1.0

    def features(X: np.ndarray) -> np.ndarray:
        return (X[..., :width] ** 2) @ selector

    features.__doc__ = f"F(x) = [||x[g]||^2 for g in {[g.tolist() for g in idx]}]"
    return features


def uniform_states(lo: Sequence[float], hi: Sequence[float]) -> Sampler:
    """A state sampler drawing uniformly from the box ``[lo, hi]`` (shape (dx,))."""
    lo_a, hi_a = _policies.check_box(lo, hi)

    def sample(rng: np.random.Generator, n: int) -> np.ndarray:
        return rng.uniform(lo_a, hi_a, size=(n, lo_a.size))

    return sample


# --------------------------------------------------------------------------- Q and the controller


def _check_theta(theta: object) -> np.ndarray:
    try:
        th = np.array(theta, dtype=float).reshape(-1) if np.ndim(theta) <= 1 else None
    except (TypeError, ValueError):
        th = None
    if th is None or th.size == 0:
        raise ValueError(f"theta={theta!r}: expected a non-empty 1-D array of feature weights")
    if not np.all(np.isfinite(th)):
        raise ValueError(f"theta={th.tolist()}: expected finite weights")
    th.flags.writeable = False
    return th


def _check_output(name: str, value: object, shape: tuple[int, ...]) -> np.ndarray:
    arr = value if value.__class__ is np.ndarray else np.asarray(value, dtype=float)
    if arr.shape != shape:
        raise ValueError(f"{name} returned shape {arr.shape}: expected {shape}")
    return arr


def _values_of(features: Features, theta: np.ndarray, X: np.ndarray) -> np.ndarray:
    """V(X) = F(X) theta for states X of shape (n, dx)."""
    Phi = features(X)
    if Phi.__class__ is not np.ndarray or Phi.shape != (X.shape[0], theta.size):
        Phi = _check_output("features", Phi, (X.shape[0], theta.size))
    return Phi @ theta


def q_function(step: Step, features: Features, theta, x) -> Callable[[np.ndarray], np.ndarray]:
    """The action value at state ``x`` as the batched callable the policies take.

    ``Q(x, u) = V(D(x, u)) = theta^T F(step(x, u))`` (eq. 4 with eq. 7): the value of the
    state the generative model reaches from ``x`` under ``u``. The returned ``q`` maps
    inputs ``U`` of shape (n, du) to values of shape (n,). With theta all negative and a
    control-affine ``step`` it is a concave quadratic in u (Proposition III.1).
    """
    return _q_function(step, features, _check_theta(theta), x)


def _q_function(step: Step, features: Features, theta: np.ndarray, x) -> Callable[[np.ndarray], np.ndarray]:
    """:func:`q_function` for a ``theta`` already checked."""
    x = np.asarray(x, dtype=float)
    if x.ndim != 1:
        raise ValueError(f"x has shape {x.shape}: expected one state of shape (dx,)")

    def q(U: np.ndarray) -> np.ndarray:
        n = U.shape[0]
        Xn = step(np.broadcast_to(x, (n, x.size)), U)
        return _values_of(features, theta, Xn)

    return q


def _batched_q(step: Step, features: Features, theta: np.ndarray, X: np.ndarray, counter: list[int]):
    """Q at many states at once for the policies' batch mode: U (S, n, du) -> (S, n)."""
    S, dx = X.shape

    def q(U: np.ndarray) -> np.ndarray:
        n, du = U.shape[-2], U.shape[-1]
        Xn = step(np.repeat(X, n, axis=0), U.reshape(S * n, du))
        if Xn.__class__ is not np.ndarray or Xn.shape != (S * n, dx):
            Xn = _check_output("step", Xn, (S * n, dx))
        counter[0] += S * n
        return _values_of(features, theta, Xn).reshape(S, n)

    return q


def select_inputs(step: Step, features: Features, theta, policy, lo, hi, X, **options) -> np.ndarray:
    """The learned controller at many states at once: the inputs ``policy`` selects on
    ``Q(x_i, .)`` for every row ``x_i`` of ``X`` (n, dx), shape (n, du).

    One batched ``step`` call per ``q`` call of the policy (the policies' ``batch=`` mode),
    so a thousand states cost about as many Python operations as one. Row ``i`` is the
    input :func:`make_policy`'s ``act(X[i])`` selects, up to the rounding of the batched
    matrix products.
    """
    theta = _check_theta(theta)
    select = _policies.get_policy(policy)
    lo, hi = _policies.check_box(lo, hi)
    X = np.asarray(X, dtype=float)
    if X.ndim != 2:
        raise ValueError(f"X has shape {X.shape}: expected states of shape (n, dx)")
    return select(_batched_q(step, features, theta, X, [0]), lo, hi, batch=X.shape[0], **options)


def make_policy(step: Step, features: Features, theta, policy, lo, hi, *, next_features=None,
                **options) -> Callable[[np.ndarray], np.ndarray]:
    """The learned controller: ``act(x) -> u``, the input ``policy`` selects on
    ``Q(x, .)`` (see :func:`q_function`) inside the box ``[lo, hi]``.

    ``policy`` is one of :mod:`controller.policies`' functions or its name; ``options``
    go to it (e.g. ``weights=`` for Convex Sum). Arguments are checked once, here, and the
    policy's axis samples and interpolation matrix made once
    (:func:`controller.policies.prepare`).

    ``next_features``, when given, is the basis at the model's next state for one state
    under many inputs: ``next_features(x) -> phi_x`` with ``phi_x(U)`` equal, bit for bit,
    to ``features(step(broadcast_to(x, (n, dx)), U))``, computing what depends on x alone
    once (a task's ``next_features``). Q at each state is then ``phi_x(U) @ theta``.

    Either way ``act(x)`` is ``policy(q_function(step, features, theta, x), lo, hi,
    **options)``, the same bits.
    """
    theta = _check_theta(theta)
    select = _policies.prepare(policy, lo, hi, **options)
    if next_features is None:
        def act(x: np.ndarray) -> np.ndarray:
            return select(_q_function(step, features, theta, x))
    else:
        k = theta.size

        def act(x: np.ndarray) -> np.ndarray:
            if x.__class__ is not np.ndarray or x.dtype != np.float64:
                x = np.asarray(x, dtype=float)
            if x.ndim != 1:
                raise ValueError(f"x has shape {x.shape}: expected one state of shape (dx,)")
            phi_x = next_features(x)

            def q(U: np.ndarray) -> np.ndarray:  # Q(x, u) = theta^T F(step(x, u)), eq. 4 with eq. 7
                Phi = phi_x(U)
                if Phi.__class__ is not np.ndarray or Phi.shape != (U.shape[0], k):
                    Phi = _check_output("next_features", Phi, (U.shape[0], k))
                return Phi @ theta

            return select(q)

    name = getattr(_policies.get_policy(policy), "__name__", policy)
    act.__doc__ = f"u = {name}(Q(x, .)) with theta = {theta.tolist()}"
    return act


def check_stability(theta) -> tuple[bool, str]:
    """Theorem III.2's condition on theta: every component negative. Returns the finding
    and a sentence saying it plainly."""
    th = np.asarray(theta, dtype=float).reshape(-1)
    shown = "[" + ", ".join(f"{t:+.4g}" for t in th) + "]"
    if not np.all(np.isfinite(th)):
        return False, f"NOT STABLE: theta = {shown} is not finite (learning diverged)."
    bad = np.flatnonzero(th >= 0)
    if bad.size == 0:
        return True, (
            f"stable: all {th.size} components of theta = {shown} are negative, so Theorem III.2 applies "
            "(with an admissible policy the system progresses to the goal)."
        )
    which = ", ".join(f"theta[{i}] = {th[i]:+.4g}" for i in bad)
    return False, (
        f"NOT STABLE: {which} {'is' if bad.size == 1 else 'are'} not negative (theta = {shown}); Theorem III.2 "
        "needs every component negative, so this controller is not guaranteed to reach the goal."
    )


# --------------------------------------------------------------------------- Algorithm 1


@functools.lru_cache(maxsize=1)
def _openblas_threads() -> tuple[Callable[[], int], Callable[[int], None]] | None:
    """(get, set) of the OpenBLAS thread count numpy is linked with, or None when numpy's
    BLAS is not an OpenBLAS this can find (then nothing is changed)."""
    try:
        with open("/proc/self/maps") as maps:
            paths = sorted({line.split()[-1] for line in maps if "openblas" in line.rsplit("/", 1)[-1]})
    except OSError:
        return None
    for path in paths:
        try:
            lib = ctypes.CDLL(path)
        except OSError:
            continue
        for prefix, suffix in (("scipy_openblas", "64_"), ("scipy_openblas", ""), ("openblas", "64_"), ("openblas", "")):
            get = getattr(lib, f"{prefix}_get_num_threads{suffix}", None)
            put = getattr(lib, f"{prefix}_set_num_threads{suffix}", None)
            if get is not None and put is not None:
                get.restype, put.argtypes = ctypes.c_int, [ctypes.c_int]
                return get, put
    return None


@contextlib.contextmanager
def _one_blas_thread() -> Iterator[None]:
    """Run the block with one BLAS thread. The learner's matrix products are small
    ((n, 3d) @ (3d, 3d), (n, k) @ (k,)) on many rows: BLAS threads only contend for the
    cores with each other (2-3x slower on a busy 2-core machine at 10,000 states). OpenBLAS
    splits a product's rows and columns among its threads, never the sums, so the values
    are the same bits with any thread count."""
    threads = _openblas_threads()
    before = threads[0]() if threads else 1
    if before > 1:
        threads[1](1)
    try:
        yield
    finally:
        if before > 1:
            threads[1](before)



def _rollout_reward(step, reward, features, theta, select, lo, hi, options, X0, steps):
    """Mean over start states of the reward summed along ``steps`` steps of the greedy policy."""
    X = X0
    total = np.zeros(X.shape[0])
    counter = [0]
    for _ in range(steps):
        total += reward(X)
        U = select(_batched_q(step, features, theta, X, counter), lo, hi, batch=X.shape[0], **options)
        X = step(X, U)
    return float(total.mean())


def _next_values(step, features, theta, select, lo, hi, options, X, chunk, counter) -> np.ndarray:
    """Lines 6-10 of Algorithm 1 for every sampled state: select ``u_i`` on ``Q(x_i, .)``, step
    to ``x'_i = step(x_i, u_i)`` and return ``theta^T F(x'_i)``, shape (n,).

    The states go through in blocks of ``chunk``, each one batched policy call: a block's
    model inputs (3 d rows per state for the axial policies) then stay in the CPU caches
    instead of streaming arrays of hundreds of thousands of rows through memory, about twice
    as fast on a busy machine. With the axial policies every state's rows are evaluated
    exactly as in one block (blocks hold at least two states: a single row takes another
    BLAS path), so the result is the same bits whatever ``chunk``; the grid policies split
    their grid into ``q`` calls by block size, which can change the last bit of a value
    (and so which of two equal grid inputs wins).
    """
    n, dx = X.shape
    out = np.empty(n)
    starts = list(range(0, n, chunk))
    if len(starts) > 1 and n - starts[-1] == 1:
        starts.pop()  # no block of one state: BLAS takes another path for a single row
    for a, b in zip(starts, starts[1:] + [n]):
        Xc = X[a:b]
        m = b - a
        U = select(_batched_q(step, features, theta, Xc, counter), lo, hi, batch=m, **options)
        Xn = step(Xc, U)
        if Xn.__class__ is not np.ndarray or Xn.shape != (m, dx):
            Xn = _check_output("step", Xn, (m, dx))
        counter[0] += m
        out[a:b] = _values_of(features, theta, Xn)
    return out


def learn(
    step: Step,
    reward: Reward,
    features: Features,
    sample_states: Sampler,
    policy,
    lo,
    hi,
    gamma: float,
    *,
    states_per_iteration: int = 3000,
    max_iterations: int = 1000,
    min_iterations: int | None = None,
    stop: str = "moving_average",
    tol: float = 1e-3,
    window: int = 20,
    rng: np.random.Generator | int | None = None,
    theta0=None,
    policy_options: dict | None = None,
    chunk: int = 1024,
    eval_states: np.ndarray | None = None,
    eval_steps: int = 0,
    eval_every: int = 1,
    progress: Callable[[IterationRecord], None] | None = None,
) -> CafviResult:
    """Learn theta with CAFVI (Algorithm 1); see the module docstring for the steps.

    step, reward, features, sample_states: the batched generative model, state reward
        rho(x), basis F(x) and state sampler (module docstring).
    policy: the action selector, a :mod:`controller.policies` function or its name
        (it must accept ``batch=``); ``policy_options`` go to it.
    lo, hi: input box, shape (du,). gamma: discount in (0, 1).
    states_per_iteration: fresh states sampled at each iteration (the paper's n_s).
    max_iterations, min_iterations: bounds on the iteration count (min defaults to
        2 * window for the moving-average rule, 2 for the paper's).
    stop, tol, window: stopping rule (module docstring).
    rng: a numpy Generator, or a seed for one; the same seed gives the same theta.
    chunk: states per batched policy call (a block that fits the CPU caches, >= 2); theta
        does not depend on it (see ``_next_values``).
    theta0: starting theta (default zeros, as in Algorithm 1).
    eval_states, eval_steps, eval_every: when given, every ``eval_every`` iterations roll
        the current greedy policy out from ``eval_states`` (m, dx) for ``eval_steps`` steps
        and record the mean accumulated reward (the learning curve of CAFVI Fig. 5b).
    progress: called with each :class:`IterationRecord` as it is made.
    """
    if not all(callable(f) for f in (step, reward, features, sample_states)):
        names = [n for n, f in zip(("step", "reward", "features", "sample_states"),
                                   (step, reward, features, sample_states)) if not callable(f)]
        raise ValueError(f"{names[0]} is not callable: expected a function (see controller.cafvi docs)")
    select = _policies.get_policy(policy)
    policy_name = getattr(select, "__name__", repr(select))
    lo, hi = _policies.check_box(lo, hi)
    if not (isinstance(gamma, (int, float)) and 0.0 < gamma < 1.0):
        raise ValueError(f"gamma={gamma!r}: expected a discount in (0, 1)")
    if stop not in STOP_RULES:
        raise ValueError(f"stop={stop!r}: expected one of {STOP_RULES}")
    if not (isinstance(tol, (int, float)) and tol > 0 and math.isfinite(tol)):
        raise ValueError(f"tol={tol!r}: expected a positive number")
    n = _count("states_per_iteration", states_per_iteration, 1)
    max_iterations = _count("max_iterations", max_iterations, 1)
    window = _count("window", window, 1)
    chunk = _count("chunk", chunk, 2)
    if min_iterations is None:
        min_iterations = 2 * window if stop == "moving_average" else 2
    min_iterations = _count("min_iterations", min_iterations, 1)
    eval_steps = _count("eval_steps", eval_steps, 0)
    eval_every = _count("eval_every", eval_every, 1)
    options = dict(policy_options or {})
    if "batch" in options:
        raise ValueError("policy_options must not set 'batch': learn selects inputs for all sampled states at once")
    rng = rng if isinstance(rng, np.random.Generator) else np.random.default_rng(rng)
    if eval_steps and eval_states is None:
        raise ValueError("eval_steps > 0 needs eval_states: an array of start states of shape (m, dx)")

    X = np.asarray(sample_states(rng, n), dtype=float)
    if X.ndim != 2 or X.shape[0] != n:
        raise ValueError(f"sample_states(rng, {n}) returned shape {X.shape}: expected ({n}, dx)")
    dx = X.shape[1]
    Phi1 = np.asarray(features(X[:1]), dtype=float)
    if Phi1.ndim != 2 or Phi1.shape[0] != 1:
        raise ValueError(f"features returned shape {Phi1.shape} for 1 state: expected (1, k)")
    k = Phi1.shape[1]
    theta = np.zeros(k) if theta0 is None else np.array(_check_theta(theta0))
    if theta.shape != (k,):
        raise ValueError(f"theta0 has {theta.size} components: features returns {k}")
    if eval_states is not None:
        eval_states = np.asarray(eval_states, dtype=float)
        if eval_states.ndim != 2 or eval_states.shape[1] != dx:
            raise ValueError(f"eval_states has shape {eval_states.shape}: expected (m, {dx})")

    history: list[IterationRecord] = []
    iterates: list[np.ndarray] = []
    start = time.perf_counter()
    converged = False
    failure = ""
    total_samples = 0
    with _one_blas_thread():
        for l in range(1, max_iterations + 1):
            t0 = time.perf_counter()
            if l > 1:
                X = _check_output("sample_states", sample_states(rng, n), (n, dx))
            rho = _check_output("reward", reward(X), (n,))
            Phi = _check_output("features", features(X), (n, k))
            counter = [0]
            try:
                with np.errstate(over="ignore", invalid="ignore"):
                    v = rho + gamma * _next_values(step, features, theta, select, lo, hi, options, X, chunk, counter)
            except _policies.NonFiniteValueError as exc:
                failure = f"stopped at iteration {l}: Q became non-finite ({exc}); theta is diverging or the model returned NaN"
                break
            theta_new = np.linalg.lstsq(Phi, v, rcond=None)[0]
            if not np.all(np.isfinite(theta_new)) or np.abs(theta_new).max() > DIVERGED:
                failure = (f"stopped at iteration {l}: |theta| reached {np.abs(theta_new).max():.3g} > {DIVERGED:.0e} "
                           "(learning diverged: the basis cannot represent this task's value, or gamma is too large)")
                break
            delta = float(np.linalg.norm(theta_new - theta))
            theta = theta_new
            iterates.append(theta)
            average_change = math.nan
            if len(iterates) >= 2 * window:
                recent = np.mean(iterates[-window:], axis=0)
                before = np.mean(iterates[-2 * window : -window], axis=0)
                average_change = float(np.linalg.norm(recent - before) / max(np.linalg.norm(recent), 1e-300))
            accumulated = None
            if eval_steps and (l % eval_every == 0 or l == 1):
                accumulated = _rollout_reward(step, reward, features, theta, select, lo, hi, options, eval_states, eval_steps)
            total_samples += counter[0]
            now = time.perf_counter()
            record = IterationRecord(
                iteration=l,
                theta=tuple(float(t) for t in theta),
                delta_theta=delta,
                average_change=average_change,
                elapsed_s=now - start,
                iteration_s=now - t0,
                states=n,
                model_samples=counter[0],
                accumulated_reward=accumulated,
            )
            history.append(record)
            if progress is not None:
                progress(record)
            if l >= min_iterations:
                if stop == "paper" and delta <= tol * max(float(np.linalg.norm(theta)), 1e-300):
                    converged = True
                    break
                if stop == "moving_average" and average_change <= tol:
                    converged = True
                    break

    if stop == "moving_average" and len(iterates) >= window and not failure:
        theta = np.mean(iterates[-window:], axis=0)
    theta = np.array(theta, dtype=float)
    theta.flags.writeable = False
    stable, stability = check_stability(theta)
    if failure:
        stable = False
        stability = f"NOT STABLE: learning failed, theta = {np.round(theta, 6).tolist()} is not a usable estimate."
        ending = failure + "."
    elif converged:
        rule = (f"the mean of the last {window} iterates moved {average_change:.2%} <= {tol:.2%}"
                if stop == "moving_average" else f"||delta theta|| = {delta:.3g} <= {tol:g} * ||theta||")
        ending = f"converged after {len(history)} iterations ({stop.replace('_', '-')} rule: {rule})."
    else:
        ending = (f"did NOT converge within {max_iterations} iterations ({stop.replace('_', '-')} rule, tol {tol:g}); "
                  "theta is the last estimate.")
    return CafviResult(
        theta=theta,
        history=tuple(history),
        stable=stable,
        converged=converged,
        verdict=f"{stability} Learning {ending}",
        stop_rule=stop,
        policy=policy_name,
        gamma=float(gamma),
        elapsed_s=time.perf_counter() - start,
        model_samples=total_samples,
    )
