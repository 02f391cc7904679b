"""The run lifecycle: a launcher and two nodes, local or on other hosts, fly runs.

Every run, local or across hosts, one-shot or one of many, goes the same way. The
launcher holds a session with a plant node and a controller node (:mod:`hil.lifecycle.node`,
paired by :mod:`hil.lifecycle.session`). For each run it first asks both nodes whether they can
fly it (:meth:`ProcessPair._check_ends`: a node that cannot refuses with one line, and
nothing flies on either end), then lays out the run folder (config, parameters, the
plant's declared interface), starts the virtual CAN bus when the run needs one, sends the
plant node the run (the plant node chooses the port its Zenoh session listens on), then
the controller node (with that endpoint), both with the content of the run's
``--zenoh-config`` (read here, never its path), watches progress,
ends the run on both ends, and writes the logs each node sends back into the run folder,
so that it holds the same files whether the processes ran here or elsewhere.

A :class:`ProcessPair` with no addresses starts both nodes itself, on 127.0.0.1, and they
end with it; ``controller_at`` / ``plant_at`` (``tcp/ADDR:PORT`` with the pairing key
file) use nodes already running on other hosts (``hil node controller --listen ...``).
A local node that dies is started again before the next run; a remote one is reported.
A remote node that kept runs after their launcher went away offers them when a pair pairs
with it, and :func:`take_kept` writes each into the run folder it belongs to (or says where
it stays), one line each on the terminal.
:func:`hil.lifecycle.pair.launch` is one run through a new pair; a pair kept from run to run
(persistent sessions, ``hil run --repeat``, the experiments, the pytest fixture) saves
starting the processes. What is carried into the next run: what was imported, and the
plant's PyBullet world when the next run builds the same one (``hil.lifecycle.process_main``), reset
to that run's start state. In lockstep a run leaves the same logs, bit for bit, through a
new pair, a kept pair, or across hosts (``tests/hil/test_pair.py``, ``tests/hil/test_nodes.py``).
"""

from __future__ import annotations

import atexit
import base64
import concurrent.futures
import contextlib
import json
import logging
import os
import select
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

from hil import rundir
from hil.config import ConfigError, RunConfig, declared_task, resolve_link
from hil.lifecycle.plan import Session, can_signals, needs_vbus, preflight, zenoh_settings
from hil.lifecycle.session import Channel, Endpoint, Ends, SessionError, connect, new_key, read_key
from hil.signals import AS_PLANNED, Stopped, deferred, describe, ending_of, exit_code
from transport.dbc import write_dbc

log = logging.getLogger(__name__)

ROLES = ("plant", "controller")
READY_TIMEOUT_S = 120.0  # importing the stack on a loaded 2-core machine
STOP_GRACE_S = 10.0  # a stopped run flushes its logs and sends them within this
CLOCK_EVERY_S = 1.0  # a clock exchange with a remote node this often during a run


# -- one run's folder and how it ends --------------------------------------------------------
def free_port(host: str = "127.0.0.1", ports: tuple[int, int] = (0, 0), udp: bool = False) -> int | None:
    """A TCP (or UDP) port free on ``host`` now: any, or the first free one in ``ports`` (LO, HI); None if none is."""
    lo, hi = ports
    family = socket.AF_INET6 if ":" in host else socket.AF_INET
    for port in range(lo, hi + 1) if lo else [0]:
        with socket.socket(family, socket.SOCK_DGRAM if udp else socket.SOCK_STREAM) as s:
            try:
                s.bind((host, port))
            except OSError:
                continue
            return s.getsockname()[1]
    return None


def plant_info(cfg: RunConfig) -> dict:
    """The plant's declared interface (:meth:`plant.tasks.Task.interface`, from the task's
    declaration: no world is built) and the control rate."""
    return {**declared_task(cfg.task).interface(cfg.physics_hz), "task": cfg.task, "rate_hz": cfg.rate_hz}


@dataclass(frozen=True)
class RunResult:
    run_dir: Path
    exit_codes: dict
    stopped_by: str  # how the run ended: a key of hil.signals.ENDINGS
    controller_died: bool
    wall_s: float
    metrics: dict | None
    child_error: str | None = None  # the failing process's own last error line, if one failed

    @property
    def ok(self) -> bool:
        """The run ended as its configuration said it would (its duration, or stop on success);
        whether the task was completed is in ``metrics``."""
        return self.stopped_by in AS_PLANNED


