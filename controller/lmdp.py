"""Linearly solvable MDPs: desirability learning, model learning and composite policies.

Implements the LMDP paper ("Combining learned controllers to achieve new goals based on
linearly solvable MDPs", ``papers/lmdp-compositional-control-quadruped.txt``) in the order
the paper presents it:

* the desirability z = exp(-v) of eq. (10) approximated by unnormalised Gaussian bases,
  z(x) = wᵀφ(x) (eq. 19 and Sec. IV-A): :class:`GaussianBasis`, :func:`desirability`;
* model-free, LSTD-like learning of w from episodes, with the state-dependent discount
  exp(-q(x)) (eq. 20-21): :func:`accumulate_episode`, :func:`solve_desirability`,
  :class:`DesirabilityLearner`, :func:`learn_desirability`;
* least-squares learning of the deterministic transition μ(x, u) = h(a(x) + B u) and of B
  from samples (eq. 4, 22): :func:`fit_transition_model`, :func:`estimate_linear_dynamics`;
* the primitive policy u_i = σ² Bᵀ ∂ln z_i/∂x (eq. 13): :func:`primitive_policy`;
* the composite task: weights w fitted to a desired terminal cost (eq. 14), the composite
  policy of eq. (16) with the mixing weights of eq. (17), and the value-weighted composite of
  eq. (18), the paper's counter-example: :func:`fit_composite_weights`,
  :func:`composite_policy`, :func:`mixing_weights`, :func:`value_weighted_policy`.

Why one file of this size: it is one algorithm, read top to bottom in the paper's order
(bases, desirability learning, model learning, policies, composition), as CleanRL keeps one
algorithm per file; each section depends only on the ones above it.

Conventions. States are rows: ``X`` has shape (n, N_x); a single state (N_x,) is accepted
wherever a batch is, and the result then drops the batch axis. ``q`` is the per-step state
cost of eq. (20), i.e. the h·q(x) of eq. (11): the discount applied to a transition is
exp(-q). Everything here is a pure function of its arguments; the frozen dataclasses hold
data only. Least-squares solves equilibrate rows and columns, report the condition number of
the matrix actually solved, and raise :class:`DegenerateDesignError` (a ``ValueError``) for a
rank-deficient or hopelessly ill-conditioned design instead of returning NaNs.

The paper's z(x, t) depends on time (finite horizon T_g). With time-invariant bases the
learned z is exact for first-exit episodes (episode ends when a terminal state is reached);
for fixed-horizon episodes append the time (or time-to-go) to the state and give the basis
a centre coordinate for it, as the paper's c_i(t) does.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Callable, Sequence

import numpy as np

__all__ = [
    "DegenerateDesignError",
    "NonPositiveDesirabilityError",
    "GaussianBasis",
    "gaussian_basis",
    "grid_basis",
    "desirability",
    "desirability_gradient",
    "LSTDStatistics",
    "empty_statistics",
    "accumulate_episode",
    "DesirabilityFit",
    "solve_desirability",
    "DesirabilityLearner",
    "learn_desirability",
    "passive_likelihood_ratio",
    "LeastSquaresFit",
    "fit_transition_model",
    "linear_features",
    "LinearDynamics",
    "estimate_linear_dynamics",
    "primitive_policy",
    "mixing_weights",
    "composite_policy",
    "value_weighted_policy",
    "CompositeWeightsFit",
    "fit_composite_weights",
    "MAX_CONDITION",
]

#: Default largest condition number (of the equilibrated matrix) a solve accepts. Beyond
#: about 1/(1e4·eps) the solution has fewer than ~4 significant digits.
MAX_CONDITION = 1e12


class DegenerateDesignError(ValueError):
    """A least-squares design matrix is rank-deficient or too ill-conditioned to solve.

    Attributes: ``what`` (which matrix), ``condition_number``, ``rank``, ``n_columns``.
    """

    def __init__(self, what: str, condition_number: float, rank: int, n_columns: int, hint: str = ""):
        self.what = what
        self.condition_number = condition_number
        self.rank = rank
        self.n_columns = n_columns
        msg = (
            f"{what} is degenerate: rank {rank} of {n_columns} columns, condition number "
            f"{condition_number:.3g} (expected full column rank and condition number <= the "
            f"max_condition limit)"
        )
        super().__init__(msg + (f"; {hint}" if hint else ""))


class NonPositiveDesirabilityError(ValueError):
    """z(x) <= 0 where ln z is needed (a linear approximator can go negative off the data)."""


# --------------------------------------------------------------------------- validation


def _array(name: str, value, ndim: tuple[int, ...], dtype=float) -> np.ndarray:
    try:
        arr = np.asarray(value, dtype=dtype)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name}: expected a numeric array, got {type(value).__name__} ({exc})") from None
    if arr.ndim not in ndim:
        raise ValueError(f"{name}: expected {' or '.join(f'{d}-D' for d in ndim)} array, got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        bad = np.argwhere(~np.isfinite(arr))[0]
        raise ValueError(f"{name}: expected finite values, got {arr[tuple(bad)]} at index {tuple(int(i) for i in bad)}")
    return arr


def _states(name: str, X, n_x: int) -> tuple[np.ndarray, bool]:
    """(n, N_x) view of X and whether X was a single state."""
    arr = _array(name, X, (1, 2))
    single = arr.ndim == 1
    arr2 = arr[None, :] if single else arr
    if arr2.shape[1] != n_x:
        raise ValueError(f"{name}: expected states with {n_x} coordinates, got shape {arr.shape}")
    return arr2, single


def _positive(name: str, value: float) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name}: expected a positive number, got {value!r}") from None
    if not (math.isfinite(v) and v > 0):
        raise ValueError(f"{name}: expected a positive finite number, got {value!r}")
    return v


def _readonly(arr: np.ndarray) -> np.ndarray:
    arr = np.array(arr, dtype=float, copy=True)
    arr.setflags(write=False)
    return arr


# --------------------------------------------------------------------------- bases (eq. 19)


@dataclass(frozen=True, eq=False)
class GaussianBasis:
    """Unnormalised Gaussian bases φ_j(x) = exp(-½ (x - c_j)ᵀ S_j (x - c_j)) (Sec. IV-A).

    ``centres`` c_j: (N_z, N_x); ``precisions`` S_j: (N_z, N_x, N_x), symmetric positive
    semi-definite (a zero direction makes φ_j constant along it, e.g. to ignore a joint).
    Build one with :func:`gaussian_basis` or :func:`grid_basis` to get shape broadcasting.
    Arrays are stored read-only copies.
    """

    centres: np.ndarray
    precisions: np.ndarray
    _diagonal: np.ndarray | None = field(init=False, repr=False, compare=False)

    def __post_init__(self):
        c = _array("centres", self.centres, (2,))
        s = _array("precisions", self.precisions, (3,))
        n_z, n_x = c.shape
        if n_z == 0 or n_x == 0:
            raise ValueError(f"centres: expected shape (N_z >= 1, N_x >= 1), got {c.shape}")
        if s.shape != (n_z, n_x, n_x):
            raise ValueError(f"precisions: expected shape {(n_z, n_x, n_x)} to match centres {c.shape}, got {s.shape}")
        asym = np.max(np.abs(s - np.swapaxes(s, 1, 2)))
        if asym > 1e-10 * max(1.0, float(np.max(np.abs(s)))):
            raise ValueError(f"precisions: expected symmetric matrices, largest |S - Sᵀ| is {asym:.3g}")
        s = 0.5 * (s + np.swapaxes(s, 1, 2))
        eig_min = np.linalg.eigvalsh(s).min(axis=1)
        scale = np.maximum(1.0, np.abs(s).max(axis=(1, 2)))
        bad = np.flatnonzero(eig_min < -1e-10 * scale)
        if bad.size:
            j = int(bad[0])
            raise ValueError(
                f"precisions[{j}]: expected positive semi-definite, smallest eigenvalue {eig_min[j]:.3g}"
            )
        diag = np.diagonal(s, axis1=1, axis2=2)
        is_diag = np.array_equal(s, diag[:, :, None] * np.eye(n_x))
        object.__setattr__(self, "centres", _readonly(c))
        object.__setattr__(self, "precisions", _readonly(s))
        object.__setattr__(self, "_diagonal", _readonly(diag) if is_diag else None)

    @property
    def n_features(self) -> int:
        """N_z, the number of bases."""
        return self.centres.shape[0]

    @property
    def n_state(self) -> int:
        """N_x, the state dimension."""
        return self.centres.shape[1]

    def _phi_and_sd(self, X2: np.ndarray):
        """Yield (rows, φ (m, N_z), S_j (x - c_j) (m, N_z, N_x)) in memory-bounded chunks."""
        step = max(1, 2_000_000 // (self.n_features * self.n_state))
        for start in range(0, X2.shape[0], step):
            sl = slice(start, min(X2.shape[0], start + step))
            d = X2[sl, None, :] - self.centres[None]  # (m, N_z, N_x)
            if self._diagonal is not None:
                sd = d * self._diagonal[None]
            else:
                sd = np.einsum("jab,mjb->mja", self.precisions, d)
            yield sl, np.exp(-0.5 * np.einsum("mja,mja->mj", d, sd)), sd

    def _evaluate(self, X2: np.ndarray, with_gradient: bool):
        phi = np.empty((X2.shape[0], self.n_features))
        grad = np.empty((X2.shape[0], self.n_features, self.n_state)) if with_gradient else None
        for sl, p, sd in self._phi_and_sd(X2):
            phi[sl] = p
            if with_gradient:
                grad[sl] = -p[:, :, None] * sd
        return phi, grad

    def __call__(self, X) -> np.ndarray:
        """Φ: (n, N_z) with Φ[k, j] = φ_j(x_k); (N_z,) for a single state."""
        X2, single = _states("X", X, self.n_state)
        phi, _ = self._evaluate(X2, False)
        return phi[0] if single else phi

    def gradient(self, X) -> np.ndarray:
        """∂φ/∂x: (n, N_z, N_x) with [k, j, :] = -φ_j(x_k) S_j (x_k - c_j); (N_z, N_x) for one state."""
        X2, single = _states("X", X, self.n_state)
        _, grad = self._evaluate(X2, True)
        return grad[0] if single else grad


def gaussian_basis(centres, precision) -> GaussianBasis:
    """A :class:`GaussianBasis` with ``precision`` broadcast to every centre.

    ``precision``: a scalar (S = s·I), (N_x,) (diagonal), (N_x, N_x) (one full matrix) or
    (N_z, N_x, N_x) (one per centre).
    """
    c = _array("centres", centres, (2,))
    n_z, n_x = c.shape
    p = _array("precision", precision, (0, 1, 2, 3))
    if p.ndim == 0:
        s = np.broadcast_to(float(p) * np.eye(n_x), (n_z, n_x, n_x))
    elif p.ndim == 1:
        if p.shape != (n_x,):
            raise ValueError(f"precision: expected diagonal of length {n_x}, got shape {p.shape}")
        s = np.broadcast_to(np.diag(p), (n_z, n_x, n_x))
    elif p.ndim == 2:
        if p.shape != (n_x, n_x):
            raise ValueError(f"precision: expected a ({n_x}, {n_x}) matrix, got shape {p.shape}")
        s = np.broadcast_to(p, (n_z, n_x, n_x))
    else:
        s = p
    return GaussianBasis(centres=c, precisions=s)


def grid_basis(lo, hi, n_per_axis, width: float = 1.0) -> GaussianBasis:
    """Gaussian bases on the regular grid spanning the box [lo, hi] with ``n_per_axis`` centres
    per axis; diagonal precision 1/(width·spacing)² per axis (an axis with one centre gets
    precision 0, i.e. the basis ignores it)."""
    lo_a = _array("lo", lo, (1,))
    hi_a = _array("hi", hi, (1,))
    n_a = np.asarray(n_per_axis)
    if lo_a.shape != hi_a.shape:
        raise ValueError(f"lo, hi: expected equal shapes, got {lo_a.shape} and {hi_a.shape}")
    if n_a.shape != lo_a.shape or not np.issubdtype(n_a.dtype, np.integer) or np.any(n_a < 1):
        raise ValueError(f"n_per_axis: expected {lo_a.shape[0]} integers >= 1, got {n_per_axis!r}")
    if np.any(hi_a < lo_a):
        raise ValueError(f"hi: expected hi >= lo, got lo={lo_a.tolist()} hi={hi_a.tolist()}")
    width = _positive("width", width)
    several = n_a > 1
    if np.any(several & (hi_a <= lo_a)):
        raise ValueError(f"lo, hi: an axis with several centres needs hi > lo, got lo={lo_a.tolist()} hi={hi_a.tolist()}")
    axes = [np.linspace(l, h, int(n)) if n > 1 else np.array([0.5 * (l + h)]) for l, h, n in zip(lo_a, hi_a, n_a)]
    centres = np.stack([g.ravel() for g in np.meshgrid(*axes, indexing="ij")], axis=1)
    spacing = (hi_a - lo_a) / np.maximum(n_a - 1, 1)
    diag = np.zeros(lo_a.shape[0])
    diag[several] = 1.0 / (width * spacing[several]) ** 2
    return gaussian_basis(centres, diag)


def _weights(name: str, w, n_z: int) -> np.ndarray:
    arr = _array(name, w, (1,))
    if arr.shape != (n_z,):
        raise ValueError(f"{name}: expected {n_z} weights (one per basis), got shape {arr.shape}")
    return arr


def desirability(basis: GaussianBasis, w, X) -> np.ndarray:
    """z(x) = wᵀφ(x) (eq. 19): (n,) for states (n, N_x), a float for one state."""
    w = _weights("w", w, basis.n_features)
    z = basis(X) @ w
    return float(z) if np.ndim(z) == 0 else z


def desirability_gradient(basis: GaussianBasis, w, X) -> np.ndarray:
    """∂z/∂x = Σ_j w_j ∂φ_j/∂x: (n, N_x), or (N_x,) for one state."""
    w = _weights("w", w, basis.n_features)
    X2, single = _states("X", X, basis.n_state)
    _, grad = _z_and_gradient(basis, w[None], X2)
    return grad[0, 0] if single else grad[:, 0]


def _z_and_gradient(basis: GaussianBasis, W: np.ndarray, X2: np.ndarray):
    """z_i = W[i]ᵀφ (n, N) and ∇z_i = -Σ_j W[i, j] φ_j S_j (x - c_j) (n, N, N_x) in one pass."""
    z = np.empty((X2.shape[0], W.shape[0]))
    grad = np.empty((X2.shape[0], W.shape[0], basis.n_state))
    for sl, phi, sd in basis._phi_and_sd(X2):
        z[sl] = phi @ W.T
        grad[sl] = -np.matmul(phi[:, None, :] * W[None], sd)  # (m, N, N_z) @ (m, N_z, N_x)
    return z, grad


# --------------------------------------------------------------------------- least squares


def _lstsq(
    what: str, M: np.ndarray, rhs: np.ndarray, max_condition: float, hint: str = "", *, scale_rows: bool = False
) -> tuple[np.ndarray, float]:
    """Solve M y ≈ rhs by SVD least squares (np.linalg.lstsq) after scaling the columns of M
    to unit norm, and also its rows when ``scale_rows`` (only for square systems, where row
    scaling does not change the solution).

    Returns (y, condition number of the scaled M). Raises DegenerateDesignError for too few
    rows, a zero column, rank deficiency or a condition number above ``max_condition``.
    """
    n_rows, n_cols = M.shape
    if n_rows < n_cols:
        raise DegenerateDesignError(what, math.inf, n_rows, n_cols, f"only {n_rows} rows for {n_cols} unknowns. {hint}".strip())
    col = np.linalg.norm(M, axis=0)
    if np.any(col == 0):
        j = int(np.flatnonzero(col == 0)[0])
        raise DegenerateDesignError(what, math.inf, int(np.count_nonzero(col)), n_cols, f"column {j} is all zero. {hint}".strip())
    Ms = M / col
    row = np.ones(n_rows)
    if scale_rows:
        row = np.linalg.norm(Ms, axis=1)
        row[row == 0] = 1.0
        Ms = Ms / row[:, None]
    rhs_s = rhs / row.reshape((-1,) + (1,) * (rhs.ndim - 1))
    y, _, rank, sv = np.linalg.lstsq(Ms, rhs_s, rcond=None)
    cond = float(sv[0] / sv[-1]) if sv[-1] > 0 else math.inf
    if rank < n_cols or not cond <= max_condition:
        raise DegenerateDesignError(what, cond, int(rank), n_cols, hint)
    return y / col.reshape((-1,) + (1,) * (rhs.ndim - 1)), cond


# --------------------------------------------------------------------------- desirability learning (eq. 20-21)


@dataclass(frozen=True, eq=False)
class LSTDStatistics:
    """The accumulators of eq. (20)-(21), plus what the residuals need.

    ``A`` (N_z, N_z) = Σ_k φ_k (φ_k - ρ_k e^{-q(x_k)} φ_{k+1})ᵀ, with φ_{N+1} = 0 after a
    terminal state (eq. 20; shared by all tasks). ``b`` (N_z, N_tasks) = Σ φ_N exp(-g_i(x_N))
    (eq. 21, one column per primitive task). ``D`` = Σ d_k d_kᵀ over non-terminal transitions
    with d_k = φ_k - ρ_k e^{-q} φ_{k+1}; ``T`` = Σ φ_N φ_Nᵀ and ``zz`` (N_tasks,) =
    Σ exp(-2 g_i(x_N)) over terminal states. ``n_episodes``, ``n_transitions`` (non-terminal),
    ``n_terminal`` count what was added.
    """

    A: np.ndarray
    b: np.ndarray
    D: np.ndarray
    T: np.ndarray
    zz: np.ndarray
    n_episodes: int
    n_transitions: int
    n_terminal: int

    @property
    def n_features(self) -> int:
        return self.A.shape[0]

    @property
    def n_tasks(self) -> int:
        return self.b.shape[1]


def empty_statistics(n_features: int, n_tasks: int = 1) -> LSTDStatistics:
    """Zero accumulators for N_z = ``n_features`` bases and ``n_tasks`` primitive tasks."""
    if not (isinstance(n_features, (int, np.integer)) and n_features >= 1):
        raise ValueError(f"n_features: expected an integer >= 1, got {n_features!r}")
    if not (isinstance(n_tasks, (int, np.integer)) and n_tasks >= 1):
        raise ValueError(f"n_tasks: expected an integer >= 1, got {n_tasks!r}")
    z = np.zeros((n_features, n_features))
    return LSTDStatistics(
        A=z, b=np.zeros((n_features, n_tasks)), D=z.copy(), T=z.copy(), zz=np.zeros(n_tasks),
        n_episodes=0, n_transitions=0, n_terminal=0,
    )


def accumulate_episode(
    stats: LSTDStatistics,
    Phi,
    q,
    g_terminal=None,
    *,
    terminal: bool = True,
    rho=None,
) -> LSTDStatistics:
    """Add one episode d = (x_0, ..., x_N) to the accumulators (eq. 20-21); returns new statistics.

    ``Phi`` (N+1, N_z): φ(x_0), ..., φ(x_N). ``q``: per-step state cost of x_0..x_{N-1}, a
    scalar or (N,) (the discount of transition k is exp(-q_k), the paper's state-dependent
    discount factor). ``g_terminal``: the terminal costs g_i(x_N), a scalar or (N_tasks,);
    required when ``terminal`` (the default: the episode ended at its terminal time or state,
    eq. 12). With ``terminal=False`` (an episode cut short) x_N only appears as a successor.
    ``rho`` (N,) optional importance ratios p⁰(x_{k+1}|x_k)/pᵘ(x_{k+1}|x_k) for samples
    collected under a policy other than the passive dynamics (see
    :func:`passive_likelihood_ratio`); not in the paper, default 1 (passive samples).
    """
    Phi = _array("Phi", Phi, (2,))
    n_z = stats.n_features
    if Phi.shape[1] != n_z or Phi.shape[0] < 1:
        raise ValueError(f"Phi: expected shape (N+1 >= 1, {n_z}), got {Phi.shape}")
    n = Phi.shape[0] - 1
    q_a = _array("q", q, (0, 1))
    if q_a.ndim == 0:
        q_a = np.full(n, float(q_a))
    if q_a.shape != (n,):
        raise ValueError(f"q: expected a scalar or {n} per-step costs (one per non-terminal state), got shape {q_a.shape}")
    if rho is None:
        rho_a = np.ones(n)
    else:
        rho_a = _array("rho", rho, (1,))
        if rho_a.shape != (n,):
            raise ValueError(f"rho: expected {n} importance ratios, got shape {rho_a.shape}")
        if np.any(rho_a < 0):
            raise ValueError(f"rho: expected non-negative ratios, got min {rho_a.min():.3g}")
    if not terminal and n < 1:
        raise ValueError(f"Phi: a non-terminal episode needs at least 2 states, got {Phi.shape[0]}")

    now, nxt = Phi[:-1], Phi[1:]
    d = now - (rho_a * np.exp(-q_a))[:, None] * nxt  # rows φ_k - ρ_k e^{-q_k} φ_{k+1}
    A = stats.A + now.T @ d
    D = stats.D + d.T @ d
    b, T, zz, n_term = stats.b, stats.T, stats.zz, stats.n_terminal
    if terminal:
        if g_terminal is None:
            raise ValueError("g_terminal: required for a terminal episode (the terminal costs g_i(x_N) of eq. 12)")
        g = _array("g_terminal", g_terminal, (0, 1)).reshape(-1)
        if g.shape != (stats.n_tasks,):
            raise ValueError(f"g_terminal: expected {stats.n_tasks} terminal costs (one per task), got shape {np.shape(g_terminal)}")
        phi_n = Phi[-1]
        z_n = np.exp(-g)
        A = A + np.outer(phi_n, phi_n)  # the k = N term of eq. (20), with φ_{N+1} = 0
        b = b + np.outer(phi_n, z_n)  # eq. (21)
        T = T + np.outer(phi_n, phi_n)
        zz = zz + z_n**2
        n_term += 1
    elif g_terminal is not None:
        raise ValueError("g_terminal: must be None for a non-terminal episode (terminal=False)")
    return LSTDStatistics(
        A=A, b=b, D=D, T=T, zz=zz,
        n_episodes=stats.n_episodes + 1, n_transitions=stats.n_transitions + n, n_terminal=n_term,
    )


@dataclass(frozen=True, eq=False)
class DesirabilityFit:
    """w = A⁻¹ b (Sec. III-A) and how good the solve was.

    ``w`` (N_tasks, N_z): one weight vector per primitive task. ``condition_number`` of the
    row- and column-equilibrated A that was solved. ``solve_residual`` (N_tasks,):
    ‖A w - b‖ / ‖b‖ for the A of eq. (20) without any ridge. ``td_residual_rms`` (N_tasks,):
    RMS of the non-terminal TD error δ_{k+1} = (φ_k - ρ_k e^{-q}φ_{k+1})ᵀw over the data;
    ``terminal_residual_rms``: RMS of the terminal error exp(-g(x_N)) - φ_Nᵀw (both from
    second moments, so exact only to about sqrt(eps)·‖w‖). ``n_episodes``, ``n_transitions``.
    """

    w: np.ndarray
    condition_number: float
    solve_residual: np.ndarray
    td_residual_rms: np.ndarray
    terminal_residual_rms: np.ndarray
    n_episodes: int
    n_transitions: int


def solve_desirability(
    stats: LSTDStatistics, *, ridge: float = 0.0, max_condition: float = MAX_CONDITION
) -> DesirabilityFit:
    """Solve A w_i = b_i for every task (the least-squares step after eq. 21).

    ``ridge`` ≥ 0 adds ridge·I to A (not in the paper; default 0). Raises
    :class:`DegenerateDesignError` when A is rank-deficient or its equilibrated condition
    number exceeds ``max_condition`` (typically: bases the data never reached).
    """
    ridge = float(ridge)
    if not (math.isfinite(ridge) and ridge >= 0):
        raise ValueError(f"ridge: expected a finite number >= 0, got {ridge!r}")
    max_condition = _positive("max_condition", max_condition)
    if stats.n_terminal == 0:
        raise ValueError("stats: no terminal state has been accumulated, so b = 0 and z ≡ 0 (eq. 12 gives the only boundary condition)")
    A = stats.A + ridge * np.eye(stats.n_features)
    y, cond = _lstsq(
        "LSTD matrix A (eq. 20)", A, stats.b, max_condition,
        "add episodes that visit every basis, drop bases outside the data, or use ridge > 0", scale_rows=True,
    )
    W = y.T  # (N_tasks, N_z)
    b_norm = np.linalg.norm(stats.b, axis=0)
    solve_res = np.linalg.norm(stats.A @ y - stats.b, axis=0) / np.where(b_norm > 0, b_norm, 1.0)
    n_tr = max(stats.n_transitions, 1)
    td_ms = np.einsum("ia,ab,ib->i", W, stats.D, W) / n_tr
    term_ms = (stats.zz - 2 * np.einsum("ia,ai->i", W, stats.b) + np.einsum("ia,ab,ib->i", W, stats.T, W)) / stats.n_terminal
    return DesirabilityFit(
        w=W,
        condition_number=cond,
        solve_residual=solve_res,
        td_residual_rms=np.sqrt(np.maximum(td_ms, 0.0)),
        terminal_residual_rms=np.sqrt(np.maximum(term_ms, 0.0)),
        n_episodes=stats.n_episodes,
        n_transitions=stats.n_transitions,
    )


class DesirabilityLearner:
    """Model-free LSTD-like learning of z_i = w_iᵀφ (Sec. III-A, eq. 19-21), episode by episode.

    The tasks share A (eq. 20; only b_i depends on the task), so one learner learns several
    primitives from the same episodes. :meth:`add` accumulates one episode
    (:func:`accumulate_episode`); :meth:`solve` solves w = A⁻¹b. ``fit`` is the last
    successful solve (None before the first): while A is still degenerate a solve keeps the
    previous fit and counts ``failed_solves`` (a learning policy would otherwise drop its
    learned correction for the rest of a run), unless called with ``strict=True``.
    ``history``: every successful solve, oldest first. ``stats``: the accumulators.
    """

    def __init__(self, n_features: int, n_tasks: int = 1, *, ridge: float = 0.0, max_condition: float = MAX_CONDITION,
                 stats: LSTDStatistics | None = None) -> None:
        self.stats = empty_statistics(n_features, n_tasks) if stats is None else stats
        ridge = float(ridge)
        if not (math.isfinite(ridge) and ridge >= 0):
            raise ValueError(f"ridge: expected a finite number >= 0, got {ridge!r}")
        self.ridge = ridge
        self.max_condition = _positive("max_condition", max_condition)
        self.fit: DesirabilityFit | None = None
        self.history: list[DesirabilityFit] = []
        self.failed_solves = 0

    def add(self, Phi, q, g_terminal=None, *, terminal: bool = True, rho=None) -> None:
        """Accumulate one episode; arguments as :func:`accumulate_episode`."""
        self.stats = accumulate_episode(self.stats, Phi, q, g_terminal, terminal=terminal, rho=rho)

    def solve(self, *, strict: bool = False) -> DesirabilityFit | None:
        """w = A⁻¹b now. A degenerate A keeps the previous fit (None before the first), or
        raises :class:`DegenerateDesignError` when ``strict``."""
        try:
            fit = solve_desirability(self.stats, ridge=self.ridge, max_condition=self.max_condition)
        except DegenerateDesignError:
            if strict:
                raise
            self.failed_solves += 1
            return self.fit
        self.fit = fit
        self.history.append(fit)
        return fit

    @property
    def w(self) -> np.ndarray:
        """The last fit's weights (N_tasks, N_z)."""
        if self.fit is None:
            raise ValueError("no successful solve yet: add episodes until A is solvable, or use ridge > 0")
        return self.fit.w

    @property
    def condition_number(self) -> float:
        if self.fit is None:
            raise ValueError("no successful solve yet")
        return self.fit.condition_number


