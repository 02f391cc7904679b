"""The run lifecycle: a launcher and two nodes, local or on other hosts, fly runs.

Every run, local or across hosts, one-shot or one of many, goes the same way. The
launcher holds a session with a plant node and a controller node (:mod:`hil.node`,
paired by :mod:`hil.session`). For each run it lays out the run folder (config,
parameters, the plant's declared interface), starts the virtual CAN bus when the run
needs one, sends the plant node the run (the plant node chooses the port its Zenoh
session listens on), then the controller node (with that endpoint), watches progress,
ends the run on both ends, and writes the logs each node sends back into the run folder,
so that it holds the same files whether the processes ran here or elsewhere.

A :class:`ProcessPair` with no addresses starts both nodes itself, on 127.0.0.1, and they
end with it; ``controller_at`` / ``plant_at`` (``tcp/ADDR:PORT`` with the pairing key
file) use nodes already running on other hosts (``hil node controller --listen ...``).
A local node that dies is started again before the next run; a remote one is reported.
:func:`hil.launch.launch` is one run through a new pair; a pair kept from run to run
(persistent sessions, ``hil run --repeat``, the experiments, the pytest fixture) saves
starting the processes. What is carried into the next run: what was imported, and the
plant's PyBullet world when the next run builds the same one (``hil.process_main``), reset
to that run's start state. In lockstep a run leaves the same logs, bit for bit, through a
new pair, a kept pair, or across hosts (``tests/hil/test_pair.py``, ``tests/hil/test_nodes.py``).
"""

from __future__ import annotations

import atexit
import base64
import contextlib
import json
import logging
import os
import select
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from hil.config import ConfigError, RunConfig
from hil.session import Channel, Endpoint, Ends, SessionError, connect, new_key, read_key

log = logging.getLogger(__name__)

ROLES = ("plant", "controller")
READY_TIMEOUT_S = 120.0  # importing the stack on a loaded 2-core machine
STOP_GRACE_S = 10.0  # a stopped run flushes its logs and sends them within this
CLOCK_EVERY_S = 1.0  # a clock exchange with a remote node this often during a run


class NodeGone(RuntimeError):
    """A node went away (its process died, or its session ended)."""


