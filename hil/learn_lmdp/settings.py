"""The settings of the quadruped's LMDP learning (LMDP paper Sec. IV): one frozen dataclass, validated
once, and the names of the four composite-task policies.

One :class:`ExperimentConfig` sets one run of the paper's protocol: what ``hil learn --task
quadruped`` learns with (its defaults) and what ``hil experiment quadruped`` repeats and
measures (``runs``, the evaluation episodes, the bootstrap). The walker's defaults (rate,
action bound and kind, ramp) are :class:`controller.lmdp_quadruped.WalkerSpec`'s own.
"""

from __future__ import annotations

import dataclasses
import itertools
import json
import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from controller import lmdp
from controller.lmdp_quadruped import WalkerSpec
from plant.quadruped import HopfConfig
from plant.quadruped_tasks import (COMPOSITE_WEIGHTS, LAYOUTS, Q_PER_S, TERMINAL_WIDTH_M, NavigationTask, composite_task,
                                   primitive_tasks)

#: The policies of the composite task: the paper's four, and eq. (14)'s weights in eq. (18) as a reference row.
POLICIES = ("composite", "composite+learning", "scratch", "value-weighted", "value-weighted-eq14")
#: The two that learn on the composite task (the others are fixed once the primitives are learned).
LEARNING = ("composite+learning", "scratch")
LABEL = {
    "cpg": "CPG only",
    "composite": "composite u'_z (eq. 16)",
    "composite+learning": "composite + learning u'*_z",
    "scratch": "from scratch u*_z",
    "value-weighted": "value-weighted u'_v (eq. 18), searched weights",
    "value-weighted-eq14": "value-weighted u'_v (eq. 18), eq. 14's weights",
}