def prepare_run_dir(cfg: RunConfig, run_dir: Path, params: dict | None, info: dict | None = None) -> Path:
    """Lay out ``run_dir`` for one run of ``cfg`` (checked by :func:`~hil.lifecycle.plan.preflight`): its
    config, parameters and the plant's declared interface (``info``, else built here), and for a
    run of DBC frames on CAN the DBC made from that interface (``bus.dbc``, what both ends use). The
    previous run's files in ``run_dir`` are removed first (:func:`hil.rundir.clear`); the
    command line refuses such a folder unless ``--overwrite`` (:func:`hil.rundir.claim`).
    Raises :class:`~hil.config.ConfigError` for a run folder that is a file."""
    run_dir = Path(run_dir)
    if run_dir.exists() and not run_dir.is_dir():
        raise ConfigError(f"run folder {str(run_dir)!r}: is a file; expected a folder")
    run_dir.mkdir(parents=True, exist_ok=True)
    rundir.clear(run_dir)
    cfg.write(run_dir / "config.json")
    if params is not None:
        (run_dir / "params.json").write_text(json.dumps(params) + "\n")
    info = info if info is not None else plant_info(cfg)
    (run_dir / "plant_info.json").write_text(json.dumps(info, indent=2) + "\n")
    signals = can_signals(cfg, info)
    if signals is not None:  # the DBC both ends lay their frames out by, for CAN tools
        write_dbc(signals, run_dir / rundir.BUS_DBC)
    return run_dir


def _ports(cfg: RunConfig) -> tuple[int, int]:
    from hil.config import port_range

    return port_range("link_ports", cfg.link_ports) if cfg.link_ports else (0, 0)


def default_timeout_s(cfg: RunConfig) -> float:
    """How long a run may take in wall time before the launcher stops it."""
    return 120.0 + (cfg.duration_s * 3 if cfg.mode == "realtime" else cfg.duration_s * 20)


def open_live(cfg: RunConfig, stack: contextlib.ExitStack):
    """The run's live view (``--live``), closed with ``stack``; None without one."""
    if not cfg.live:
        return None
    from hil.live import LiveView

    live = LiveView(cfg.live, cfg.task)  # ValueError (a ConfigError's base) if it cannot serve
    stack.callback(live.close)
    return live


def open_bus(cfg: RunConfig, run_dir: Path, stack: contextlib.ExitStack, host: str = "127.0.0.1"):
    """The virtual CAN bus the run needs (:func:`~hil.lifecycle.plan.needs_vbus`), listening on ``host``
    (loopback, or this host's address toward a remote node) on a port of ``cfg.link_ports``,
    stopped with ``stack`` after its statistics are written to ``vbus.json``; None when the
    run needs none. A CAN run on a bus the launcher does not run (``socketcan`` adapters, or
    a socketcand bus at ``can_host``:``can_port``) has no capture: each end records its own
    frames instead (``bus-ROLE.log``, :meth:`hil.lifecycle.plan.Plan.link`) and the report merges the
    two (:func:`hil.logs.bus.merged_wire`)."""
    if not needs_vbus(cfg):
        return None
    from transport.vbus import VirtualCanBus

    # The bus is part of the wire: in realtime its thread gets SCHED_FIFO like the two
    # processes (threads inherit the policy of the thread that creates them); the
    # launcher's own thread goes back to normal scheduling right after.
    with _fifo_for_new_threads(cfg.mode == "realtime" and cfg.realtime_sched):
        name = "bus.log" if cfg.bus_capture is None else cfg.bus_capture
        capture = run_dir / name if name else None
        port = free_port(host, _ports(cfg))
        if port is None:
            raise ConfigError(f"link_ports={cfg.link_ports!r}: no free port left on {host} for the virtual CAN bus")
        bus = VirtualCanBus(host=host, port=port, bitrate=cfg.can_bitrate, capture=capture)
        bus.start()

    def stop() -> None:
        bus.stop()  # flushes and closes the capture
        (run_dir / "vbus.json").write_text(json.dumps(bus.stats(), default=str, indent=2) + "\n")

    stack.callback(stop)
    return bus