def learn_desirability(
    basis: GaussianBasis,
    episodes: Sequence,
    terminal_cost: Callable[[np.ndarray], np.ndarray],
    q: float | Callable[[np.ndarray], np.ndarray],
    *,
    rho: Sequence | None = None,
    terminal: Sequence[bool] | None = None,
    stats: LSTDStatistics | None = None,
    ridge: float = 0.0,
    max_condition: float = MAX_CONDITION,
    solve_every: int = 1,
) -> DesirabilityLearner:
    """:class:`DesirabilityLearner` over a batch of state arrays (Sec. III-A, eq. 19-21).

    Episode by episode, as the paper does: add the episode to A and b_i (eq. 20-21), then
    solve w_i = A⁻¹ b_i every ``solve_every`` episodes. ``episodes``: a sequence of state
    arrays (N_e + 1, N_x), x_0 ... x_N. ``terminal_cost(X) -> (n,) or (n, N_tasks)``: g_i at
    terminal states. ``q``: per-step state cost, a number or ``q(X) -> (n,)`` (the paper's
    q(x) = 0.95). ``rho``: optional per-episode importance ratios (see
    :func:`accumulate_episode`). ``terminal``: per-episode flags, default all True.
    ``stats``: accumulators to continue from. Solves while A is still degenerate (early
    episodes) are skipped; the final solve must succeed or :class:`DegenerateDesignError`
    is raised. Returns the learner (``fit``, ``stats``, ``history``: one fit per solve).
    """
    if not isinstance(solve_every, (int, np.integer)) or solve_every < 1:
        raise ValueError(f"solve_every: expected an integer >= 1, got {solve_every!r}")
    if len(episodes) == 0 and stats is None:
        raise ValueError("episodes: expected at least one episode")
    if rho is not None and len(rho) != len(episodes):
        raise ValueError(f"rho: expected one array per episode ({len(episodes)}), got {len(rho)}")
    if terminal is not None and len(terminal) != len(episodes):
        raise ValueError(f"terminal: expected one flag per episode ({len(episodes)}), got {len(terminal)}")
    learner = None if stats is None else DesirabilityLearner(stats.n_features, stats.n_tasks, ridge=ridge,
                                                             max_condition=max_condition, stats=stats)
    for e, episode in enumerate(episodes):
        Xe = _array(f"episodes[{e}]", episode, (2,))
        if Xe.shape[1] != basis.n_state or Xe.shape[0] < 1:
            raise ValueError(f"episodes[{e}]: expected shape (N+1, {basis.n_state}), got {Xe.shape}")
        is_term = True if terminal is None else bool(terminal[e])
        g = None
        if is_term:
            g = np.asarray(terminal_cost(Xe[-1:]), dtype=float).reshape(-1)
        if learner is None:
            if g is None:
                raise ValueError("episodes[0]: the first episode must be terminal (or pass stats) to fix the number of tasks")
            learner = DesirabilityLearner(basis.n_features, g.shape[0], ridge=ridge, max_condition=max_condition)
        qe = np.asarray(q(Xe[:-1]), dtype=float).reshape(-1) if callable(q) else q
        learner.add(basis(Xe), qe, g, terminal=is_term, rho=None if rho is None else rho[e])
        if (e + 1) % solve_every == 0 and e + 1 < len(episodes) and learner.stats.n_terminal > 0:
            learner.solve()
    learner.solve(strict=True)
    return learner


