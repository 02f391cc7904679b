"""One episode through the runtime: the plant loop and the controller loop in lockstep.

:class:`InprocRunner` flies both runtime loops in this process (:func:`hil.runtime.fly_in_process`,
over ``transport.inproc``); :class:`TwoProcessRunner` runs a full ``hil run``
(plant and controller processes over Zenoh). Either way the learner sees only the plant's
log: :func:`finish_episode` replays the controller (deterministic in its observations and
seed) to recover the LMDP decisions and checks the replay reproduces the logged commands.
"""

from __future__ import annotations

import shutil
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from controller.lmdp_quadruped import WalkerController, WalkerPolicy, WalkerSpec, decision_arrays, replay
from hil.experiments.quadruped.settings import ExperimentConfig
from plant.quadruped_tasks import primitive_tasks

#: The plug-in the two-process episodes load in the controller process (see EpisodeController).
CONTROLLER_SPEC = "hil.experiments.quadruped.episodes:EpisodeController"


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
        t0 = time.perf_counter()
        X, U = self.fly(controller_for(spec, self.cfg.spec), spec.start_seed)
        return finish_episode(self.cfg, spec, X, U, self.info, self.goal_x, time.perf_counter() - t0)

    def fly(self, ctrl, start_seed: int) -> tuple[np.ndarray, np.ndarray]:
        """One episode of any controller (``reset(info)`` / ``act``) from ``world.reset(seed=start_seed)``:
        the plant's observations X (n, 6) and the commands in force U (n, 4), until the landmark
        row or ``max_episode_s``."""
        import pandas as pd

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


class TwoProcessRunner:
    """Episodes as full two-process runs (plant and controller processes over Zenoh, lockstep):
    through this worker's persistent pair (:func:`hil.pair.shared`), or new processes per
    episode with ``HIL_FRESH_PROCESSES=1`` (:func:`hil.launch.launch`), the same logs either
    way. The controller process loads :class:`EpisodeController`; the episode's policy is the
    run's parameters (``params.json``, handed to the plug-in in ``reset(info)``)."""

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
        from hil.pair import fly

        t0 = time.perf_counter()
        cfg = self.cfg
        run_dir = self._tmp / f"ep{self._count}"
        self._count += 1
        run_cfg = RunConfig(
            task="quadruped", controller=CONTROLLER_SPEC, mode="lockstep", rate_hz=cfg.rate_hz, physics_hz=cfg.physics_hz,
            duration_s=cfg.max_episode_s, seed=spec.start_seed, realtime_sched=False, deadline_s=1.0,
            lockstep_timeout_s=10.0,
        )
        result = fly(run_cfg, run_dir, params=episode_payload(spec, cfg.spec), report=False,
                     timeout_s=120.0 + 20 * cfg.max_episode_s)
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
    """The plug-in the two-process controller loads ("hil.experiments.quadruped.episodes:EpisodeController").

    ``hil.process_main`` builds plug-ins with no arguments; the episode (its policy, the walker,
    the exploration noise and its seed, as :func:`episode_payload` lays them out) comes as the
    run's parameters in ``reset(info)``, so one controller process can fly episode after episode.
    """

    def __init__(self) -> None:
        self._ctrl = None

    def reset(self, info: dict) -> None:
        d = info.get("params")
        if not isinstance(d, dict) or not {"walker", "noise_std", "noise_seed"} <= set(d):
            raise ValueError("EpisodeController: the run's params must be an episode (policy, walker, noise_std, "
                             f"noise_seed) as hil experiment quadruped writes it; got {type(d).__name__}")
        policy = None if d.get("policy") is None else WalkerPolicy.from_dict(d["policy"])
        self._ctrl = WalkerController(policy, WalkerSpec(**d["walker"]), noise_std=d["noise_std"], noise_seed=d["noise_seed"])
        self._ctrl.reset(info)

    def act(self, observation, t_s: float):
        return self._ctrl.act(observation, t_s)


def make_runner(cfg: ExperimentConfig):
    return TwoProcessRunner(cfg) if cfg.two_process else InprocRunner(cfg)
