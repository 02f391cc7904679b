"""One end of one run, from its run folder: what a node (:mod:`hil.lifecycle.node`) does for each run.

This is the only place that knows both sides: it reads ``RUN_DIR/config.json`` and
the run's :class:`~hil.lifecycle.plan.Session` (``ports.json``), takes each side's
configuration from :mod:`hil.lifecycle.plan`, builds the world (plant side) or the controller
(controller side), and hands them to the loops in ``plant.process`` and
``controller.process``, which only meet through ``transport`` links. A failure is
logged as one ``error:`` line that the launcher repeats to the user.

With ``HIL_PROFILE=1`` in the environment each side writes a cProfile of its run to
``RUN/plant.prof`` / ``RUN/controller.prof`` (``python -m pstats``), to see where a loop's
time goes.
"""

from __future__ import annotations

import contextlib
import json
import logging
import os
import sys
import threading
import time
from pathlib import Path

import numpy as np

from hil.config import RunConfig, declared_task, from_mapping
from hil.lifecycle.plan import Plan, Session

log = logging.getLogger("hil.lifecycle.process_main")


def start_state(cfg: RunConfig, task) -> np.ndarray | None:
    """The run's start: the configured state, else the task's sampler with the run's seed; None
    for a task whose world draws its own (then ``World.reset(seed=...)``)."""
    if cfg.start_state is not None:
        return np.asarray(cfg.start_state, dtype=float)
    if task.sample_start is None:
        return None
    return np.asarray(task.sample_start(np.random.default_rng(cfg.seed), 1)[0], dtype=float)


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


class _Worlds:
    """Where a plant run gets its world. One-shot (``keep=False``): a new world, closed after
    the run. Served (:mod:`hil.lifecycle.pair`, ``keep=True``): the last run's world is kept for the next
    run that builds the same one (task and physics rate, no GUI), saving PyBullet's connect
    and load; ``reset`` then sets every state the run starts from, so its logs are the same
    bits as in a new world (tests/hil/test_pair.py, tests/hil/test_experiment_quadruped.py)."""

    def __init__(self, keep: bool) -> None:
        self.keep = keep
        self._kept_key = self._world = None

    @staticmethod
    def _key(cfg) -> tuple:
        return cfg.task, float(cfg.physics_hz), bool(cfg.gui)

    def take(self, cfg, make_world):
        world, self._world = self._world, None
        if world is not None and self._kept_key != self._key(cfg):
            world.close()
            world = None
        return world if world is not None else make_world(cfg.task, physics_hz=cfg.physics_hz, gui=cfg.gui)

    def give_back(self, cfg, world, in_order: bool) -> None:
        """After the run: kept if this process serves runs, the world is headless and the run
        left it in order; closed otherwise."""
        if self.keep and in_order and not cfg.gui:
            self._kept_key, self._world = self._key(cfg), world
        else:
            world.close()


_worlds = _Worlds(keep=False)  # main() makes it a keeping one when this process serves runs


def plant_main(run_dir: Path, p: Plan, stop: threading.Event | None = None) -> int:
    from plant import make_world
    from plant.process import run_plant
    from plant.world import PlantInterface
    from transport.links import open_link
    from transport.pacing import try_realtime

    cfg = p.cfg
    rt = try_realtime(cfg.realtime_sched and cfg.mode == "realtime")
    task = declared_task(cfg.task)
    with contextlib.ExitStack() as stack:  # on any way out: everything opened is closed, the world kept or closed
        world = _worlds.take(cfg, make_world)
        in_order = []
        stack.callback(lambda: _worlds.give_back(cfg, world, bool(in_order)))
        x0 = start_state(cfg, task)
        if x0 is not None:
            world.reset(state=x0)
        else:
            world.reset(seed=cfg.seed)
        header = {
            "process": "plant",
            "pid": os.getpid(),
            **PlantInterface.of(world, cfg.task).as_dict(),
            "start_state": None if x0 is None else x0.tolist(),
            "config": cfg.to_dict(),
            "ports": p.session.public(),
            "realtime": rt.as_dict(),
            "started_unix_s": time.time(),
        }
        # the task's success set ends a run that asks to stop on it (the quadruped's: its landmark row)
        done = lambda obs: bool(task.success(np.asarray(obs)[None, :])[0])  # noqa: E731
        sender = _telemetry(p)
        if sender is not None:
            stack.callback(sender.close)
        link = open_link(p.link("plant", run_dir), role="plant")
        stack.callback(link.close)
        progress = _Progress(run_dir)
        stack.callback(progress.close)
        summary = run_plant(world, link, p.plant_loop(), run_dir, header, done=done, progress=progress, stop=stop,
                            telemetry=(lambda row: sender.put("/plant/state", row, urgent=row["failsafe"])) if sender else None)
        if summary.get("stopped_by") != "state_unsendable":  # diverged physics (NaN): not a world to fly again
            in_order.append(True)
    log.info("plant finished: %s", summary)
    return 0