class NodeClient:
    """The launcher's end of one node: a local node it started (``endpoint`` None) or a
    remote one at ``endpoint``, paired with ``key``."""

    def __init__(self, role: str, log_path: Path, endpoint: Endpoint | None = None, key: bytes | None = None) -> None:
        self.role = role
        self.remote = endpoint is not None
        self.proc: subprocess.Popen | None = None
        self._tmp: Path | None = None
        self.channel: Channel | None = None
        self.gone: str | None = None
        if endpoint is None:
            endpoint, key = self._start_local(log_path)
        self.endpoint = endpoint
        try:
            self.channel = connect(endpoint, key)
            ready = self.channel.recv(READY_TIMEOUT_S)
        except SessionError as exc:
            self.kill()
            raise ConfigError(f"--{role}-at {str(endpoint)!r}: {exc}") if self.remote else RuntimeError(
                f"the local {role} node did not start: {exc} (see {log_path})") from None
        if not ready or "ready" not in ready or self.channel.peer.get("hello") != role:
            got = self.channel.peer.get("hello")
            self.kill()
            raise ConfigError(f"--{role}-at {str(endpoint)!r}: expected a {role} node, found a {got} node")
        self.pid = ready["ready"]
        self.kept = ready.get("kept", [])

    def _start_local(self, log_path: Path) -> tuple[Endpoint, bytes]:
        self._tmp = Path(tempfile.mkdtemp(prefix=f"hil-node-{self.role}-"))
        key_file = new_key(self._tmp / "key")
        self._log = open(log_path, "ab")
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "hil.node", self.role, "--listen", "tcp/127.0.0.1:0", "--key", str(key_file),
             "--home", str(self._tmp / "home"), "--with-parent"],
            stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=self._log,
            env=dict(os.environ, PYTHONUNBUFFERED="1"), cwd=os.getcwd(),
            start_new_session=True,  # Ctrl-C reaches the launcher only; it stops the nodes in order
        )
        line = _read_line(self.proc, READY_TIMEOUT_S)
        if "listening on " not in line:
            self.kill()
            raise RuntimeError(f"the local {self.role} node did not start (see {log_path})")
        endpoint = Endpoint.parse(line.split("listening on ", 1)[1].split()[0], "the local node")
        return endpoint, read_key(key_file)

    def alive(self) -> bool:
        if self.gone is not None or self.channel is None:
            return False
        return self.proc is None or self.proc.poll() is None

    def send(self, msg: dict) -> None:
        try:
            self.channel.send(msg)
        except (OSError, SessionError, AttributeError) as exc:
            self._lost(f"the session failed ({exc})")

    def recv(self, timeout_s: float) -> dict | None:
        """The node's next message within ``timeout_s``, else None; :class:`NodeGone` once it is gone."""
        if not self.alive():
            self.gone = self.gone or f"its process ended ({self.returncode()})"
            raise NodeGone(self.gone)
        try:
            return self.channel.recv(timeout_s)
        except (OSError, SessionError) as exc:
            self._lost(str(exc))

    def _lost(self, why: str) -> None:
        self.gone = self.gone or why
        if self.proc is not None:
            with contextlib.suppress(subprocess.TimeoutExpired):
                self.proc.wait(timeout=2)
        raise NodeGone(self.gone)

    def remote_gone(self) -> str | None:
        """``"tcp/ADDR:PORT: why"`` for a remote node that went away, else None."""
        return f"{self.endpoint}: {self.gone}" if self.remote and self.gone else None

    def returncode(self) -> int | None:
        return None if self.proc is None else self.proc.poll()

    def kill(self) -> None:
        """A local node: SIGKILL its process. A remote one: close the session (it ends the run)."""
        if self.proc is not None and self.proc.poll() is None:
            self.proc.kill()
            with contextlib.suppress(subprocess.TimeoutExpired):
                self.proc.wait(timeout=5)
        self._close_channel()
        self.gone = self.gone or "killed"

    def close(self) -> None:
        if self.channel is not None and self.alive() and self.proc is not None:
            with contextlib.suppress(OSError, SessionError):
                self.channel.send({"exit": True})
        self._close_channel()
        if self.proc is not None:
            try:
                self.proc.wait(timeout=STOP_GRACE_S)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(timeout=5)
            with contextlib.suppress(OSError, ValueError):
                self.proc.stdout.close()
                self._log.close()
        if self._tmp is not None:
            shutil.rmtree(self._tmp, ignore_errors=True)

    def _close_channel(self) -> None:
        if self.channel is not None:
            self.channel.close()
            self.channel = None


def _read_line(proc: subprocess.Popen, timeout_s: float) -> str:
    """The first line ``proc`` writes on stdout, or '' if none within ``timeout_s``."""
    deadline = time.monotonic() + timeout_s
    buf = b""
    fd = proc.stdout.fileno()
    while b"\n" not in buf:
        ready, _, _ = select.select([fd], [], [], max(0.0, deadline - time.monotonic()))
        if not ready:
            return ""
        chunk = os.read(fd, 4096)
        if not chunk:
            return ""
        buf += chunk
    return buf.split(b"\n", 1)[0].decode(errors="replace")