def _log_upper_tail(x: np.ndarray) -> np.ndarray:
    """ln P(N(0, 1) >= x), finite for |x| up to about 37 (clamped beyond)."""
    x = np.clip(np.asarray(x, dtype=float), -37.0, 37.0)
    q = np.array([0.5 * math.erfc(v / math.sqrt(2.0)) for v in x.ravel()]).reshape(x.shape)
    return np.log(np.maximum(q, 1e-300))


def passive_likelihood_ratio(u_policy, u_applied, sigma: float, h_s: float, *, lo=None, hi=None) -> np.ndarray:
    """ρ = p⁰(x'|x) / pᵘ(x'|x) for one step of eq. (2) discretised as eq. (3).

    Under a policy u the applied input over a step is ũ = u + σ Δω/h with Δω ~ N(0, h I)
    (the noise enters through B, eq. 2), so ũ ~ N(u, σ²/h I); under the passive dynamics
    ũ ~ N(0, σ²/h I). When B has full column rank x' determines ũ and
    ρ = exp(-(h / 2σ²)(2 uᵀũ - ‖u‖²)). ``u_policy``, ``u_applied``: (n, N_u) or (N_u,).

    ``lo``, ``hi`` (optional, broadcastable to ``u_applied``): the bounds the applied input was
    clipped to, ũ = clip(u + noise, lo, hi), in the same coordinates. A component at a bound
    is censored: its factor is the ratio of the probabilities of reaching the bound,
    P⁰(ũ ≥ hi) / Pᵘ(ũ ≥ hi) (or the lower tails), not of Gaussian densities. Without this,
    a policy far outside the box (|u| ≫ bound, where z is small and ∂ ln z large) gets
    ratios of 1e6 and more for samples that both policies produce at the bound alike, and
    one such episode can make A (eq. 20) singular (``docs/quadruped.md``, "Decision notes":
    censored likelihood ratios).
    Not in the paper: it lets :func:`accumulate_episode` use samples taken under a policy.
    """
    sigma = _positive("sigma", sigma)
    h_s = _positive("h_s", h_s)
    u = _array("u_policy", u_policy, (1, 2))
    ua = _array("u_applied", u_applied, (1, 2))
    if u.shape != ua.shape:
        raise ValueError(f"u_applied: expected the shape of u_policy {u.shape}, got {ua.shape}")
    s = sigma / math.sqrt(h_s)  # std of the applied input's noise
    per = -(2 * u * ua - u * u) / (2 * s * s)  # log density ratio per component
    for name, bound, sign in (("lo", lo, -1.0), ("hi", hi, 1.0)):
        if bound is None:
            continue
        try:
            b = np.broadcast_to(_array(name, bound, (0, 1, 2)), ua.shape)
        except ValueError as exc:
            raise ValueError(f"{name}: expected bounds broadcastable to u_applied {ua.shape} ({exc})") from None
        at = sign * (ua - b) >= -1e-12 * np.maximum(1.0, np.abs(b))
        if np.any(at):
            # upper: ln Q(hi/s) - ln Q((hi - u)/s); lower: ln Q(-lo/s) - ln Q((u - lo)/s)
            tail = _log_upper_tail(sign * b[at] / s) - _log_upper_tail(sign * (b[at] - u[at]) / s)
            per = per.copy()
            per[at] = tail
    log_rho = np.sum(per, axis=-1)
    return np.exp(np.minimum(log_rho, 700.0))


