"""Navigation tasks on the quadruped: the LMDP paper's three primitives and their composite.

Sec. IV-A of the LMDP paper: three landmarks stand in front of the robot; primitive task i
is "walk to landmark i", characterised only by its terminal cost g_i (the state cost q and
the horizon are shared, which is what makes the desirabilities superpose, eq. 8, 14-15);
the composite task "go between landmarks 1 and 2" has exp(-g') = Σ w_i exp(-g_i) with
w = (0.86, 0.86, 0) (eq. 14).

Choices made here (the paper gives none of these numbers):

* **Terminal cost** g_i(p) = ‖p - l_i‖² / (2 w²) with width w = 0.144 m, so exp(-g_i) is a
  bump of height 1 on landmark i. The width is what makes the paper's weights meaningful:
  with the landmarks d = 0.3 m apart and w = (d/2)/√(2 ln 1.72) = 0.144 m,
  0.86·(exp(-g_1) + exp(-g_2)) = 1.000 at the midpoint, i.e. the composite's terminal cost
  is 0 at its target, like each primitive's at its landmark (:func:`composite_peak`).
* **Why the landmarks are this close** (``plant.quadruped.DEFAULT_LANDMARKS_M``). Under the
  LMDP's control cost (eq. 8-13) the optimal controlled distribution of the end point is
  the passive one reweighted by exp(-g): p*(p_N) ∝ p⁰(p_N) exp(-g(p_N)). With a passive
  end-point spread s across the row and a landmark at lateral distance l, the optimal mean
  end point is l·s²/(s² + w²): a landmark is only reached if the passive walks spread about
  as far as the terminal cost is wide. So the spacing follows the spread s of the walks
  under the experiment's exploration noise (std 0.8 on the turn action per 1 s step,
  ``controller.lmdp_quadruped``), which more noise widens only a little, since the turn
  rate saturates at the largest offset. The measured spreads, and how far short of a side
  landmark a wider geometry left the optimum, are in ``docs/quadruped.md``, "Decision
  notes" (Noise, Landmarks).
* **Episodes end at the landmark row** (first exit): when p_x reaches the landmarks' x
  (the robot cannot stop: the CPG always walks), or at a time limit (then the terminal
  cost is evaluated where the robot is). A first-exit episode
  makes the time-invariant desirability of ``controller.lmdp`` exact (no c_i(t)).
* **State cost** q = 0.1 per second (the paper's 0.95 is :data:`PAPER_Q_PER_S`), applied as
  exp(-q h) per LMDP step of h seconds (eq. 11). An episode lasts as long as the CPG takes
  to walk 1.5 m to the row, and over that time q = 0.95/s would scale z near the start
  below the error of the linear approximator, where z <= 0 (ln z undefined, the policy
  falls back to its base) at a large share of the visited states; ``docs/quadruped.md``,
  "Decision notes" (q), has the shares measured with both values. Since the CPG sets the
  walking speed, the time to the landmark row hardly depends on the policy and q has
  little to select.
* **Layouts** (:data:`LAYOUTS`). "paper": :data:`plant.quadruped.DEFAULT_LANDMARKS_M`, where the
  CPG alone already ends near the composite target (exp(-g') about 0.9 at its mean end point),
  so composite policies have little to gain. "headroom": the same row moved to the right
  (-y) by :data:`HEADROOM_SHIFT_M`, chosen by the rule of :func:`headroom_shift`: the smallest
  shift, in steps of 0.05 m, at which the CPG's mean end point earns at most half the
  composite's peak desirability (exp(-g') <= 0.5 there), which puts the composite target
  about two passive end-point spreads from the CPG's end point (the spreads measured:
  ``docs/quadruped.md``).
* **Distance to the target** (the learning curves' y axis): to landmark i for primitive i,
  to the weighted mean of the landmarks, Σ w_i l_i / Σ w_i, for a composite (the point
  halfway between landmarks 1 and 2).

Numpy only (no physics): the same task serves the learner, the plots and the tests.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

# The quadruped's declared interface (plant.quadruped's world has the same): numpy-free, so
# the declaration imports on a controller host with neither pybullet nor gymnasium.
LEGS = ("fl", "fr", "hl", "hr")

OBS_NAMES = tuple(f"theta_hip_{leg}_rad" for leg in LEGS) + ("p_x_m", "p_y_m")
OBS_UNITS = ("rad",) * 4 + ("m", "m")
CMD_NAMES = tuple(f"u_hip_{leg}_rad" for leg in LEGS)
CMD_UNITS = ("rad",) * 4
U_MAX_RAD = 0.35  # |u_i| bound (20°): keeps |θ_hip| <= A + U_MAX = 0.75 rad inside the hip limits

# Landmarks (x, y) in m: a row across the robot's path 1.5 m ahead, 0.3 m apart,
# landmark 2 straight ahead as in the paper's Fig. 3, 1 to the right, 3 to the left. The
# paper does not say on which side its landmark 1 stands; here it is on the side the walks
# do not drift to, so that the composite task "between landmarks 1 and 2" needs steering,
# as it did in the paper. 0.3 m, not wider: an LMDP can only steer the robot about as far as
# its passive dynamics explore, and the walks with the LMDP's exploration noise spread about
# that far across the row (the module docstring says why; the measured drift and spread are
# in docs/quadruped.md, "Decision notes": Landmarks, Noise).
DEFAULT_LANDMARKS_M = ((1.5, -0.3), (1.5, 0.0), (1.5, 0.3))


__all__ = [
    "TERMINAL_WIDTH_M",
    "Q_PER_S",
    "PAPER_Q_PER_S",
    "COMPOSITE_WEIGHTS",
    "NavigationTask",
    "LAYOUTS",
    "HEADROOM_SHIFT_M",
    "headroom_shift",
    "shifted_landmarks",
    "primitive_terminal_costs",
    "primitive_tasks",
    "composite_task",
    "composite_peak",
    "task_metrics",
]

TERMINAL_WIDTH_M = 0.144
Q_PER_S = 0.1
PAPER_Q_PER_S = 0.95
COMPOSITE_WEIGHTS = (0.86, 0.86, 0.0)
#: The CPG's mean end point at the landmark row with the experiment's exploration noise, y in m
#: (the walks drift 0.03 m left: ``docs/quadruped.md``, Decision notes, Landmarks).
CPG_MEAN_END_Y_M = 0.03
#: The lateral shift of the "headroom" layout (:func:`headroom_shift` of the defaults).
HEADROOM_SHIFT_M = 0.15


def _landmarks(landmarks_m) -> np.ndarray:
    L = np.asarray(landmarks_m, dtype=float)
    if L.ndim != 2 or L.shape[1] != 2 or L.shape[0] < 1 or not np.all(np.isfinite(L)):
        raise ValueError(f"landmarks_m={landmarks_m!r}: expected a sequence of finite (x, y) pairs in m")
    return L


def _positions(P) -> tuple[np.ndarray, bool]:
    arr = np.asarray(P, dtype=float)
    single = arr.ndim == 1
    arr2 = arr[None, :] if single else arr
    if arr2.ndim != 2 or arr2.shape[1] < 2:
        raise ValueError(f"P: expected positions (n, 2) (or states whose first two entries are p_x, p_y), got shape {arr.shape}")
    if not np.all(np.isfinite(arr2[:, :2])):
        raise ValueError("P: expected finite positions")
    return arr2[:, :2], single


def shifted_landmarks(dy_m: float, landmarks_m=DEFAULT_LANDMARKS_M) -> tuple[tuple[float, float], ...]:
    """The landmark row moved by ``dy_m`` across the walking direction (+y: left)."""
    return tuple((float(x), round(float(y) + float(dy_m), 9)) for x, y in _landmarks(landmarks_m))


def headroom_shift(cpg_end_y_m: float = CPG_MEAN_END_Y_M, weights=COMPOSITE_WEIGHTS, landmarks_m=DEFAULT_LANDMARKS_M,
                   width_m: float = TERMINAL_WIDTH_M, step_m: float = 0.05, level: float = 0.5) -> float:
    """The "headroom" layout's rule: the smallest shift of the row to the right (-y, away from
    the CPG's drift), in steps of ``step_m``, at which exp(-g') of the composite task at the
    CPG's mean end point (x of the row, y ``cpg_end_y_m``) is at most ``level`` times its peak.
    Returns the shift in m (>= 0; 0 if the layout already meets the rule)."""
    x_row = float(min(x for x, _ in _landmarks(landmarks_m)))
    for k in range(0, 41):
        L = shifted_landmarks(-k * step_m, landmarks_m)
        task = NavigationTask("composite", tuple(weights), L, width_m)
        if math.exp(-task.terminal_cost(np.array([x_row, cpg_end_y_m]))) <= level * composite_peak(task):
            return round(k * step_m, 10)
    raise ValueError(f"no shift up to {40 * step_m} m brings exp(-g') at the CPG's end point to {level} of its peak")


def primitive_terminal_costs(P, landmarks_m=DEFAULT_LANDMARKS_M, width_m: float = TERMINAL_WIDTH_M) -> np.ndarray:
    """g_i(p) = ‖p - l_i‖² / (2 width²) for every landmark: (n, N), or (N,) for one position.

    ``P``: positions (n, 2), or states (n, ≥2) whose first two entries are p."""
    L = _landmarks(landmarks_m)
    width = float(width_m)
    if not (math.isfinite(width) and width > 0):
        raise ValueError(f"width_m={width_m!r}: expected a positive width in m")
    P2, single = _positions(P)
    G = np.sum((P2[:, None, :] - L[None]) ** 2, axis=2) / (2 * width**2)
    return G[0] if single else G


@dataclass(frozen=True, eq=False)
class NavigationTask:
    """One task: walk from the start to ``target_m``, scored by the terminal cost
    g(p) = -ln Σ_i w_i exp(-g_i(p)) (eq. 14; a primitive has one-hot ``weights``).

    ``goal_line_x_m``: the episode ends at the first state with p_x >= it (first exit).
    ``q_per_s``: the state cost rate q (per LMDP step: q·h).
    """

    name: str
    weights: tuple[float, ...]
    landmarks_m: tuple[tuple[float, float], ...] = DEFAULT_LANDMARKS_M
    width_m: float = TERMINAL_WIDTH_M
    q_per_s: float = Q_PER_S

    def __post_init__(self) -> None:
        L = _landmarks(self.landmarks_m)
        w = np.asarray(self.weights, dtype=float)
        if w.shape != (L.shape[0],) or not np.all(np.isfinite(w)) or np.any(w < 0) or not np.sum(w) > 0:
            raise ValueError(
                f"weights={self.weights!r}: expected {L.shape[0]} finite weights >= 0 (one per landmark), not all zero"
            )
        if not (math.isfinite(self.width_m) and self.width_m > 0):
            raise ValueError(f"width_m={self.width_m!r}: expected a positive width in m")
        if not (math.isfinite(self.q_per_s) and self.q_per_s >= 0):
            raise ValueError(f"q_per_s={self.q_per_s!r}: expected a state cost rate >= 0 per second")
        object.__setattr__(self, "weights", tuple(float(v) for v in w))
        object.__setattr__(self, "landmarks_m", tuple((float(x), float(y)) for x, y in L))

    @property
    def goal_line_x_m(self) -> float:
        """The x of the landmark row (the nearest landmark's x if they are not in a row)."""
        return float(min(x for x, _ in self.landmarks_m))

    @property
    def target_m(self) -> np.ndarray:
        """Σ w_i l_i / Σ w_i: the landmark of a primitive, the weighted midpoint of a composite."""
        w = np.asarray(self.weights)
        return (w @ np.asarray(self.landmarks_m)) / w.sum()

    def terminal_cost(self, P) -> np.ndarray:
        """g(p) = -ln Σ w_i exp(-g_i(p)) (eq. 14), evaluated stably: (n,), or a float for one p."""
        G = np.atleast_2d(primitive_terminal_costs(P, self.landmarks_m, self.width_m))
        w = np.asarray(self.weights)
        active = w > 0
        a = -G[:, active] + np.log(w[active])
        m = a.max(axis=1)
        g = -(m + np.log(np.exp(a - m[:, None]).sum(axis=1)))
        return float(g[0]) if np.ndim(P) == 1 else g

    def distance_m(self, P) -> np.ndarray:
        """‖p - target‖: (n,), or a float for one position."""
        P2, single = _positions(P)
        d = np.linalg.norm(P2 - self.target_m, axis=1)
        return float(d[0]) if single else d

    def reached(self, p) -> bool:
        """True once p_x >= the landmark row (the first-exit terminal set)."""
        return bool(float(np.asarray(p, dtype=float)[0]) >= self.goal_line_x_m)

    def q_step(self, dt_s: float) -> float:
        """The per-step cost q·dt of eq. (11), the log of the discount exp(-q·dt)."""
        return self.q_per_s * float(dt_s)


def primitive_tasks(landmarks_m=DEFAULT_LANDMARKS_M, width_m: float = TERMINAL_WIDTH_M, q_per_s: float = Q_PER_S) -> tuple[NavigationTask, ...]:
    """Primitive task i = reach landmark i (one-hot weights), i = 1..N."""
    L = _landmarks(landmarks_m)
    n = L.shape[0]
    return tuple(
        NavigationTask(f"landmark {i + 1}", tuple(1.0 if j == i else 0.0 for j in range(n)), tuple(map(tuple, L)), width_m, q_per_s)
        for i in range(n)
    )


def composite_task(weights=COMPOSITE_WEIGHTS, landmarks_m=DEFAULT_LANDMARKS_M, width_m: float = TERMINAL_WIDTH_M,
                   q_per_s: float = Q_PER_S) -> NavigationTask:
    """The composite task of eq. (14), by default w = (0.86, 0.86, 0): between landmarks 1 and 2."""
    L = _landmarks(landmarks_m)
    return NavigationTask("composite", tuple(weights), tuple(map(tuple, L)), width_m, q_per_s)


def composite_peak(task: NavigationTask) -> float:
    """exp(-g') at the composite's target: 1.000 for the defaults (g' = 0 there)."""
    return float(math.exp(-task.terminal_cost(task.target_m)))


def task_metrics(p_end, weights=COMPOSITE_WEIGHTS, landmarks_m=DEFAULT_LANDMARKS_M, width_m: float = TERMINAL_WIDTH_M) -> dict:
    """The navigation task's numbers for a run that ended at ``p_end`` (x, y in m), for a report.

    ``distance_to_landmark_m`` (one per landmark), ``distance_to_composite_target_m`` (to
    Σ w_i l_i / Σ w_i), ``terminal_cost_landmark`` g_i(p_end) and ``terminal_cost_composite``
    g'(p_end) (eq. 14, dimensionless), ``reached_row`` (p_x at or past the landmark row)."""
    p = np.asarray(p_end, dtype=float).reshape(-1)[:2]
    if p.shape != (2,) or not np.all(np.isfinite(p)):
        raise ValueError(f"p_end={p_end!r}: expected a finite position (x, y) in m")
    comp = composite_task(weights, landmarks_m, width_m)
    L = np.asarray(comp.landmarks_m)
    return {
        "final_position_m": p.tolist(),
        "distance_to_landmark_m": np.linalg.norm(L - p, axis=1).tolist(),
        "distance_to_composite_target_m": comp.distance_m(p),
        "composite_target_m": comp.target_m.tolist(),
        "terminal_cost_landmark": primitive_terminal_costs(p, landmarks_m, width_m).tolist(),
        "terminal_cost_composite": comp.terminal_cost(p),
        "reached_row": comp.reached(p),
    }


#: The landmark layouts of the experiment (see the module docstring).
LAYOUTS = {"paper": tuple(DEFAULT_LANDMARKS_M), "headroom": shifted_landmarks(-HEADROOM_SHIFT_M)}


# ----------------------------------------------------------------------------- the declaration

_XY = [OBS_NAMES.index("p_x_m"), OBS_NAMES.index("p_y_m")]


def _reached_row(x) -> np.ndarray:
    """The composite task's terminal set, batched: p_x at or past the landmark row."""
    x = np.asarray(x, dtype=float)
    return x[..., _XY[0]] >= composite_task().goal_line_x_m


def _distance_to_target(x) -> np.ndarray:
    x = np.asarray(x, dtype=float)
    return np.linalg.norm(x[..., _XY] - composite_task().target_m, axis=-1)


def _judge(t_s, X) -> dict:
    """The navigation task's numbers at the last tick (:func:`task_metrics`): ``completed`` is
    whether it reached the landmark row, ``final_distance_m`` the distance to the composite
    target (eq. 14's weighted landmarks); times to goal and swings do not apply (None)."""
    m = task_metrics(np.asarray(X)[-1, _XY], landmarks_m=DEFAULT_LANDMARKS_M)
    return {"completed": bool(m["reached_row"]), "time_to_goal_s": None,
            "final_distance_m": float(m["distance_to_composite_target_m"]), "final_swing_deg": None,
            "max_swing_deg": None, "landmarks_m": [list(xy) for xy in DEFAULT_LANDMARKS_M], **m}


def _quadruped_task():
    from plant.tasks import Task

    return Task(
        name="quadruped",
        description="a CPG-driven quadruped walks between landmarks with composed LMDP primitives (LMDP IV-A)",
        obs_names=OBS_NAMES,
        obs_units=OBS_UNITS,
        cmd_names=CMD_NAMES,
        cmd_units=CMD_UNITS,
        cmd_lo=np.full(4, -U_MAX_RAD),
        cmd_hi=np.full(4, U_MAX_RAD),
        world="plant.quadruped:QuadrupedWorld",
        sample_start=None,  # the world draws its own start (a CPG phase, a heading and a position)
        success=_reached_row,
        distance_m=_distance_to_target,
        judge=_judge,
        learner="lmdp",
        plots=("landmarks", "hips"),
    )


quadruped = _quadruped_task()
"""The quadruped's navigation task, registered as ``quadruped`` (pyproject.toml's ``hil.tasks``)."""
