"""The experiment's ``--two-process`` episodes: each one a full ``hil run`` (plant and controller
processes over Zenoh, lockstep), giving the same logs, and so the same episode, as the
in-process runner of :mod:`hil.learn_lmdp.episodes`.
"""

from __future__ import annotations

import shutil
import tempfile
import time
from pathlib import Path

from controller.lmdp_quadruped import WalkerController, WalkerPolicy, WalkerSpec
from hil.config import RunConfig
from hil.learn_lmdp.episodes import Episode, EpisodeSpec, ExperimentError, InprocRunner, finish_episode, plant_info
from hil.learn_lmdp.settings import ExperimentConfig
from hil.lifecycle.pair import fly
from plant.quadruped import QuadrupedWorld
from plant.quadruped_tasks import primitive_tasks

#: The plug-in the two-process episodes load in the controller process (see EpisodeController).
CONTROLLER_SPEC = "hil.experiments.quadruped.episodes:EpisodeController"


class TwoProcessRunner:
    """Episodes as full two-process runs (plant and controller processes over Zenoh, lockstep):
    through this worker's persistent pair (:func:`hil.lifecycle.pair.shared`), or new processes per
    episode with ``HIL_FRESH_PROCESSES=1`` (:func:`hil.lifecycle.pair.launch`), the same logs either
    way. The controller process loads :class:`EpisodeController`; the episode's policy is the
    run's parameters (``params.json``, handed to the plug-in in ``reset(info)``).

    ``controller_at`` (``tcp/ADDR:PORT``, with the pairing ``key_file``): every episode's
    controller flies on that node, on another host (docs/deploy.md), through one pair kept
    for all of this runner's episodes (its plant node started here)."""

    def __init__(self, cfg: ExperimentConfig, keep_dir: Path | None = None, *, controller_at: str | None = None,
                 key_file: str | None = None) -> None:
        self.cfg = cfg
        self.remote = {"controller_at": controller_at, "key_file": key_file} if controller_at else {}
        self._pair = None
        if controller_at:
            from hil.lifecycle.pair import ProcessPair
            from hil.lifecycle.session import Ends

            self._pair = ProcessPair(ends=Ends(controller_at, None, key_file))
        with QuadrupedWorld(physics_hz=cfg.physics_hz) as world:
            self.info = plant_info(cfg, world)
        self.goal_x = primitive_tasks()[0].goal_line_x_m
        self._keep = keep_dir
        self._tmp = Path(keep_dir) if keep_dir else Path(tempfile.mkdtemp(prefix="hil_quadruped_2p_"))
        self._tmp.mkdir(parents=True, exist_ok=True)
        self._count = 0

    def run(self, spec: EpisodeSpec) -> Episode:
        import pandas as pd  # kept out of `hil --help`

        t0 = time.perf_counter()
        cfg = self.cfg
        run_dir = self._tmp / f"ep{self._count}"
        self._count += 1
        run_cfg = RunConfig(
            task="quadruped", controller=CONTROLLER_SPEC, mode="lockstep", rate_hz=cfg.rate_hz, physics_hz=cfg.physics_hz,
            duration_s=cfg.max_episode_s, seed=spec.start_seed, realtime_sched=False, deadline_s=1.0,
            lockstep_timeout_s=10.0, **self.remote,
        )
        options = dict(params=episode_payload(spec, cfg.spec), report=False, timeout_s=120.0 + 20 * cfg.max_episode_s)
        result = self._pair.run(run_cfg, run_dir, **options) if self._pair is not None else fly(run_cfg, run_dir, **options)
        if not result.ok or result.controller_died:
            raise ExperimentError(f"two-process episode in {run_dir} ended with {result.stopped_by} (exit codes {result.exit_codes}); see its plant.log / controller.log")
        plant = pd.read_parquet(run_dir / "plant.parquet")
        X = plant[[f"x_{n}" for n in self.info["obs_names"]]].to_numpy()
        U = plant[[f"u_{n}" for n in self.info["cmd_names"]]].to_numpy()
        if self._keep is None:
            shutil.rmtree(run_dir, ignore_errors=True)
        return finish_episode(cfg, spec, X, U, self.info, self.goal_x, time.perf_counter() - t0)

    def close(self) -> None:
        if self._pair is not None:
            self._pair.close()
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

    ``hil.lifecycle.process_main`` builds plug-ins with no arguments; the episode (its policy, the walker,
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


def make_runner(cfg: ExperimentConfig, controller_at: str | None = None, key_file: str | None = None):
    """The episode runner ``cfg`` asks for: two processes per episode (their controller on the
    node at ``controller_at``, when given), or both loops in this process."""
    if controller_at:
        return TwoProcessRunner(cfg, controller_at=controller_at, key_file=key_file)
    return TwoProcessRunner(cfg) if cfg.two_process else InprocRunner(cfg)