def launch(cfg: RunConfig, run_dir: Path, *, params: dict | None = None, progress: bool = False, report: bool = True,
           plots: bool = True, kill_controller_after_s: float | None = None, timeout_s: float | None = None,
           reraise: bool = True) -> RunResult:
    """Fly one run into ``run_dir`` with a new pair of nodes (:class:`hil.lifecycle.pair.ProcessPair`):
    started here for a local run, or the remote ones ``cfg.controller_at`` / ``cfg.plant_at``
    name. ``kill_controller_after_s`` SIGKILLs a local controller that long after the plant
    starts ticking (to test the failsafe); ``timeout_s`` bounds the run's wall time. Ctrl-C,
    SIGTERM and SIGHUP (under :func:`hil.signals.as_exceptions`) stop both ends in order and
    complete the run folder; the report is then left for ``hil report``. With ``reraise``
    the KeyboardInterrupt or :class:`~hil.signals.Stopped` goes on up after that; without,
    the returned result says how the run ended. Raises :class:`~hil.config.ConfigError`
    before starting anything if ``cfg`` cannot run. ``params`` None: the parameters ``cfg``
    names (its ``params`` file, else the cache, learning them once), as ``hil run`` gets them
    (:func:`hil.learn.params_for`).
    """
    cfg = resolve_link(cfg, same_host_harness=False)  # a run that shows the transport: Zenoh unless asked
    if params is None:
        from hil.learn import params_for  # here, not above: a node's host (no gymnasium) imports this module

        try:
            params = params_for(cfg, progress=progress)
        except ValueError as exc:  # an unreadable params file, or one for another task
            raise ConfigError(str(exc)) from None
    pair = ProcessPair(ends=Ends.of(cfg))  # its nodes start once the run is checked
    try:
        return pair.run(cfg, run_dir, params=params, progress=progress, report=report, plots=plots,
                        kill_controller_after_s=kill_controller_after_s, timeout_s=timeout_s, reraise=reraise)
    finally:
        pair.close()


def _reraise(result: RunResult) -> RunResult:
    """``result``, or the KeyboardInterrupt / Stopped that ended it, raised again."""
    code = exit_code(result.stopped_by)
    if code == 130:
        raise KeyboardInterrupt
    if code is not None:
        raise Stopped(code - 128)
    return result


class Deaths:
    """The processes of a run that died before their run ended: exit code or signal, the tick
    of the run they died at, and their own last error line (for run.json and the terminal)."""

    def __init__(self, run_dir: Path) -> None:
        self.run_dir = run_dir
        self.codes: dict[str, int | None] = {}
        self.ticks: dict[str, int | None] = {}  # None: it died before the plant's first tick
        self.remote: dict[str, str] = {}  # role -> "tcp/ADDR:PORT: why" for a node on another host

    def died(self, role: str, code: int | None, remote: str | None = None) -> str:
        """Note that ``role`` ended with ``code`` (negative: the signal that killed it; None for
        a ``remote`` node, ``"tcp/ADDR:PORT: why"``, whose session ended) at the plant's current
        tick; returns the ending word a plant death gives a run."""
        self.codes.setdefault(role, code)
        if remote:
            self.remote.setdefault(role, remote)
        self.ticks.setdefault(role, _ticks(self.run_dir) if (self.run_dir / "progress").exists() else None)
        return "plant_died"

    @property
    def controller_died(self) -> bool:
        return "controller" in self.codes

    def records(self) -> dict:
        """``{role: {"exit", "signal", "tick", "error"}}`` for run.json (after the logs are recovered)."""
        out = {}
        for role, code in self.codes.items():
            tick = self.ticks[role]
            out[role] = {"exit": code, "signal": _signal_name(code),
                         "tick": None if tick is None else _last_tick(self.run_dir, role, tick),
                         "error": _own_error(self.run_dir, role), "node": self.remote.get(role)}
        return out

    def line(self) -> str | None:
        """One line naming each dead process: how it ended, at which tick, its own last error."""
        parts = []
        for role, r in self.records().items():
            when = "before the run started" if r["tick"] is None else f"at tick {r['tick']}"
            if r["node"]:
                at, _, why = r["node"].partition(": ")
                text = f"the {role} node at {at} went away {when} ({why})"
            else:
                how = f"was killed by {r['signal']}" if r["signal"] else f"exited with code {r['exit']}"
                text = f"the {role} process {how} {when}"
            parts.append(text + (f" ({r['error']})" if r["error"] else ""))
        return "; ".join(parts) or None


def _signal_name(code: int | None) -> str | None:
    if code is None or code >= 0:
        return None
    try:
        return signal.Signals(-code).name
    except ValueError:
        return f"signal {-code}"


def _last_tick(run_dir: Path, role: str, fallback: int) -> int:
    """The run's tick when ``role`` died: the last state the controller answered, or the plant's
    last logged tick; ``fallback`` (the progress counter when the death was seen) without a log."""
    import pyarrow.parquet as pq

    path, column = (run_dir / "plant_rx.parquet", "state_seq") if role == "controller" else (run_dir / "plant.parquet", "tick")
    try:
        values = pq.read_table(path, columns=[column]).column(column).to_pylist()
    except Exception:  # no log, or one the process could not finish: what the launcher saw instead
        return fallback
    return int(max(values)) if values else fallback