class ProcessPair:
    """A plant node and a controller node that fly many runs in a row (module docs).

    ``run(cfg, run_dir, ...)`` takes the same arguments as :func:`hil.launch.launch` and
    returns the same :class:`~hil.launch.RunResult`. Use it as a context manager, or call
    :meth:`close`. Not for use from several threads at once. ``ends`` says where the nodes
    are (default: both started here); a run whose ``controller_at`` / ``plant_at`` differ
    from the pair's is refused.
    """

    def __init__(self, log_dir: Path | None = None, ends: Ends | None = None) -> None:
        self._own_dir = log_dir is None
        self.log_dir = Path(tempfile.mkdtemp(prefix="hil-pair-")) if log_dir is None else Path(log_dir)
        self.log_dir.mkdir(parents=True, exist_ok=True)
        self.ends = ends or Ends()
        self._nodes: dict[str, NodeClient] = {}
        self._info: dict[tuple, dict] = {}
        self.starts = {role: 0 for role in ROLES}  # nodes started or paired with, per role (restarts included)

    # -- nodes
    def start(self) -> "ProcessPair":
        """Start (or pair with) whichever node is not there (``run`` does this itself)."""
        for role in ROLES:
            node = self._nodes.get(role)
            if node is None or not node.alive():
                if node is not None:
                    node.kill()
                    node.close()
                self._nodes[role] = NodeClient(role, self.log_dir / f"{role}.log", self.ends.endpoints[role], self.ends.key)
                self.starts[role] += 1
        return self

    def pids(self) -> dict[str, int | None]:
        return {role: n.pid for role, n in self._nodes.items()}

    def close(self) -> None:
        for node in self._nodes.values():
            node.close()
        self._nodes.clear()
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
            report: bool = True, plots: bool = True, timeout_s: float | None = None, reraise: bool = True,
            kill_controller_after_s: float | None = None):
        """Fly one run into ``run_dir`` with this pair's nodes; see :func:`hil.launch.launch`."""
        from hil.launch import Deaths, _reraise, _ticks, default_timeout_s, finish_run, open_bus, open_live, prepare_run_dir, watch
        from hil.signals import AS_PLANNED, deferred

        if Ends.of(cfg) != self.ends:
            raise ConfigError(f"controller_at={cfg.controller_at!r}, plant_at={cfg.plant_at!r}: this pair's nodes are at "
                              f"{self.ends.at['controller']!r} / {self.ends.at['plant']!r}")
        if kill_controller_after_s is not None and self.ends.remote:
            raise ConfigError("kill_controller_after_s: only a controller node started here can be killed")
        run_dir = prepare_run_dir(cfg, run_dir, params, self._plant_info(cfg)).resolve()
        if timeout_s is None:
            timeout_s = default_timeout_s(cfg)
        self.start()
        nodes = self._nodes
        run_id = f"{run_dir.name}-{os.getpid()}-{time.monotonic_ns() % 10**9}"
        t_start = time.monotonic()
        codes: dict[str, int | None] = {"plant": None, "controller": None}
        deaths = Deaths(run_dir)
        clock = ClockSamples()
        with contextlib.ExitStack() as stack:
            live = open_live(cfg, stack)
            bus = open_bus(cfg, run_dir, stack, host=self._bus_host())
            session = self._start_ends(cfg, run_dir, run_id, params, bus, live, clock)
            kill_at = None

            def step() -> str | None:
                nonlocal kill_at
                if self._pump("plant", run_dir, run_id, codes, 0.05):
                    return "duration" if codes["plant"] == 0 else deaths.died("plant", codes["plant"])
                if nodes["plant"].gone is not None:
                    codes["plant"] = nodes["plant"].returncode()
                    return deaths.died("plant", codes["plant"], nodes["plant"].remote_gone())
                if codes["controller"] is None and not deaths.controller_died:
                    ended = self._pump("controller", run_dir, run_id, codes, 0)
                    if ended and codes["controller"] != 0 or nodes["controller"].gone is not None:
                        if codes["controller"] is None:
                            codes["controller"] = nodes["controller"].returncode()
                        deaths.died("controller", codes["controller"], nodes["controller"].remote_gone())
                        if not (run_dir / "progress").exists():
                            log.error("the controller failed before the run started; see %s", run_dir / "controller.log")
                            return "controller_failed_to_start"
                        log.warning("the controller %s; the plant keeps running (failsafe)",
                                    nodes["controller"].gone or f"ended its run with {codes['controller']}")
                    elif nodes["controller"].remote:
                        clock.maybe_ping(nodes["controller"])
                if kill_controller_after_s is not None and kill_at is None and (run_dir / "progress").exists():
                    if _ticks(run_dir) * cfg.period_s >= kill_controller_after_s:
                        nodes["controller"].kill()
                        kill_at = time.monotonic()
                return None

            stopped_by = watch(step, run_dir, t_start, timeout_s, progress) if session else "controller_failed_to_start"
            with deferred():
                self._end_run(run_dir, run_id, codes)
                if codes["controller"] not in (0, None) and not deaths.controller_died and stopped_by in AS_PLANNED:
                    deaths.died("controller", codes["controller"])
                clock.write(run_dir)
                stack.close()
                result = finish_run(cfg, run_dir, codes, stopped_by, deaths, time.monotonic() - t_start,
                                    report=report, plots=plots)
        return _reraise(result) if reraise else result

    def _bus_host(self) -> str:
        """Where what this host serves a run listens (the virtual CAN bus, a local plant's Zenoh
        session): this host's address toward a remote node, else loopback."""
        for role in ("controller", "plant"):
            node = self._nodes.get(role)
            if node is not None and node.remote and node.channel is not None:
                return node.channel.sock.getsockname()[0]
        return "127.0.0.1"

    def _start_ends(self, cfg, run_dir: Path, run_id: str, params, bus, live, clock) -> bool:
        """Send the run to the plant node, then (with the plant's Zenoh endpoint) to the
        controller node; write the run's session into ``run_dir``. False if the controller
        node refused the run (its line is in controller.log)."""
        from hil.plan import Session

        info = json.loads((run_dir / "plant_info.json").read_text())
        # a plant node on this host listens where a remote controller reaches it; a remote one, on its own address
        session = Session.new("", cfg.zenoh_port, bus.port if bus else 0, live.telemetry_port if live else 0,
                              can_host=bus.host if bus else "127.0.0.1",
                              zenoh_host="" if self._nodes["plant"].remote else self._bus_host())
        session = session.replace(rig=f"r{os.getpid()}x{time.monotonic_ns() % 100000}")
        plant = self._nodes["plant"]
        try:
            started = self._send_run(plant, cfg, run_dir, run_id, params, info, session)
        except _Refused as exc:
            raise ConfigError(str(exc)) from None
        host, _, port = started["zenoh"].removeprefix("tcp/").rpartition(":")
        session = session.replace(zenoh_host=host, zenoh_port=int(port))
        session.write(run_dir)
        ctrl = self._nodes["controller"]
        if ctrl.remote:
            clock.exchange(ctrl, 16)
        try:
            self._send_run(ctrl, cfg, run_dir, run_id, params, info, session)
        except _Refused as exc:
            (run_dir / "controller.log").write_text(f"error: {exc}\n")
            return False
        return True

    def _send_run(self, node: NodeClient, cfg, run_dir: Path, run_id: str, params, info: dict, session) -> dict:
        """Send ``node`` its end of the run (a node on this host flies in ``run_dir`` itself);
        its ``started`` answer, or :class:`_Refused` with its one line."""
        node.send({"run": run_id, "config": cfg.to_dict(), "params": params, "plant_info": info,
                   "session": session.public(), "run_key": node.channel.wrap(session.key),
                   "folder": None if node.remote else str(run_dir)})
        deadline = time.monotonic() + READY_TIMEOUT_S
        while time.monotonic() < deadline:
            msg = node.recv(1.0)
            if msg is None:
                continue
            if msg.get("refused") == run_id:
                raise _Refused(msg["error"])
            if msg.get("started") == run_id:
                return msg
        raise NodeGone(f"the {node.role} node did not start run {run_id} within {READY_TIMEOUT_S:.0f} s")

    def _pump(self, role: str, run_dir: Path, run_id: str, codes: dict, timeout_s: float) -> bool:
        """Take the node's messages for this run (progress, log files, clock); True once it said done."""
        node = self._nodes[role]
        wait = timeout_s
        while True:
            try:
                msg = node.recv(wait)
            except NodeGone:
                return False
            if msg is None:
                return False
            wait = 0
            if msg.get("run", run_id) != run_id and msg.get("done", run_id) != run_id:
                continue  # a late message of an earlier run
            if "progress" in msg:
                _write_progress(run_dir, *msg["progress"])
            elif "file" in msg and msg["file"]:
                (run_dir / Path(msg["file"]).name).write_bytes(base64.b64decode(msg["data"]))
            elif "done" in msg:
                codes[role] = msg.get("rc")
                return True

    def _end_run(self, run_dir: Path, run_id: str, codes: dict) -> None:
        """End the run on both ends (the controller's always, the plant's when it has not
        ended) and take their logs; a node that does not end its run in time is killed."""
        for role in ("controller", "plant"):
            node = self._nodes[role]
            if codes[role] is None and node.alive():
                node.send({"stop": run_id})
        for role in ("controller", "plant"):
            node = self._nodes[role]
            if codes[role] is not None or not node.alive():
                if codes[role] is None:
                    codes[role] = node.returncode()
                continue
            deadline = time.monotonic() + STOP_GRACE_S
            while codes[role] is None and node.alive() and time.monotonic() < deadline:
                self._pump(role, run_dir, run_id, codes, 0.1)
            if codes[role] is None:
                if node.alive():
                    log.error("the %s node did not end its run within %.0f s; %s", role, STOP_GRACE_S,
                              "closing its session" if node.remote else "restarting it")
                    node.kill()
                codes[role] = node.returncode()