# --------------------------------------------------------------------------- model learning (eq. 22)


@dataclass(frozen=True, eq=False)
class LeastSquaresFit:
    """W minimising ½ Σ ‖y_k - Wᵀφ_k‖² (eq. 22). ``W`` (N_φ, N_out); ``condition_number`` of
    the column-equilibrated design Φ; ``residual_rms`` (N_out,); ``n_samples``."""

    W: np.ndarray
    condition_number: float
    residual_rms: np.ndarray
    n_samples: int


def fit_transition_model(Phi, dX, *, max_condition: float = MAX_CONDITION) -> LeastSquaresFit:
    """Least-squares estimate of μ(x, u; W) = Wᵀφ(x, u) (eq. 22): W = (ΦᵀΦ)⁻¹ΦᵀΔX, solved
    by an SVD least-squares call on the column-scaled Φ rather than the normal equations.

    ``Phi`` (N_s, N_φ): rows φ(x_k, u_k). ``dX`` (N_s, N_x): rows Δx_k = x_{k+1} - x_k.
    """
    Phi = _array("Phi", Phi, (2,))
    dX = _array("dX", dX, (2,))
    if dX.shape[0] != Phi.shape[0]:
        raise ValueError(f"dX: expected {Phi.shape[0]} rows to match Phi, got shape {dX.shape}")
    max_condition = _positive("max_condition", max_condition)
    W, cond = _lstsq("transition design Φ (eq. 22)", Phi, dX, max_condition,
                     "the samples do not excite every basis function independently")
    res = dX - Phi @ W
    return LeastSquaresFit(W=W, condition_number=cond, residual_rms=np.sqrt(np.mean(res**2, axis=0)), n_samples=Phi.shape[0])


