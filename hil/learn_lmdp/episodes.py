"""One episode through the runtime: the plant loop and the controller loop in lockstep.

:class:`InprocRunner` flies both runtime loops in this process (:func:`hil.runtime.fly_in_process`,
over ``transport.inproc``); the experiment's ``--two-process`` runner
(``hil.experiments.quadruped.episodes``) runs a full ``hil run`` instead. Either way the
learner sees only the plant's log: :func:`finish_episode` replays the controller
(deterministic in its observations and seed) to recover the LMDP decisions and checks the
replay reproduces the logged commands.
"""

from __future__ import annotations

import shutil
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from controller.lmdp_quadruped import WalkerController, WalkerPolicy, WalkerSpec, decision_arrays, replay
from hil.learn_lmdp.settings import ExperimentConfig
from plant.quadruped import QuadrupedWorld
from plant.registry import get_task
from plant.quadruped_tasks import primitive_tasks


class ExperimentError(RuntimeError):
    """An episode did not run as the experiment requires (e.g. the replay does not match the log)."""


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


def plant_info_dict(rate_hz: float = WalkerSpec.rate_hz) -> dict:
    """The quadruped's declared interface (what ``plant_info.json`` holds, from its declaration
    in :mod:`plant.quadruped_tasks`), without a physics client."""
    return {**get_task("quadruped").interface(), "rate_hz": rate_hz}


def plant_info(cfg: ExperimentConfig, world) -> dict:
    """The interface of ``world`` (which agrees with the declaration, :func:`plant.make_world`)."""
    return plant_info_dict(cfg.rate_hz)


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


class InprocRunner:
    """Episodes through both runtime loops in this process (threads, lockstep, inproc link)."""

    def __init__(self, cfg: ExperimentConfig) -> None:
        self.cfg = cfg
        self.world = QuadrupedWorld(physics_hz=cfg.physics_hz)
        self.info = plant_info(cfg, self.world)
        self.goal_x = primitive_tasks()[0].goal_line_x_m
        self._tmp = Path(tempfile.mkdtemp(prefix="hil_quadruped_"))
        self._count = 0

    def run(self, spec: EpisodeSpec) -> Episode:
        t0 = time.perf_counter()
        X, U = self.fly(controller_for(spec, self.cfg.spec), spec.start_seed)
        return finish_episode(self.cfg, spec, X, U, self.info, self.goal_x, time.perf_counter() - t0)

    def fly(self, ctrl, start_seed: int) -> tuple[np.ndarray, np.ndarray]:
        """One episode of any controller (``reset(info)`` / ``act``) from ``world.reset(seed=start_seed)``:
        the plant's observations X (n, 6) and the commands in force U (n, 4), until the landmark
        row or ``max_episode_s``."""
        import pandas as pd  # pandas and the loops (pyarrow) stay out of `hil --help`

        from controller.process import ControllerLoopConfig
        from hil.runtime import ControllerLoopFailed, fly_in_process
        from plant.process import PlantLoopConfig

        cfg = self.cfg
        log_dir = self._tmp / f"ep{self._count}"
        self._count += 1
        self.world.reset(seed=int(start_seed))
        try:
            run = fly_in_process(
                self.world, ctrl,
                PlantLoopConfig(rate_hz=cfg.rate_hz, duration_s=cfg.max_episode_s, mode="lockstep", stop_on_success=True,
                                lockstep_timeout_s=10.0),
                ControllerLoopConfig(rate_hz=cfg.rate_hz, deadline_s=1.0, mode="lockstep", idle_timeout_s=30.0),
                self.info, log_dir, done=lambda obs: bool(obs[4] >= self.goal_x))
        except ControllerLoopFailed as exc:
            raise ExperimentError(str(exc)) from exc
        summary = run.plant
        if summary.get("stopped_by") == "stop":
            raise KeyboardInterrupt
        if summary.get("lockstep_timeouts", 0) or summary.get("failsafe_ticks", 0):
            raise ExperimentError(f"the controller did not answer every state in lockstep: {summary}")
        plant = pd.read_parquet(log_dir / "plant.parquet")
        shutil.rmtree(log_dir, ignore_errors=True)
        X = plant[[f"x_{n}" for n in self.info["obs_names"]]].to_numpy()
        U = plant[[f"u_{n}" for n in self.info["cmd_names"]]].to_numpy()
        return X, U

    def close(self) -> None:
        self.world.close()
        shutil.rmtree(self._tmp, ignore_errors=True)