class _Refused(RuntimeError):
    """A node refused a run (its one line)."""


def _write_progress(run_dir: Path, k: int, n: int) -> None:
    tmp = run_dir / "progress.tmp"
    tmp.write_text(f"{k} {n}\n")
    os.replace(tmp, run_dir / "progress")


class ClockSamples:
    """Four-timestamp clock exchanges with a remote node: t1 (sent, here), t2 / t3 (received /
    answered, the node's monotonic clock), t4 (answer received, here), in ns."""

    def __init__(self) -> None:
        self.samples: list[tuple[str, int, int, int, int]] = []
        self._next = 0.0

    def exchange(self, node: NodeClient, n: int) -> None:
        for _ in range(n):
            t1 = time.monotonic_ns()
            node.send({"clock": t1})
            deadline = time.monotonic() + 2.0
            while time.monotonic() < deadline:
                msg = node.recv(0.5)
                if msg is not None and msg.get("clock") == t1:
                    self.samples.append((node.role, t1, int(msg["t2"]), int(msg["t3"]), time.monotonic_ns()))
                    break
        self._next = time.monotonic() + CLOCK_EVERY_S

    def maybe_ping(self, node: NodeClient) -> None:
        """During a run: one exchange a second (the answer is taken with the node's other messages)."""
        if time.monotonic() >= self._next:
            self.exchange(node, 1)

    def write(self, run_dir: Path) -> None:
        if self.samples:
            rows = [dict(zip(("node", "t1_ns", "t2_ns", "t3_ns", "t4_ns"), s)) for s in self.samples]
            (run_dir / "clock_sync.json").write_text(json.dumps(rows) + "\n")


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


# -- the node side: what a node imports once, and how it keeps one run's effects to that run --
def preload(role: str) -> None:
    """Import what every run of ``role`` needs, so that a run does not pay for it."""
    import importlib

    names = ["numpy", "pyarrow.parquet", "zenoh", "can", "transport.links", "transport.zenoh_link", "transport.can_link",
             "transport.tick_log", "hil.plan"]
    names += ["pybullet", "plant", "plant.process", "plant.tasks"] if role == "plant" else \
        ["controller.process", "controller.cafvi", "controller.policies", "hil.learn", "plant.tasks"]
    for name in names:
        try:
            importlib.import_module(name)
        except ImportError as exc:  # a run that needs it fails with its own error line
            log.warning("could not preload %s: %s", name, exc)


@contextlib.contextmanager
def output_to(path: Path):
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
def process_state_kept():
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