def linear_features(X, U) -> np.ndarray:
    """φ(x, u) = [x, u, 1], the linear basis the paper uses for μ (Sec. IV-A): (n, N_x + N_u + 1)."""
    X = _array("X", X, (2,))
    U = _array("U", U, (2,))
    if U.shape[0] != X.shape[0]:
        raise ValueError(f"U: expected {X.shape[0]} rows to match X, got shape {U.shape}")
    return np.hstack([X, U, np.ones((X.shape[0], 1))])


@dataclass(frozen=True, eq=False)
class LinearDynamics:
    """Estimated dx = (a(x) + B u) dt + B σ dω with a(x) = a_matrix x + a_offset (eq. 2, 4).

    ``a_matrix`` (N_x, N_x), ``a_offset`` (N_x,), ``B`` (N_x, N_u) constant (linear basis),
    ``h_s`` the step used; ``residual_cov`` (N_x, N_x): covariance of the per-step residual,
    which estimates h σ² B Bᵀ (eq. 3, 5) when the model form is right; ``fit``: the underlying
    :class:`LeastSquaresFit` (condition number, residual RMS).
    """

    a_matrix: np.ndarray
    a_offset: np.ndarray
    B: np.ndarray
    h_s: float
    residual_cov: np.ndarray
    fit: LeastSquaresFit

    @property
    def condition_number(self) -> float:
        return self.fit.condition_number