def watch(step, run_dir: Path, t_start: float, timeout_s: float, progress: bool) -> str:
    """Call ``step()`` until it says how the run ended (it returns None while the run goes
    on, and waits a little each call), the run exceeds ``timeout_s`` of wall time
    (``"timeout"``) or a signal stops it (``"interrupted"``, ``"terminated"``, ``"hangup"``:
    :mod:`hil.signals`); with ``progress``, a progress bar from ``run_dir/progress`` meanwhile."""
    bar = _progress_bar(progress and sys.stderr.isatty())
    try:
        while True:
            stopped_by = step()
            _update_bar(bar, run_dir)
            if stopped_by is not None:
                return stopped_by
            if time.monotonic() - t_start > timeout_s:
                log.error("run exceeded %.0f s of wall time; stopping it", timeout_s)
                return "timeout"
    except (KeyboardInterrupt, Stopped) as exc:
        return ending_of(exc)
    finally:
        if bar is not None:
            bar.close()


def finish_run(cfg: RunConfig, run_dir: Path, codes: dict, stopped_by: str, deaths: Deaths, wall_s: float, *,
               report: bool, plots: bool) -> RunResult:
    """Complete a run folder once both processes have stopped: recover unclosed logs, write
    ``run.json`` (how it ended; which process died, how, at which tick, its own error line),
    then the report and the MCAP file when asked. A run ended by a signal leaves the report
    for ``hil report`` (run.json says so)."""
    _recover_logs(run_dir)
    plant_summary = _plant_summary(run_dir)
    if stopped_by == "duration" and plant_summary.get("stopped_by") in ("success", "no_controller", "state_unsendable"):
        stopped_by = plant_summary["stopped_by"]
    run_info = {"stopped_by": stopped_by, "ended": describe(stopped_by), "exit": codes,
                "controller_died": deaths.controller_died, "wall_s": wall_s}
    if plant_summary:
        run_info["plant_stopped_by"] = plant_summary.get("stopped_by")
    if deaths.codes:
        run_info["died"] = deaths.records()
    child_error = deaths.line()
    if child_error is None and stopped_by not in AS_PLANNED:
        child_error = _child_error(run_dir, "plant")
    if child_error:
        run_info["child_error"] = child_error
    by_signal = exit_code(stopped_by) is not None
    if by_signal and report:
        run_info["report"] = f"not written: the run was {stopped_by}; `hil report {run_dir}` writes it"
    _write_run_json(run_dir, run_info)
    metrics = None
    if report and not by_signal and (run_dir / "plant.parquet").exists():
        from hil.logs import LogError
        from hil.report import build

        try:
            metrics = build(run_dir, plots=plots)
        except LogError as exc:  # e.g. the controller died before it opened its log
            log.error("no report for %s: %s (see controller.log / plant.log there)", run_dir, exc)
            run_info["report_error"] = str(exc)
            _write_run_json(run_dir, run_info)
    if cfg.mcap and not by_signal and (run_dir / "plant.parquet").exists():
        from hil.export import export_mcap
        from hil.logs import LogError

        try:
            run_info["mcap"] = str(export_mcap(run_dir))
        except (LogError, OSError) as exc:
            log.error("no MCAP for %s: %s", run_dir, exc)
            run_info["mcap_error"] = str(exc)
        _write_run_json(run_dir, run_info)
    return RunResult(run_dir, codes, stopped_by, deaths.controller_died, wall_s, metrics, child_error)


def _write_run_json(run_dir: Path, run_info: dict) -> None:
    tmp = run_dir / "run.json.tmp"
    tmp.write_text(json.dumps(run_info, indent=2) + "\n")
    os.replace(tmp, run_dir / "run.json")


def _own_error(run_dir: Path, role: str) -> str | None:
    """``role``'s own last error line in its log: its ``error:`` line, else a traceback's last line."""
    try:
        lines = (run_dir / f"{role}.log").read_text(errors="replace").splitlines()
    except OSError:
        return None
    for line in reversed(lines):
        if line.startswith("error: "):
            return line[len("error: "):]
    for i in range(len(lines) - 1, -1, -1):
        if lines[i].startswith("Traceback (most recent call last)"):
            tail = [ln for ln in lines[i + 1:] if ln.strip() and not ln.startswith(" ")]
            if tail:
                return f"{role}: {tail[-1]}"
    return None


def _child_error(run_dir: Path, first: str) -> str | None:
    """The failing process's own last error line, from ``first``'s log, then the other's."""
    for role in (first, "plant" if first == "controller" else "controller"):
        line = _own_error(run_dir, role)
        if line:
            return line
    return None


