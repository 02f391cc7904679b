"""Action selection at one state: CAFVI's axial policies and their baselines.

Every policy has the signature ``policy(q, lo, hi, **options) -> u``:

- ``q`` maps a batch of inputs ``U`` of shape ``(n, d)`` to their action values,
  shape ``(n,)``, at the current state (for CAFVI, ``Q(x, u) = V(D(x, u))``, eq. 4);
- ``lo``, ``hi`` are the box bounds of the input, shape ``(d,)``, ``lo <= hi``;
- the result ``u`` has shape ``(d,)`` and lies inside the box.

The policies (CAFVI section III-B, Theorem III.4, and the ASAP study):

===================== ============================================ ===================
policy                what it returns                              batched ``q`` calls
===================== ============================================ ===================
``manhattan``         axis maxima in turn, axes 1..d, each through  d
                      the point the previous axes reached (eq. 13)
``convex_sum``        sum_i lambda_i * (axis-i maximum) e_i,        1
                      lambda_i = 1/d by default (eq. 14)
``axial_sum``         the better of ``convex_sum`` and              2
                      ``axial_composition`` (eq. 15)
``axial_composition`` sum_i (axis-i maximum) e_i, the plain         1
                      composition ASAP selects (eq. 15, h_n)
``discrete``          best of a grid, 13 values per axis            ceil(13**d / max_rows),
                                                                    1 for d <= 3
``hoot``              best of 3 grid levels, each a tenth of the    3 for d <= 4 (more
                      previous level's width (scheme below)         once a level exceeds
                                                                    ``max_rows``)
===================== ============================================ ===================

Axis maxima (eq. 12). The restriction of ``Q`` to axis ``i`` through the origin,
``u -> Q(u e_i)``, is sampled at three points ``s1 < s2 < s3`` of ``[lo_i, hi_i]``
(by default ``lo_i``, the midpoint and ``hi_i``; option ``samples`` gives them as
fractions of the box) and interpolated by the parabola through them (Lagrange).
With ``q1, q2, q3`` the sampled values,

    num = q1 (s2^2 - s3^2) + q2 (s3^2 - s1^2) + q3 (s1^2 - s2^2)
    den = q1 (s2 - s3)     + q2 (s3 - s1)     + q3 (s1 - s2)

the parabola's leading coefficient is ``-den / ((s1 - s2)(s2 - s3)(s3 - s1))``, so it
is concave exactly when ``den > 0``; its maximiser ``num / (2 den)`` is clipped to
the box. Where the restriction is not concave (convex or linear) the better endpoint
of ``[lo_i, hi_i]`` under the parabola is taken (either one when they tie), and where
it is flat (all three samples equal) the origin.
Because a quadratic is fixed by any three of its points, the result does not depend
on the samples used (the policies are *consistent*). The axial policies start from
the origin, so they require ``lo <= 0 <= hi`` (the paper's assumption (10)).

HOOT scheme (``hoot``). CAFVI compares against HOOT [27] set up as "three
hierarchical levels, each covering one tenth of the input size per dimension and
maintaining the same number of inputs at each level". This module implements exactly
that deterministic hierarchical grid (not the stochastic HOO tree search of the
original HOOT):

1. level 1 is a grid of ``points`` equidistant values per axis (default 11) spanning
   the whole box, ``points**d`` inputs;
2. level k+1 is a grid of the same ``points`` per axis spanning a box whose width per
   axis is ``shrink`` (default 1/10) times level k's width, centred on level k's best
   input and shifted, without shrinking, to lie inside the input box;
3. after ``levels`` (default 3) levels, the best input evaluated at any level is
   returned.

With 11 points per axis, one level's spacing equals the next level's width (W/10), so
each level exactly tiles the grid cell around the previous level's best input; the
last level's spacing is W/1000. It costs ``3 * 11**d`` evaluations against
``13**d`` for ``discrete``.

Batch mode. Every policy also accepts ``batch=S``: then ``q`` maps inputs of shape
``(S, n, d)`` (one row block per state or per function) to values of shape ``(S, n)``
and the policy returns ``(S, d)``, choosing independently for each of the S
problems. CAFVI uses this to select inputs at thousands of states per ``q`` call.
The arrays a policy passes to ``q`` may be read-only views; ``q`` must not write to
them.

One state after another. A controller decides at one state, then the next, with the
same policy, box and options: :func:`prepare` checks them once and returns
``select(q)``, the policy's single-state mode with the axis samples, eq. 12's
interpolation matrix (or ``discrete``'s grid) made once. Eq. 12's maximiser at one state
is computed in Python floats, the same IEEE operations as the array version (and so the
same bits), at a fraction of the cost of numpy calls on three numbers.

Bad input raises :class:`ValueError` naming the argument, the bad value and what was
expected; a non-finite value from ``q`` raises :class:`NonFiniteValueError` (a
``ValueError``) naming the input row that produced it.

Why one module: the five selections of the paper's Section III share one set of axis
samples, one interpolation (eq. 12) and one grid search, and are read side by side
(Table II compares them); splitting them would part each from the code it is built on.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from typing import Callable

import numpy as np

__all__ = [
    "NonFiniteValueError",
    "POLICIES",
    "SAMPLES",
    "axial_composition",
    "axial_sum",
    "check_box",
    "convex_sum",
    "discrete",
    "get_policy",
    "hoot",
    "manhattan",
    "prepare",
]

QFunction = Callable[[np.ndarray], np.ndarray]

SAMPLES = (0.0, 0.5, 1.0)
"""Default axis samples, as fractions of ``[lo_i, hi_i]``: both ends and the midpoint."""

MAX_ROWS = 2**14
"""Default bound on the rows of one ``q`` call for the grid policies. Larger batches were
slower here (cache misses and page faults on big temporaries): ``discrete`` at d = 5 took
about 45 ms per decision with 16,384 rows per call against about 270 ms with 262,144."""


class NonFiniteValueError(ValueError):
    """``q`` returned NaN or an infinity."""


# --------------------------------------------------------------------------- input checks


def _as_bounds(lo: object, hi: object) -> tuple[np.ndarray, np.ndarray]:
    try:
        lo = np.asarray(lo, dtype=float)
        hi = np.asarray(hi, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"lo={lo!r}, hi={hi!r}: expected numeric arrays of shape (d,) ({exc})") from None
    return lo, hi


def _validate_box(lo: np.ndarray, hi: np.ndarray, need_origin: bool) -> None:
    if lo.ndim != 1 or lo.size == 0:
        raise ValueError(f"lo has shape {lo.shape}: expected a non-empty 1-D array of shape (d,)")
    if hi.shape != lo.shape:
        raise ValueError(f"hi has shape {hi.shape}: expected the shape of lo, {lo.shape}")
    for name, arr in (("lo", lo), ("hi", hi)):
        bad = np.flatnonzero(~np.isfinite(arr))
        if bad.size:
            raise ValueError(f"{name}[{bad[0]}]={arr[bad[0]]!r}: expected a finite bound")
    bad = np.flatnonzero(lo > hi)
    if bad.size:
        i = bad[0]
        raise ValueError(f"lo[{i}]={lo[i]!r} > hi[{i}]={hi[i]!r}: expected lo <= hi on every axis")
    if need_origin:
        bad = np.flatnonzero((lo > 0) | (hi < 0))
        if bad.size:
            i = bad[0]
            raise ValueError(
                f"box [lo[{i}], hi[{i}]] = [{lo[i]!r}, {hi[i]!r}] excludes 0: the axial policies start "
                "from the origin and need lo <= 0 <= hi (CAFVI assumption (10))"
            )


def check_box(lo: object, hi: object, *, need_origin: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """Return ``lo``, ``hi`` as float arrays of shape (d,) after checking them.

    Raises ValueError for wrong shapes, non-finite bounds, ``lo > hi`` on any axis,
    and (with ``need_origin``) a box that excludes the origin.
    """
    lo, hi = _as_bounds(lo, hi)
    _validate_box(lo, hi, need_origin)
    return lo, hi


def _check_batch(batch: object) -> int | None:
    if batch is None:
        return None
    if isinstance(batch, bool) or not isinstance(batch, (int, np.integer)) or batch < 1:
        raise ValueError(f"batch={batch!r}: expected None or a positive integer (number of problems)")
    return int(batch)


def _values(q: QFunction, U: np.ndarray, shape: tuple[int, ...]) -> np.ndarray:
    """Call ``q`` once and check its answer: shape ``shape``, all finite."""
    v = q(U)
    if v.__class__ is not np.ndarray:
        try:
            v = np.asarray(v, dtype=float)
        except (TypeError, ValueError) as exc:
            raise ValueError(f"q returned {type(v).__name__}: expected a float array of shape {shape} ({exc})") from None
    if v.shape != shape:
        raise ValueError(f"q returned shape {v.shape} for inputs of shape {U.shape}: expected {shape}")
    # (a Python sum of a short row costs a fraction of numpy's reduction; either is only a test)
    if not math.isfinite(sum(v.tolist()) if v.ndim == 1 and v.size <= 64 else v.sum()):
        bad = ~np.isfinite(v)
        if bad.any():  # (the sum can also overflow on finite values; that is not an error)
            idx = tuple(int(i[0]) for i in np.nonzero(bad))
            row = U[idx] if U.ndim == v.ndim + 1 else U[idx[-1]]
            raise NonFiniteValueError(
                f"q returned {v[idx]!r} at index {idx} for input {np.asarray(row).tolist()}: expected finite values"
            )
    return v


# --------------------------------------------------------------------------- axis maxima (eq. 12)


@dataclass(frozen=True)
class _AxialPlan:
    """Everything about the axis samples that depends only on the box and the sample fractions."""

    lo: np.ndarray  # (d,)
    hi: np.ndarray  # (d,)
    d: int
    S: np.ndarray  # (3, d) sample values s_k on axis i
    U: np.ndarray  # (3d, d) the samples as inputs, row k*d + i = s_k[i] e_i (read-only)
    M: np.ndarray  # (3d, 3d): values @ M = [num / 2 | den | endpoint criterion], each (d,)
    Mn: np.ndarray  # (d, 3, 3): the same for one axis, for Manhattan
    reach: np.ndarray  # (d,) a distance beyond either end of the box
    weights: np.ndarray  # (d,) 1/d each
    # the same numbers as Python floats, for one state at a time (:func:`_axis_argmax_floats`)
    lo_f: tuple[float, ...]
    hi_f: tuple[float, ...]
    reach_f: tuple[float, ...]
    S_f: tuple[tuple[float, float, float], ...]  # (d, 3): s_1, s_2, s_3 on axis i


def _readonly(a: np.ndarray) -> np.ndarray:
    a.flags.writeable = False
    return a


@functools.lru_cache(maxsize=64)
def _axial_plan_cached(lo_key: bytes, hi_key: bytes, samples: tuple[float, float, float]) -> _AxialPlan:
    lo = _readonly(np.frombuffer(lo_key, dtype=float).copy())
    hi = _readonly(np.frombuffer(hi_key, dtype=float).copy())
    _validate_box(lo, hi, need_origin=True)
    d = lo.size
    f = np.asarray(samples, dtype=float)[:, None]
    S = lo + f * (hi - lo)
    S[0] = np.where(f[0] == 0.0, lo, S[0])  # exact ends where the fraction is 0 or 1
    S[2] = np.where(f[2] == 1.0, hi, S[2])
    s1, s2, s3 = S
    cn = np.stack([s2 * s2 - s3 * s3, s3 * s3 - s1 * s1, s1 * s1 - s2 * s2])  # (3, d)
    cd = np.stack([s2 - s3, s3 - s1, s1 - s2])
    # Q(hi) - Q(lo) of the parabola = (hi - lo)(num - (lo + hi) den) / P with P > 0.
    ce = cn - (lo + hi) * cd
    Mn = np.stack([0.5 * cn, cd, ce], axis=-1).transpose(1, 0, 2)  # (d, 3 samples, 3 quantities)
    M = np.zeros((3 * d, 3 * d))
    U = np.zeros((3 * d, d))
    axes = np.arange(d)
    for k in range(3):
        rows = k * d + axes
        U[rows, axes] = S[k]
        for m in range(3):
            M[rows, m * d + axes] = Mn[:, k, m]
    return _AxialPlan(
        lo=lo,
        hi=hi,
        d=d,
        S=_readonly(S),
        U=_readonly(U),
        M=_readonly(M),
        Mn=_readonly(Mn),
        reach=_readonly(hi - lo + 1.0),
        weights=_readonly(np.full(d, 1.0 / d)),
        lo_f=tuple(lo.tolist()),
        hi_f=tuple(hi.tolist()),
        reach_f=tuple((hi - lo + 1.0).tolist()),
        S_f=tuple(tuple(col) for col in S.T.tolist()),
    )


def _check_samples(samples: object) -> tuple[float, float, float]:
    try:
        s = tuple(float(x) for x in samples)  # type: ignore[union-attr]
    except (TypeError, ValueError):
        raise ValueError(f"samples={samples!r}: expected three fractions of the box in [0, 1]") from None
    if len(s) != 3 or not all(0.0 <= x <= 1.0 for x in s) or not s[0] < s[1] < s[2]:
        raise ValueError(f"samples={samples!r}: expected three strictly increasing fractions in [0, 1]")
    return s  # type: ignore[return-value]


def _axial_plan(lo: object, hi: object, samples: object) -> _AxialPlan:
    """The cached plan for this box; checks the box once per distinct box."""
    if samples is not SAMPLES:
        samples = _check_samples(samples)
    lo_a, hi_a = _as_bounds(lo, hi)
    if lo_a.ndim != 1 or hi_a.shape != lo_a.shape:
        _validate_box(lo_a, hi_a, need_origin=True)  # raises: the bytes below would not tell the shapes apart
    return _axial_plan_cached(lo_a.tobytes(), hi_a.tobytes(), samples)


def _axis_argmax(num_half, den, crit, lo, hi, reach):
    """Maximiser of each axis parabola on [lo, hi] from eq. 12's numerator and denominator.

    Concave (den > 0): the vertex num / (2 den), clipped. Otherwise the better end
    (sign of ``crit``; either end when they tie), or the origin when the parabola is
    flat (den == crit == 0).
    """
    beyond = np.copysign(reach, crit)
    beyond *= (den != 0) | (crit != 0)
    t = np.divide(num_half, den, out=beyond, where=den > 0)
    return np.minimum(np.maximum(t, lo), hi)


def _axis_argmax_1(num_half: float, den: float, crit: float, lo: float, hi: float) -> float:
    """:func:`_axis_argmax` for one axis, in floats."""
    if den > 0:
        return min(max(num_half / den, lo), hi)
    if crit == 0 and den == 0:
        return min(max(0.0, lo), hi)
    return hi if math.copysign(1.0, crit) > 0 else lo


def _axis_argmax_floats(r: list[float], plan: _AxialPlan) -> list[float] | None:
    """:func:`_axis_argmax` at one state, in Python floats, from ``r = values @ plan.M``
    (``[num / 2 | den | crit]``, 3d floats): the same IEEE operations, so the same bits.

    Returns None where numpy's ``maximum`` / ``minimum`` could pick either of two zeros of
    opposite sign (a tie of the maximiser with a bound at 0), or the maximiser is NaN:
    the caller then takes :func:`_axis_argmax` itself.
    """
    d = plan.d
    u = []
    for i in range(d):
        num_half, den, crit = r[i], r[d + i], r[2 * d + i]
        lo, hi = plan.lo_f[i], plan.hi_f[i]
        if den > 0:  # concave: the vertex
            t = num_half / den
        elif den != 0 or crit != 0:  # convex or linear: beyond the better end
            t = math.copysign(plan.reach_f[i], crit)
        else:  # flat: a zero (signed as crit, as in the array version)
            t = math.copysign(plan.reach_f[i], crit) * 0.0
        if t != t or (t == 0 and (lo == 0 or hi == 0)) or (lo == 0 and hi == 0):
            return None
        u.append(lo if t < lo else hi if t > hi else t)
    return u


def _axis_maxima(q: QFunction, plan: _AxialPlan, batch: int | None) -> np.ndarray:
    """The maximum on every axis through the origin from one batched ``q`` call: (d,) or (S, d)."""
    d = plan.d
    if batch is None:
        return np.array(_axis_maxima_1(q, plan))
    v = _values(q, np.broadcast_to(plan.U, (batch, 3 * d, d)), (batch, 3 * d))
    r = v @ plan.M
    return _axis_argmax(r[..., :d], r[..., d : 2 * d], r[..., 2 * d :], plan.lo, plan.hi, plan.reach)


def _axis_maxima_1(q: QFunction, plan: _AxialPlan) -> list[float]:
    """:func:`_axis_maxima` at one state, as d Python floats: the 3d axis samples in one
    ``q`` call, eq. 12 in floats (the same bits as in arrays)."""
    d = plan.d
    r = _values(q, plan.U, (3 * d,)) @ plan.M
    u = _axis_argmax_floats(r.tolist(), plan)
    if u is None:
        u = _axis_argmax(r[:d], r[d : 2 * d], r[2 * d :], plan.lo, plan.hi, plan.reach).tolist()
    return u


def _convex_weights(weights: object, d: int) -> np.ndarray:
    try:
        w = np.asarray(weights, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f"weights={weights!r}: expected {d} non-negative numbers summing to 1") from None
    if w.shape != (d,):
        raise ValueError(f"weights has shape {w.shape}: expected ({d},)")
    if not np.all(np.isfinite(w)) or np.any(w < 0) or abs(w.sum() - 1.0) > 1e-9:
        raise ValueError(f"weights={w.tolist()}: expected non-negative numbers summing to 1 (a convex combination)")
    return w


# --------------------------------------------------------------------------- the axial policies


def manhattan(q: QFunction, lo, hi, *, samples=SAMPLES, batch: int | None = None) -> np.ndarray:
    """Manhattan policy (eq. 13): maximise along axis 1 from the origin, then along axis 2
    through the point reached, and so on to axis d. One ``q`` call of 3 inputs per axis."""
    plan = _axial_plan(lo, hi, samples)
    batch = _check_batch(batch)
    if batch is None:
        return _manhattan_1(q, plan)
    d, S = plan.d, plan.S
    u = np.zeros((batch, d))
    for n in range(d):
        U = np.repeat(u[:, None, :], 3, axis=-2)
        U[..., n] = S[:, n]
        r = _values(q, U, (batch, 3)) @ plan.Mn[n]
        u[:, n] = _axis_argmax(r[:, 0], r[:, 1], r[:, 2], plan.lo[n], plan.hi[n], plan.reach[n])
    return u


def _manhattan_1(q: QFunction, plan: _AxialPlan) -> np.ndarray:
    """:func:`manhattan` at one state: u starts at the origin; on axis n the three inputs are
    u with u_n = s_1, s_2, s_3."""
    d = plan.d
    u = [0.0] * d
    for n, samples_n in enumerate(plan.S_f):
        U = np.array([ui if i != n else s for s in samples_n for i, ui in enumerate(u)]).reshape(3, d)
        r = _values(q, U, (3,)) @ plan.Mn[n]
        u[n] = _axis_argmax_1(*r.tolist(), plan.lo_f[n], plan.hi_f[n])
    return np.array(u)


def axial_composition(q: QFunction, lo, hi, *, samples=SAMPLES, batch: int | None = None) -> np.ndarray:
    """Plain axial composition: the vector of the axis maxima through the origin
    (CAFVI eq. 15's h_n; the ASAP paper's selection). One ``q`` call. Not admissible in
    general: it can lose value when the inputs are strongly coupled."""
    return _axis_maxima(q, _axial_plan(lo, hi, samples), _check_batch(batch))


def _axial_composition_1(q: QFunction, plan: _AxialPlan) -> np.ndarray:
    return np.array(_axis_maxima_1(q, plan))


def convex_sum(q: QFunction, lo, hi, *, weights=None, samples=SAMPLES, batch: int | None = None) -> np.ndarray:
    """Convex Sum policy (eq. 14): sum_i lambda_i * (axis-i maximum) e_i with
    ``weights`` lambda (default 1/d each, as in CAFVI's evaluation). One ``q`` call."""
    plan = _axial_plan(lo, hi, samples)
    w = plan.weights if weights is None else _convex_weights(weights, plan.d)
    batch = _check_batch(batch)
    if batch is None:
        return _convex_sum_1(q, plan, tuple(w.tolist()))
    return w * _axis_maxima(q, plan, batch)


def _convex_sum_1(q: QFunction, plan: _AxialPlan, w: tuple[float, ...]) -> np.ndarray:
    """:func:`convex_sum` at one state, with the weights as floats."""
    return np.array([wi * h for wi, h in zip(w, _axis_maxima_1(q, plan))])


def axial_sum(q: QFunction, lo, hi, *, weights=None, samples=SAMPLES, batch: int | None = None) -> np.ndarray:
    """Axial Sum policy (eq. 15): the Convex Sum input if its value is at least that of the
    axial composition, else the composition. Two ``q`` calls: the 3d axis samples, then
    the two candidates."""
    plan = _axial_plan(lo, hi, samples)
    w = plan.weights if weights is None else _convex_weights(weights, plan.d)
    batch = _check_batch(batch)
    if batch is None:
        return _axial_sum_1(q, plan, tuple(w.tolist()))
    composition = _axis_maxima(q, plan, batch)
    convex = w * composition
    v = _values(q, np.stack([convex, composition], axis=1), (batch, 2))
    return np.where((v[:, 0] >= v[:, 1])[:, None], convex, composition)


def _axial_sum_1(q: QFunction, plan: _AxialPlan, w: tuple[float, ...]) -> np.ndarray:
    """:func:`axial_sum` at one state, with the weights as floats."""
    composition = _axis_maxima_1(q, plan)
    convex = [wi * h for wi, h in zip(w, composition)]
    U = np.array(convex + composition).reshape(2, plan.d)  # the rows: convex sum, composition
    v = _values(q, U, (2,))
    return U[0 if v[0] >= v[1] else 1].copy()


# --------------------------------------------------------------------------- grid baselines


def _check_int(name: str, value: object, least: int) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < least:
        raise ValueError(f"{name}={value!r}: expected an integer >= {least}")
    return int(value)


@functools.lru_cache(maxsize=16)
def _unit_grid(points: int, d: int) -> np.ndarray:
    """All ``points**d`` grid indices, last axis fastest (itertools.product order)."""
    idx = np.indices((points,) * d, dtype=np.int32).reshape(d, -1).T
    return _readonly(np.ascontiguousarray(idx))


def _grid_rows(points: int, d: int, start: int, stop: int, max_rows: int) -> np.ndarray:
    """Grid indices of rows ``start:stop`` (cached when the whole grid fits one call)."""
    total = points**d
    if total <= max_rows:
        return _unit_grid(points, d)[start:stop]
    flat = np.arange(start, stop, dtype=np.int64)
    powers = points ** np.arange(d - 1, -1, -1, dtype=np.int64)
    return (flat[:, None] // powers) % points


def _grid_search(q, levels, points, max_rows, batch, best_u, best_v):
    """Evaluate the grid with per-axis values ``levels`` ((points, d) or (S, points, d))
    in as few calls as ``max_rows`` allows; update ``best_u``/``best_v`` in place."""
    d = levels.shape[-1]
    total = points**d
    per_call = max(1, max_rows // (batch or 1))
    axes = np.arange(d)
    for start in range(0, total, per_call):
        stop = min(total, start + per_call)
        idx = _grid_rows(points, d, start, stop, max_rows)
        if batch is None:
            U = levels[idx, axes]
            v = _values(q, U, (stop - start,))
            j = int(np.argmax(v))
            if v[j] > best_v[0]:
                best_v[0] = v[j]
                best_u[:] = U[j]
        else:
            if levels.ndim == 2:
                U = np.broadcast_to(levels[idx, axes], (batch, stop - start, d))
            else:
                U = levels[:, idx, axes]
            v = _values(q, U, (batch, stop - start))
            j = np.argmax(v, axis=1)
            vj = v[np.arange(batch), j]
            better = vj > best_v
            best_v[better] = vj[better]
            best_u[better] = U[better, j[better]]


def discrete(q: QFunction, lo, hi, *, points: int = 13, max_rows: int = MAX_ROWS,
             batch: int | None = None) -> np.ndarray:
    """Discrete greedy policy: the best of the grid of ``points`` equidistant values per
    axis from ``lo`` to ``hi`` inclusive (CAFVI's baseline: 13 per axis). The first
    best grid point wins ties. ``q`` sees at most ``max_rows`` inputs per call."""
    lo, hi = check_box(lo, hi)
    points = _check_int("points", points, 2)
    max_rows = _check_int("max_rows", max_rows, 1)
    batch = _check_batch(batch)
    d = lo.size
    levels = np.linspace(lo, hi, points)  # (points, d), ends exact
    best_u = np.zeros(d if batch is None else (batch, d))
    best_v = np.full(1 if batch is None else batch, -np.inf)
    _grid_search(q, levels, points, max_rows, batch, best_u, best_v)
    return best_u


def hoot(q: QFunction, lo, hi, *, levels: int = 3, points: int = 11, shrink: float = 0.1,
         max_rows: int = MAX_ROWS, batch: int | None = None) -> np.ndarray:
    """Hierarchical grid refinement standing in for HOOT (see the module docstring for the
    exact scheme): ``levels`` grids of ``points`` values per axis, each spanning ``shrink``
    times the previous one's width around its best input. Returns the best input seen."""
    lo, hi = check_box(lo, hi)
    levels = _check_int("levels", levels, 1)
    points = _check_int("points", points, 2)
    max_rows = _check_int("max_rows", max_rows, 1)
    if not (isinstance(shrink, (int, float)) and 0.0 < shrink <= 1.0):
        raise ValueError(f"shrink={shrink!r}: expected a number in (0, 1]")
    batch = _check_batch(batch)
    d = lo.size
    frac = np.linspace(0.0, 1.0, points)[:, None]  # (points, 1)
    best_u = np.zeros(d if batch is None else (batch, d))
    best_v = np.full(1 if batch is None else batch, -np.inf)
    width = hi - lo
    start = np.broadcast_to(lo, best_u.shape)
    for level in range(levels):
        if level:
            width = width * shrink
            start = np.minimum(np.maximum(best_u - 0.5 * width, lo), hi - width)
        grid = start[..., None, :] + frac * width  # (points, d) or (S, points, d)
        _grid_search(q, grid, points, max_rows, batch, best_u, best_v)
    return np.minimum(np.maximum(best_u, lo), hi)


# --------------------------------------------------------------------------- one state after another


def prepare(policy, lo, hi, **options) -> Callable[[QFunction], np.ndarray]:
    """``policy`` for deciding at one state after another: ``select = prepare(policy, lo, hi,
    **options)`` checks the policy, the box and the options once, and ``select(q)`` is then
    ``policy(q, lo, hi, **options)``, the same bits, without checking them again.

    For the axial policies the axis samples and eq. 12's interpolation matrix come from the
    plan made here; for ``discrete`` the grid (when it fits one ``q`` call). A callable or
    ``hoot`` is called as it is, with the box checked here. Single-state mode only: the
    batch mode is the policy itself with ``batch=``.
    """
    select = get_policy(policy)
    if "batch" in options:
        raise ValueError("prepare() is the single-state mode: options must not set 'batch'")
    prepared = _PREPARE.get(select)
    if prepared is not None:
        return prepared(lo, hi, **options)
    lo, hi = check_box(lo, hi)
    return lambda q: select(q, lo, hi, **options)


def _prepare_axial(core, lo, hi, *, samples=SAMPLES):
    return functools.partial(core, plan=_axial_plan(lo, hi, samples))


def _prepare_weighted(core, lo, hi, *, weights=None, samples=SAMPLES):
    plan = _axial_plan(lo, hi, samples)
    w = plan.weights if weights is None else _convex_weights(weights, plan.d)
    return functools.partial(core, plan=plan, w=tuple(w.tolist()))


def _prepare_discrete(lo, hi, *, points: int = 13, max_rows: int = MAX_ROWS):
    lo, hi = check_box(lo, hi)
    points = _check_int("points", points, 2)
    max_rows = _check_int("max_rows", max_rows, 1)
    d = lo.size
    if points**d > max_rows:  # the grid takes several q calls: the policy as it is
        return functools.partial(discrete, lo=lo, hi=hi, points=points, max_rows=max_rows)
    U = _readonly(np.linspace(lo, hi, points)[_unit_grid(points, d), np.arange(d)])
    return functools.partial(_discrete_1, U=U)


def _discrete_1(q: QFunction, U: np.ndarray) -> np.ndarray:
    """:func:`discrete` at one state on its whole grid ``U`` in one ``q`` call: the first best."""
    v = _values(q, U, (U.shape[0],))
    return U[int(np.argmax(v))].copy()


_PREPARE: dict[Callable[..., np.ndarray], Callable[..., Callable[[QFunction], np.ndarray]]] = {}  # filled below


# --------------------------------------------------------------------------- registry

POLICIES: dict[str, Callable[..., np.ndarray]] = {
    "manhattan": manhattan,
    "convex_sum": convex_sum,
    "axial_sum": axial_sum,
    "axial_composition": axial_composition,
    "discrete": discrete,
    "hoot": hoot,
}
"""The policies by name, in the order the papers discuss them."""

_PREPARE.update({
    manhattan: functools.partial(_prepare_axial, _manhattan_1),
    axial_composition: functools.partial(_prepare_axial, _axial_composition_1),
    convex_sum: functools.partial(_prepare_weighted, _convex_sum_1),
    axial_sum: functools.partial(_prepare_weighted, _axial_sum_1),
    discrete: _prepare_discrete,
})


def get_policy(policy: str | Callable[..., np.ndarray]) -> Callable[..., np.ndarray]:
    """Return the policy named ``policy`` (a key of :data:`POLICIES`), or ``policy`` itself
    if it is callable."""
    if callable(policy):
        return policy
    try:
        return POLICIES[policy]  # type: ignore[index]
    except (KeyError, TypeError):
        raise ValueError(f"policy={policy!r}: expected one of {sorted(POLICIES)} or a callable") from None