def estimate_linear_dynamics(X, U, X_next, h_s: float, *, max_condition: float = MAX_CONDITION) -> LinearDynamics:
    """Estimate a(x) and B from samples (x_k, u_k, x_{k+1}) by eq. (22) with φ = [x, u, 1].

    Δx_k = h (a_matrix x_k + a_offset + B u_k) + noise, so the u-rows of W are h Bᵀ. ``U`` is
    the input actually applied, including the exploration noise the experimenter injects
    (σ is set by the experimenter, Sec. III-B): with u ≡ 0 B is not identifiable and the
    design is reported as degenerate. ``X``, ``X_next``: (N_s, N_x); ``U``: (N_s, N_u).
    """
    h_s = _positive("h_s", h_s)
    X = _array("X", X, (2,))
    X_next = _array("X_next", X_next, (2,))
    if X_next.shape != X.shape:
        raise ValueError(f"X_next: expected the shape of X {X.shape}, got {X_next.shape}")
    Phi = linear_features(X, U)
    n_x, n_u = X.shape[1], Phi.shape[1] - X.shape[1] - 1
    if X.shape[0] <= Phi.shape[1]:
        raise ValueError(
            f"X: expected more than {Phi.shape[1]} samples (N_x + N_u + 1 unknowns per state coordinate, "
            f"plus at least one for the noise estimate), got {X.shape[0]}"
        )
    dX = X_next - X
    try:
        fit = fit_transition_model(Phi, dX, max_condition=max_condition)
    except DegenerateDesignError as exc:
        names = [f"x[{i}]" for i in range(n_x)] + [f"u[{i}]" for i in range(n_u)] + ["1"]
        raise DegenerateDesignError(
            exc.what, exc.condition_number, exc.rank, exc.n_columns,
            f"features are {names}; B needs inputs u that vary independently of the state (inject exploration noise)",
        ) from None
    W = fit.W
    res = dX - Phi @ W
    cov = res.T @ res / (X.shape[0] - Phi.shape[1])  # the intercept makes the residual mean zero
    return LinearDynamics(
        a_matrix=W[:n_x].T / h_s,
        a_offset=W[-1] / h_s,
        B=W[n_x : n_x + n_u].T / h_s,
        h_s=h_s,
        residual_cov=cov,
        fit=fit,
    )


