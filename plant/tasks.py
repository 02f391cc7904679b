"""The task declaration, and the built-in tasks: cargo delivery, ground robot, rendezvous.

A task is one :class:`Task`: every part of the product reads it (the plant process, the
controller side, configuration and the CLI, the CAN bus's DBC, the report, the MCAP export,
Gymnasium and learning). Tasks are found through the ``hil.tasks`` entry-point group
(:mod:`plant.registry`); the built-ins are registered there the same way as a user's.

A :class:`Task` bundles what a learner may use (the generative model as a black box
``model_step(x, u) -> x'``, the reward ρ(x), the value basis F(x), a state sampler)
with what a run is judged by (start states, the goal test, Table III's metrics).
Everything here is pure numpy and batched over leading dimensions: ``x`` has shape
``(..., n)`` and per-state results have shape ``(...)``. This module does not import
pybullet: the PyBullet world is named as ``"module:Class"`` and imported by the plant alone.

Numbers follow CAFVI Section IV-B/C and the recipe in DESIGN.md ("Facts measured"):
Δt = 0.02 s, ρ = −‖p‖² − c‖η‖² with c = 5 (3 to 10 worked), learning states uniform
in |p_i| <= 4 m, |v_i| <= 3 m/s, |η_i| <= 30°, |η̇_i| <= 120°/s, starts 3 m from the
goal at rest with the load hanging, and the paper's strict success set
‖p‖ <= 0.010 m, ‖v‖ <= 0.025 m/s, ‖η‖ <= 1°, ‖η̇‖ <= 5°/s.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from typing import Callable

import numpy as np

from plant import models
from plant.world import readonly

DEG = math.pi / 180.0
_FLOAT64 = np.dtype(np.float64)

CARGO_OBS = ("px", "py", "pz", "vx", "vy", "vz", "theta", "phi", "dtheta", "dphi")
CARGO_UNITS = ("m",) * 3 + ("m/s",) * 3 + ("rad",) * 2 + ("rad/s",) * 2
CARGO_CMD = ("ax", "ay", "az")
QUADROTOR_ACCEL_MPS2 = 3.0  # |u_i| <= 3 m/s^2 (CAFVI Section IV-B)

GROUND_OBS = ("px", "py", "vx", "vy")
GROUND_UNITS = ("m", "m", "m/s", "m/s")
GROUND_CMD = ("ax", "ay")
# The paper says only that the ground robot's acceleration limit is lower than the
# quadrotor's; we use half of it.
GROUND_ACCEL_MPS2 = 1.5

RENDEZVOUS_OBS = CARGO_OBS + ("gx", "gy", "gz", "gvx", "gvy", "gvz")
RENDEZVOUS_UNITS = CARGO_UNITS + ("m",) * 3 + ("m/s",) * 3
RENDEZVOUS_CMD = CARGO_CMD + ("gax", "gay")
HANDOVER_Z_M = 0.0  # height of the ground robot's hand-over point (g_z is fixed there)

# Success sets (CAFVI Section IV-B, the stricter set).
GOAL_POSITION_M = 0.010
GOAL_SPEED_MPS = 0.025
GOAL_SWING_RAD = 1.0 * DEG
GOAL_SWING_RATE_RADPS = 5.0 * DEG

SWING_WEIGHT = 5.0  # c in ρ = −‖p‖² − c‖η‖²
# The rendezvous reward also penalises the robots' speeds (CAFVI Section IV-C), lightly: a
# heavier weight keeps the robots from closing the gap within the horizon (the measurement
# behind 0.01 is in docs/decisions/2026-12-17-rendezvous-speed-weight.md).
RENDEZVOUS_SPEED_WEIGHT = 0.01
START_DISTANCE_M = 3.0
HORIZON_S = 30.0


LEARNERS = ("cafvi", "lmdp")
"""How a task's built-in policies are learned: CAFVI (the generative model, reward and basis
below; ``hil learn``) or LMDP (the quadruped's primitives, :mod:`hil.learn_lmdp`)."""


@dataclass(frozen=True, eq=False, kw_only=True)
class Task:
    """One control task, declared once: what it is, what a learner may use, how a run of it
    is judged, and where its PyBullet world is.

    What it is (the plant's declared interface, :meth:`interface`; the CAN bus's DBC):

    name:          the name runs use (``--task NAME``); a registered entry point's name.
    obs_names:     state components, in order, with ``obs_units``.
    cmd_names:     input components with ``cmd_units``; ``cmd_lo`` / ``cmd_hi`` bound them (box).
    control_dt_s:  the control period, s (the default rate is its inverse); ``model_step``
                   advances by exactly this (CAFVI's 0.02 s).
    horizon_s:     longest trajectory a run should fly before giving up, s.
    failsafe:      the input the plant holds when commands stop; None: zero.
    description:   one line for ``hil tasks``.

    The controller side (numpy only, imported on the controller's host without pybullet; a
    task without a CAFVI learner leaves them None):

    model_step:    generative model ``(x (..., n), u (..., d)) -> x' (..., n)`` (black box).
    reward:        ρ(x), ``(..., n) -> (...)``.
    features:      value basis F(x), ``(..., n) -> (..., k)``, named by ``feature_names``.
    sample_states: ``(rng, count) -> (count, n)``, states to learn on.
    next_features: the basis at the model's next state, for one state under many inputs:
                   ``next_features(x (n,)) -> phi_x`` with ``phi_x(U (m, d)) -> (m, k)`` equal,
                   bit for bit, to ``features(model_step(broadcast_to(x, (m, n)), U))``; what
                   depends on x alone is computed once (a controller's fast path, see
                   ``controller.cafvi.make_policy``); cargo and rendezvous have it, None elsewhere.
    learner:       "cafvi", "lmdp" (:data:`LEARNERS`) or None (fly your own ``--controller``).

    How a run is judged (the plant process and the report):

    sample_start:  ``(rng, count) -> (count, n)``, start states of trials; None: the world
                   draws its own (``World.reset(seed=...)``).
    success:       goal test, ``(..., n) -> bool (...)`` (``--stop-on-success`` ends a run on it).
    distance_m:    distance to the goal, ``(..., n) -> (...)``, for Table III's final distance.
    swing_rad:     the load's swing ‖η‖, ``(..., n) -> (...)``; None for a task without a load.
    judge:         a task's own metrics ``(t_s, X) -> dict`` in place of :meth:`metrics`'s
                   Table III columns (the quadruped's landmarks); None: those columns.
    plots:         the task's own plots in the report, between the common ones: names of the
                   report's plots (``swing``, ``path``, ``rendezvous``, ``landmarks``,
                   ``hips``) or ``"module:function"`` drawing one (``function(run, metrics,
                   plt) -> figure or None``, saved as ``function.png``).

    The plant side (named, imported where it is used):

    world:         ``"module:Class"``, a :class:`plant.world.World` subclass; a world that
                   leaves its ``obs_names`` ... ``cmd_hi`` empty gets them from here, one that
                   sets them must agree (:func:`plant.make_world`).
    gym_id:        a Gymnasium id to register (``plant.envs.PlantEnv`` over the world); None: none.
    scene:         ``"module:function"`` drawing the 3-D scene of one tick for the MCAP export and
                   the live view (``function(x: dict name -> value) -> list of shapes``, plain dicts
                   described in :mod:`hil.export.scene`); None: the built-ins' own scenes, or none.
    """

    name: str
    obs_names: tuple[str, ...]
    obs_units: tuple[str, ...]
    cmd_names: tuple[str, ...]
    cmd_units: tuple[str, ...]
    cmd_lo: np.ndarray
    cmd_hi: np.ndarray
    world: str
    sample_start: Callable[[np.random.Generator, int], np.ndarray] | None
    success: Callable[[np.ndarray], np.ndarray]
    distance_m: Callable[[np.ndarray], np.ndarray]
    swing_rad: Callable[[np.ndarray], np.ndarray] | None = None
    model_step: Callable[[np.ndarray, np.ndarray], np.ndarray] | None = None
    reward: Callable[[np.ndarray], np.ndarray] | None = None
    features: Callable[[np.ndarray], np.ndarray] | None = None
    feature_names: tuple[str, ...] = ()
    sample_states: Callable[[np.random.Generator, int], np.ndarray] | None = None
    next_features: Callable[[np.ndarray], Callable[[np.ndarray], np.ndarray]] | None = None
    learner: str | None = None
    judge: Callable[[np.ndarray, np.ndarray], dict] | None = None
    plots: tuple[str, ...] = ()
    failsafe: tuple[float, ...] | None = None
    gym_id: str | None = None
    scene: str | None = None
    description: str = ""
    control_dt_s: float = models.CARGO_DT_S
    horizon_s: float = HORIZON_S

    def __post_init__(self) -> None:
        check_declaration(self)

    @property
    def rate_hz(self) -> float:
        """The default control rate, Hz (the inverse of ``control_dt_s``)."""
        return 1.0 / self.control_dt_s

    def interface(self, physics_hz: float | None = None) -> dict:
        """The plant's declared interface (:class:`plant.world.PlantInterface`'s fields) at
        ``physics_hz`` (left out when None): what ``plant_info.json`` and the controller's
        ``reset(info)`` get."""
        out = {"task": self.name, "obs_names": list(self.obs_names), "obs_units": list(self.obs_units),
               "cmd_names": list(self.cmd_names), "cmd_units": list(self.cmd_units),
               "cmd_lo": [float(v) for v in self.cmd_lo], "cmd_hi": [float(v) for v in self.cmd_hi]}
        if physics_hz is not None:
            out["physics_hz"] = float(physics_hz)
        return out

    def failsafe_input(self) -> np.ndarray:
        """The input the plant holds when commands stop (``failsafe``, else zero)."""
        return np.zeros(self.cmd_dim) if self.failsafe is None else np.array(self.failsafe, dtype=float)

    @property
    def obs_dim(self) -> int:
        return len(self.obs_names)

    @property
    def cmd_dim(self) -> int:
        return len(self.cmd_names)

    def metrics(self, t_s: object, X: object) -> dict:
        """Table III's columns for one trajectory (states ``X[k]`` at times ``t_s[k]``).

        completed:       the trajectory entered the success set.
        time_to_goal_s:  time of the first state in the success set, measured from
                         ``t_s[0]``; NaN if never.
        final_distance_m, final_swing_deg: at the last state.
        max_swing_deg:   largest ‖η‖ along the trajectory.
        Swing entries are NaN for a task without a load. A task with its own ``judge``
        returns what that gives (the keys above, None where one does not apply, and more).
        """
        n, task = self.obs_dim, self.name
        t = np.asarray(t_s, dtype=float)
        Xa = np.asarray(X, dtype=float)
        if t.ndim != 1 or t.size == 0:
            raise ValueError(f"{task} metrics: t_s has shape {t.shape}: expected (T,) with T >= 1")
        if Xa.shape != (t.size, n):
            raise ValueError(f"{task} metrics: X has shape {Xa.shape}: expected ({t.size}, {n}) to match t_s")
        if not (np.all(np.isfinite(t)) and np.all(np.diff(t) > 0)):
            raise ValueError(f"{task} metrics: t_s must be finite and strictly increasing")
        if self.judge is not None:
            return self.judge(t, Xa)
        inside = np.flatnonzero(self.success(Xa))
        completed = bool(inside.size)
        swing = self.swing_rad(Xa) / DEG if self.swing_rad is not None else np.full(t.size, math.nan)
        return {
            "completed": completed,
            "time_to_goal_s": float(t[inside[0]] - t[0]) if completed else math.nan,
            "final_distance_m": float(self.distance_m(Xa[-1])),
            "final_swing_deg": float(swing[-1]),
            "max_swing_deg": float(np.max(swing)) if self.swing_rad is not None else math.nan,
        }


class TaskError(ValueError):
    """A task declaration that cannot be used, or a task name that names none."""


# the declaration's functions (what check_declaration checks are callable, what plant.registry.fingerprint hashes)
CALLABLES = ("sample_start", "success", "distance_m", "swing_rad", "model_step", "reward", "features",
              "sample_states", "next_features", "judge")


def check_declaration(t: "Task") -> None:
    """Refuse a declaration the product could not use, with one line naming the task and the
    field (raises :class:`TaskError`)."""
    def bad(field: str, why: str) -> TaskError:
        return TaskError(f"task {t.name!r}: {field}: {why}")

    if not isinstance(t.name, str) or not t.name.isidentifier():
        raise TaskError(f"task name {t.name!r}: expected an identifier (letters, digits, _)")
    for names, units in (("obs_names", "obs_units"), ("cmd_names", "cmd_units")):
        nv, uv = getattr(t, names), getattr(t, units)
        if not isinstance(nv, tuple) or not nv or not all(isinstance(v, str) and v for v in nv):
            raise bad(names, f"{nv!r}: expected a non-empty tuple of names")
        if len(set(nv)) != len(nv):
            raise bad(names, f"{nv!r}: names repeat")
        if not isinstance(uv, tuple) or len(uv) != len(nv) or not all(isinstance(v, str) for v in uv):
            raise bad(units, f"{uv!r}: expected one unit string per name of {names} ({len(nv)})")
    lo, hi = np.asarray(t.cmd_lo, dtype=float), np.asarray(t.cmd_hi, dtype=float)
    if lo.shape != (len(t.cmd_names),) or hi.shape != lo.shape or not (np.isfinite(lo).all() and np.isfinite(hi).all()
                                                                       and (lo < hi).all()):
        raise bad("cmd_lo/cmd_hi", f"expected {len(t.cmd_names)} finite bounds each, lo < hi; got {lo.tolist()} / {hi.tolist()}")
    if not isinstance(t.world, str) or t.world.count(":") != 1 or not all(t.world.split(":")):
        raise bad("world", f"{t.world!r}: expected 'module:Class'")
    for field in CALLABLES:
        fn = getattr(t, field)
        if fn is not None and not callable(fn):
            raise bad(field, f"{fn!r} is not callable")
    for field in ("success", "distance_m"):
        if getattr(t, field) is None:
            raise bad(field, "required")
    if t.learner is not None and t.learner not in LEARNERS:
        raise bad("learner", f"{t.learner!r}: expected one of {', '.join(LEARNERS)} or None")
    if t.learner == "cafvi":
        missing = [f for f in ("model_step", "reward", "features", "sample_states") if getattr(t, f) is None]
        if missing or not t.feature_names:
            raise bad("learner", f"'cafvi' learns on the generative model: declare {', '.join(missing or ['feature_names'])}")
    if not isinstance(t.plots, tuple) or not all(isinstance(p, str) and p for p in t.plots):
        raise bad("plots", f"{t.plots!r}: expected a tuple of plot names or 'module:function'")
    if t.failsafe is not None:
        u = np.asarray(t.failsafe, dtype=float)
        if u.shape != lo.shape or not ((lo <= u) & (u <= hi)).all():
            raise bad("failsafe", f"{t.failsafe!r}: expected {len(t.cmd_names)} values inside the command box")
    if not (isinstance(t.control_dt_s, (int, float)) and t.control_dt_s > 0 and t.horizon_s > 0):
        raise bad("control_dt_s/horizon_s", f"{t.control_dt_s!r} / {t.horizon_s!r}: expected positive seconds")
    if t.scene is not None and (not isinstance(t.scene, str) or t.scene.count(":") != 1 or not all(t.scene.split(":"))):
        raise bad("scene", f"{t.scene!r}: expected 'module:function'")
    if t.gym_id is not None and (not isinstance(t.gym_id, str) or "-v" not in t.gym_id):
        raise bad("gym_id", f"{t.gym_id!r}: expected a Gymnasium id such as 'hil/Crane-v0'")


# ----------------------------------------------------------------------------- helpers


def _states(x: object, n: int, task: str) -> np.ndarray:
    xa = np.asarray(x, dtype=float)
    if xa.ndim == 0 or xa.shape[-1] != n:
        raise ValueError(f"{task}: x has shape {xa.shape}: expected (..., {n})")
    return xa


def _count(count: int) -> int:
    if isinstance(count, bool) or not isinstance(count, (int, np.integer)) or count < 0:
        raise ValueError(f"count={count!r}: expected an integer >= 0")
    return int(count)


def _sq(x: np.ndarray) -> np.ndarray:
    """Σ x_i² over the last axis. On large batches with a short last axis (<= 7 entries)
    column by column, in the order ``np.sum`` adds them (bit-identical to it): on the
    policies' batches of thousands of rows that is about 4x faster than a reduction along
    a short inner axis."""
    n = x.shape[-1]
    if n == 0 or n > 7 or x.size < 256:  # small arrays: one reduction call is cheaper
        return np.sum(x * x, axis=-1)
    out = x[..., 0] * x[..., 0]
    for i in range(1, n):
        out = out + x[..., i] * x[..., i]
    return out


def _norm(x: np.ndarray) -> np.ndarray:
    return np.sqrt(_sq(x))


FEW_INPUTS = 32
"""Inputs per call up to which a task's ``next_features`` takes the model's one-state pass and
the basis in Python floats (the same IEEE double operations in the same order as the numpy
arrays'); more go through the model and the basis as numpy arrays."""


def _uniform(rng: np.random.Generator, count: int, half_widths: list[float]) -> np.ndarray:
    h = np.asarray(half_widths, dtype=float)
    return rng.uniform(-h, h, size=(_count(count), h.size))


def _directions(rng: np.random.Generator, count: int, upper_half: bool = False) -> np.ndarray:
    """Unit vectors uniform on the sphere (or on its z >= 0 half), shape (count, 3)."""
    d = rng.normal(size=(_count(count), 3))
    norms = np.linalg.norm(d, axis=1, keepdims=True)
    d = d / np.where(norms > 0, norms, 1.0)
    if upper_half:
        d[:, 2] = np.abs(d[:, 2])
    return d


# ----------------------------------------------------------------------------- cargo


def _cargo_reward(x: object) -> np.ndarray:
    """ρ(x) = −‖p‖² − c‖η‖², c = SWING_WEIGHT."""
    x = _states(x, 10, "cargo")
    return -_sq(x[..., 0:3]) - SWING_WEIGHT * _sq(x[..., 6:8])


def _cargo_features(x: object) -> np.ndarray:
    """F(x) = [‖p‖², ‖v‖², ‖η‖², ‖η̇‖²] (CAFVI Section IV-B)."""
    x = _states(x, 10, "cargo")
    x2 = x * x
    out = np.empty(x.shape[:-1] + (4,))
    # each sum in the order np.sum adds a short axis, so the values are the same bits as
    # np.sum(x2[..., a:b], axis=-1); column by column it is 2-10x faster on the policies' batches
    np.add(x2[..., 0], x2[..., 1], out=out[..., 0])
    out[..., 0] += x2[..., 2]
    np.add(x2[..., 3], x2[..., 4], out=out[..., 1])
    out[..., 1] += x2[..., 5]
    np.add(x2[..., 6], x2[..., 7], out=out[..., 2])
    np.add(x2[..., 8], x2[..., 9], out=out[..., 3])
    return out


def _cargo_next_features(x: object, dt_s: float = models.CARGO_DT_S) -> Callable[[np.ndarray], np.ndarray]:
    """F(D(x, u)) for one state x (10,) under many inputs: ``phi_x(U)`` with U (m, 3) returns
    the (m, 4) features of the next states, the same bits as
    ``_cargo_features(models.cargo_step(broadcast_to(x, (m, 10)), U, dt_s))``. A few inputs go
    through the model's one-state pass (:func:`plant.models.cargo_step_at`) and the basis in
    Python floats, each squared norm summed left to right as ``_cargo_features`` sums it."""
    steps = models.cargo_step_at(x, dt_s)

    def phi_x(U: np.ndarray) -> np.ndarray:
        m = U.shape[0]
        if not (0 < m <= FEW_INPUTS and U.shape == (m, 3) and U.dtype is _FLOAT64):
            return _cargo_features(models.cargo_step(np.broadcast_to(x, (m, 10)), U, dt_s))
        F = []  # row after row (one flat list: the quickest to turn into an array)
        for px, py, pz, vx, vy, vz, et, ep, etd, epd in steps(U.tolist()):
            F += (px * px + py * py + pz * pz, vx * vx + vy * vy + vz * vz, et * et + ep * ep, etd * etd + epd * epd)
        return np.array(F, _FLOAT64).reshape(m, 4)

    return phi_x


def _cargo_sample_states(rng: np.random.Generator, count: int) -> np.ndarray:
    return _uniform(rng, count, [4.0] * 3 + [3.0] * 3 + [30 * DEG] * 2 + [120 * DEG] * 2)


def _cargo_sample_start(rng: np.random.Generator, count: int) -> np.ndarray:
    """3 m from the goal in a uniformly random direction, at rest, load hanging."""
    x = np.zeros((_count(count), 10))
    x[:, 0:3] = START_DISTANCE_M * _directions(rng, count)
    return x


def _cargo_success(x: object) -> np.ndarray:
    x = _states(x, 10, "cargo")
    return (
        (_norm(x[..., 0:3]) <= GOAL_POSITION_M)
        & (_norm(x[..., 3:6]) <= GOAL_SPEED_MPS)
        & (_norm(x[..., 6:8]) <= GOAL_SWING_RAD)
        & (_norm(x[..., 8:10]) <= GOAL_SWING_RATE_RADPS)
    )


def _swing(x: np.ndarray) -> np.ndarray:
    return _norm(x[..., 6:8])


def _cargo_distance(x: np.ndarray) -> np.ndarray:
    return _norm(x[..., 0:3])


def _cargo_task() -> Task:
    lim = np.full(3, QUADROTOR_ACCEL_MPS2)
    return Task(
        name="cargo",
        description="a quadrotor delivers a suspended load swing-free to the origin (CAFVI IV-B)",
        obs_names=CARGO_OBS,
        obs_units=CARGO_UNITS,
        cmd_names=CARGO_CMD,
        cmd_units=("m/s^2",) * 3,
        world="plant.quadrotor:QuadrotorWorld",
        learner="cafvi",
        plots=("swing",),
        gym_id="hil/CargoDelivery-v0",
        cmd_lo=readonly(-lim),
        cmd_hi=readonly(lim),
        model_step=functools.partial(models.cargo_step, dt_s=models.CARGO_DT_S),
        reward=_cargo_reward,
        features=_cargo_features,
        feature_names=("|p|^2", "|v|^2", "|eta|^2", "|eta_dot|^2"),
        sample_states=_cargo_sample_states,
        sample_start=_cargo_sample_start,
        success=_cargo_success,
        distance_m=_cargo_distance,
        swing_rad=_swing,
        next_features=_cargo_next_features,
    )


# ----------------------------------------------------------------------------- ground


def _ground_reward(x: object) -> np.ndarray:
    """ρ(x) = −‖p‖²."""
    return -_sq(_states(x, 4, "ground")[..., 0:2])


def _ground_features(x: object) -> np.ndarray:
    """F(x) = [‖p‖², ‖v‖²]."""
    x = _states(x, 4, "ground")
    return np.stack((_sq(x[..., 0:2]), _sq(x[..., 2:4])), axis=-1)


def _ground_sample_states(rng: np.random.Generator, count: int) -> np.ndarray:
    return _uniform(rng, count, [4.0, 4.0, 2.0, 2.0])


def _ground_sample_start(rng: np.random.Generator, count: int) -> np.ndarray:
    """3 m from the goal in a uniformly random planar direction, at rest."""
    angle = rng.uniform(0.0, 2 * math.pi, size=_count(count))
    x = np.zeros((angle.size, 4))
    x[:, 0], x[:, 1] = START_DISTANCE_M * np.cos(angle), START_DISTANCE_M * np.sin(angle)
    return x


def _ground_success(x: object) -> np.ndarray:
    x = _states(x, 4, "ground")
    return (_norm(x[..., 0:2]) <= GOAL_POSITION_M) & (_norm(x[..., 2:4]) <= GOAL_SPEED_MPS)


def _ground_distance(x: np.ndarray) -> np.ndarray:
    return _norm(x[..., 0:2])


def _ground_task() -> Task:
    lim = np.full(2, GROUND_ACCEL_MPS2)
    return Task(
        name="ground",
        description="a planar ground robot comes to rest at the origin",
        obs_names=GROUND_OBS,
        obs_units=GROUND_UNITS,
        cmd_names=GROUND_CMD,
        cmd_units=("m/s^2",) * 2,
        world="plant.ground:GroundWorld",
        plots=("path",),
        gym_id="hil/GroundRobot-v0",
        cmd_lo=readonly(-lim),
        cmd_hi=readonly(lim),
        model_step=functools.partial(models.ground_step, dt_s=models.CARGO_DT_S),
        reward=_ground_reward,
        features=_ground_features,
        feature_names=("|p|^2", "|v|^2"),
        sample_states=_ground_sample_states,
        sample_start=_ground_sample_start,
        success=_ground_success,
        distance_m=_ground_distance,
        swing_rad=None,
    )


# ----------------------------------------------------------------------------- rendezvous


def handover_offset(x: np.ndarray) -> np.ndarray:
    """Δ = p_q − L e_z − p_g: where the quadrotor is relative to the spot above the ground
    robot from which its hanging load rests on the hand-over point (0 at the goal)."""
    d = x[..., 0:3] - x[..., 10:13]
    d[..., 2] -= models.TETHER_M
    return d


def _rendezvous_reward(x: object) -> np.ndarray:
    """ρ(x) = −‖p_load − p_g‖² − c‖η‖² − c_v (‖v_q‖² + ‖v_g‖²): load-to-robot distance,
    swing and the robots' speeds (CAFVI Section IV-C)."""
    x = _states(x, 16, "rendezvous")
    gap = models.load_position(x) - x[..., 10:13]
    speeds = _sq(x[..., 3:6]) + _sq(x[..., 13:16])
    return -_sq(gap) - SWING_WEIGHT * _sq(x[..., 6:8]) - RENDEZVOUS_SPEED_WEIGHT * speeds


def _rendezvous_features(x: object) -> np.ndarray:
    """F(x) = [‖Δ‖², ‖v_q‖², ‖η‖², ‖η̇‖², ‖v_g‖²] with Δ from :func:`handover_offset`."""
    x = _states(x, 16, "rendezvous")
    return np.stack(
        (
            _sq(handover_offset(x)),
            _sq(x[..., 3:6]),
            _sq(x[..., 6:8]),
            _sq(x[..., 8:10]),
            _sq(x[..., 13:16]),
        ),
        axis=-1,
    )


def _rendezvous_next_features(x: object, dt_s: float = models.CARGO_DT_S) -> Callable[[np.ndarray], np.ndarray]:
    """F(D(x, u)) for one state x (16,) under many inputs: ``phi_x(U)`` with U (m, 5) returns
    the (m, 5) features of the next states, the same bits as
    ``_rendezvous_features(models.rendezvous_step(broadcast_to(x, (m, 16)), U, dt_s))``. A few
    inputs go through :func:`plant.models.rendezvous_step_at` and the basis in Python floats:
    Δ as :func:`handover_offset` takes it, each squared norm summed left to right as ``np.sum``
    sums a short axis."""
    steps = models.rendezvous_step_at(x, dt_s)
    L = models.TETHER_M

    def phi_x(U: np.ndarray) -> np.ndarray:
        m = U.shape[0]
        if not (0 < m <= FEW_INPUTS and U.shape == (m, 5) and U.dtype is _FLOAT64):
            return _rendezvous_features(models.rendezvous_step(np.broadcast_to(x, (m, 16)), U, dt_s))
        F = []
        for px, py, pz, vx, vy, vz, et, ep, etd, epd, gx, gy, gz, gvx, gvy, gvz in steps(U.tolist()):
            dx, dy, dz = px - gx, py - gy, pz - gz - L
            F += (dx * dx + dy * dy + dz * dz, vx * vx + vy * vy + vz * vz, et * et + ep * ep, etd * etd + epd * epd,
                  gvx * gvx + gvy * gvy + gvz * gvz)
        return np.array(F, _FLOAT64).reshape(m, 5)

    return phi_x


def _rendezvous_from_parts(ground: np.ndarray, offset: np.ndarray, rest: np.ndarray) -> np.ndarray:
    """Assemble 16-D states from ground [gx, gy, gvx, gvy], Δ (3) and [v_q, η, η̇] (7)."""
    x = np.zeros((ground.shape[0], 16))
    x[:, 10:12], x[:, 12] = ground[:, 0:2], HANDOVER_Z_M
    x[:, 13:15] = ground[:, 2:4]
    x[:, 0:3] = x[:, 10:13] + offset
    x[:, 2] += models.TETHER_M
    x[:, 3:10] = rest
    return x


def _rendezvous_sample_states(rng: np.random.Generator, count: int) -> np.ndarray:
    ground = _uniform(rng, count, [4.0, 4.0, 2.0, 2.0])
    offset = _uniform(rng, count, [4.0] * 3)
    rest = _uniform(rng, count, [3.0] * 3 + [30 * DEG] * 2 + [120 * DEG] * 2)
    return _rendezvous_from_parts(ground, offset, rest)


def _rendezvous_sample_start(rng: np.random.Generator, count: int) -> np.ndarray:
    """Ground robot at the origin, the quadrotor 3 m from its hand-over position in a
    uniformly random direction of the upper half space, both at rest, load hanging."""
    n = _count(count)
    offset = START_DISTANCE_M * _directions(rng, n, upper_half=True)
    return _rendezvous_from_parts(np.zeros((n, 4)), offset, np.zeros((n, 7)))


def _rendezvous_success(x: object) -> np.ndarray:
    """The cargo success set, relative to the ground robot, with the ground robot at rest too."""
    x = _states(x, 16, "rendezvous")
    return (
        (_norm(handover_offset(x)) <= GOAL_POSITION_M)
        & (_norm(x[..., 3:6]) <= GOAL_SPEED_MPS)
        & (_norm(x[..., 13:16]) <= GOAL_SPEED_MPS)
        & (_norm(x[..., 6:8]) <= GOAL_SWING_RAD)
        & (_norm(x[..., 8:10]) <= GOAL_SWING_RATE_RADPS)
    )


def _rendezvous_distance(x: np.ndarray) -> np.ndarray:
    return _norm(handover_offset(x))


def _rendezvous_task() -> Task:
    lim = np.array([QUADROTOR_ACCEL_MPS2] * 3 + [GROUND_ACCEL_MPS2] * 2)
    return Task(
        name="rendezvous",
        description="the quadrotor hands its load over to a moving ground robot (CAFVI IV-C)",
        obs_names=RENDEZVOUS_OBS,
        obs_units=RENDEZVOUS_UNITS,
        cmd_names=RENDEZVOUS_CMD,
        cmd_units=("m/s^2",) * 5,
        world="plant.rendezvous:RendezvousWorld",
        learner="cafvi",
        plots=("swing", "rendezvous"),
        gym_id="hil/Rendezvous-v0",
        cmd_lo=readonly(-lim),
        cmd_hi=readonly(lim),
        model_step=functools.partial(models.rendezvous_step, dt_s=models.CARGO_DT_S),
        reward=_rendezvous_reward,
        features=_rendezvous_features,
        feature_names=("|delta|^2", "|v_q|^2", "|eta|^2", "|eta_dot|^2", "|v_g|^2"),
        sample_states=_rendezvous_sample_states,
        sample_start=_rendezvous_sample_start,
        success=_rendezvous_success,
        distance_m=_rendezvous_distance,
        swing_rad=_swing,
        next_features=_rendezvous_next_features,
    )


# The built-ins, registered under the ``hil.tasks`` entry-point group (pyproject.toml) as a
# user's tasks are: plant.registry finds them there.
cargo = _cargo_task()
ground = _ground_task()
rendezvous = _rendezvous_task()

