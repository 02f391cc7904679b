"""Both runtime loops in this process: the plant loop and the controller loop joined by an
in-process link (:mod:`transport.inproc`), for experiments that fly many short lockstep
episodes and for tests of the loops themselves.

:func:`fly_in_process` runs ``plant.process.run_plant`` in the calling thread and
``controller.process.run_controller`` in a second one. They are the loops a two-process
run uses, with the same logs (``log_dir/plant.parquet``, ``plant_rx.parquet``,
``controller.parquet``); only the link differs, and with it what a network link adds
(codec, MAC, wire time). In lockstep the outcome is the same as a two-process run's for the
same configuration (``hil experiment quadruped --two-process`` checks it).
"""

from __future__ import annotations

import signal
import threading
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np


@dataclass(frozen=True)
class InProcessRun:
    """What :func:`fly_in_process` returns: each loop's summary (also in its log header)."""

    plant: dict
    controller: dict


class ControllerLoopFailed(RuntimeError):
    """The controller loop raised (the plant loop had finished or stopped meanwhile)."""


def fly_in_process(world, controller, plant_cfg, controller_cfg, info: dict, log_dir: Path, *,
                   fallback=None, done: Callable[[np.ndarray], bool] | None = None,
                   plant_header: dict | None = None, controller_header: dict | None = None,
                   progress=None, stop_controller_at_state: int | None = None) -> InProcessRun:
    """Fly ``world`` (already reset) under ``controller`` through both loops in this process.

    ``plant_cfg`` / ``controller_cfg`` are ``PlantLoopConfig`` / ``ControllerLoopConfig``;
    ``info`` is what the controller's ``reset`` gets (the plant's declared interface and
    ``rate_hz``); ``fallback`` the controller's fallback (default: zero input); ``done`` ends
    the episode when the plant's observation satisfies it and ``plant_cfg.stop_on_success``.
    ``stop_controller_at_state`` stops the controller loop just before the plant sends that
    state (a controller that dies, for failsafe tests). The caller's SIGINT/SIGTERM handlers
    are kept (the plant loop installs its own while it runs in the main thread). Raises
    :class:`ControllerLoopFailed` if the controller loop raised.
    """
    from controller.api import ZeroController
    from controller.process import run_controller
    from plant.process import run_plant
    from transport.inproc import inproc_pair

    log_dir = Path(log_dir)
    log_dir.mkdir(parents=True, exist_ok=True)
    plant_end, ctrl_end = inproc_pair()
    stop = threading.Event()
    result: dict = {}
    failure: list[BaseException] = []

    def controller_loop() -> None:
        try:
            result["controller"] = run_controller(
                controller, fallback or ZeroController(), ctrl_end, controller_cfg, info, log_dir / "controller",
                {"process": "controller", **(controller_header or {})}, stop=stop)
        except BaseException as exc:  # surfaced in the caller's thread
            failure.append(exc)

    thread = threading.Thread(target=controller_loop, name="controller-loop", daemon=True)
    if stop_controller_at_state is not None:
        send = plant_end.send

        def send_unless_stopped(msg) -> None:
            if msg.seq >= stop_controller_at_state and thread.is_alive():
                stop.set()  # run_controller interrupts its link's wait on a stop
                thread.join(timeout=10)
            send(msg)

        plant_end.send = send_unless_stopped
    handlers = ({sig: signal.getsignal(sig) for sig in (signal.SIGINT, signal.SIGTERM)}
                if threading.current_thread() is threading.main_thread() else {})
    thread.start()
    try:
        summary = run_plant(world, plant_end, plant_cfg, log_dir, {"process": "plant", **(plant_header or {})},
                            done=done, progress=progress)
    finally:
        for sig, handler in handlers.items():
            signal.signal(sig, handler)
        stop.set()  # the controller loop's wait for a state ends at once (run_controller interrupts its link)
        thread.join(timeout=10)
    if failure:
        raise ControllerLoopFailed(f"the controller loop failed: {failure[0]!r}") from failure[0]
    if thread.is_alive():
        raise ControllerLoopFailed("the controller loop did not stop within 10 s")
    return InProcessRun(plant=summary, controller=result.get("controller", {}))