# --------------------------------------------------------------------------- policies (eq. 13, 16-18)


def _input_matrix(B, n: int, n_x: int) -> np.ndarray:
    """B as (n, N_x, N_u): a constant (N_x, N_u) is broadcast over the batch."""
    Ba = _array("B", B, (2, 3))
    if Ba.ndim == 2:
        if Ba.shape[0] != n_x:
            raise ValueError(f"B: expected shape ({n_x}, N_u), got {Ba.shape}")
        return np.broadcast_to(Ba, (n,) + Ba.shape)
    if Ba.shape[:2] != (n, n_x):
        raise ValueError(f"B: expected shape ({n_x}, N_u) or ({n}, {n_x}, N_u) for {n} states, got {Ba.shape}")
    return Ba


def _floor(name: str, z: np.ndarray, X2: np.ndarray, z_min: float | None) -> np.ndarray:
    if z_min is not None:
        return np.maximum(z, _positive("z_min", z_min))
    bad = np.flatnonzero(~(z > 0))
    if bad.size:
        k = int(bad[0])
        raise NonPositiveDesirabilityError(
            f"{name} = {z[k]:.3g} <= 0 at state {X2[k].tolist()} ({bad.size} of {z.size} states): ln z is "
            f"undefined there (expected z > 0; pass z_min to floor z, or fall back to another controller)"
        )
    return z


def _mix_weights(name: str, w_mix, n_tasks: int) -> np.ndarray:
    arr = _array(name, w_mix, (1,))
    if arr.shape != (n_tasks,):
        raise ValueError(f"{name}: expected {n_tasks} weights (one per primitive), got shape {arr.shape}")
    return arr


def _task_weights(W, n_z: int) -> np.ndarray:
    Wa = _array("W", W, (2,))
    if Wa.shape[1] != n_z or Wa.shape[0] < 1:
        raise ValueError(f"W: expected shape (N_tasks, {n_z}) (one row of basis weights per primitive), got {Wa.shape}")
    return Wa


def primitive_policy(basis: GaussianBasis, w, B, sigma: float, X, *, z_min: float | None = None) -> np.ndarray:
    """u_i(x) = σ² B(x)ᵀ ∂ln z_i/∂x = σ² Bᵀ ∇z_i / z_i (eq. 13), z_i = wᵀφ.

    ``B``: (N_x, N_u) or per state (n, N_x, N_u). Returns (n, N_u), or (N_u,) for one state.
    Raises :class:`NonPositiveDesirabilityError` where z_i <= 0 unless ``z_min`` floors z.
    """
    sigma = _positive("sigma", sigma)
    w = _weights("w", w, basis.n_features)
    X2, single = _states("X", X, basis.n_state)
    z, grad = _z_and_gradient(basis, w[None], X2)
    z = _floor("z", z[:, 0], X2, z_min)
    grad_ln_z = grad[:, 0] / z[:, None]
    u = sigma**2 * np.einsum("nau,na->nu", _input_matrix(B, X2.shape[0], basis.n_state), grad_ln_z)
    return u[0] if single else u