@contextlib.contextmanager
def _fifo_for_new_threads(enable: bool):
    """Threads started inside this block run under SCHED_FIFO where the OS allows it."""
    from transport.pacing import normal_scheduling, try_realtime

    rt = try_realtime(enable)
    try:
        yield
    finally:
        if rt.sched == "SCHED_FIFO":
            normal_scheduling()


def _recover_logs(run_dir: Path) -> None:
    from transport.tick_log import recover

    for stream in run_dir.glob("*.arrows"):
        recover(stream, "the process ended without closing its log")


def _plant_summary(run_dir: Path) -> dict:
    from transport.tick_log import read_header

    path = run_dir / "plant.parquet"
    return read_header(path).get("summary", {}) if path.exists() else {}


def _ticks(run_dir: Path) -> int:
    try:
        return int((run_dir / "progress").read_text().split()[0])
    except (OSError, ValueError, IndexError):
        return 0


def _progress_bar(enabled: bool):
    if not enabled:
        return None
    from tqdm import tqdm

    return tqdm(total=1, unit="tick", desc="run", leave=False, file=sys.stderr)


def _update_bar(bar, run_dir: Path) -> None:
    if bar is None:
        return
    try:
        k, n = (int(v) for v in (run_dir / "progress").read_text().split())
    except (OSError, ValueError):
        return
    if bar.n == k and bar.total == n:
        return
    bar.total = n
    bar.n = k
    bar.refresh()



# -- nodes -----------------------------------------------------------------------------------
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
        self.kept = ready.get("kept_runs", [])  # runs it kept after their launcher went away (hil.lifecycle.node)

    def _start_local(self, log_path: Path) -> tuple[Endpoint, bytes]:
        self._tmp = Path(tempfile.mkdtemp(prefix=f"hil-node-{self.role}-"))
        key_file = new_key(self._tmp / "key")
        self._log = open(log_path, "ab")
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "hil.lifecycle.node", self.role, "--listen", "tcp/127.0.0.1:0", "--key", str(key_file),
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


def take_kept(node: NodeClient, kept: dict, key_file: str | None) -> str:
    """Take a run ``node`` kept after its launcher went away (``kept``: the node's record,
    :meth:`hil.lifecycle.node.Node.kept_runs`) into the run folder it belongs to, if that folder is on
    this host and still holds that run: its ``ports.json`` has the run's rig and the run key
    whose SHA-256 the node kept. The node's logs are then written beside the plant's (none
    over a file already there), the unclosed logs recovered and ``run.json`` written (how the
    run ended: its launcher went away), and the node forgets the run. A run whose folder is
    gone, or holds another run now, stays on the node. Returns the terminal's one line."""

    run_id, folder = str(kept.get("run")), kept.get("folder")
    run_dir = Path(folder) if folder else None
    if run_dir is not None and _holds_run(run_dir, kept):
        try:
            got = fetch_run(node.channel, run_id, run_dir, keep_existing=True)
        except (SessionError, OSError, AttributeError) as exc:
            return (f"{run_dir}: could not take the {node.role} node's logs of its run {run_id} ({exc}); "
                    f"hil node fetch --node {node.endpoint} --key {key_file or 'FILE'} --out DIR")
        node.send({"forget": run_id})
        _recover_logs(run_dir)
        if not (run_dir / "run.json").exists():
            _write_run_json(run_dir, {"stopped_by": "launcher_lost", "ended": describe("launcher_lost"),
                                      "exit": {node.role: kept.get("rc")}, "controller_died": False,
                                      "taken_later": f"{', '.join(got) or 'no files'} from the {node.role} node at "
                                                     f"{node.endpoint}, by the next launcher that paired with it"})
        return (f"{run_dir}: took the {node.role} node's logs of the run its launcher left mid-run ({', '.join(got)}); "
                f"`hil report {run_dir}` writes its report")
    where = f"{run_dir}, which holds another run now or is not on this host" if run_dir else "no run folder recorded"
    return (f"the {node.role} node at {node.endpoint} keeps run {run_id} whose launcher went away ({where}): "
            f"hil node fetch --node {node.endpoint} --key {key_file or 'FILE'} --out DIR")


def _holds_run(run_dir: Path, kept: dict) -> bool:
    """True if ``run_dir`` holds the run ``kept`` records (its session: the same rig and run key)."""
    import hashlib

    try:
        session = Session.read(run_dir)
    except (OSError, ValueError, KeyError):
        return False
    return (bool(kept.get("rig")) and session.rig == kept.get("rig")
            and hashlib.sha256(session.key).hexdigest() == kept.get("key_sha256"))


