"""Entry point of the two processes a run starts: ``python -m hil.proc plant|controller RUN_DIR``.

This is the only place that knows both sides: it reads ``RUN_DIR/config.json`` and
builds the world (plant side) or the controller (controller side), then hands them to
the loops in ``plant.process`` and ``controller.process``, which only meet through
``transport`` links.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import sys
import threading
import time
from pathlib import Path

import numpy as np

from hil.config import RunConfig, from_mapping

log = logging.getLogger("hil.proc")


def _link_config(cfg: RunConfig, ports: dict, *, with_faults: bool):
    from transport.faults import FaultConfig, parse_faults
    from transport.links import CanConfig, LinkConfig, ZenohConfig

    faults = parse_faults(cfg.faults, seed=cfg.seed) if (with_faults and cfg.faults) else FaultConfig()
    can_port = ports.get("can_port") or cfg.can_port or CanConfig.port  # socketcand's usual 29536
    return LinkConfig(
        kind=cfg.link,
        rig=ports.get("rig", "default"),
        zenoh=ZenohConfig(port=ports.get("zenoh_port") or cfg.zenoh_port, config_file=cfg.zenoh_config),
        can=CanConfig(interface=cfg.can_interface, channel=cfg.can_channel, host="127.0.0.1", port=can_port),
        faults=faults,
    )


def sim_channel(cfg: RunConfig):
    """Lockstep applies link faults in simulated time, on the plant side."""
    from plant.process import SimChannel
    from transport.faults import parse_faults

    if not cfg.faults:
        return SimChannel(seed=cfg.seed)
    f = parse_faults(cfg.faults, seed=cfg.seed)
    return SimChannel(latency_s=f.latency_s, jitter_s=f.jitter_s, drop=f.drop, corrupt=f.corrupt, seed=cfg.seed)


def start_state(cfg: RunConfig, task) -> np.ndarray | None:
    if cfg.start_state is not None:
        return np.asarray(cfg.start_state, dtype=float)
    if task is None:
        return None
    return np.asarray(task.sample_start(np.random.default_rng(cfg.seed), 1)[0], dtype=float)


def get_task(name: str):
    from plant.tasks import get_task as _get

    try:
        return _get(name)
    except (KeyError, ValueError):
        return None


def _write_progress(run_dir: Path, k: int, n: int) -> None:
    tmp = run_dir / "progress.tmp"
    tmp.write_text(f"{k} {n}\n")
    os.replace(tmp, run_dir / "progress")


class _Progress:
    """``RUN_DIR/progress`` ("ticks done, ticks in all"), written by a thread so that a
    file write never blocks the plant loop (see ``transport.tick_log``). The loop's call
    only stores the newest value; ``close`` writes the last one."""

    def __init__(self, run_dir: Path) -> None:
        self.run_dir = run_dir
        self._latest: tuple[int, int] | None = None
        self._wake = threading.Event()
        self._stop = False
        self._thread = threading.Thread(target=self._run, name="progress", daemon=True)
        self._thread.start()

    def __call__(self, k: int, n: int) -> None:
        self._latest = (k, n)
        self._wake.set()

    def _run(self) -> None:
        from transport.pacing import normal_scheduling

        normal_scheduling()
        while not self._stop:
            self._wake.wait()
            self._wake.clear()
            latest = self._latest
            if latest is not None:
                _write_progress(self.run_dir, *latest)

    def close(self) -> None:
        self._stop = True
        self._wake.set()
        self._thread.join(timeout=5.0)
        if self._latest is not None:  # the thread may have stopped between the last call and its write
            _write_progress(self.run_dir, *self._latest)


def plant_main(run_dir: Path, cfg: RunConfig, ports: dict) -> int:
    from plant import make_world
    from plant.process import PlantLoopConfig, run_plant
    from transport.links import open_link
    from transport.pacing import try_realtime

    rt = try_realtime(cfg.realtime_sched and cfg.mode == "realtime")
    task = get_task(cfg.task)
    world = make_world(cfg.task, physics_hz=cfg.physics_hz, gui=cfg.gui)
    x0 = start_state(cfg, task)
    if x0 is not None:
        world.reset(state=x0)
    else:
        world.reset(seed=cfg.seed)
    loop_cfg = PlantLoopConfig(
        rate_hz=cfg.rate_hz,
        duration_s=cfg.duration_s,
        mode=cfg.mode,
        failsafe_silence_ticks=cfg.failsafe_silence_ticks,
        lockstep_timeout_s=cfg.lockstep_timeout_s,
        stop_on_success=cfg.stop_on_success,
        channel=sim_channel(cfg) if cfg.mode == "lockstep" else sim_channel(cfg.replace(faults="")),
    )
    header = {
        "process": "plant",
        "pid": os.getpid(),
        "obs_names": list(world.obs_names),
        "obs_units": list(world.obs_units),
        "cmd_names": list(world.cmd_names),
        "cmd_units": list(world.cmd_units),
        "cmd_lo": np.asarray(world.cmd_lo).tolist(),
        "cmd_hi": np.asarray(world.cmd_hi).tolist(),
        "physics_hz": world.physics_hz,
        "start_state": None if x0 is None else x0.tolist(),
        "config": cfg.to_dict(),
        "ports": ports,
        "realtime": rt.as_dict(),
        "started_unix_s": time.time(),
    }
    done = None
    if task is not None and hasattr(task, "success"):
        done = lambda obs: bool(task.success(np.asarray(obs)[None, :])[0])  # noqa: E731
    link = open_link(_link_config(cfg, ports, with_faults=cfg.mode == "realtime"), role="plant")
    progress = _Progress(run_dir)
    try:
        summary = run_plant(world, link, loop_cfg, run_dir, header, done=done, progress=progress)
    finally:
        progress.close()
        link.close()
        world.close()
    log.info("plant finished: %s", summary)
    return 0


def build_controller(cfg: RunConfig, info: dict, params: dict | None):
    """The controller the run uses: a plug-in, or a built-in CAFVI policy with learned θ."""
    from controller.api import ZeroController, as_controller, load_controller

    if cfg.controller:
        return load_controller(cfg.controller)
    return as_controller(builtin_policy(cfg.policy, cfg.task, params)) if cfg.policy != "zero" else ZeroController()


def builtin_policy(policy: str, task_name: str, params: dict | None):
    from controller.api import ZeroController
    from hil.learn import policy_controller

    if policy == "zero":
        return ZeroController()
    if params is None:
        raise ValueError(f"policy {policy!r} needs learned parameters (run `hil learn --task {task_name}`)")
    return policy_controller(task_name, policy, params)


def controller_main(run_dir: Path, cfg: RunConfig, ports: dict) -> int:
    from controller.process import ControllerLoopConfig, run_controller
    from transport.links import open_link
    from transport.pacing import try_realtime

    rt = try_realtime(cfg.realtime_sched and cfg.mode == "realtime")
    info = json.loads((run_dir / "plant_info.json").read_text())
    params = None
    if (run_dir / "params.json").exists():
        params = json.loads((run_dir / "params.json").read_text())
    if params is not None:
        info = dict(info, params=params)  # plug-ins get their parameters in reset(info)
    main_ctrl = build_controller(cfg, info, params)
    fallback = builtin_policy(cfg.fallback_policy, cfg.task, params)
    loop_cfg = ControllerLoopConfig(
        rate_hz=cfg.rate_hz,
        deadline_s=cfg.effective_deadline_s,
        mode=cfg.mode,
        overrun=cfg.overrun,
        fallback_ticks=cfg.fallback_ticks,
        out_of_range=cfg.out_of_range,
    )
    header = {
        "process": "controller",
        "pid": os.getpid(),
        "policy": cfg.controller or cfg.policy,
        "fallback_policy": cfg.fallback_policy,
        "overrun_policy": cfg.overrun,
        "deadline_s": cfg.effective_deadline_s,
        "cmd_names": info["cmd_names"],
        "config": cfg.to_dict(),
        "ports": ports,
        "realtime": rt.as_dict(),
        "sched": rt.sched,
        "spin_us": rt.spin_us,
        "started_unix_s": time.time(),
    }
    link = open_link(_link_config(cfg, ports, with_faults=cfg.mode == "realtime"), role="controller")
    (run_dir / "controller.ready").write_text(str(os.getpid()))
    try:
        summary = run_controller(main_ctrl, fallback, link, loop_cfg, info, run_dir / "controller", header)
    finally:
        link.close()
    log.info("controller finished: %s", summary)
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m hil.proc")
    parser.add_argument("role", choices=("plant", "controller"))
    parser.add_argument("run_dir", type=Path)
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format=f"%(asctime)s {args.role} %(name)s %(levelname)s: %(message)s")
    cfg = from_mapping(json.loads((args.run_dir / "config.json").read_text()), source="config.json")
    ports = json.loads((args.run_dir / "ports.json").read_text())
    return plant_main(args.run_dir, cfg, ports) if args.role == "plant" else controller_main(args.run_dir, cfg, ports)


if __name__ == "__main__":
    sys.exit(main())