def mixing_weights(w_mix, Z) -> np.ndarray:
    """m_i(x) = w_i z_i(x) / Σ_j w_j z_j(x) (eq. 17). ``Z`` (n, N) or (N,) primitive
    desirabilities; returns the same shape. Raises where the composite z' = Σ w_j z_j <= 0."""
    Za = _array("Z", Z, (1, 2))
    single = Za.ndim == 1
    Z2 = Za[None] if single else Za
    w = _mix_weights("w_mix", w_mix, Z2.shape[1])
    wz = Z2 * w
    total = wz.sum(axis=1)
    bad = np.flatnonzero(~(total > 0))
    if bad.size:
        raise NonPositiveDesirabilityError(
            f"Z: composite desirability Σ w_j z_j = {total[bad[0]]:.3g} <= 0 at row {int(bad[0])} "
            f"({bad.size} of {total.size} rows); eq. (17) needs it positive"
        )
    m = wz / total[:, None]
    return m[0] if single else m


def composite_policy(basis: GaussianBasis, W, w_mix, B, sigma: float, X, *, z_min: float | None = None) -> np.ndarray:
    """u'(x) = Σ_i m_i(x) u_i(x) (eq. 16) with m_i of eq. (17), primitives z_i = W[i]ᵀφ.

    Evaluated as σ² Bᵀ Σ_i w_i ∇z_i / Σ_j w_j z_j, which is eq. (16)-(17) multiplied out
    (m_i u_i = σ² Bᵀ w_i ∇z_i / z'), i.e. σ² Bᵀ ∂ln z'/∂x for the composite desirability
    z' = Σ w_i z_i of eq. (15). It therefore only needs z' > 0: a primitive whose own z_i is
    zero or negative somewhere (with weight 0, or outside its data) does not poison the sum.
    ``W`` (N, N_z); ``w_mix`` (N,) the task weights of eq. (14). Returns (n, N_u) or (N_u,).
    """
    sigma = _positive("sigma", sigma)
    W = _task_weights(W, basis.n_features)
    w = _mix_weights("w_mix", w_mix, W.shape[0])
    X2, single = _states("X", X, basis.n_state)
    w_comp = w @ W  # z' = Σ w_i W[i]ᵀφ: the composite is linear in the basis weights too (eq. 15)
    z, grad = _z_and_gradient(basis, w_comp[None], X2)
    z = _floor("composite desirability z'", z[:, 0], X2, z_min)
    grad = grad[:, 0]
    u = sigma**2 * np.einsum("nau,na->nu", _input_matrix(B, X2.shape[0], basis.n_state), grad / z[:, None])
    return u[0] if single else u


def value_weighted_policy(basis: GaussianBasis, W, w_mix, B, sigma: float, X, *, z_min: float | None = None) -> np.ndarray:
    """The policy of the value-weighted composite v' = Σ_i w_i v_i with v_i = -ln z_i (eq. 18).

    u = -σ² Bᵀ ∂v'/∂x = Σ_i w_i u_i: constant, unnormalised mixing, which is not optimal for
    any terminal cost in general because the HJB equation is nonlinear in v (Sec. II-D); the
    paper's comparison. Primitives with w_i = 0 are skipped; every other z_i must be > 0
    (or floored by ``z_min``). Returns (n, N_u) or (N_u,).
    """
    sigma = _positive("sigma", sigma)
    W = _task_weights(W, basis.n_features)
    w = _mix_weights("w_mix", w_mix, W.shape[0])
    X2, single = _states("X", X, basis.n_state)
    active = np.flatnonzero(w != 0)
    Z, G = _z_and_gradient(basis, W[active], X2)
    grad_v = np.zeros_like(X2)  # accumulates -∂v'/∂x = Σ w_i ∇z_i / z_i
    for col, i in enumerate(active):
        z_i = _floor(f"z_{i}", Z[:, col], X2, z_min)
        grad_v += w[i] * G[:, col] / z_i[:, None]
    u = sigma**2 * np.einsum("nau,na->nu", _input_matrix(B, X2.shape[0], basis.n_state), grad_v)
    return u[0] if single else u


@dataclass(frozen=True, eq=False)
class CompositeWeightsFit:
    """w fitted by least squares to exp(-g') ≈ Σ w_i exp(-g_i) (eq. 14). ``w`` (N,),
    ``condition_number`` of the column-scaled design, ``residual_rms`` of the fit in the
    exp(-g) space, ``max_abs_residual``."""

    w: np.ndarray
    condition_number: float
    residual_rms: float
    max_abs_residual: float


def fit_composite_weights(g_primitives, g_target, *, max_condition: float = MAX_CONDITION) -> CompositeWeightsFit:
    """Least-squares weights of eq. (14): minimise Σ_k (exp(-g'(x_k)) - Σ_i w_i exp(-g_i(x_k)))².

    ``g_primitives`` (n, N): the primitive terminal costs g_i at n sample states;
    ``g_target`` (n,): the desired composite terminal cost g' there. Primitives whose
    exp(-g_i) are linearly dependent on the samples raise :class:`DegenerateDesignError`.
    """
    G = _array("g_primitives", g_primitives, (2,))
    g = _array("g_target", g_target, (1,))
    if g.shape != (G.shape[0],):
        raise ValueError(f"g_target: expected {G.shape[0]} costs to match g_primitives rows, got shape {g.shape}")
    E = np.exp(-G)
    max_condition = _positive("max_condition", max_condition)
    w, cond = _lstsq("composite design exp(-g_i) (eq. 14)", E, np.exp(-g), max_condition,
                     "two or more primitive terminal costs are (nearly) linearly dependent on these samples, "
                     "or one underflows to 0 on all of them")
    res = np.exp(-g) - E @ w
    return CompositeWeightsFit(w=w, condition_number=cond, residual_rms=float(np.sqrt(np.mean(res**2))),
                               max_abs_residual=float(np.max(np.abs(res))))
