"""Persistent sessions: one plant process and one controller process that fly many runs in a row.

Starting the two processes (the interpreter, numpy, PyBullet, Zenoh, pyarrow) costs more
than a short lockstep run itself. A :class:`ProcessPair` starts them once and then flies
each run as :func:`hil.launch.launch` would: the run gets its own run folder, session (rig
name, Zenoh port, key), links, controller, logs, ``run.json`` and report, and its
processes' output goes to ``RUN/plant.log`` / ``RUN/controller.log``. What is carried into
the next run: what was imported, and the plant's PyBullet world when the next run builds the
same one (``hil.process_main``), reset to that run's start state. In lockstep a run flown
through a pair leaves the same logs, bit for bit, as the same run flown by a new pair of
processes (``tests/hil/test_pair.py``; ``hil bench sessions`` measures the throughput).

The launcher talks to each process over its stdin and stdout (the supervision channel,
never the plant-controller link). Requests, one JSON object per line:
``{"run": RUN}`` starts a run from its folder, ``{"stop": RUN}`` ends that run (the
controller's ends this way; the plant ends its own at the run's duration), ``{"exit":
true}`` or end of input ends the process. Replies: ``{"ready": PID}`` once the process
has imported what runs need, ``{"done": RUN, "rc": 0|1}`` after each run (1: the run
failed; its ``error:`` line is in the run's log). A process that dies or does not answer
is killed and started again before the next run.
"""

from __future__ import annotations

import atexit
import contextlib
import json
import logging
import os
import queue
import select
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Callable

from hil.config import RunConfig, resolve_link

log = logging.getLogger(__name__)

ROLES = ("plant", "controller")
READY_TIMEOUT_S = 120.0  # importing the stack on a loaded 2-core machine
STOP_GRACE_S = 10.0  # a stopped run flushes its logs within this


# -- the process side: python -m hil.process_main plant|controller (no run folder) ---------
def _preload(role: str) -> None:
    """Import what every run of ``role`` needs, so that a run does not pay for it."""
    import importlib

    names = ["numpy", "pyarrow.parquet", "zenoh", "can", "transport.links", "transport.zenoh_link", "transport.can_link", "transport.shm_link",
             "transport.tick_log", "hil.plan"]
    names += ["pybullet", "plant", "plant.process", "plant.tasks"] if role == "plant" else \
        ["controller.process", "controller.cafvi", "controller.policies", "hil.learn", "plant.tasks"]
    for name in names:
        try:
            importlib.import_module(name)
        except ImportError as exc:  # a run that needs it fails with its own error line
            log.warning("could not preload %s: %s", name, exc)


@contextlib.contextmanager
def _output_to(path: Path):
    """Send this process's stdout and stderr (file descriptors 1 and 2) to ``path`` meanwhile."""
    sys.stdout.flush()
    sys.stderr.flush()
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
    saved = os.dup(1), os.dup(2)
    os.dup2(fd, 1)
    os.dup2(fd, 2)
    os.close(fd)
    try:
        yield
    finally:
        sys.stdout.flush()
        sys.stderr.flush()
        os.dup2(saved[0], 1)
        os.dup2(saved[1], 2)
        for s in saved:
            os.close(s)


@contextlib.contextmanager
def _process_state_kept():
    """Undo what a run may change in the process: CPU affinity (``--target-cpu cpu=``) and
    the main thread's scheduling class (``try_realtime``)."""
    affinity = os.sched_getaffinity(0) if hasattr(os, "sched_getaffinity") else None
    try:
        yield
    finally:
        from transport.pacing import normal_scheduling

        normal_scheduling()
        if affinity is not None:
            with contextlib.suppress(OSError):
                os.sched_setaffinity(0, affinity)


def serve(role: str, run_one: Callable[[str, Path, threading.Event], int]) -> int:
    """Serve runs of ``role`` as the module docstring describes; ``run_one(role, run_dir,
    stop)`` flies one (``hil.process_main.run_one``). Returns the process's exit code."""
    reply = os.fdopen(os.dup(1), "w", buffering=1)
    os.dup2(2, 1)  # a stray print goes to the process's own log, never into the replies
    _preload(role)
    requests: queue.Queue = queue.Queue()
    lock = threading.Lock()
    stops: dict[str, threading.Event] = {}  # run folder -> its stop event, made by whichever comes first

    def stop_of(run: str) -> threading.Event:
        with lock:
            return stops.setdefault(run, threading.Event())

    def read() -> None:
        for line in sys.stdin:
            try:
                msg = json.loads(line)
            except ValueError:
                log.error("ignoring a request that is not JSON: %r", line[:200])
                continue
            if "stop" in msg:
                stop_of(str(msg["stop"])).set()
            else:
                requests.put(msg)
        requests.put({"exit": True})
        with lock:
            for event in stops.values():
                event.set()

    threading.Thread(target=read, name="requests", daemon=True).start()
    signal.signal(signal.SIGTERM, lambda *_: requests.put({"exit": True}))  # between runs; a run installs its own
    reply.write(json.dumps({"ready": os.getpid()}) + "\n")
    while True:
        msg = requests.get()
        if msg.get("exit") or "run" not in msg:
            return 0
        run = str(msg["run"])
        stop = stop_of(run)
        with _output_to(Path(run) / f"{role}.log"), _process_state_kept():
            rc = run_one(role, Path(run), stop)
        with lock:
            stops.pop(run, None)
        reply.write(json.dumps({"done": run, "rc": rc}) + "\n")