@dataclass(frozen=True)
class ExperimentConfig:
    """Sizes, rates and learning settings. Times in s, rates in Hz.

    ``noise_std``: exploration std of the action per LMDP step, σ/√h (σ of eq. 2); why 0.8:
    ``plant.quadruped_tasks`` and the Markdown's "How this differs from the paper".
    ``stride_ticks``: control ticks per gait cycle (None: from the world's CPG frequency);
    an LMDP step is ``strides_per_step`` cycles. ``basis_lo`` / ``basis_hi`` / ``basis_n``:
    the grid of Gaussian bases over s = [p_x, p_y, ψ̂] (centres per axis, width one
    spacing), covering where passive walks go with a margin, with about the terminal width
    between p_y centres; ``basis_study`` compares it with other grids by held-out error.
    ``ridge``: added to A before solving (bases the data have not reached get z ≈ 0, and
    the policy falls back to its base there).
    ``primitive_episodes``: episodes each primitive task learns from, on its own task (LMDP
    paper Sec. IV-B: "the Spring Dog learns to approach one of landmarks in the primitive
    task"): its own A and b (eq. 20-21), its own episodes, flown with its current policy and
    reweighted to the CPG's dynamics; B (eq. 22) from the passive (held) episodes of all three.
    ``hold_episodes``: a learner flies its base (the CPG, or the composite for u'*_z) until it
    has this many episodes; only then does its correction enter the policy it flies and the
    one it is evaluated with. Why: the LSTD solve w = A⁻¹b has no prior, and a correction fitted
    from 5 episodes made episodes 6-10 worse than the base (issue 28); the held episodes are
    samples of the base itself (ρ = 1).
    ``checkpoints``: the learning episodes after which the two composite-task learners are
    evaluated on the paired set (0, the base, is always evaluated; checkpoints beyond
    ``composite_episodes`` are dropped, the last episode is always one);
    ``paired_episodes``: the paired evaluation set, the same starts and noise seeds for every
    policy and checkpoint of a run (Fig. 8-9 are drawn from these episodes).
    ``layout``: the landmarks (``plant.quadruped_tasks.LAYOUTS``: "paper", or "headroom" with
    the CPG's end point far from the composite target).
    ``value_grid``: the exhaustive search of the value-weighted weights (eq. 18): every
    (w_1, w_2, w_3) with w_i from ``value_grid[i]``, except all zero, each flown
    ``value_search_episodes`` times on the search's own starts and noise (not the paired
    set it is judged on); the lowest mean task cost of the composite task wins. ``heldout_folds``: folds of the
    cross-validation that reports the desirability fits' held-out error.
    ``bootstrap_samples``: resamples of the runs for the confidence intervals.
    ``physics_hz``: 250 Hz, 4x faster than the plant's default 1 kHz and above its
    stability limit (``QuadrupedWorld.min_physics_hz``); both modes use the same rate.
    """

    runs: int = 10
    primitive_episodes: int = 20
    hold_episodes: int = 10
    eval_episodes: int = 3
    composite_episodes: int = 40
    checkpoints: tuple[int, ...] = (5, 10, 20, 40)
    paired_episodes: int = 8
    value_grid: tuple[tuple[float, ...], ...] = ((0.0, 0.5, 1.0, 2.0), (0.0, 0.5, 1.0, 2.0), (0.0,))
    value_search_episodes: int = 3
    layout: str = "paper"
    heldout_folds: int = 5
    bootstrap_samples: int = 2000
    rate_hz: float = WalkerSpec.rate_hz
    physics_hz: float = 250.0
    stride_ticks: int | None = None
    strides_per_step: int = 1
    max_episode_s: float = 20.0
    noise_std: float = 0.8
    a_max: float = WalkerSpec.a_max
    action: str = WalkerSpec.action
    ramp_ticks: int = WalkerSpec.ramp_ticks
    basis_lo: tuple[float, float, float] = (0.0, -0.45, -0.4)
    basis_hi: tuple[float, float, float] = (1.5, 0.45, 0.4)
    basis_n: tuple[int, int, int] = (4, 7, 5)
    ridge: float = 1e-3
    weights: tuple[float, float, float] = COMPOSITE_WEIGHTS
    q_per_s: float = Q_PER_S
    terminal_width_m: float = TERMINAL_WIDTH_M
    seed: int = 0
    two_process: bool = False
    jobs: int = 1

    def __post_init__(self) -> None:
        for name in ("runs", "primitive_episodes", "composite_episodes", "paired_episodes",
                     "value_search_episodes", "strides_per_step", "jobs", "ramp_ticks",
                     "bootstrap_samples"):
            _int_at_least(name, getattr(self, name), 1)
        _int_at_least("eval_episodes", self.eval_episodes, 0)
        _int_at_least("hold_episodes", self.hold_episodes, 1)
        if self.hold_episodes > self.primitive_episodes:
            raise ValueError(f"hold_episodes={self.hold_episodes}: expected at most primitive_episodes={self.primitive_episodes} "
                             "(B is estimated from the held, passive, episodes)")
        if (not isinstance(self.checkpoints, tuple) or not self.checkpoints
                or any(isinstance(c, bool) or not isinstance(c, int) or c < 1 for c in self.checkpoints)):
            raise ValueError(f"checkpoints={self.checkpoints!r}: expected episode counts >= 1")
        if self.layout not in LAYOUTS:
            raise ValueError(f"layout={self.layout!r}: expected one of {', '.join(LAYOUTS)}")
        if self.stride_ticks is not None:
            _int_at_least("stride_ticks", self.stride_ticks, 1)
        _int_at_least("seed", self.seed, 0)
        for name in ("rate_hz", "physics_hz", "max_episode_s", "noise_std", "a_max", "terminal_width_m"):
            v = getattr(self, name)
            if isinstance(v, bool) or not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ValueError(f"{name}={v!r}: expected a positive number")
        ratio = self.physics_hz / self.rate_hz
        if abs(ratio - round(ratio)) > 1e-9:
            raise ValueError(f"physics_hz={self.physics_hz} / rate_hz={self.rate_hz} = {ratio:g}: expected a whole number of physics steps per tick")
        if (len(self.value_grid) != 3 or any(not axis for axis in self.value_grid)
                or any(not (math.isfinite(c) and c >= 0) for axis in self.value_grid for c in axis)
                or not self.value_candidates()):
            raise ValueError(f"value_grid={self.value_grid!r}: expected 3 non-empty tuples of weights >= 0, "
                             "not only zeros (one per primitive, eq. 18)")
        _int_at_least("heldout_folds", self.heldout_folds, 2)
        if not (isinstance(self.ridge, (int, float)) and math.isfinite(self.ridge) and self.ridge >= 0):
            raise ValueError(f"ridge={self.ridge!r}: expected a finite number >= 0")
        if len(self.basis_n) != 3 or any(int(n) < 1 for n in self.basis_n):
            raise ValueError(f"basis_n={self.basis_n!r}: expected 3 centre counts >= 1 (p_x, p_y, ψ̂)")
        if len(self.weights) != 3 or any(not (math.isfinite(w) and w >= 0) for w in self.weights):
            raise ValueError(f"weights={self.weights!r}: expected 3 composite weights >= 0 (eq. 14)")
        if not (isinstance(self.q_per_s, (int, float)) and math.isfinite(self.q_per_s) and self.q_per_s >= 0):
            raise ValueError(f"q_per_s={self.q_per_s!r}: expected a state cost rate >= 0 per second")
        WalkerSpec(action=self.action)  # validates the action kind

    @property
    def ticks_per_stride(self) -> int:
        """Control ticks per gait cycle: ``stride_ticks``, or 1/f of the world's default CPG."""
        if self.stride_ticks is not None:
            return self.stride_ticks
        return max(1, round(self.rate_hz / HopfConfig().gait_hz))

    @property
    def spec(self) -> WalkerSpec:
        n = self.ticks_per_stride
        return WalkerSpec(rate_hz=self.rate_hz, decision_ticks=n * self.strides_per_step, heading_window_ticks=n,
                          a_max=self.a_max, action=self.action, ramp_ticks=min(self.ramp_ticks, n * self.strides_per_step))

    @property
    def sigma(self) -> float:
        """σ of eq. (2): the per-step noise std is σ/√h."""
        return self.noise_std * math.sqrt(self.spec.h_s)

    def basis(self) -> lmdp.GaussianBasis:
        return lmdp.grid_basis(self.basis_lo, self.basis_hi, np.array(self.basis_n, dtype=int))

    def tasks(self) -> tuple[tuple[NavigationTask, ...], NavigationTask]:
        """(the three primitives, the composite) with this configuration's layout, q and width."""
        L = LAYOUTS[self.layout]
        return (primitive_tasks(L, width_m=self.terminal_width_m, q_per_s=self.q_per_s),
                composite_task(self.weights, L, width_m=self.terminal_width_m, q_per_s=self.q_per_s))

    def eval_checkpoints(self) -> list[int]:
        """The learning episodes after which the learners are evaluated: 0 (the base), the
        ``checkpoints`` within ``composite_episodes``, and ``composite_episodes``."""
        return sorted({0, self.composite_episodes} | {c for c in self.checkpoints if c <= self.composite_episodes})

    def value_candidates(self) -> list[tuple[float, float, float]]:
        """Every weight vector of ``value_grid`` except all zero, in grid order."""
        return [tuple(float(v) for v in c) for c in itertools.product(*self.value_grid) if any(v > 0 for v in c)]

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    def key(self) -> str:
        """Every setting as one string (part of the parameters' cache key)."""
        return json.dumps(self.to_dict(), sort_keys=True)

    @classmethod
    def from_dict(cls, d: dict) -> "ExperimentConfig":
        def tup(v):
            return tuple(tup(x) for x in v) if isinstance(v, (list, tuple)) else v

        return cls(**{k: tup(v) for k, v in d.items()})


def _int_at_least(name: str, v: Any, lo: int) -> None:
    if isinstance(v, bool) or not isinstance(v, int) or v < lo:
        raise ValueError(f"{name}={v!r}: expected an integer >= {lo}")

