"""The LMDP navigation controller for the quadruped: its state, its action and its policy.

The LMDP paper (Sec. IV) walks the Spring Dog to landmarks with the policies of eq. (13)
(primitive), eq. (16)-(17) (composite) and eq. (18) (value-weighted composite) on top of a
CPG. This module is the controller-process side of that experiment: pure numpy, fed only
by the plant's messages (x = [θ_hip (4), p (2)]), answering with hip offsets u (4).

**LMDP state.** s = [p_x, p_y, ψ̂]: the position and the walking direction ψ̂, estimated
by the controller as the direction of the displacement over the last gait cycle
(:func:`heading_estimate`). The paper's x = [θ_hip, p] is not Markov on this robot: where
it ends depends on its heading, which x does not contain, while the hip angles follow
θ_CPG + u (position servos) and say nothing about it.

**LMDP action.** ``action="turn"`` (the default): one number a, held for one LMDP step of
``decision_ticks`` control ticks (default one gait cycle); the command is the turn pattern
u = ``turn_scale_rad``·a·[+1, -1, -1, +1] (legs fl, fr, hl, hr; :func:`turn_command`): one
trot diagonal's hips forward, the other's back, which turns the robot left for a > 0 (see
``plant.quadruped``). Why this action:

* *Control-affine.* The heading response to the turn pattern is odd in a, so the linear B
  of eq. (22) describes it; the response to per-side stride gains is even in the gain (both
  signs turn the robot the same way), which no linear B can describe.
* *Ramped.* A step change of the hip offsets mid-stride makes a foot slip in a direction set
  by the gait phase, so each decision's change is spread over ``ramp_ticks`` ticks (default
  5, half a stride): the command goes linearly from the previous action to the new one (a
  first-order hold of the same step-wise action), and the response does not depend on the
  phase (``tests/hil/test_experiment_quadruped.py`` checks both on the robot).
* *Authority.* Larger offsets do not turn faster but slow the walk, so a = ±1 maps to the
  plant's bound, 0.35 rad.

The measurements behind these choices are in the dated decision notes of
``docs/quadruped.md``. The other kinds stay available: ``"stride_gain"`` (a = (a_L, a_R),
u = [a_L θ_fl, a_R θ_fr, a_L θ_hl, a_R θ_hr], :func:`stride_command`) and ``"side_offset"``
(constant hip offsets per side, the paper's u restricted to two values).

**Policy.** a(s) = Σ base terms + correction (:class:`WalkerPolicy`). A term is one of the
paper's policies on learned desirabilities z = Wφ(s): ``"primitive"`` (eq. 13),
``"composite"`` (eq. 16-17) or ``"value_weighted"`` (eq. 18), each σ² Bᵀ ∂(·)/∂s with the
constant B of eq. (22). The base is the "passive dynamics" the correction was learned
against: nothing (CPG only), or the composite policy when the composite replaces the CPG
as the base controller (the paper's u'*_z). Where a term's desirability is not positive
(far from the data of a linear approximator), the term contributes 0 and the decision is
flagged: the controller falls back to its base.

**Exploration.** The applied action is ã = a(s) + ε, ε ~ N(0, σ²/h I) (eq. 2 discretised,
eq. 3), clipped to ±``a_max``; ε comes from a seeded generator, so the same observations
and seed give the same decisions: :func:`replay` recomputes an episode's decisions from
the plant's log, which is how the learner gets its data in one process or two.

Why one module: the state estimate, the action's command, the policy and the controller are
one decision, the one :func:`replay` recomputes from the plant's log; they change together
or the replayed decisions stop being the controller's.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Sequence

import numpy as np

from controller import lmdp

__all__ = [
    "STATE_NAMES",
    "ACTION_NAMES",
    "ACTION_NAMES_BY_KIND",
    "TURN_PATTERN",
    "turn_command",
    "TERM_KINDS",
    "WalkerSpec",
    "heading_estimate",
    "stride_command",
    "PolicyTerm",
    "WalkerPolicy",
    "Decision",
    "WalkerController",
    "replay",
    "decision_arrays",
    "state_from_positions",
]

STATE_NAMES = ("p_x_m", "p_y_m", "psi_hat_rad")
TERM_KINDS = ("primitive", "composite", "value_weighted")
#: The LMDP action's components for each action kind (see the module docstring).
ACTION_NAMES_BY_KIND = {"turn": ("a_turn",), "stride_gain": ("a_left", "a_right"), "side_offset": ("a_left", "a_right")}
ACTION_KINDS = tuple(ACTION_NAMES_BY_KIND)
#: The action names of the default kind ("turn").
ACTION_NAMES = ACTION_NAMES_BY_KIND["turn"]
#: u = s·TURN_PATTERN turns the robot left for s > 0 (legs fl, fr, hl, hr; the same pattern
#: as ``plant.quadruped.TURN_PATTERN``, repeated here because the controller may not import the plant).
TURN_PATTERN = (1.0, -1.0, -1.0, 1.0)
N_STATE = len(STATE_NAMES)
OBS_DIM = 6  # [θ_hip (4), p (2)]
CMD_DIM = 4


def _positive(name: str, value: Any) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name}={value!r}: expected a positive finite number") from None
    if not (math.isfinite(v) and v > 0):
        raise ValueError(f"{name}={value!r}: expected a positive finite number")
    return v


def _canonical(a) -> np.ndarray:
    """A read-only float64 copy with plain C strides (stride of a length-1 axis included).

    numpy's matmul / einsum may pick a different kernel, and so round differently in the last
    bit, for equal values in a different memory layout (a transposed B, a broadcast row of W).
    The controller process rebuilds its policy from JSON; canonical layouts make it compute
    bit-identically to the in-process replay, which the experiment checks every episode.
    """
    src = np.asarray(a, dtype=float)
    out = np.empty(src.shape, dtype=float)
    out[...] = src
    out.setflags(write=False)
    return out


def _count(name: str, value: Any, lo: int = 1) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < lo:
        raise ValueError(f"{name}={value!r}: expected an integer >= {lo}")
    return int(value)


@dataclass(frozen=True)
class WalkerSpec:
    """How observations become LMDP states and actions become commands.

    ``rate_hz``: control rate (ticks per second) the controller expects.
    ``decision_ticks``: control ticks per LMDP step; the step is h = decision_ticks / rate_hz
    (default 10 at 10 Hz = 1 s, one stride of the 1 Hz CPG).
    ``heading_window_ticks``: ψ̂ is the direction of p_k - p_(k - window) (default one stride,
    which cancels the trot's periodic sway); before the window fills, ψ̂ = ``initial_heading_rad``.
    ``a_max``: bound on each action component. ``action``: the action kind (module docstring);
    ``turn_scale_rad``: the turn pattern's hip offset for a = 1; ``offset_scale_rad``: the
    side offset for a = 1. ``ramp_ticks``: a decision's change of the action reaches the
    command linearly over this many ticks (1: at once; must not exceed ``decision_ticks``).
    """

    rate_hz: float = 10.0
    decision_ticks: int = 10
    heading_window_ticks: int = 10
    a_max: float = 1.0
    initial_heading_rad: float = 0.0
    action: str = "turn"
    offset_scale_rad: float = 0.2
    turn_scale_rad: float = 0.35
    ramp_ticks: int = 5

    def __post_init__(self) -> None:
        if self.action not in ACTION_KINDS:
            raise ValueError(f"action={self.action!r}: expected one of {', '.join(ACTION_KINDS)}")
        _positive("offset_scale_rad", self.offset_scale_rad)
        _positive("turn_scale_rad", self.turn_scale_rad)
        _count("ramp_ticks", self.ramp_ticks)
        if self.ramp_ticks > self.decision_ticks:
            raise ValueError(f"ramp_ticks={self.ramp_ticks}: expected at most decision_ticks={self.decision_ticks} "
                             "(a ramp must end within its step)")
        _positive("rate_hz", self.rate_hz)
        _count("decision_ticks", self.decision_ticks)
        _count("heading_window_ticks", self.heading_window_ticks)
        _positive("a_max", self.a_max)
        if not math.isfinite(self.initial_heading_rad):
            raise ValueError(f"initial_heading_rad={self.initial_heading_rad!r}: expected a finite angle in rad")

    @property
    def h_s(self) -> float:
        """The LMDP step h, s."""
        return self.decision_ticks / self.rate_hz

    @property
    def action_names(self) -> tuple[str, ...]:
        return ACTION_NAMES_BY_KIND[self.action]

    @property
    def n_action(self) -> int:
        """N_u, the number of action components."""
        return len(self.action_names)

    def to_dict(self) -> dict:
        return {k: getattr(self, k) for k in ("rate_hz", "decision_ticks", "heading_window_ticks", "a_max", "initial_heading_rad",
                                               "action", "offset_scale_rad", "turn_scale_rad", "ramp_ticks")}

    def command(self, a, theta_hip, u_max) -> np.ndarray:
        """The hip offsets for action a: :func:`turn_command`, :func:`stride_command`, or
        ``offset_scale_rad``·a per side."""
        if self.action == "turn":
            return turn_command(a, self.turn_scale_rad, u_max)
        if self.action == "stride_gain":
            return stride_command(a, theta_hip, u_max)
        u = self.offset_scale_rad * np.array([a[0], a[1], a[0], a[1]], dtype=float)
        return np.clip(u, -np.asarray(u_max, dtype=float), np.asarray(u_max, dtype=float))


def heading_estimate(p_now, p_then, fallback_rad: float) -> float:
    """ψ̂ = atan2 of the displacement p_now - p_then (walking direction), or ``fallback_rad``
    when the robot has not moved (displacement below 1 mm)."""
    dx = float(p_now[0]) - float(p_then[0])
    dy = float(p_now[1]) - float(p_then[1])
    if dx * dx + dy * dy < 1e-6:
        return float(fallback_rad)
    return math.atan2(dy, dx)


def state_from_positions(P, k: int, spec: WalkerSpec) -> np.ndarray:
    """s = [p_x, p_y, ψ̂] at tick k from the positions P (n, 2) of ticks 0..n-1 (as the
    controller computes it online)."""
    P = np.asarray(P, dtype=float)
    k = int(k)
    j = k - spec.heading_window_ticks
    psi = spec.initial_heading_rad if j < 0 else heading_estimate(P[k], P[j], spec.initial_heading_rad)
    return np.array([P[k, 0], P[k, 1], psi])


def turn_command(a, scale_rad: float, u_max) -> np.ndarray:
    """u = scale_rad·a·TURN_PATTERN = scale_rad·a·[+1, -1, -1, +1], clipped to ±u_max."""
    u = float(scale_rad) * float(np.asarray(a, dtype=float).reshape(-1)[0]) * np.asarray(TURN_PATTERN)
    return np.clip(u, -np.asarray(u_max, dtype=float), np.asarray(u_max, dtype=float))


def stride_command(a, theta_hip, u_max) -> np.ndarray:
    """u = [a_L θ_fl, a_R θ_fr, a_L θ_hl, a_R θ_hr], clipped to ±u_max (legs fl, fr, hl, hr)."""
    a_l, a_r = float(a[0]), float(a[1])
    th = np.asarray(theta_hip, dtype=float)
    u = np.array([a_l * th[0], a_r * th[1], a_l * th[2], a_r * th[3]])
    return np.clip(u, -np.asarray(u_max, dtype=float), np.asarray(u_max, dtype=float))


# --------------------------------------------------------------------------- policy


@dataclass(frozen=True, eq=False)
class PolicyTerm:
    """One policy of the paper on desirabilities z_i = W[i]ᵀφ(s).

    ``kind``: "primitive" (eq. 13, W has one row), "composite" (eq. 16-17 with task weights
    ``w_mix``) or "value_weighted" (eq. 18 with weights ``w_mix``). ``W`` (N, N_z).
    """

    kind: str
    W: np.ndarray
    w_mix: np.ndarray | None = None

    def __post_init__(self) -> None:
        if self.kind not in TERM_KINDS:
            raise ValueError(f"kind={self.kind!r}: expected one of {', '.join(TERM_KINDS)}")
        W = np.asarray(self.W, dtype=float)
        if W.ndim == 1:
            W = W.reshape(1, -1)
        if W.ndim != 2 or W.shape[0] < 1 or not np.all(np.isfinite(W)):
            raise ValueError(f"W: expected a finite (N_tasks, N_z) array, got shape {np.shape(self.W)}")
        if self.kind == "primitive" and W.shape[0] != 1:
            raise ValueError(f"W: a primitive term has one row of basis weights, got {W.shape[0]}")
        object.__setattr__(self, "W", _canonical(W))
        if self.kind == "primitive":
            object.__setattr__(self, "w_mix", None)
            return
        if self.w_mix is None:
            raise ValueError(f"w_mix: required for a {self.kind} term (one weight per primitive)")
        w = np.asarray(self.w_mix, dtype=float)
        if w.shape != (W.shape[0],) or not np.all(np.isfinite(w)):
            raise ValueError(f"w_mix: expected {W.shape[0]} finite weights, got {np.shape(self.w_mix)}")
        object.__setattr__(self, "w_mix", _canonical(w))

    def action(self, basis: lmdp.GaussianBasis, B: np.ndarray, sigma: float, s: np.ndarray, z_floor: float) -> np.ndarray | None:
        """This term's action at state s (N_A,), or None where its desirability is <= z_floor."""
        Z = self.W @ basis(s)
        if self.kind == "primitive":
            if not Z[0] > z_floor:
                return None
            return lmdp.primitive_policy(basis, self.W[0], B, sigma, s)
        if self.kind == "composite":
            if not float(self.w_mix @ Z) > z_floor:
                return None
            return lmdp.composite_policy(basis, self.W, self.w_mix, B, sigma, s)
        active = self.w_mix != 0
        if not np.all(Z[active] > z_floor):
            return None
        return lmdp.value_weighted_policy(basis, self.W, self.w_mix, B, sigma, s)

    def to_dict(self) -> dict:
        return {"kind": self.kind, "W": self.W.tolist(), "w_mix": None if self.w_mix is None else self.w_mix.tolist()}

    @classmethod
    def from_dict(cls, d: dict) -> "PolicyTerm":
        return cls(kind=d["kind"], W=np.asarray(d["W"], dtype=float), w_mix=d.get("w_mix"))


@dataclass(frozen=True, eq=False)
class WalkerPolicy:
    """a(s) = Σ ``base`` terms + ``correction`` (each σ² Bᵀ ∂(·)/∂s), on one ``basis``.

    ``B`` (3, N_u): the input matrix of s (eq. 22); ``sigma``: the noise scale σ of eq. (2)
    (the exploration noise per LMDP step is σ/√h). ``correction``: the term being learned
    against the base (None: not learned yet). ``z_floor``: a term whose desirability is not
    above it contributes nothing at that state.
    """

    basis: lmdp.GaussianBasis
    B: np.ndarray
    sigma: float
    base: tuple[PolicyTerm, ...] = ()
    correction: PolicyTerm | None = None
    z_floor: float = 1e-12

    def __post_init__(self) -> None:
        if not isinstance(self.basis, lmdp.GaussianBasis):
            raise ValueError(f"basis: expected a controller.lmdp.GaussianBasis, got {type(self.basis).__name__}")
        if self.basis.n_state != N_STATE:
            raise ValueError(f"basis: expected bases over the {N_STATE}-D state {STATE_NAMES}, got {self.basis.n_state}-D")
        object.__setattr__(self, "basis", lmdp.GaussianBasis(centres=_canonical(self.basis.centres),
                                                             precisions=_canonical(self.basis.precisions)))
        B = np.asarray(self.B, dtype=float)
        if B.ndim != 2 or B.shape[0] != N_STATE or B.shape[1] < 1 or not np.all(np.isfinite(B)):
            raise ValueError(f"B: expected a finite ({N_STATE}, N_u) input matrix, got shape {np.shape(self.B)}")
        object.__setattr__(self, "B", _canonical(B))
        object.__setattr__(self, "sigma", _positive("sigma", self.sigma))
        object.__setattr__(self, "base", tuple(self.base))
        for t in self.base + ((self.correction,) if self.correction is not None else ()):
            if not isinstance(t, PolicyTerm):
                raise ValueError(f"base/correction: expected PolicyTerm objects, got {type(t).__name__}")
            if t.W.shape[1] != self.basis.n_features:
                raise ValueError(f"{t.kind} term: W has {t.W.shape[1]} columns, expected {self.basis.n_features} (one per basis)")
        if not (math.isfinite(self.z_floor) and self.z_floor >= 0):
            raise ValueError(f"z_floor={self.z_floor!r}: expected a finite number >= 0")

    @property
    def n_action(self) -> int:
        """N_u, the number of action components (columns of B)."""
        return self.B.shape[1]

    def parts(self, s) -> tuple[np.ndarray, np.ndarray, int]:
        """(base action, correction action, number of terms that fell back to 0) at s."""
        s = np.asarray(s, dtype=float)
        base = np.zeros(self.n_action)
        fallbacks = 0
        for t in self.base:
            a = t.action(self.basis, self.B, self.sigma, s, self.z_floor)
            if a is None:
                fallbacks += 1
            else:
                base += a
        corr = np.zeros(self.n_action)
        if self.correction is not None:
            a = self.correction.action(self.basis, self.B, self.sigma, s, self.z_floor)
            if a is None:
                fallbacks += 1
            else:
                corr = np.asarray(a, dtype=float)
        return base, corr, fallbacks

    def __call__(self, s) -> np.ndarray:
        base, corr, _ = self.parts(s)
        return base + corr

    def with_correction(self, correction: PolicyTerm | None) -> "WalkerPolicy":
        return WalkerPolicy(self.basis, self.B, self.sigma, self.base, correction, self.z_floor)

    def to_dict(self) -> dict:
        return {
            "centres": self.basis.centres.tolist(),
            "precisions": self.basis.precisions.tolist(),
            "B": self.B.tolist(),
            "sigma": self.sigma,
            "base": [t.to_dict() for t in self.base],
            "correction": None if self.correction is None else self.correction.to_dict(),
            "z_floor": self.z_floor,
        }

    @classmethod
    def from_dict(cls, d: dict) -> "WalkerPolicy":
        basis = lmdp.GaussianBasis(centres=np.asarray(d["centres"], dtype=float), precisions=np.asarray(d["precisions"], dtype=float))
        corr = d.get("correction")
        return cls(
            basis=basis,
            B=np.asarray(d["B"], dtype=float),
            sigma=float(d["sigma"]),
            base=tuple(PolicyTerm.from_dict(t) for t in d.get("base", [])),
            correction=None if corr is None else PolicyTerm.from_dict(corr),
            z_floor=float(d.get("z_floor", 1e-12)),
        )


# --------------------------------------------------------------------------- controller


@dataclass(frozen=True)
class Decision:
    """One LMDP step taken at control tick ``tick``: state ``s`` (3,), the ``base`` and
    ``correction`` actions (N_u,), ``applied`` ã = clip(base + correction + ε), and how many
    terms fell back to 0 (``fallbacks``)."""

    tick: int
    s: np.ndarray
    base: np.ndarray
    correction: np.ndarray
    applied: np.ndarray
    fallbacks: int


class WalkerController:
    """The controller process's view of the experiment: ``reset(info)`` / ``act(obs, t_s)``.

    ``policy``: a :class:`WalkerPolicy`, or None for the CPG alone (a = 0 + ε, the passive
    dynamics of the paper). ``noise_std``: σ/√h, the std of ε per LMDP step (0: none).
    ``noise_seed``: seed of ε. Decisions are kept in ``decisions`` (oldest first).
    """

    def __init__(self, policy: WalkerPolicy | None, spec: WalkerSpec = WalkerSpec(), *, noise_std: float = 0.0, noise_seed: int = 0) -> None:
        if policy is not None and not isinstance(policy, WalkerPolicy):
            raise ValueError(f"policy: expected a WalkerPolicy or None, got {type(policy).__name__}")
        if not isinstance(spec, WalkerSpec):
            raise ValueError(f"spec: expected a WalkerSpec, got {type(spec).__name__}")
        noise_std = float(noise_std)
        if not (math.isfinite(noise_std) and noise_std >= 0):
            raise ValueError(f"noise_std={noise_std!r}: expected a finite number >= 0")
        if policy is not None and policy.n_action != spec.n_action:
            raise ValueError(f"policy: its B has {policy.n_action} action columns, but the {spec.action!r} action has "
                             f"{spec.n_action} ({', '.join(spec.action_names)})")
        self.policy, self.spec, self.noise_std, self.noise_seed = policy, spec, noise_std, int(noise_seed)
        self.u_max = np.full(CMD_DIM, np.inf)
        self.reset(None)

    def reset(self, info: dict | None) -> None:
        if info is not None:
            obs_names, cmd_names = list(info.get("obs_names", [])), list(info.get("cmd_names", []))
            if len(obs_names) != OBS_DIM or len(cmd_names) != CMD_DIM:
                raise ValueError(
                    f"info: expected the quadruped's {OBS_DIM} observations [θ_hip (4), p (2)] and {CMD_DIM} hip "
                    f"offsets, got obs_names={obs_names} cmd_names={cmd_names}"
                )
            rate = float(info.get("rate_hz", self.spec.rate_hz))
            if abs(rate - self.spec.rate_hz) > 1e-9 * self.spec.rate_hz:
                raise ValueError(f"info rate_hz={rate}: this controller was built for {self.spec.rate_hz} Hz (WalkerSpec.rate_hz)")
            self.u_max = np.minimum(np.abs(np.asarray(info["cmd_lo"], dtype=float)), np.abs(np.asarray(info["cmd_hi"], dtype=float)))
        self._rng = np.random.default_rng(self.noise_seed)
        self._positions: dict[int, np.ndarray] = {}
        self._a = np.zeros(self.spec.n_action)
        self._a_prev = np.zeros(self.spec.n_action)
        self._decided_at = 0
        self._next_decision = 0
        self.decisions: list[Decision] = []

    def state(self, k: int) -> np.ndarray:
        """s at tick k from the positions seen so far (ψ̂ needs p at k - window)."""
        p = self._positions[k]
        then = self._positions.get(k - self.spec.heading_window_ticks)
        psi = self.spec.initial_heading_rad if then is None else heading_estimate(p, then, self.spec.initial_heading_rad)
        return np.array([p[0], p[1], psi])

    def act(self, observation, t_s: float) -> np.ndarray:
        x = np.asarray(observation, dtype=float)
        if x.shape != (OBS_DIM,):
            raise ValueError(f"observation has shape {x.shape}: expected ({OBS_DIM},) = [θ_hip (4), p (2)]")
        k = int(round(float(t_s) * self.spec.rate_hz))
        self._positions[k] = x[4:6].copy()
        for old in [j for j in self._positions if j < k - self.spec.heading_window_ticks]:
            del self._positions[old]
        if k >= self._next_decision:
            self._a_prev = self._a
            self._decide(k)
            self._decided_at = k
            self._next_decision = k + self.spec.decision_ticks
        return self.spec.command(self.commanded_action(k), x[:4], self.u_max)

    def commanded_action(self, k: int) -> np.ndarray:
        """The action in the command at tick k: the last decision's, reached linearly from the
        one before over ``spec.ramp_ticks`` ticks (the decision tick itself is the first)."""
        level = min(1.0, (k - self._decided_at + 1) / self.spec.ramp_ticks)
        if level >= 1.0:
            return self._a
        return self._a_prev + (self._a - self._a_prev) * level

    def _decide(self, k: int) -> None:
        s = self.state(k)
        if self.policy is None:
            base, corr, fallbacks = np.zeros(self.spec.n_action), np.zeros(self.spec.n_action), 0
        else:
            base, corr, fallbacks = self.policy.parts(s)
        eps = self._rng.standard_normal(self.spec.n_action) * self.noise_std
        applied = np.clip(base + corr + eps, -self.spec.a_max, self.spec.a_max)
        self._a = applied
        self.decisions.append(Decision(k, s, base, corr, applied, fallbacks))


def replay(controller: WalkerController, X_obs, info: dict | None = None) -> tuple[list[Decision], np.ndarray]:
    """Feed the logged observations X_obs (n, 6), tick k at t = k / rate, to a fresh reset of
    ``controller``; return its decisions and the commands it answered (n, 4).

    The controller is deterministic in its observations and seed, so this recomputes what
    the controller process did from the plant's log alone.
    """
    X = np.asarray(X_obs, dtype=float)
    if X.ndim != 2 or X.shape[1] != OBS_DIM:
        raise ValueError(f"X_obs: expected shape (n, {OBS_DIM}), got {X.shape}")
    controller.reset(info)
    U = np.array([controller.act(x, k / controller.spec.rate_hz) for k, x in enumerate(X)]).reshape(len(X), CMD_DIM)
    return list(controller.decisions), U


def decision_arrays(decisions: Sequence[Decision], n_action: int | None = None) -> dict[str, np.ndarray]:
    """Decisions as arrays: tick (n,), s (n, 3), base, correction, applied (n, N_u), fallbacks (n,).

    ``n_action``: N_u, needed only to shape an empty list (default: from the decisions, else 1)."""
    if n_action is None:
        n_action = len(decisions[0].applied) if decisions else 1
    n_u = _count("n_action", n_action)
    return {
        "tick": np.array([d.tick for d in decisions], dtype=int),
        "s": np.array([d.s for d in decisions]).reshape(-1, N_STATE),
        "base": np.array([d.base for d in decisions]).reshape(-1, n_u),
        "correction": np.array([d.correction for d in decisions]).reshape(-1, n_u),
        "applied": np.array([d.applied for d in decisions]).reshape(-1, n_u),
        "fallbacks": np.array([d.fallbacks for d in decisions], dtype=int),
    }
