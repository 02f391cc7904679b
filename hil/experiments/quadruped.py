"""``hil experiment quadruped``: LMDP primitives and composites on the walking robot (LMDP paper Sec. IV).

What it does, per run (``--runs``, default 10, each with its own seeds):

1. **Primitives from passive dynamics.** ``--passive-episodes`` episodes of the CPG alone plus
   exploration noise (a = ε, the paper's uncontrolled dynamics). After each, the LSTD
   statistics of eq. (20)-(21) are updated; A is shared by the three primitive tasks (only
   b_i depends on the task), so one set of episodes learns all three. B is estimated from
   the same samples by eq. (22). Every ``--eval-every`` episodes each primitive policy
   (eq. 13) is evaluated on ``--eval-episodes`` episodes: the learning curves of Fig. 6,
   and the final positions of Fig. 7.
2. **Composite task** (w = (0.86, 0.86, 0), eq. 14), four policies, ``--composite-episodes``
   episodes each, the same start and noise seeds for all four (paired):

   - ``composite``: u'_z of eq. (16)-(17) from the three primitives, no further learning;
   - ``composite+learning``: u'*_z, the composite replaces the CPG-only base and a correction
     desirability is learned on the composite cost from the episodes it runs;
   - ``scratch``: u*_z, learned on the composite cost from the CPG-only base;
   - ``value-weighted``: u'_v of eq. (18), with the scale of its weights chosen by an
     exhaustive search over ``ExperimentConfig.value_scales`` as the paper did.

   Learning policies run their current policy plus exploration noise; their samples are
   reweighted to their base's dynamics with the per-step likelihood ratio ρ
   (``controller.lmdp.passive_likelihood_ratio``), the LSTD form of "redefine the passive
   dynamics as the base controller". The distance to the target at the end of every
   episode gives Fig. 8; the end positions of the last ``--final-episodes`` give Fig. 9.

Every episode runs through the runtime: the plant loop (``plant.process.run_plant``) and the
controller loop (``controller.process.run_controller``) in lockstep, joined in this process by
``transport.inproc`` (default), or, with ``--two-process``, as a full ``hil run`` (plant and
controller processes over Zenoh, ``hil.launch.launch``). The learner never sees the
controller's internals: it takes the plant's log (observations and applied commands) and
replays the controller (deterministic in its observations and seed) to recover the LMDP
decisions, checking that the replayed commands equal the logged ones. Lockstep makes both
modes give the same numbers for the same seed.

The LMDP state, action and task choices (heading estimate, turn action and its ramp, landmarks and terminal width,
first exit at the landmark row) are explained in ``controller.lmdp_quadruped`` and
``plant.quadruped_tasks``.

Outputs in ``--out DIR``: ``primitive_curves.csv``, ``primitive_final_positions.csv``,
``learning_curves.csv`` (every composite-task episode), ``final_positions.csv``,
``summary.json``, ``quadruped.md``, and the figures ``fig6_primitive_learning.png``,
``fig7_primitive_positions.png``, ``fig8_composite_learning.png``,
``fig9_composite_positions.png``.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import logging
import math
import os
import shutil
import sys
import tempfile
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from controller import lmdp
from controller.lmdp_quadruped import (
    STATE_NAMES,
    PolicyTerm,
    WalkerController,
    WalkerPolicy,
    WalkerSpec,
    decision_arrays,
    replay,
    state_from_positions,
)
from plant.quadruped_tasks import COMPOSITE_WEIGHTS, Q_PER_S, TERMINAL_WIDTH_M, NavigationTask, composite_peak, composite_task, primitive_tasks

HELP = "LMDP on the quadruped: learn three primitives, compare four composite policies (LMDP paper Fig. 6-9)"

log = logging.getLogger(__name__)

POLICIES = ("composite", "composite+learning", "scratch", "value-weighted")
LABEL = {
    "composite": "composite u'_z (eq. 16)",
    "composite+learning": "composite + learning u'*_z",
    "scratch": "from scratch u*_z",
    "value-weighted": "value-weighted u'_v (eq. 18)",
}
COLOR = {"composite": "black", "composite+learning": "tab:gray", "scratch": "tab:purple", "value-weighted": "tab:orange"}
PRIMITIVE_COLORS = ("tab:green", "tab:blue", "tab:red")

#: Environment variable naming the JSON file the two-process controller loads (see EpisodeController).
EPISODE_ENV = "HIL_QUADRUPED_EPISODE"
CONTROLLER_SPEC = "hil.experiments.quadruped:EpisodeController"


class ExperimentError(RuntimeError):
    """An episode did not run as the experiment requires (e.g. the replay does not match the log)."""


# --------------------------------------------------------------------------- configuration


@dataclass(frozen=True)
class ExperimentConfig:
    """Sizes, rates and learning settings. Times in s, rates in Hz.

    ``noise_std``: exploration std of the action per LMDP step, σ/√h (σ of eq. 2); why 0.8:
    ``plant.quadruped_tasks`` and the Markdown's "How this differs from the paper".
    ``stride_ticks``: control ticks per gait cycle (None: from the world's CPG frequency);
    an LMDP step is ``strides_per_step`` cycles. ``basis_lo`` / ``basis_hi`` / ``basis_n``:
    the grid of Gaussian bases over s = [p_x, p_y, ψ̂] (centres per axis, width one
    spacing), covering where passive walks go with a margin (5-95 % of the visited states
    with noise 0.8: p_y in [-0.10, 0.22] m, ψ̂ in [-0.17, 0.27] rad; 0.15 m between p_y
    centres, about the terminal width). ``ridge``: added to A before solving (bases the
    data have not reached get z ≈ 0, and the policy falls back to its base there).
    ``value_scales``: candidate c for the value-weighted weights c·w (exhaustive search).
    ``physics_hz``: 250 Hz, 4x faster than the plant's default 1 kHz and above its
    stability limit (``QuadrupedWorld.min_physics_hz``); both modes use the same rate.
    """

    runs: int = 10
    passive_episodes: int = 60
    eval_every: int = 20
    eval_episodes: int = 5
    composite_episodes: int = 40
    final_episodes: int = 10
    value_scales: tuple[float, ...] = (0.5, 1.0, 2.0)
    value_search_episodes: int = 2
    rate_hz: float = 10.0
    physics_hz: float = 250.0
    stride_ticks: int | None = None
    strides_per_step: int = 1
    max_episode_s: float = 20.0
    noise_std: float = 0.8
    a_max: float = 1.0
    action: str = "turn"
    ramp_ticks: int = 5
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
        for name in ("runs", "passive_episodes", "eval_every", "eval_episodes", "composite_episodes", "final_episodes",
                     "value_search_episodes", "strides_per_step", "jobs", "ramp_ticks"):
            _int_at_least(name, getattr(self, name), 1)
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
        if self.final_episodes > self.composite_episodes:
            raise ValueError(f"final_episodes={self.final_episodes}: expected at most composite_episodes={self.composite_episodes}")
        if not self.value_scales or any(not (math.isfinite(c) and c > 0) for c in self.value_scales):
            raise ValueError(f"value_scales={self.value_scales!r}: expected one or more positive scales")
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
        from plant.quadruped import HopfConfig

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
        """(the three primitives, the composite) with this configuration's q and width."""
        return (primitive_tasks(width_m=self.terminal_width_m, q_per_s=self.q_per_s),
                composite_task(self.weights, width_m=self.terminal_width_m, q_per_s=self.q_per_s))

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> "ExperimentConfig":
        return cls(**{k: tuple(v) if isinstance(v, list) else v for k, v in d.items()})


def _int_at_least(name: str, v: Any, lo: int) -> None:
    if isinstance(v, bool) or not isinstance(v, int) or v < lo:
        raise ValueError(f"{name}={v!r}: expected an integer >= {lo}")


QUICK = dict(runs=2, passive_episodes=5, eval_every=5, eval_episodes=1, composite_episodes=3, final_episodes=1,
             value_scales=(1.0,), value_search_episodes=1)


# --------------------------------------------------------------------------- episodes


@dataclass(frozen=True)
class EpisodeSpec:
    """One episode: the controller's policy (None: CPG only), its noise, the start."""

    policy: WalkerPolicy | None
    start_seed: int
    noise_seed: int
    noise_std: float


@dataclass(frozen=True, eq=False)
class Episode:
    """What the plant logged, cut at the first exit, and the controller's replayed decisions.

    ``X`` (n, 6): observations of ticks 0..n-1 (the last is the terminal state);
    ``U`` (n, 4): the command in force during each tick; ``reached``: ended at the landmark
    row (else at the time limit); ``decisions``: arrays of :func:`decision_arrays` for the
    decisions taken before the terminal tick; ``wall_s``: time the episode took.
    """

    X: np.ndarray
    U: np.ndarray
    reached: bool
    decisions: dict
    wall_s: float

    @property
    def end_position(self) -> np.ndarray:
        return self.X[-1, 4:6]


def plant_info_dict(rate_hz: float = 10.0) -> dict:
    """The quadruped's declared interface (what ``plant_info.json`` holds), without a physics client."""
    from plant.quadruped import CMD_NAMES, CMD_UNITS, OBS_NAMES, OBS_UNITS, U_MAX_RAD

    return {
        "task": "quadruped",
        "obs_names": list(OBS_NAMES),
        "obs_units": list(OBS_UNITS),
        "cmd_names": list(CMD_NAMES),
        "cmd_units": list(CMD_UNITS),
        "cmd_lo": [-float(U_MAX_RAD)] * len(CMD_NAMES),
        "cmd_hi": [float(U_MAX_RAD)] * len(CMD_NAMES),
        "rate_hz": rate_hz,
    }


def plant_info(cfg: ExperimentConfig, world) -> dict:
    return {
        "task": "quadruped",
        "obs_names": list(world.obs_names),
        "obs_units": list(world.obs_units),
        "cmd_names": list(world.cmd_names),
        "cmd_units": list(world.cmd_units),
        "cmd_lo": [float(v) for v in world.cmd_lo],
        "cmd_hi": [float(v) for v in world.cmd_hi],
        "rate_hz": cfg.rate_hz,
    }


def controller_for(spec: EpisodeSpec, walker: WalkerSpec) -> WalkerController:
    return WalkerController(spec.policy, walker, noise_std=spec.noise_std, noise_seed=spec.noise_seed)


def finish_episode(cfg: ExperimentConfig, spec: EpisodeSpec, X: np.ndarray, U: np.ndarray, info: dict,
                   goal_x: float, wall_s: float) -> Episode:
    """Cut the plant's log at the first exit, replay the controller and check it matches."""
    if len(X) == 0:
        raise ExperimentError("the plant logged no ticks")
    hit = np.flatnonzero(X[:, 4] >= goal_x)
    n = int(hit[0]) + 1 if hit.size else len(X)
    X, U = X[:n], U[:n]
    decisions, U_replay = replay(controller_for(spec, cfg.spec), X, info)
    # the command in force during tick k answers state k (lockstep, no latency); the last
    # tick's command never matters (the episode ends at its state)
    if n > 1 and not np.array_equal(U_replay[: n - 1], U[: n - 1]):
        k = int(np.flatnonzero(np.any(U_replay[: n - 1] != U[: n - 1], axis=1))[0])
        raise ExperimentError(
            f"replaying the controller does not reproduce the plant's log at tick {k}: logged {U[k].tolist()}, "
            f"replayed {U_replay[k].tolist()} (was a command lost, late or altered on the link?)"
        )
    before = [d for d in decisions if d.tick < n - 1]
    return Episode(X=X, U=U, reached=bool(hit.size), decisions=decision_arrays(before, cfg.spec.n_action), wall_s=wall_s)


def _signal_handlers() -> dict | None:
    import signal

    if threading.current_thread() is not threading.main_thread():
        return None
    return {sig: signal.getsignal(sig) for sig in (signal.SIGINT, signal.SIGTERM)}


def _restore_signal_handlers(handlers: dict | None) -> None:
    import signal

    for sig, handler in (handlers or {}).items():
        signal.signal(sig, handler)


class InprocRunner:
    """Episodes through both runtime loops in this process (threads, lockstep, inproc link)."""

    def __init__(self, cfg: ExperimentConfig) -> None:
        from plant.quadruped import QuadrupedWorld

        self.cfg = cfg
        self.world = QuadrupedWorld(physics_hz=cfg.physics_hz)
        self.info = plant_info(cfg, self.world)
        self.goal_x = primitive_tasks()[0].goal_line_x_m
        self._tmp = Path(tempfile.mkdtemp(prefix="hil_quadruped_"))
        self._count = 0

    def run(self, spec: EpisodeSpec) -> Episode:
        import pandas as pd

        from controller.api import ZeroController
        from controller.process import ControllerLoopConfig, run_controller
        from plant.process import PlantLoopConfig, run_plant
        from transport import State
        from transport.inproc import inproc_pair

        t0 = time.perf_counter()
        cfg = self.cfg
        log_dir = self._tmp / f"ep{self._count}"
        self._count += 1
        self.world.reset(seed=spec.start_seed)
        plant_end, ctrl_end = inproc_pair()
        stop = threading.Event()
        failure: list[BaseException] = []
        ctrl = controller_for(spec, cfg.spec)

        def controller_thread() -> None:
            try:
                run_controller(
                    ctrl, ZeroController(), ctrl_end,
                    ControllerLoopConfig(rate_hz=cfg.rate_hz, deadline_s=1.0, mode="lockstep", idle_timeout_s=30.0),
                    self.info, log_dir / "controller", {"process": "controller"}, stop=stop,
                )
            except BaseException as exc:  # surfaced below
                failure.append(exc)

        thread = threading.Thread(target=controller_thread, name="quadruped-controller", daemon=True)
        thread.start()
        handlers = _signal_handlers()  # run_plant installs its own (they set its stop event)
        try:
            summary = run_plant(
                self.world, plant_end,
                PlantLoopConfig(rate_hz=cfg.rate_hz, duration_s=cfg.max_episode_s, mode="lockstep", stop_on_success=True,
                                lockstep_timeout_s=10.0),
                log_dir, {"process": "plant"}, done=lambda obs: bool(obs[4] >= self.goal_x),
            )
        finally:
            _restore_signal_handlers(handlers)
            stop.set()
            plant_end.send(State(seq=0, t_mono_ns=time.monotonic_ns(), t_sim_ns=0, x=(0.0,) * 6))  # wakes the loop
            thread.join(timeout=10)
        if failure:
            raise ExperimentError(f"the controller loop failed: {failure[0]!r}") from failure[0]
        if summary.get("stopped_by") == "stop":
            raise KeyboardInterrupt
        if summary.get("lockstep_timeouts", 0) or summary.get("failsafe_ticks", 0):
            raise ExperimentError(f"the controller did not answer every state in lockstep: {summary}")
        plant = pd.read_parquet(log_dir / "plant.parquet")
        shutil.rmtree(log_dir, ignore_errors=True)
        X = plant[[f"x_{n}" for n in self.info["obs_names"]]].to_numpy()
        U = plant[[f"u_{n}" for n in self.info["cmd_names"]]].to_numpy()
        return finish_episode(cfg, spec, X, U, self.info, self.goal_x, time.perf_counter() - t0)

    def close(self) -> None:
        self.world.close()
        shutil.rmtree(self._tmp, ignore_errors=True)


class TwoProcessRunner:
    """Episodes as full two-process runs (``hil.launch.launch``: plant and controller
    processes over Zenoh, lockstep). The controller process loads :class:`EpisodeController`,
    which reads the episode's policy from the file named by ``$HIL_QUADRUPED_EPISODE``."""

    def __init__(self, cfg: ExperimentConfig, keep_dir: Path | None = None) -> None:
        from plant.quadruped import QuadrupedWorld

        self.cfg = cfg
        with QuadrupedWorld(physics_hz=cfg.physics_hz) as world:
            self.info = plant_info(cfg, world)
        self.goal_x = primitive_tasks()[0].goal_line_x_m
        self._keep = keep_dir
        self._tmp = Path(keep_dir) if keep_dir else Path(tempfile.mkdtemp(prefix="hil_quadruped_2p_"))
        self._tmp.mkdir(parents=True, exist_ok=True)
        self._count = 0

    def run(self, spec: EpisodeSpec) -> Episode:
        import pandas as pd

        from hil.config import RunConfig
        from hil.launch import launch

        t0 = time.perf_counter()
        cfg = self.cfg
        run_dir = self._tmp / f"ep{self._count}"
        self._count += 1
        run_dir.mkdir(parents=True, exist_ok=True)
        episode_file = run_dir / "episode_controller.json"
        episode_file.write_text(json.dumps(episode_payload(spec, cfg.spec)) + "\n")
        run_cfg = RunConfig(
            task="quadruped", controller=CONTROLLER_SPEC, mode="lockstep", rate_hz=cfg.rate_hz, physics_hz=cfg.physics_hz,
            duration_s=cfg.max_episode_s, seed=spec.start_seed, realtime_sched=False, link="zenoh", deadline_s=1.0,
            lockstep_timeout_s=10.0,
        )
        previous = os.environ.get(EPISODE_ENV)
        os.environ[EPISODE_ENV] = str(episode_file)
        try:
            result = launch(run_cfg, run_dir, report=False, timeout_s=120.0 + 20 * cfg.max_episode_s)
        finally:
            if previous is None:
                os.environ.pop(EPISODE_ENV, None)
            else:
                os.environ[EPISODE_ENV] = previous
        if result.stopped_by != "completed" or result.controller_died:
            raise ExperimentError(f"two-process episode in {run_dir} ended with {result.stopped_by} (exit codes {result.exit_codes}); see its plant.log / controller.log")
        plant = pd.read_parquet(run_dir / "plant.parquet")
        X = plant[[f"x_{n}" for n in self.info["obs_names"]]].to_numpy()
        U = plant[[f"u_{n}" for n in self.info["cmd_names"]]].to_numpy()
        if self._keep is None:
            shutil.rmtree(run_dir, ignore_errors=True)
        return finish_episode(cfg, spec, X, U, self.info, self.goal_x, time.perf_counter() - t0)

    def close(self) -> None:
        if self._keep is None:
            shutil.rmtree(self._tmp, ignore_errors=True)


def episode_payload(spec: EpisodeSpec, walker: WalkerSpec) -> dict:
    return {
        "policy": None if spec.policy is None else spec.policy.to_dict(),
        "walker": walker.to_dict(),
        "noise_std": spec.noise_std,
        "noise_seed": spec.noise_seed,
    }


class EpisodeController:
    """The plug-in the two-process controller loads ("hil.experiments.quadruped:EpisodeController").

    ``hil.proc`` builds plug-ins with no arguments and passes them no parameters, so the
    episode's policy travels in a JSON file named by the environment variable
    ``$HIL_QUADRUPED_EPISODE`` (set by :class:`TwoProcessRunner`, inherited by the process).
    """

    def __init__(self) -> None:
        path = os.environ.get(EPISODE_ENV)
        if not path:
            raise ValueError(f"${EPISODE_ENV} is not set: expected the path of an episode file written by hil experiment quadruped")
        try:
            d = json.loads(Path(path).read_text())
        except (OSError, json.JSONDecodeError) as exc:
            raise ValueError(f"${EPISODE_ENV}={path!r}: cannot read the episode file ({exc})") from None
        policy = None if d.get("policy") is None else WalkerPolicy.from_dict(d["policy"])
        self._ctrl = WalkerController(policy, WalkerSpec(**d["walker"]), noise_std=d["noise_std"], noise_seed=d["noise_seed"])

    def reset(self, info: dict) -> None:
        self._ctrl.reset(info)

    def act(self, observation, t_s: float):
        return self._ctrl.act(observation, t_s)


def make_runner(cfg: ExperimentConfig):
    return TwoProcessRunner(cfg) if cfg.two_process else InprocRunner(cfg)


# --------------------------------------------------------------------------- LMDP data and learning


@dataclass(frozen=True, eq=False)
class Transitions:
    """One episode as LMDP steps: states S (m+1, 3) (decision states, then the terminal
    state), durations dt_s (m,), applied actions (m, 2), base and correction actions (m, 2),
    and which steps lasted a full h (``full``, for eq. 22)."""

    S: np.ndarray
    dt_s: np.ndarray
    applied: np.ndarray
    base: np.ndarray
    correction: np.ndarray
    full: np.ndarray


def transitions(ep: Episode, walker: WalkerSpec) -> Transitions:
    d = ep.decisions
    n = len(ep.X)
    P = ep.X[:, 4:6]
    ticks = np.r_[d["tick"], n - 1]
    S = np.array([state_from_positions(P, k, walker) for k in ticks]).reshape(-1, 3)
    dt = np.diff(ticks) / walker.rate_hz
    full = np.diff(ticks) == walker.decision_ticks
    return Transitions(S=S, dt_s=dt, applied=d["applied"], base=d["base"], correction=d["correction"], full=full)


class DesirabilityLearner:
    """LSTD-like learning of z for one or more tasks that share A (eq. 20-21), episode by episode."""

    def __init__(self, basis: lmdp.GaussianBasis, tasks: Sequence[NavigationTask], ridge: float) -> None:
        self.basis, self.tasks, self.ridge = basis, tuple(tasks), float(ridge)
        self.stats = lmdp.empty_statistics(basis.n_features, len(self.tasks))
        self.fit: lmdp.DesirabilityFit | None = None
        self.failed_solves = 0

    def add(self, tr: Transitions, rho: np.ndarray | None = None) -> None:
        q = np.array([self.tasks[0].q_step(dt) for dt in tr.dt_s])
        g = np.array([t.terminal_cost(tr.S[-1]) for t in self.tasks])
        self.stats = lmdp.accumulate_episode(self.stats, self.basis(tr.S), q, g, rho=rho)

    def solve(self) -> lmdp.DesirabilityFit | None:
        """w = A⁻¹b now; while A is degenerate, the last good fit (None before the first).

        Keeping the last fit matters for learning policies: dropping to None would silently
        turn a learned correction off for the rest of the run."""
        try:
            self.fit = lmdp.solve_desirability(self.stats, ridge=self.ridge)
        except lmdp.DegenerateDesignError as exc:
            self.failed_solves += 1
            log.debug("desirability not solvable now (%s); keeping the previous fit", exc)
        return self.fit


def importance_ratios(tr: Transitions, sigma: float, h_s: float, a_max: float | None = None) -> np.ndarray:
    """ρ_k = p_base(x'|x) / p_policy(x'|x): the sample of the policy base + correction, seen
    as a sample of the base (the new passive dynamics). ``a_max``: the controller clips the
    applied action to ±a_max, so actions at a bound are censored samples (see
    ``controller.lmdp.passive_likelihood_ratio``)."""
    if len(tr.dt_s) == 0:
        return np.ones(0)
    if a_max is None:
        return lmdp.passive_likelihood_ratio(tr.correction, tr.applied - tr.base, sigma, h_s)
    return lmdp.passive_likelihood_ratio(tr.correction, tr.applied - tr.base, sigma, h_s,
                                         lo=-a_max - tr.base, hi=a_max - tr.base)


def fit_input_matrix(samples: list[Transitions], h_s: float) -> lmdp.LinearDynamics:
    """B (and a(s)) of s from the full-length steps of passive episodes (eq. 22)."""
    X, U, Xn = [], [], []
    for tr in samples:
        idx = np.flatnonzero(tr.full)
        X.append(tr.S[idx])
        U.append(tr.applied[idx])
        Xn.append(tr.S[idx + 1])
    return lmdp.estimate_linear_dynamics(np.vstack(X), np.vstack(U), np.vstack(Xn), h_s)


# --------------------------------------------------------------------------- one run


def _seeds(cfg: ExperimentConfig, run: int) -> np.random.SeedSequence:
    return np.random.SeedSequence([cfg.seed, run])


def _ints(ss: np.random.SeedSequence, n: int) -> list[int]:
    return [int(v) for v in ss.generate_state(n, dtype=np.uint32)]


def run_one(cfg: ExperimentConfig, run: int, progress=None) -> dict:
    """One complete run (all phases); returns plain records (lists of dicts) and numbers."""
    walker = cfg.spec
    basis = cfg.basis()
    prims, comp = cfg.tasks()
    ss_passive, ss_eval, ss_search, ss_comp = _seeds(cfg, run).spawn(4)
    passive_seeds = np.array(_ints(ss_passive, 2 * cfg.passive_episodes)).reshape(-1, 2)
    inner = make_runner(cfg)
    out: dict[str, Any] = {"run": run, "primitive_curves": [], "primitive_positions": [], "episodes": [], "final_positions": []}
    tick = progress or (lambda: None)
    walls: list[float] = []

    class _Counting:
        def run(self, spec: EpisodeSpec) -> Episode:
            ep = inner.run(spec)
            walls.append(ep.wall_s)
            return ep

    runner = _Counting()
    try:
        # 1. passive episodes -> three primitives (shared A) and B
        t0 = time.perf_counter()
        learner = DesirabilityLearner(basis, prims, cfg.ridge)
        samples: list[Transitions] = []
        checkpoints = sorted({n for n in range(cfg.eval_every, cfg.passive_episodes + 1, cfg.eval_every)} | {cfg.passive_episodes})
        eval_ss = ss_eval.spawn(len(checkpoints))
        dyn = None
        learn_s = 0.0
        for n, (start, noise) in enumerate(passive_seeds, start=1):
            t_learn = time.perf_counter()
            ep = runner.run(EpisodeSpec(None, int(start), int(noise), cfg.noise_std))
            tick()
            tr = transitions(ep, walker)
            samples.append(tr)
            learner.add(tr)
            learn_s += time.perf_counter() - t_learn
            for i, task in enumerate(prims):
                out["primitive_curves"].append({"run": run, "primitive": i + 1, "passive_episodes": 0, "eval": n - 1,
                                                "distance_m": task.distance_m(ep.end_position), "source": "passive"})
            if n not in checkpoints:
                continue
            t_learn = time.perf_counter()
            fit = learner.solve()
            try:
                dyn = fit_input_matrix(samples, walker.h_s)
            except ValueError as exc:  # too few full-length steps yet, or a degenerate design
                if n == cfg.passive_episodes:
                    raise ExperimentError(f"run {run}: B (eq. 22) cannot be estimated from {n} passive episodes: {exc}") from None
                log.warning("run %d: B not estimable after %d passive episodes (%s); primitives not evaluated", run, n, exc)
                continue
            learn_s += time.perf_counter() - t_learn
            if fit is None:
                log.warning("run %d: A is still degenerate after %d passive episodes; primitives not evaluated", run, n)
                continue
            final = n == cfg.passive_episodes
            seeds = np.array(_ints(eval_ss[checkpoints.index(n)], 2 * cfg.eval_episodes * len(prims))).reshape(len(prims), -1, 2)
            for i, task in enumerate(prims):
                policy = WalkerPolicy(basis, dyn.B, cfg.sigma, base=(PolicyTerm("primitive", fit.w[i]),))
                for e, (start, noise) in enumerate(seeds[i]):
                    ev = runner.run(EpisodeSpec(policy, int(start), int(noise), cfg.noise_std))
                    tick()
                    out["primitive_curves"].append({"run": run, "primitive": i + 1, "passive_episodes": n, "eval": e,
                                                    "distance_m": task.distance_m(ev.end_position), "source": "policy"})
                    if final:
                        out["primitive_positions"].append({"run": run, "primitive": i + 1, "eval": e,
                                                           "x_m": float(ev.end_position[0]), "y_m": float(ev.end_position[1]),
                                                           "reached": ev.reached})
        out["primitive_learning_s"] = learn_s  # passive episodes, LSTD updates and solves, B: no evaluation episodes
        out["primitive_episodes_s"] = time.perf_counter() - t0
        if learner.fit is None or dyn is None:
            raise ExperimentError(f"run {run}: the primitives could not be learned from {cfg.passive_episodes} passive episodes "
                                  "(A degenerate: add episodes or set ridge > 0)")
        W = learner.fit.w
        out["B"] = dyn.B.tolist()
        out["B_condition"] = dyn.condition_number
        out["A_condition"] = learner.fit.condition_number
        out["W"] = W.tolist()

        # 2. the composite task
        w_mix = np.asarray(cfg.weights, dtype=float)
        composite = PolicyTerm("composite", W, w_mix)
        search_seeds = np.array(_ints(ss_search, 2 * cfg.value_search_episodes)).reshape(-1, 2)
        scores = {}
        for c in cfg.value_scales:
            pol = WalkerPolicy(basis, dyn.B, cfg.sigma, base=(PolicyTerm("value_weighted", W, c * w_mix),))
            d = [comp.distance_m(runner.run(EpisodeSpec(pol, int(a), int(b), cfg.noise_std)).end_position) for a, b in search_seeds]
            tick()
            scores[c] = float(np.mean(d))
        best_c = min(scores, key=scores.get)
        out["value_scale"] = best_c
        out["value_scale_scores"] = {str(k): v for k, v in scores.items()}
        fixed = {
            "composite": WalkerPolicy(basis, dyn.B, cfg.sigma, base=(composite,)),
            "value-weighted": WalkerPolicy(basis, dyn.B, cfg.sigma, base=(PolicyTerm("value_weighted", W, best_c * w_mix),)),
        }
        learners = {
            "composite+learning": (WalkerPolicy(basis, dyn.B, cfg.sigma, base=(composite,)), DesirabilityLearner(basis, [comp], cfg.ridge)),
            "scratch": (WalkerPolicy(basis, dyn.B, cfg.sigma), DesirabilityLearner(basis, [comp], cfg.ridge)),
        }
        comp_seeds = np.array(_ints(ss_comp, 2 * cfg.composite_episodes)).reshape(-1, 2)
        for name in POLICIES:
            for e, (start, noise) in enumerate(comp_seeds):
                if name in fixed:
                    policy = fixed[name]
                else:
                    policy0, lrn = learners[name]
                    corr = None if lrn.fit is None else PolicyTerm("primitive", lrn.fit.w[0])
                    policy = policy0.with_correction(corr)
                ep = runner.run(EpisodeSpec(policy, int(start), int(noise), cfg.noise_std))
                tick()
                tr = transitions(ep, walker)
                if name in learners:
                    lrn = learners[name][1]
                    lrn.add(tr, rho=importance_ratios(tr, cfg.sigma, walker.h_s, walker.a_max))
                    lrn.solve()
                dec = ep.decisions
                some = len(dec["tick"]) > 0
                row = {"run": run, "policy": name, "episode": e + 1, "distance_m": comp.distance_m(ep.end_position),
                       "x_m": float(ep.end_position[0]), "y_m": float(ep.end_position[1]), "reached": ep.reached,
                       "t_end_s": (len(ep.X) - 1) / cfg.rate_hz,
                       "fallback_share": float(np.mean(dec["fallbacks"] > 0)) if some else 0.0,
                       "mean_abs_policy_a": float(np.mean(np.abs(dec["base"] + dec["correction"]))) if some else 0.0}
                out["episodes"].append(row)
                if e >= cfg.composite_episodes - cfg.final_episodes:
                    out["final_positions"].append({k: row[k] for k in ("run", "policy", "episode", "x_m", "y_m", "distance_m", "reached")})
        for name, (_, lrn) in learners.items():
            out[f"{name}_A_condition"] = None if lrn.fit is None else lrn.fit.condition_number
            out[f"{name}_failed_solves"] = lrn.failed_solves
    finally:
        inner.close()
    out["episode_count"] = len(walls)
    out["episode_wall_s"] = float(np.mean(walls)) if walls else 0.0
    return out


# --------------------------------------------------------------------------- aggregation


def moving_average(y: np.ndarray, window: int) -> np.ndarray:
    """Trailing mean over the last ``window`` points (fewer at the start)."""
    y = np.asarray(y, dtype=float)
    c = np.cumsum(np.r_[0.0, y])
    idx = np.arange(1, len(y) + 1)
    lo = np.maximum(0, idx - window)
    return (c[idx] - c[lo]) / (idx - lo)


def episodes_to_reach(curve: np.ndarray, level: float, window: int) -> int | None:
    """First episode (1-based, at least ``window``) whose trailing mean distance over the last
    ``window`` episodes is <= ``level``, or None.

    Only full windows count: with a partial one, the first episode alone (the mean over runs
    of a single, noisy episode) could "reach" the level, which in a measured 2-run test made
    the from-scratch policy reach its own final level at episode 1."""
    window = max(1, min(int(window), len(curve)))
    hit = np.flatnonzero(moving_average(curve, window)[window - 1:] <= level + 1e-12)
    return int(hit[0]) + window if hit.size else None


def _mean_std_se(values) -> dict:
    v = np.asarray(values, dtype=float)
    return {"mean": float(v.mean()), "std": float(v.std(ddof=0)),
            "se": float(v.std(ddof=1) / math.sqrt(len(v))) if len(v) > 1 else math.nan}


def summarise(cfg: ExperimentConfig, results: list[dict]) -> dict:
    """The headline numbers from the runs' records (pure; used by the report and tests).

    Per policy: ``initial_m`` and ``final_m`` are each run's mean distance over its first and
    last ``final_episodes`` episodes, then mean / std / standard error over runs;
    ``improvement_m`` is the per-run initial - final (paired), and ``improved`` says whether it
    exceeds two standard errors. ``episodes_to_scratch_final``: the first episode whose
    trailing mean (over runs, window ``smoothing_window_episodes``) is at or below the
    from-scratch policy's final mean. The paper's claim is judged only when the from-scratch
    policy improved measurably (else reaching "its final performance" is immediate and the
    comparison says nothing).
    """
    import pandas as pd

    ep = pd.DataFrame([r for res in results for r in res["episodes"]])
    pc = pd.DataFrame([r for res in results for r in res["primitive_curves"]])
    n_runs = len(results)
    k = cfg.final_episodes
    curves = ep.groupby(["policy", "episode"]).distance_m.mean().unstack(0)
    final_runs = ep[ep.episode > cfg.composite_episodes - k].groupby(["policy", "run"]).distance_m.mean().unstack(0)
    initial_runs = ep[ep.episode <= k].groupby(["policy", "run"]).distance_m.mean().unstack(0)
    window = max(1, min(5, cfg.composite_episodes // 4))
    scratch_final = float(final_runs["scratch"].mean())
    policies = {}
    for name in POLICIES:
        sub = ep[ep.policy == name]
        imp = _mean_std_se(initial_runs[name] - final_runs[name])
        policies[name] = {
            "label": LABEL[name],
            "initial_m": _mean_std_se(initial_runs[name]),
            "final_m": _mean_std_se(final_runs[name]),
            "improvement_m": imp,
            "improved": bool(n_runs > 1 and imp["mean"] > 2 * imp["se"]),
            "episodes_to_scratch_final": episodes_to_reach(curves[name].to_numpy(), scratch_final, window),
            "reached_share": float(sub.reached.mean()),
            "fallback_share": float(sub.fallback_share.mean()),
            "mean_abs_policy_a": float(sub.mean_abs_policy_a.mean()),
        }
    n_cl = policies["composite+learning"]["episodes_to_scratch_final"]
    n_s = policies["scratch"]["episodes_to_scratch_final"]
    if not policies["scratch"]["improved"]:
        claim, why = None, "the from-scratch policy did not improve measurably (initial - final <= 2 standard errors)"
    elif n_cl is None or n_s is None:
        claim, why = None, "a learning curve never reached the from-scratch final level"
    else:
        claim = bool(n_cl <= 0.5 * n_s)
        why = f"composite + learning needed {n_cl} episodes, from scratch {n_s}"
    # composite vs the others at the end: paired differences per run
    diffs = {f"{other} - composite": _mean_std_se(final_runs[other] - final_runs["composite"])
             for other in POLICIES if other != "composite"}
    # primitives: per-run mean at each checkpoint, then mean/std over runs
    per_run = pc.groupby(["primitive", "passive_episodes", "run"]).distance_m.mean()
    primitives = {}
    for i in sorted(pc.primitive.unique()):
        c = per_run.loc[i]
        checkpoints = sorted(c.index.get_level_values(0).unique())
        first, last = c.loc[checkpoints[0]], c.loc[checkpoints[-1]]
        primitives[str(int(i))] = {
            "cpg_only_m": _mean_std_se(first),
            "learned_m": _mean_std_se(last),
            "improvement_m": _mean_std_se(first - last.reindex(first.index)),
            "checkpoints": [int(v) for v in checkpoints],
        }
    learn_s = [r["primitive_learning_s"] for r in results]
    comp = cfg.tasks()[1]
    return {
        "runs": n_runs,
        "mode": "two-process (plant and controller processes over Zenoh, lockstep)" if cfg.two_process
        else "in-process (plant and controller loops over transport.inproc, lockstep)",
        "scratch_final_m": scratch_final,
        "smoothing_window_episodes": window,
        "claim_half_the_episodes": claim,
        "claim_reason": why,
        "policies": policies,
        "final_differences_m": diffs,
        "primitives": primitives,
        "primitive_learning_wall_s": {"mean": float(np.mean(learn_s)), "max": float(np.max(learn_s)),
                                      "passive_episodes": cfg.passive_episodes},
        "value_scales_chosen": [r["value_scale"] for r in results],
        "B_mean": np.mean([r["B"] for r in results], axis=0).tolist(),
        "B_condition_max": float(max(r["B_condition"] for r in results)),
        "A_condition_max": float(max(r["A_condition"] for r in results)),
        "composite_target_m": comp.target_m.tolist(),
        "composite_peak_exp_minus_g": composite_peak(comp),
        "episode_wall_s_mean": float(np.mean([r["episode_wall_s"] for r in results])),
        "episodes_total": int(sum(r["episode_count"] for r in results)),
    }


# --------------------------------------------------------------------------- outputs


def _landmark_artists(ax, weights=None) -> None:
    from matplotlib.patches import Circle

    marks = primitive_tasks()[0].landmarks_m
    for i, (x, y) in enumerate(marks):
        ax.add_patch(Circle((x, y), 0.05, fill=False, lw=2, color=PRIMITIVE_COLORS[i % 3]))
        ax.annotate(f"L{i + 1}", (x, y), xytext=(6, 6), textcoords="offset points", color=PRIMITIVE_COLORS[i % 3])
    if weights is not None:
        t = composite_task(weights).target_m
        ax.plot([t[0]], [t[1]], marker="*", ms=14, color="gold", mec="k", ls="", label="composite target")


def write_figures(cfg: ExperimentConfig, results: list[dict], out: Path) -> list[str]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import pandas as pd

    names = []
    pc = pd.DataFrame([r for res in results for r in res["primitive_curves"]])
    per_run = pc.groupby(["primitive", "passive_episodes", "run"]).distance_m.mean().reset_index()
    fig, ax = plt.subplots(figsize=(6.4, 4.2))
    for i, grp in per_run.groupby("primitive"):
        agg = grp.groupby("passive_episodes").distance_m.agg(["mean", lambda s: s.std(ddof=0)])
        agg.columns = ["mean", "std"]
        ax.errorbar(agg.index, agg["mean"], yerr=agg["std"], marker="o", capsize=3, color=PRIMITIVE_COLORS[int(i) - 1],
                    label=f"landmark {int(i)}")
    ax.set_xlabel("passive episodes learned from (0: CPG only)")
    ax.set_ylabel("distance to the landmark at episode end [m]")
    ax.set_title(f"Primitive tasks (mean ± std over {len(results)} runs)")
    ax.grid(alpha=0.3)
    ax.legend()
    fig.tight_layout()
    fig.savefig(out / "fig6_primitive_learning.png", dpi=120)
    plt.close(fig)
    names.append("fig6_primitive_learning.png")

    pp = pd.DataFrame([r for res in results for r in res["primitive_positions"]])
    fig, ax = plt.subplots(figsize=(5.6, 5.0))
    if len(pp):
        for i, grp in pp.groupby("primitive"):
            typical = grp[grp.run == grp.run.min()]
            ax.scatter(grp.x_m, grp.y_m, marker="x", s=18, alpha=0.25, color=PRIMITIVE_COLORS[int(i) - 1])
            ax.scatter(typical.x_m, typical.y_m, marker="x", s=60, color=PRIMITIVE_COLORS[int(i) - 1],
                       label=f"primitive {int(i)} (run {int(grp.run.min())}: bold)")
    _landmark_artists(ax)
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_title("End positions of the learned primitives")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out / "fig7_primitive_positions.png", dpi=120)
    plt.close(fig)
    names.append("fig7_primitive_positions.png")

    ep = pd.DataFrame([r for res in results for r in res["episodes"]])
    fig, ax = plt.subplots(figsize=(6.8, 4.4))
    for name in POLICIES:
        agg = ep[ep.policy == name].groupby("episode").distance_m.agg(["mean", lambda s: s.std(ddof=0)])
        agg.columns = ["mean", "std"]
        ax.plot(agg.index, agg["mean"], color=COLOR[name], label=LABEL[name], lw=1.8)
        ax.fill_between(agg.index, agg["mean"] - agg["std"], agg["mean"] + agg["std"], color=COLOR[name], alpha=0.12)
    ax.set_xlabel("episode")
    ax.set_ylabel("distance to the composite target at episode end [m]")
    ax.set_title(f"Composite task (mean ± std over {len(results)} runs)")
    ax.set_ylim(bottom=0)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out / "fig8_composite_learning.png", dpi=120)
    plt.close(fig)
    names.append("fig8_composite_learning.png")

    fp = pd.DataFrame([r for res in results for r in res["final_positions"]])
    markers = {"composite": "o", "composite+learning": "x", "scratch": "+", "value-weighted": "s"}
    fig, ax = plt.subplots(figsize=(5.6, 5.0))
    for name in POLICIES:
        sub = fp[fp.policy == name]
        if markers[name] in ("o", "s"):
            ax.scatter(sub.x_m, sub.y_m, marker=markers[name], s=30, facecolors="none", edgecolors=COLOR[name], label=LABEL[name])
        else:
            ax.scatter(sub.x_m, sub.y_m, marker=markers[name], s=30, color=COLOR[name], label=LABEL[name])
    _landmark_artists(ax, cfg.weights)
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_title(f"End positions, last {cfg.final_episodes} episodes of each run")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(out / "fig9_composite_positions.png", dpi=120)
    plt.close(fig)
    names.append("fig9_composite_positions.png")
    return names


def write_tables(cfg: ExperimentConfig, results: list[dict], out: Path) -> list[str]:
    import pandas as pd

    names = cfg.spec.action_names
    tables = {
        "primitive_curves.csv": [r for res in results for r in res["primitive_curves"]],
        "primitive_final_positions.csv": [r for res in results for r in res["primitive_positions"]],
        "learning_curves.csv": [r for res in results for r in res["episodes"]],
        "final_positions.csv": [r for res in results for r in res["final_positions"]],
    }
    for name, rows in tables.items():
        pd.DataFrame(rows).to_csv(out / name, index=False)
    runs = pd.DataFrame([{
        "run": r["run"], "primitive_learning_s": r["primitive_learning_s"], "value_scale": r["value_scale"],
        "A_condition": r["A_condition"], "B_condition": r["B_condition"], "episodes": r["episode_count"],
        "episode_wall_s": r["episode_wall_s"],
        **{f"B_{STATE_NAMES[i]}_{names[j]}": r["B"][i][j] for i in range(3) for j in range(len(names))},
    } for r in results])
    runs.to_csv(out / "runs.csv", index=False)
    return list(tables) + ["runs.csv"]


def _pm(d: dict, unit: str = " m") -> str:
    return f"{d['mean']:.3f} ± {d['std']:.3f}{unit}"


def _diff(d: dict) -> str:
    se = d.get("se", math.nan)
    return f"{d['mean']:+.3f} m (SE {se:.3f})" if math.isfinite(se) else f"{d['mean']:+.3f} m"


def write_markdown(cfg: ExperimentConfig, summary: dict, out: Path, command: str, elapsed_s: float) -> None:
    P = summary["policies"]
    k = cfg.final_episodes
    lines = [
        "# LMDP on the quadruped: primitives and composite policies",
        "",
        f"Reproduce: `{command}` ({elapsed_s:.0f} s wall on a shared 2-core machine; {summary['episodes_total']} "
        f"episodes, {summary['episode_wall_s_mean']:.2f} s each). Mode: {summary['mode']}.",
        "",
        f"{summary['runs']} runs; primitives learned from {cfg.passive_episodes} passive episodes (CPG + exploration noise "
        f"σ/√h = {cfg.noise_std} on the {cfg.spec.action} action per LMDP step of {cfg.spec.h_s:g} s); composite task "
        f"w = {tuple(cfg.weights)} (eq. 14), target ({summary['composite_target_m'][0]:.2f}, "
        f"{summary['composite_target_m'][1]:.2f}) m, exp(-g') there = {summary['composite_peak_exp_minus_g']:.3f}; "
        f"{cfg.composite_episodes} episodes per policy; q = {cfg.q_per_s}/s, terminal width {cfg.terminal_width_m} m.",
        "",
        "## Composite task (Fig. 8 and 9)",
        "",
        f"| policy | first {k} episodes | last {k} episodes | improvement | episodes to reach from-scratch final | "
        "mean policy action abs(a) | base fallback |",
        "|---|---|---|---|---|---|---|",
    ]
    for name in POLICIES:
        p = P[name]
        n = p["episodes_to_scratch_final"]
        lines.append(
            f"| {p['label']} | {_pm(p['initial_m'])} | {_pm(p['final_m'])} | {_diff(p['improvement_m'])}"
            f"{' (significant)' if p['improved'] else ''} | {'never' if n is None else n} | "
            f"{p['mean_abs_policy_a']:.3f} | {100 * p['fallback_share']:.0f} % |"
        )
    claim = summary["claim_half_the_episodes"]
    verdict = "cannot be judged" if claim is None else ("holds" if claim else "does NOT hold")
    window = summary["smoothing_window_episodes"]
    at_floor = [P[name]["label"] for name in POLICIES
                if name != "scratch" and P[name]["episodes_to_scratch_final"] == window]
    floor_note = (f" An episode count of {window} is the smallest the measure can give (its first full window): "
                  f"{', '.join(at_floor)} started at or below the from-scratch final level." if at_floor else "")
    lines += [
        "",
        f"Distances: to the composite target at the end of each episode; each run's mean over the episodes named, then "
        f"mean ± std over runs. Improvement: per-run first - last (paired), with its standard error. \"Episodes to "
        f"reach\": the first episode whose trailing {summary['smoothing_window_episodes']}-episode mean over runs is at "
        f"or below the from-scratch final level, {summary['scratch_final_m']:.3f} m. The exploration noise on the "
        f"{cfg.spec.action} action has std {cfg.noise_std} (clipped to ±{cfg.a_max}); the policy's own action is the mean abs(a) column. All four policies "
        f"run episode e of a run from the same start and with the same noise (paired), which is why their curves "
        f"share their ups and downs.",
        "",
        "Final differences to the composite policy (paired per run): "
        + "; ".join(f"{name}: {_diff(d)}" for name, d in summary["final_differences_m"].items()) + ".",
        "",
        f"**Claim** \"composite + learning reaches the from-scratch final performance in at most half the episodes\": "
        f"{verdict} ({summary['claim_reason']}).{floor_note}",
        "",
        f"Value-weighted weights c·w with c chosen per run by exhaustive search over {list(cfg.value_scales)} "
        f"({cfg.value_search_episodes} episodes each): chosen {summary['value_scales_chosen']}.",
        "",
        "## Primitive tasks (Fig. 6 and 7)",
        "",
        "| landmark | CPG only (+ noise) | learned primitive | improvement |",
        "|---|---|---|---|",
    ]
    for i, p in summary["primitives"].items():
        lines.append(f"| {i} | {_pm(p['cpg_only_m'])} | {_pm(p['learned_m'])} | {_diff(p['improvement_m'])} |")
    lw = summary["primitive_learning_wall_s"]
    lines += [
        "",
        f"Learning the primitives ({lw['passive_episodes']} passive episodes, the LSTD solves and B; A is shared, so this "
        f"learns all three at once) took {lw['mean']:.1f} s per run on average, at most {lw['max']:.1f} s "
        f"(target: under 300 s for one primitive).",
        "",
        f"B (eq. 22, mean over runs; rows {', '.join(STATE_NAMES)}, columns {', '.join(cfg.spec.action_names)}, per s): "
        f"{np.round(summary['B_mean'], 3).tolist()}; largest condition numbers: A {summary['A_condition_max']:.3g}, "
        f"design of B {summary['B_condition_max']:.3g}.",
        "",
        "## Figures",
        "",
        "![primitive learning](fig6_primitive_learning.png)",
        "![primitive positions](fig7_primitive_positions.png)",
        "![composite learning](fig8_composite_learning.png)",
        "![composite positions](fig9_composite_positions.png)",
        "",
        "## How this differs from the paper",
        "",
        "Each choice below was measured on this robot first; the numbers and the code are in the docstrings named.",
        "",
        "- **State** s = [p_x, p_y, ψ̂] (ψ̂: walking direction over the last stride), not [θ_hip, p]: where the robot "
        "ends depends on its heading, which [θ_hip, p] does not contain (`controller/lmdp_quadruped.py`).",
        "- **Action**: one number a per LMDP step of one stride (1 s), the turn pattern u = 0.35 rad·a·[+1, -1, -1, +1] "
        "(one trot diagonal's hips forward, the other's back), not four free hip offsets. The first version used one "
        "stride gain per side; its heading response was even in the gain (a one-step pulse a_L = +1 turned the robot "
        "0.075 rad left, a_L = -1 0.20 rad left too), so eq. (22) estimated B_ψ ≈ 0.02 rad/s per unit gain against "
        "0.06 rad/s measured with a held gain, and the learned policies barely acted (mean abs(a) 0.01-0.06 for an "
        "exploration std of 0.5; primitive 1 ended 0.05 m worse than the CPG). The turn pattern is odd in a "
        "(held ±0.35 rad: ±0.077 rad/s) and eq. (22) gives B_ψ ≈ 0.09 rad/s.",
        "- **Ramp**: each decision's change of a reaches the hips linearly over half a stride (a first-order hold of "
        "the same step-wise action). Switched at once, a pulse a = +1 turned the robot 0.10-0.19 rad and a = -1 only "
        "0.07 rad depending on the gait phase, and noise-driven walks drifted 0.17 m left; ramped: +0.08 / -0.08 to "
        "-0.09 rad at every phase tried.",
        f"- **Exploration noise** σ/√h = {cfg.noise_std} (σ of eq. 2 also sets the control cost u'u/2σ²): the LMDP's "
        "optimal end point is the passive one reweighted by exp(-g) (eq. 8-13), so a policy can only steer as far as "
        "the passive walks spread. Spread of the end points across the row (std): 0.10 m at 0.5, 0.14-0.16 m at 0.7, "
        "0.17 m at 0.8 (600 episodes), 0.17-0.20 m at 1.0 (the turn rate saturates near 0.08 rad/s, so more noise "
        "adds little and is clipped more often at ±a_max).",
        f"- **Landmarks** 0.3 m apart (not a measured paper value; the first version used 0.5 m), landmark 1 on the "
        f"right, terminal width {cfg.terminal_width_m} m = (0.3/2)/√(2 ln 1.72) so that 0.86·(exp(-g_1) + exp(-g_2)) = 1 "
        "at the composite target. With 0.5 m and 0.24 m the LMDP optimum stops 0.33 m short of a side landmark. Noise "
        "walks drift 0.03 m left on average (SE 0.007, 600 episodes); with landmark 1 on the right the composite "
        "target (between 1 and 2) is further off the CPG's path, 0.18 m instead of 0.12 m, as in the paper, where the "
        "CPG walked to the front landmark and the composite needed learning (`plant/quadruped_tasks.py`).",
        f"- Episodes end at the landmark row (first exit), so z needs no time dependence; q = {cfg.q_per_s}/s instead "
        "of 0.95 (measured with the first version: with 0.95/s, z <= 0 at 36 % of the visited states of an 11 s walk, "
        "against 0.4-4.5 % with 0.1/s).",
        "- Learning policies run their current policy plus noise and reweight the samples to their base dynamics with "
        "per-step likelihood ratios ρ (actions clipped at ±a_max count as censored samples; without that one "
        "episode's ratios of 1e6 made A singular); a solve that fails keeps the previous fit. The primitives learn from "
        "passive episodes only.",
        "- \"Episodes to reach\" uses full trailing windows only (a partial window let a lucky first episode count).",
        "- The value-weighted composite's weights are c·w with c from an exhaustive search, as in the paper. Note for "
        "reading the distances: the composite's terminal cost g' (eq. 14) is nearly flat between landmarks 1 and 2 "
        "(exp(-g') >= 0.86 from one to the other), so the policies learned on it are not asked to end at the midpoint "
        "the distance is measured to; v' = c·Σ w_i v_i (eq. 18) has its minimum at the midpoint.",
        "",
        "Data: `learning_curves.csv`, `final_positions.csv`, `primitive_curves.csv`, `primitive_final_positions.csv`, "
        "`runs.csv`, `summary.json`.",
        "",
    ]
    (out / "quadruped.md").write_text("\n".join(lines))


# --------------------------------------------------------------------------- CLI


def add_arguments(parser: argparse.ArgumentParser) -> None:
    d = ExperimentConfig()
    parser.add_argument("--out", type=Path, required=True, help="directory for the CSV, PNG and Markdown outputs")
    parser.add_argument("--quick", action="store_true", help="a few episodes and 2 runs (for CI); explicit options override it")
    parser.add_argument("--runs", type=int, help=f"independent runs (default {d.runs}; --quick: {QUICK['runs']})")
    parser.add_argument("--passive-episodes", type=int, help=f"passive episodes the primitives learn from (default {d.passive_episodes})")
    parser.add_argument("--eval-every", type=int, help=f"evaluate the primitives every N passive episodes (default {d.eval_every})")
    parser.add_argument("--eval-episodes", type=int, help=f"episodes per primitive evaluation (default {d.eval_episodes})")
    parser.add_argument("--composite-episodes", type=int, help=f"episodes per composite-task policy (default {d.composite_episodes})")
    parser.add_argument("--final-episodes", type=int, help=f"last episodes counted as final (default {d.final_episodes})")
    parser.add_argument("--noise", dest="noise_std", type=float, help=f"exploration std per LMDP step, σ/√h (default {d.noise_std})")
    parser.add_argument("--q", dest="q_per_s", type=float, help=f"state cost rate q per s (default {d.q_per_s})")
    parser.add_argument("--seed", type=int, help="base seed (default 0)")
    parser.add_argument("--two-process", action="store_true",
                        help="run every episode as a plant process and a controller process over Zenoh (hil run, lockstep)")
    parser.add_argument("--jobs", type=int, help="runs in parallel worker processes (default 1)")


_OPTIONS = (("runs", "--runs"), ("passive_episodes", "--passive-episodes"), ("eval_every", "--eval-every"),
            ("eval_episodes", "--eval-episodes"), ("composite_episodes", "--composite-episodes"),
            ("final_episodes", "--final-episodes"), ("noise_std", "--noise"), ("q_per_s", "--q"), ("seed", "--seed"),
            ("jobs", "--jobs"))


def command_line(args: argparse.Namespace) -> str:
    """The command that repeats this run (for the Markdown summary)."""
    parts = ["hil experiment quadruped", f"--out {args.out}"]
    if args.quick:
        parts.append("--quick")
    parts += [f"{flag} {getattr(args, name)}" for name, flag in _OPTIONS if getattr(args, name, None) is not None]
    if args.two_process:
        parts.append("--two-process")
    return " ".join(parts)


def config_from_args(args: argparse.Namespace) -> ExperimentConfig:
    values: dict[str, Any] = dict(QUICK) if args.quick else {}
    for name, _ in _OPTIONS:
        v = getattr(args, name, None)
        if v is not None:
            values[name] = v
    if args.two_process:
        values["two_process"] = True
    if "final_episodes" not in values and "composite_episodes" in values:
        values["final_episodes"] = max(1, min(ExperimentConfig.final_episodes, values["composite_episodes"] // 4))
    return ExperimentConfig(**values)


def _run_worker(args: tuple[dict, int]) -> dict:
    cfg_d, run = args
    logging.basicConfig(level=logging.WARNING)
    return run_one(ExperimentConfig.from_dict(cfg_d), run)


def run_experiment(cfg: ExperimentConfig, out: Path, command: str = "hil experiment quadruped", progress: bool = False) -> dict:
    """All runs, then the CSV, figures, ``summary.json`` and ``quadruped.md`` in ``out``; returns the summary."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    if cfg.jobs > 1 and cfg.runs > 1:
        import multiprocessing
        from concurrent.futures import ProcessPoolExecutor

        with ProcessPoolExecutor(max_workers=min(cfg.jobs, cfg.runs), mp_context=multiprocessing.get_context("spawn")) as pool:
            results = list(pool.map(_run_worker, [(cfg.to_dict(), r) for r in range(cfg.runs)]))
    else:
        bar = None
        if progress:
            from tqdm import tqdm

            per_run = (cfg.passive_episodes + 4 * cfg.composite_episodes + len(cfg.value_scales)
                       + 3 * cfg.eval_episodes * len(range(cfg.eval_every, cfg.passive_episodes + 1, cfg.eval_every)))
            bar = tqdm(total=per_run * cfg.runs, unit="episode", desc="quadruped", file=sys.stderr)
        results = []
        try:
            for r in range(cfg.runs):
                results.append(run_one(cfg, r, progress=(bar.update if bar is not None else None)))
        finally:
            if bar is not None:
                bar.close()
    elapsed = time.perf_counter() - t0
    summary = summarise(cfg, results)
    summary["elapsed_s"] = elapsed
    summary["config"] = cfg.to_dict()
    write_tables(cfg, results, out)
    summary["figures"] = write_figures(cfg, results, out)
    (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    write_markdown(cfg, summary, out, command, elapsed)
    return summary


def main(args: argparse.Namespace) -> int:
    try:
        cfg = config_from_args(args)
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    summary = run_experiment(cfg, args.out, command=command_line(args), progress=True)
    P = summary["policies"]
    print(f"wrote {args.out}/quadruped.md (+ CSV, PNG, summary.json) in {summary['elapsed_s']:.0f} s, {summary['mode']}")
    for name in POLICIES:
        p = P[name]
        n = p["episodes_to_scratch_final"]
        print(f"  {p['label']:30s} first {_pm(p['initial_m'])}  last {_pm(p['final_m'])}  "
              f"episodes to from-scratch final: {'never' if n is None else n}")
    claim = summary["claim_half_the_episodes"]
    print(f"  claim (composite+learning needs at most half the episodes of scratch): "
          f"{'cannot be judged' if claim is None else ('holds' if claim else 'does not hold')} ({summary['claim_reason']})")
    lw = summary["primitive_learning_wall_s"]
    print(f"  primitives learned in {lw['mean']:.1f} s per run (max {lw['max']:.1f} s) from {lw['passive_episodes']} passive episodes")
    return 0