def _telemetry(p: Plan):
    """The live view's telemetry sender, when the run has one (``hil run --live``)."""
    if not p.session.telemetry_port:
        return None
    from transport.telemetry import TelemetrySender

    return TelemetrySender(p.session.telemetry_port)


def build_controller(cfg: RunConfig, info: dict, params: dict | None):
    """The controller the run uses: a plug-in, or a built-in CAFVI policy with learned θ."""
    from controller.api import ZeroController, as_controller, load_controller

    if cfg.controller:
        return load_controller(cfg.controller)
    return as_controller(builtin_policy(cfg.policy, cfg.task, params)) if cfg.policy != "zero" else ZeroController()


def builtin_policy(policy: str, task_name: str, params: dict | None):
    from controller.api import ZeroController
    from hil.builtin import policy_controller

    if policy == "zero":
        return ZeroController()
    if params is None:
        raise ValueError(f"policy {policy!r} needs learned parameters (run `hil learn --task {task_name}`)")
    if policy.startswith("lmdp-"):
        from controller.lmdp_controller import quadruped_controller

        return quadruped_controller(policy, params)
    return policy_controller(task_name, policy, params)


def controller_main(run_dir: Path, p: Plan, stop: threading.Event | None = None) -> int:
    from controller.process import run_controller
    from transport.links import open_link
    from transport.pacing import try_realtime

    cfg = p.cfg
    rt = try_realtime(cfg.realtime_sched and cfg.mode == "realtime")
    info = json.loads((run_dir / "plant_info.json").read_text())
    params = None
    if (run_dir / "params.json").exists():
        params = json.loads((run_dir / "params.json").read_text())
    if params is not None:
        info = dict(info, params=params)  # plug-ins get their parameters in reset(info)
    main_ctrl = p.wrap_controller(build_controller(cfg, info, params))
    fallback = builtin_policy(cfg.fallback_policy, cfg.task, params)
    loop_cfg = p.controller_loop()
    header = {
        "process": "controller",
        "pid": os.getpid(),
        "policy": cfg.controller or cfg.policy,
        "target_cpu": cfg.target_cpu,
        # non-empty: this log's stamps are on the controller's own clock (simulated, or its own host's)
        "clock": cfg.clock or ("host" if cfg.controller_at else ""),
        "fallback_policy": cfg.fallback_policy,
        "overrun_policy": cfg.overrun,
        "deadline_s": loop_cfg.deadline_s,
        "cmd_names": info["cmd_names"],
        "config": cfg.to_dict(),
        "ports": p.session.public(),
        "realtime": rt.as_dict(),
        "sched": rt.sched,
        "spin_us": rt.spin_us,
        "started_unix_s": time.time(),
    }
    sender = _telemetry(p)
    link = open_link(p.link("controller", run_dir), role="controller")
    try:
        summary = run_controller(main_ctrl, fallback, link, loop_cfg, info, run_dir / "controller", header, stop=stop,
                                 telemetry=(lambda row: sender.put("/controller/tick", row, urgent=not row["deadline_met"]))
                                 if sender else None)
    finally:
        if sender is not None:
            sender.close()
        link.close()
    log.info("controller finished: %s", summary)
    return 0


def run_one(role: str, run_dir: Path, stop: threading.Event | None = None, session_file: str | None = None) -> int:
    """One run of ``role`` from its run folder (its session from ``session_file``, default
    ``ports.json``); 0, or 1 after logging the failure as one ``error:`` line on stderr
    (which the launcher repeats to the user)."""
    try:
        cfg = from_mapping(json.loads((run_dir / "config.json").read_text()), source="config.json")
        p = Plan(cfg, Session.read(run_dir, session_file), zenoh_user=_zenoh_user(cfg, run_dir, session_file))
        if os.environ.get("HIL_PROFILE"):
            import cProfile

            prof = cProfile.Profile()
            try:
                return prof.runcall(plant_main if role == "plant" else controller_main, run_dir, p, stop)
            finally:
                prof.dump_stats(str(run_dir / f"{role}.prof"))
        return plant_main(run_dir, p, stop) if role == "plant" else controller_main(run_dir, p, stop)
    except Exception as exc:
        log.exception("the %s process failed", role)
        print(f"error: {role}: {type(exc).__name__}: {exc}", file=sys.stderr, flush=True)  # the launcher repeats this line
        return 1


def _zenoh_user(cfg: RunConfig, run_dir: Path, session_file: str | None) -> dict | None:
    """The content of the run's ``--zenoh-config``, as the run carried it in its session file
    (never the file's path: that is on the launcher's host)."""
    carried = json.loads((run_dir / (session_file or "ports.json")).read_text()).get("zenoh_config")
    if cfg.zenoh_config and cfg.link in ("zenoh", "both") and carried is None:
        raise ValueError(f"zenoh_config={cfg.zenoh_config!r}: the run names a Zenoh config, but its content did not "
                         "come with the run")
    return carried


def keep_worlds() -> None:
    """From now on, a plant run keeps its world for the next run that builds the same one (a node)."""
    global _worlds
    _worlds = _Worlds(keep=True)