# -- the launcher side --------------------------------------------------------------------------
class _Server:
    """One served process and the reply lines read from its stdout."""

    def __init__(self, role: str, log_path: Path) -> None:
        self.role = role
        self._log = open(log_path, "ab")
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "hil.process_main", role],
            stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=self._log,
            env=dict(os.environ, PYTHONUNBUFFERED="1"), cwd=os.getcwd(),
            start_new_session=True,  # Ctrl-C reaches the launcher only
        )
        self._buf = b""
        self._lines: list[dict] = []
        self.pid = None

    def alive(self) -> bool:
        return self.proc.poll() is None

    def send(self, msg: dict) -> bool:
        try:
            self.proc.stdin.write((json.dumps(msg) + "\n").encode())
            self.proc.stdin.flush()
            return True
        except (BrokenPipeError, OSError, ValueError):
            return False

    def reply(self, timeout_s: float) -> dict | None:
        """The next reply, waiting at most ``timeout_s``; None if none came (or the process ended)."""
        deadline = time.monotonic() + timeout_s
        while not self._lines:
            fd = self.proc.stdout.fileno()
            ready, _, _ = select.select([fd], [], [], max(0.0, deadline - time.monotonic()))
            if not ready:
                return None
            chunk = os.read(fd, 65536)
            if not chunk:  # the process closed its stdout: it is ending
                self.proc.wait(timeout=5)
                return None
            self._buf += chunk
            *lines, self._buf = self._buf.split(b"\n")
            for line in lines:
                try:
                    self._lines.append(json.loads(line))
                except ValueError:
                    log.warning("%s process: unreadable reply %r", self.role, line[:200])
        return self._lines.pop(0)

    def kill(self) -> None:
        if self.alive():
            self.proc.kill()
        with contextlib.suppress(subprocess.TimeoutExpired):
            self.proc.wait(timeout=5)
        self.close_pipes()

    def close(self) -> None:
        if self.alive():
            self.send({"exit": True})
            with contextlib.suppress(OSError, ValueError):
                self.proc.stdin.close()
            try:
                self.proc.wait(timeout=STOP_GRACE_S)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(timeout=5)
        self.close_pipes()

    def close_pipes(self) -> None:
        for f in (self.proc.stdin, self.proc.stdout, self._log):
            with contextlib.suppress(OSError, ValueError):
                f.close()