class ProcessPair:
    """A plant node and a controller node that fly many runs in a row (module docs).

    ``run(cfg, run_dir, ...)`` takes the same arguments as :func:`hil.lifecycle.pair.launch` and
    returns the same :class:`~hil.lifecycle.pair.RunResult`. Use it as a context manager, or call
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
        missing = []
        for role in ROLES:
            node = self._nodes.get(role)
            if node is None or not node.alive():
                if node is not None:
                    node.kill()
                    node.close()
                    del self._nodes[role]
                missing.append(role)
        # both at once: each imports the stack before it listens
        with concurrent.futures.ThreadPoolExecutor(max_workers=2) as pool:
            made = {role: pool.submit(NodeClient, role, self.log_dir / f"{role}.log", self.ends.endpoints[role],
                                      self.ends.key) for role in missing}
        errors = []
        for role, future in made.items():
            try:
                self._nodes[role] = future.result()
                self.starts[role] += 1
            except Exception as exc:  # each node's own failure
                errors.append(exc)
        if errors:
            raise errors[0]
        for role in missing:
            node = self._nodes[role]
            for kept in node.kept:  # one line each on the terminal: taken into its folder, or where it is
                log.warning("%s", take_kept(node, kept, self.ends.key_file))
            node.kept = []
        return self

    def remote_nodes(self) -> list[tuple[str, NodeClient]]:
        return [(role, n) for role, n in self._nodes.items() if n.remote]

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
        key = (cfg.task, cfg.physics_hz, cfg.rate_hz)
        if key not in self._info:
            plant = self._nodes.get("plant")
            self._info[key] = self._remote_info(plant, cfg) if plant is not None and plant.remote else plant_info(cfg)
        return self._info[key]

    @staticmethod
    def _remote_info(node: NodeClient, cfg: RunConfig) -> dict:
        """The plant's declared interface, from a plant node on another host (its world, not ours)."""
        node.send({"info": cfg.to_dict()})
        deadline = time.monotonic() + READY_TIMEOUT_S
        while time.monotonic() < deadline:
            msg = node.recv(1.0)
            if msg is not None and "info" in msg:
                if msg["info"] is None:
                    raise ConfigError(msg["error"])
                return msg["info"]
        raise NodeGone(f"the plant node at {node.endpoint} did not describe its plant within {READY_TIMEOUT_S:.0f} s")

    # -- one run
    def run(self, cfg: RunConfig, run_dir: Path, *, params: dict | None = None, progress: bool = False,
            report: bool = True, plots: bool = True, timeout_s: float | None = None, reraise: bool = True,
            kill_controller_after_s: float | None = None, checked: bool = False):
        """Fly one run into ``run_dir`` with this pair's nodes; see :func:`hil.lifecycle.pair.launch`.
        ``cfg`` is checked first (:func:`hil.lifecycle.plan.preflight`) unless the caller has (``checked``)."""
        # both ends this pair's, on this host: shared memory unless a link was asked for
        cfg = resolve_link(cfg, same_host_harness=not self.ends.remote)
        if not checked:
            preflight(cfg)
        if Ends.of(cfg) != self.ends:
            raise ConfigError(f"controller_at={cfg.controller_at!r}, plant_at={cfg.plant_at!r}: this pair's nodes are at "
                              f"{self.ends.at['controller']!r} / {self.ends.at['plant']!r}")
        if kill_controller_after_s is not None and self.ends.remote:
            raise ConfigError("kill_controller_after_s: only a controller node started here can be killed")
        self.start()
        zenoh_user = zenoh_settings(cfg)  # the --zenoh-config file's content: read here, carried to both ends
        run_id = f"{Path(run_dir).resolve().name}-{os.getpid()}-{time.monotonic_ns() % 10**9}"
        info = self._check_ends(cfg, run_id, params, zenoh_user)  # a node that cannot fly it: refused, nothing flies
        run_dir = prepare_run_dir(cfg, run_dir, params, info).resolve()
        if timeout_s is None:
            timeout_s = default_timeout_s(cfg)
        nodes = self._nodes
        t_start = time.monotonic()
        codes: dict[str, int | None] = {"plant": None, "controller": None}
        deaths = Deaths(run_dir)
        clock = ClockSamples()
        with contextlib.ExitStack() as stack:
            live = open_live(cfg, stack)
            bus = open_bus(cfg, run_dir, stack, host=self._bus_host())
            session = self._start_ends(cfg, run_dir, run_id, params, bus, live, clock, zenoh_user)
            kill_at = None

            def step() -> str | None:
                nonlocal kill_at
                if self._pump("plant", run_dir, run_id, codes, 0.05):
                    return "duration" if codes["plant"] == 0 else deaths.died("plant", codes["plant"])
                if nodes["plant"].gone is not None:
                    codes["plant"] = nodes["plant"].returncode()
                    return deaths.died("plant", codes["plant"], nodes["plant"].remote_gone())
                if codes["controller"] is None and not deaths.controller_died:
                    ended = self._pump("controller", run_dir, run_id, codes, 0, clock)
                    if ended and codes["controller"] != 0 or nodes["controller"].gone is not None:
                        if codes["controller"] is None:
                            codes["controller"] = nodes["controller"].returncode()
                        deaths.died("controller", codes["controller"], nodes["controller"].remote_gone())
                        if not (run_dir / "progress").exists():
                            log.error("the controller failed before the run started; see %s", run_dir / "controller.log")
                            return "controller_failed_to_start"
                        gone = nodes["controller"].gone
                        log.warning("the controller %s; the plant keeps running (failsafe)",
                                    f"node went away: {gone}" if gone else f"ended its run with {codes['controller']}")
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

    def _check_ends(self, cfg: RunConfig, run_id: str, params, zenoh_user: dict | None) -> dict:
        """Ask both nodes whether they can fly this run, before either flies it: the plant node
        (the config: its task's world), then, with the plant's declared interface, the controller
        node (the config, the parameters, the interface: its task, policy, controller, cores),
        each with the run's Zenoh configuration. Returns the plant's interface; raises
        :class:`~hil.config.ConfigError` with the first refusing node's one line."""
        msg = {"check": run_id, "config": cfg.to_dict(), "params": None, "plant_info": None, "zenoh_config": zenoh_user}
        self._ask_check(self._nodes["plant"], msg)
        info = self._plant_info(cfg)
        self._ask_check(self._nodes["controller"], dict(msg, params=params, plant_info=info))
        return info

    @staticmethod
    def _ask_check(node: NodeClient, msg: dict) -> None:
        node.send(msg)
        deadline = time.monotonic() + READY_TIMEOUT_S
        while time.monotonic() < deadline:
            answer = node.recv(1.0)
            if answer is not None and answer.get("checked") == msg["check"]:
                if answer.get("error"):
                    raise ConfigError(answer["error"])
                return
        raise NodeGone(f"the {node.role} node at {node.endpoint} did not check run {msg['check']} within "
                       f"{READY_TIMEOUT_S:.0f} s")

    def _start_ends(self, cfg, run_dir: Path, run_id: str, params, bus, live, clock, zenoh_user: dict | None = None) -> bool:
        """Send the run to the plant node, then (with the plant's Zenoh endpoint) to the
        controller node; write the run's session into ``run_dir``. False if the controller
        node refused the run (its line is in controller.log)."""
        info = json.loads((run_dir / "plant_info.json").read_text())
        # a plant node on this host listens where a remote controller reaches it; a remote one, on its own address
        zenoh_port = cfg.zenoh_port
        if not zenoh_port and cfg.link_ports and not self._nodes["plant"].remote:  # this host's range for the plant's Zenoh
            zenoh_port = free_port(self._bus_host(), _ports(cfg), udp=cfg.zenoh_protocol == "udp")
            if zenoh_port is None:
                raise ConfigError(f"link_ports={cfg.link_ports!r}: no free port left on {self._bus_host()} for Zenoh")
        session = Session.new("", zenoh_port, bus.port if bus else 0, live.telemetry_port if live else 0,
                              can_host=bus.host if bus else (cfg.can_host or "127.0.0.1"),  # a bus run by others: where it is
                              zenoh_host="" if self._nodes["plant"].remote else self._bus_host())
        session = session.replace(rig=f"r{os.getpid()}x{time.monotonic_ns() % 100000}")
        plant = self._nodes["plant"]
        try:
            started = self._send_run(plant, cfg, run_dir, run_id, params, info, session, zenoh_user)
        except _Refused as exc:
            raise ConfigError(str(exc)) from None
        host, _, port = started["zenoh"].rpartition(":")
        session = session.replace(zenoh_host=host, zenoh_port=int(port))
        session.write(run_dir)
        ctrl = self._nodes["controller"]
        if ctrl.remote:
            clock.exchange(ctrl, 16)
        try:
            self._send_run(ctrl, cfg, run_dir, run_id, params, info, session, zenoh_user)
        except _Refused as exc:
            (run_dir / "controller.log").write_text(f"error: {exc}\n")
            return False
        return True

    def _send_run(self, node: NodeClient, cfg, run_dir: Path, run_id: str, params, info: dict, session,
                  zenoh_user: dict | None = None) -> dict:
        """Send ``node`` its end of the run (a node on this host flies in ``run_dir`` itself), with
        the content of the run's Zenoh configuration (every node alike, never its path); its
        ``started`` answer, or :class:`_Refused` with its one line."""
        node.send({"run": run_id, "config": cfg.to_dict(), "params": params, "plant_info": info,
                   "session": session.public(), "run_key": node.channel.wrap(session.key), "zenoh_config": zenoh_user,
                   "folder": None if node.remote else str(run_dir), "origin": str(run_dir) if node.remote else None})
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

    def _pump(self, role: str, run_dir: Path, run_id: str, codes: dict, timeout_s: float,
              clock: "ClockSamples | None" = None) -> bool:
        """Take the node's messages for this run (progress, log files, clock answers); True once it said done."""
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
            if clock is not None and clock.take(node, msg) is not None:
                continue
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
    answered, the node's monotonic clock), t4 (answer received, here), in ns. Before the run
    they are taken one after another (:meth:`exchange`); during it one a second is sent
    (:meth:`maybe_ping`) and its answer taken with the node's other messages (:meth:`take`)."""

    def __init__(self) -> None:
        self.samples: list[tuple[str, int, int, int, int]] = []
        self._next = 0.0

    def exchange(self, node: NodeClient, n: int) -> None:
        for _ in range(n):
            t1 = time.monotonic_ns()
            node.send({"clock": t1})
            deadline = time.monotonic() + 2.0
            while time.monotonic() < deadline:
                msg = node.recv(0.5)  # before the run the node sends nothing else
                if msg is not None and self.take(node, msg) == t1:
                    break
        self._next = time.monotonic() + CLOCK_EVERY_S

    def maybe_ping(self, node: NodeClient) -> None:
        if time.monotonic() >= self._next:
            node.send({"clock": time.monotonic_ns()})
            self._next = time.monotonic() + CLOCK_EVERY_S

    def take(self, node: NodeClient, msg: dict) -> int | None:
        """Record ``msg`` if it answers a clock exchange; its t1, else None."""
        if "clock" not in msg or "t2" not in msg:
            return None
        t1 = int(msg["clock"])
        self.samples.append((node.role, t1, int(msg["t2"]), int(msg["t3"]), time.monotonic_ns()))
        return t1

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
    or by new nodes (:func:`launch`) with ``HIL_FRESH_PROCESSES=1`` in the environment or a
    remote end in ``cfg``; the same logs either way. ``options`` are :meth:`ProcessPair.run`'s."""
    if os.environ.get("HIL_FRESH_PROCESSES") or cfg.controller_at or cfg.plant_at:
        return launch(cfg, run_dir, **options)
    return shared().run(cfg, run_dir, **options)