class ProcessPair:
    """A plant process and a controller process that fly many runs in a row (module docs).

    ``run(cfg, run_dir, ...)`` takes the same arguments as :func:`hil.launch.launch` (but for
    ``kill_controller_after_s``) and returns the same :class:`~hil.launch.RunResult`. Use it as
    a context manager, or call :meth:`close`. Not for use from several threads at once.
    """

    def __init__(self, log_dir: Path | None = None) -> None:
        self._own_dir = log_dir is None
        self.log_dir = Path(tempfile.mkdtemp(prefix="hil-pair-")) if log_dir is None else Path(log_dir)
        self.log_dir.mkdir(parents=True, exist_ok=True)
        self._servers: dict[str, _Server] = {}
        self._info: dict[tuple, dict] = {}
        self.starts = {role: 0 for role in ROLES}  # processes started, per role (restarts included)

    # -- processes
    def _start(self, role: str) -> _Server:
        server = _Server(role, self.log_dir / f"{role}.log")
        msg = server.reply(READY_TIMEOUT_S)
        if not msg or "ready" not in msg:
            server.kill()
            raise RuntimeError(f"the {role} process did not start (see {self.log_dir / (role + '.log')})")
        server.pid = msg["ready"]
        self.starts[role] += 1
        return server

    def start(self) -> "ProcessPair":
        """Start whichever of the two processes is not running (``run`` does this itself)."""
        for role in ROLES:
            s = self._servers.get(role)
            if s is None or not s.alive():
                if s is not None:
                    s.close_pipes()
                self._servers[role] = self._start(role)
        return self

    def pids(self) -> dict[str, int | None]:
        return {role: s.pid for role, s in self._servers.items()}

    def close(self) -> None:
        for s in self._servers.values():
            s.close()
        self._servers.clear()
        if self._own_dir:
            shutil.rmtree(self.log_dir, ignore_errors=True)

    def __enter__(self) -> "ProcessPair":
        return self.start()

    def __exit__(self, *exc) -> None:
        self.close()

    def _plant_info(self, cfg: RunConfig) -> dict:
        from hil.launch import plant_info

        key = (cfg.task, cfg.physics_hz, cfg.rate_hz)
        if key not in self._info:
            self._info[key] = plant_info(cfg)
        return self._info[key]

    # -- one run
    def run(self, cfg: RunConfig, run_dir: Path, *, params: dict | None = None, progress: bool = False,
            report: bool = True, plots: bool = True, timeout_s: float | None = None):
        """Fly one run into ``run_dir`` with this pair's processes; see :func:`hil.launch.launch`."""
        from hil.launch import default_timeout_s, finish_run, free_port, open_bus, open_live, prepare_run_dir, watch
        from hil.plan import Session

        cfg = resolve_link(cfg, same_host_harness=True)  # both ends are this pair's, on this host: shm unless asked
        run_dir = prepare_run_dir(cfg, run_dir, params, self._plant_info(cfg)).resolve()
        if timeout_s is None:
            timeout_s = default_timeout_s(cfg)
        self.start()
        plant, ctrl = self._servers["plant"], self._servers["controller"]
        t_start = time.monotonic()
        codes: dict[str, int | None] = {"plant": None, "controller": None}
        controller_died = False
        with contextlib.ExitStack() as stack:
            live = open_live(cfg, stack)
            bus = open_bus(cfg, run_dir, stack)
            rig = f"r{os.getpid()}x{time.monotonic_ns() % 100000}"
            Session.new(rig, cfg.zenoh_port or free_port(), bus.port if bus else 0,
                        live.telemetry_port if live else 0).write(run_dir)
            run = str(run_dir)
            for s in (plant, ctrl):
                s.send({"run": run})

            def step() -> str | None:
                nonlocal controller_died
                msg = plant.reply(0.05)
                if msg is not None:
                    codes["plant"] = msg.get("rc")
                    return "completed" if codes["plant"] == 0 else "child_crash"
                if not plant.alive():
                    codes["plant"] = plant.proc.returncode
                    return "child_crash"
                if codes["controller"] is None and not controller_died:
                    cmsg = ctrl.reply(0)
                    if cmsg is not None:  # the controller's run ended on its own (an error, or idle)
                        codes["controller"] = cmsg.get("rc")
                        if codes["controller"] != 0:
                            controller_died = True
                            if not (run_dir / "progress").exists():
                                log.error("the controller failed before the run started; see %s", run_dir / "controller.log")
                                return "controller_failed_to_start"
                    elif not ctrl.alive():
                        controller_died = True
                        codes["controller"] = ctrl.proc.returncode
                        log.warning("controller process exited with %s; the plant keeps running (failsafe)",
                                    codes["controller"])
                return None

            stopped_by = watch(step, run_dir, t_start, timeout_s, progress)
            # end the run on both sides: the controller's always, the plant's when it has not ended
            for role, s in (("controller", ctrl), ("plant", plant)):
                if codes[role] is None and s.alive():
                    s.send({"stop": run})
            for role, s in (("controller", ctrl), ("plant", plant)):
                if codes[role] is not None or not s.alive():
                    if codes[role] is None:
                        codes[role] = s.proc.returncode
                    continue
                msg = s.reply(STOP_GRACE_S)
                if msg is not None:
                    codes[role] = msg.get("rc")
                else:
                    log.error("the %s process did not end its run within %.0f s; restarting it", role, STOP_GRACE_S)
                    s.kill()
                    codes[role] = s.proc.returncode
            if codes["controller"] not in (0, None) and stopped_by == "completed":
                controller_died = True
        return finish_run(cfg, run_dir, codes, stopped_by, controller_died, time.monotonic() - t_start,
                          report=report, plots=plots)


_shared: ProcessPair | None = None


def shared() -> ProcessPair:
    """This process's own :class:`ProcessPair`, started on first use and closed at exit (for
    experiments that fly many runs from each worker process)."""
    global _shared
    if _shared is None:
        from multiprocessing import util

        _shared = ProcessPair()
        atexit.register(_shared.close)
        util.Finalize(_shared, _shared.close, exitpriority=10)  # a pool's worker process skips atexit
    return _shared


def fly(cfg: RunConfig, run_dir: Path, **options):
    """One run the way the experiments fly theirs: through this process's :func:`shared` pair,
    or by new processes (:func:`hil.launch.launch`) with ``HIL_FRESH_PROCESSES=1`` in the
    environment; the same logs either way. ``options`` are :meth:`ProcessPair.run`'s."""
    if os.environ.get("HIL_FRESH_PROCESSES"):
        from hil.launch import launch

        return launch(cfg, run_dir, **options)
    return shared().run(cfg, run_dir, **options)