# -- the node side: what a node imports once, and how it keeps one run's effects to that run --
def preload(role: str) -> None:
    """Import what every run of ``role`` needs, so that a run does not pay for it."""
    import importlib

    names = ["numpy", "pyarrow.parquet", "zenoh", "can", "transport.links", "transport.zenoh_link", "transport.can_link",
             "transport.shm_link", "transport.tick_log", "hil.lifecycle.plan"]
    names += ["plant._bullet", "plant", "plant.process", "plant.tasks"] if role == "plant" else \
        ["controller.process", "controller.cafvi", "controller.policies", "hil.builtin", "plant.tasks"]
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


def fetch_run(channel: Channel, run_id: str, run_dir: Path, *, keep_existing: bool = False) -> list[str]:
    """Ask for a kept run and write its files into ``run_dir``: every file, or with
    ``keep_existing`` only those ``run_dir`` does not hold yet (the config, the plant's logs
    of a launcher's own folder stay as they are). Returns the names written."""
    run_dir.mkdir(parents=True, exist_ok=True)
    channel.send({"fetch": run_id})
    got = []
    while True:
        msg = channel.recv(60)
        if msg is None:
            raise SessionError(f"the node sent no more of run {run_id} within 60 s")
        if msg.get("fetched") == run_id:
            return got
        if msg.get("file"):
            path = run_dir / Path(msg["file"]).name
            if not (keep_existing and path.exists()):
                path.write_bytes(base64.b64decode(msg["data"]))
                got.append(path.name)
        elif msg.get("config") is not None and not (keep_existing and (run_dir / "config.json").exists()):
            (run_dir / "config.json").write_text(json.dumps(msg["config"], indent=2) + "\n")
