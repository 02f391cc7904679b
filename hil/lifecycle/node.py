"""``hil node plant|controller``: a long-lived process that flies the runs a launcher sends it.

A node is given no run folder. It listens on the address its user names (``--listen
tcp/ADDR:PORT``), pairs with a launcher that holds the same key (:mod:`hil.lifecycle.session`), and
then, for each run, receives the run's configuration, learned parameters, the plant's
declared interface, the run key and the links' endpoints; it writes them into a folder of
its own (``--home``), flies its end of the run there (:func:`hil.lifecycle.process_main.run_one`,
as a local run does), and sends its logs back at the end, so the launcher's run folder
holds the same files as a run whose processes it started itself. It then waits for the
next run. The launcher sends configuration and parameters, never code: the node's host
has the project and the task's package installed, and a run it cannot fly (a task,
policy or controller it lacks) is refused with one line naming it.

A node that loses its launcher mid-run ends that run, keeps what it logged in its own
folder, with where the launcher's run folder was (``origin.json``), and goes back to
listening. The next launcher that pairs with it is offered the kept runs (``kept_runs`` in
``ready``) and takes each one whose folder it still holds (:meth:`hil.lifecycle.pair.ProcessPair.start`);
``hil node fetch`` gets the others. A run's messages go only to the launcher that sent it.
One launcher at a time: another is told the node is busy. A node a launcher started for a
local run (``--with-parent``) ends with that launcher.

Before a run flies on either end, the launcher asks both nodes whether they can fly it
(``check``: the config, parameters, the plant's declared interface and the content of the
run's ``--zenoh-config``); a node that cannot (a task, world, policy, controller or core it
lacks, a Zenoh configuration its Zenoh refuses) answers with one line naming itself and
what it lacks, and the launcher sends no run to either (``hil run`` exits 2 with that line).

Messages, launcher -> node: ``check`` (could this node fly this run?), ``run`` (the run's
files and session, the content of its Zenoh configuration, and the launcher's run folder
for it, ``origin``), ``stop`` (end the run in flight), ``clock`` (a four-timestamp clock
exchange), ``info`` (describe the plant), ``fetch`` / ``forget`` (runs kept after a lost
launcher), ``exit``. Node -> launcher: ``ready`` (its pid and the runs it keeps),
``checked`` (None, or why not), ``started`` (with the ports it chose), ``refused``,
``progress``, ``file`` (one log file), ``done`` (the run's exit status), ``clock``,
``info``, ``fetched``.
"""

from __future__ import annotations

import argparse
import base64
import contextlib
import hashlib
import json
import logging
import os
import queue
import shutil
import socket
import sys
import threading
import time
from pathlib import Path

from hil.lifecycle.session import Channel, Endpoint, SessionError, pair_as_node, read_key

log = logging.getLogger("hil.lifecycle.node")

HELP = "serve runs on this host: the plant or the controller end, for a launcher on another (docs/deploy.md)"
ROLES = ("plant", "controller")
INPUTS = ("config.json", "plant_info.json", "params.json", "ports.json", "origin.json")  # never sent back as a log
IDLE_WAIT_S = 30.0  # a new launcher waits this long for a run whose launcher went away to finish ending
PROGRESS_EVERY_S = 0.25


def add_arguments(parser) -> None:
    sub = parser.add_subparsers(dest="node_command", metavar="ROLE|fetch")
    for role in ROLES:
        p = sub.add_parser(role, help=f"serve the {role} end of runs", description=f"serve the {role} end of runs")
        p.add_argument("--listen", required=True, metavar="tcp/ADDR:PORT", help="the address to listen on (port 0: any free)")
        p.add_argument("--key", required=True, metavar="FILE", help="the pairing key (hil key new FILE), mode 600")
        p.add_argument("--home", metavar="DIR", help="where runs are flown and kept (default: ~/.local/share/hil/node-ROLE)")
        p.add_argument("--ports", default="0", metavar="LO-HI",
                       help="the range the run's own link ports are taken from, for a firewall (default: any free)")
        p.add_argument("--with-parent", action="store_true", help=argparse.SUPPRESS)  # a launcher's own local node
        p.set_defaults(_role=role)
    f = sub.add_parser("fetch", help="fetch the runs a node kept after it lost its launcher")
    f.add_argument("--node", required=True, metavar="tcp/ADDR:PORT")
    f.add_argument("--key", required=True, metavar="FILE")
    f.add_argument("--out", required=True, metavar="DIR", help="one folder per kept run is made here")
    f.set_defaults(_role="fetch")


def port_range(text: str) -> tuple[int, int]:
    from hil.config import port_range as parse

    return (0, 0) if text in ("", "0") else parse("--ports", text)


def main(args) -> int:
    from hil.config import ConfigError

    if getattr(args, "_role", None) is None:
        print("error: hil node: expected plant, controller or fetch (hil node --help)", file=sys.stderr)
        return 2
    try:
        if args._role == "fetch":
            endpoint = Endpoint.parse(args.node, "--node")
            key = read_key(args.key)
        else:
            endpoint = Endpoint.parse(args.listen, "--listen", listen=True)
            key = read_key(args.key)
            ports = port_range(args.ports)
    except ConfigError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    if args._role == "fetch":
        return fetch_main(endpoint, key, Path(args.out))
    logging.getLogger().setLevel(min(logging.getLogger().level, logging.INFO))  # a run's log says what its end did
    home = Path(args.home) if args.home else Path.home() / ".local" / "share" / "hil" / f"node-{args._role}"
    try:
        node = Node(args._role, endpoint, key, home, ports=ports)
    except OSError as exc:
        print(f"error: --listen {args.listen!r}: cannot listen there ({exc.strerror or exc})", file=sys.stderr)
        return 2
    print(f"hil node {args._role}: listening on {node.endpoint} (home {home})", flush=True)
    if args.with_parent:
        from hil.signals import end_with_parent

        end_with_parent(on_gone=node.end)  # the launcher killed -9: end the run in flight, flushing its logs
        os.dup2(2, 1)  # the launcher read the line above; anything else goes to the node's log
    return node.serve()


class Node:
    """One node: the listening socket, the session thread, and the main thread flying runs."""

    def __init__(self, role: str, endpoint: Endpoint, key: bytes, home: Path, *, ports: tuple[int, int] = (0, 0)) -> None:
        self.role = role
        self.key = key
        self.home = Path(home)
        (self.home / "runs").mkdir(parents=True, exist_ok=True)
        os.chmod(self.home, 0o700)  # run keys are written here
        self.ports = ports
        self.sock = socket.socket(endpoint.family, socket.SOCK_STREAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self.sock.bind((endpoint.host, endpoint.port))
        self.sock.listen(4)
        self.endpoint = Endpoint(endpoint.host, self.sock.getsockname()[1])
        self.runs: queue.Queue = queue.Queue()
        self._channel: Channel | None = None
        self._send_lock = threading.Lock()
        self._busy_with: str | None = None
        self._current: tuple[str, threading.Event] | None = None
        self._closing = threading.Event()
        self._idle = threading.Event()  # no run in flight, or being ended, here
        self._idle.set()

    # -- the session ---------------------------------------------------------------------
    def serve(self) -> int:
        """Accept launchers (one at a time) in a thread; fly runs in this (the main) thread."""
        from hil.lifecycle.pair import preload
        from hil.lifecycle.process_main import keep_worlds

        keep_worlds()
        preload(self.role)
        threading.Thread(target=self._accept, name="accept", daemon=True).start()
        import signal

        signal.signal(signal.SIGTERM, lambda *_: self.runs.put(None))  # between runs; a run installs its own
        while True:
            item = self.runs.get()
            if item is None:
                break
            self._fly(*item)
        self._closing.set()
        with contextlib.suppress(OSError):
            self.sock.close()
        return 0

    def end(self) -> None:
        """End the run in flight (its logs are flushed as at any stop), then the node."""
        current = self._current
        if current is not None:
            current[1].set()
        self.runs.put(None)

    def _accept(self) -> None:
        while not self._closing.is_set():
            try:
                conn, addr = self.sock.accept()
            except OSError:
                return
            conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            threading.Thread(target=self._session, args=(conn, addr), name="session", daemon=True).start()

    def _session(self, conn: socket.socket, addr) -> None:
        with self._send_lock:  # one launcher at a time: the first to connect holds the node
            busy = self._busy_with
            if busy is None:
                self._busy_with = f"the launcher at {addr[0]}"
        try:
            channel = pair_as_node(conn, self.key, self.role, busy=busy)
        except (SessionError, OSError, ValueError) as exc:
            log.warning("%s (from %s)", exc, addr[0])
            conn.close()
            if busy is None:
                self._busy_with = None
            return
        self._busy_with = f"the launcher at {addr[0]} (pid {channel.peer.get('pid')})"
        if not self._idle.wait(IDLE_WAIT_S):  # the last launcher's run is still ending: its logs are not kept yet
            log.warning("a run is still ending after %.0f s; the launcher at %s is not offered it", IDLE_WAIT_S, addr[0])
        self._channel = channel
        log.info("paired with the launcher at %s, pid %s", addr[0], channel.peer.get("pid"))
        kept = self.kept_runs()
        self.send({"ready": os.getpid(), "kept": [k["run"] for k in kept], "kept_runs": kept})
        try:
            while True:
                msg = channel.recv()
                if not self._handle(msg):
                    break
        except (SessionError, OSError, ValueError) as exc:
            log.warning("the session with %s ended: %s", addr[0], exc)
        finally:
            if self._channel is channel:
                self._channel = None
            self._busy_with = None
            current = self._current
            if current is not None:  # the launcher is gone: end its run, keep the logs
                log.error("lost the launcher during run %s; ending it and keeping its logs in %s", current[0],
                          self.home / "runs" / current[0])
                current[1].set()
            channel.close()

    def send(self, msg: dict, to: Channel | None = None) -> bool:
        """Send ``msg`` to the launcher paired now (only if that is ``to``, when given: a run's
        messages go to the launcher that sent the run, never to the next one); False if none."""
        channel = self._channel
        if channel is None or (to is not None and to is not channel):
            return False
        try:
            with self._send_lock:
                channel.send(msg)
            return True
        except (OSError, SessionError):
            return False

    def _handle(self, msg: dict) -> bool:
        if "check" in msg:
            why = self.check_run(msg)
            if why:
                log.warning("refused run %s: %s", msg["check"], why)
            self.send({"checked": msg["check"], "error": why})
        elif "run" in msg:
            self._prepare(msg)
        elif "stop" in msg:
            current = self._current
            if current is not None and current[0] == msg["stop"]:
                current[1].set()
        elif "clock" in msg:
            t2 = time.monotonic_ns()
            self.send({"clock": msg["clock"], "t2": t2, "t3": time.monotonic_ns()})
        elif "info" in msg:  # the plant's declared interface, for a launcher that has no world of its own
            try:
                from hil.config import from_mapping
                from hil.lifecycle.pair import plant_info

                self.send({"info": plant_info(from_mapping(msg["info"], source="the launcher's run"))})
            except (ValueError, KeyError, TypeError) as exc:
                self.send({"info": None, "error": f"the {self.role} node at {self.endpoint}: {exc}"})
        elif "fetch" in msg:
            self._send_files(str(msg["fetch"]), kept=True)
            self.send({"fetched": msg["fetch"]})
        elif "forget" in msg:
            shutil.rmtree(self._run_dir(str(msg["forget"])), ignore_errors=True)
        elif "exit" in msg:
            self.runs.put(None)
            return False
        return True

    # -- one run -------------------------------------------------------------------------
    def _run_dir(self, run_id: str) -> Path:
        name = Path(run_id).name
        if not name or name in (".", "..") or name != run_id:
            raise ValueError(f"run id {run_id!r}: expected a plain name")
        return self.home / "runs" / name

    def _prepare(self, msg: dict) -> None:
        """Write the run's inputs into this node's folder for it, check it can be flown here,
        choose the ports this end listens on, and queue it for the main thread."""
        from hil.config import ConfigError

        run_id = str(msg["run"])
        try:
            in_place = msg.get("folder")  # a node on the launcher's host flies in the launcher's run folder
            run_dir = Path(in_place) if in_place else self._run_dir(run_id)
            if not in_place:
                if run_dir.exists():
                    shutil.rmtree(run_dir)
                run_dir.mkdir(parents=True)
            session = dict(msg["session"])
            session["key"] = self._channel.unwrap(msg["run_key"]).hex()
            session["zenoh_config"] = msg.get("zenoh_config")  # its content: this host never reads the launcher's path
            if self.role == "plant":
                session["zenoh_port"] = session.get("zenoh_port") or self._free_port(msg["config"].get("zenoh_protocol") == "udp")
                session["zenoh_host"] = session.get("zenoh_host") or self.endpoint.host
            files = {"config.json": msg["config"], "plant_info.json": msg["plant_info"], "ports.json": session,
                     # which launcher run folder this run belongs to: the next launcher takes it there if lost
                     "origin.json": {"folder": msg.get("origin"), "rig": session.get("rig"),
                                     "key_sha256": hashlib.sha256(bytes.fromhex(session["key"])).hexdigest(),
                                     "launcher": self._busy_with}}
            if msg.get("params") is not None:
                files["params.json"] = msg["params"]
            if in_place:  # the launcher wrote the run's files; this end's session is its own
                files = {f"ports-{self.role}.json": session}
            for name, content in files.items():
                _write_private(run_dir / name, content)
            self.check(run_dir)
        except (ConfigError, ValueError, KeyError, TypeError) as exc:
            self.send({"refused": run_id, "error": f"the {self.role} node at {self.endpoint}: {exc}"})
            return
        stop = threading.Event()
        self._current = (run_id, stop)
        self._idle.clear()
        log.info("run %s: flying the %s end", run_id, self.role)
        self.send({"started": run_id, "zenoh": f"{session.get('zenoh_host', '127.0.0.1')}:{session['zenoh_port']}"
                   if self.role == "plant" else None})
        self.runs.put((run_id, run_dir, stop, bool(in_place), self._channel))

    def check_run(self, msg: dict) -> str | None:
        """Why this node cannot fly the run ``msg`` (a ``check``) describes, in one line naming
        the node and what it lacks; None if it can. Nothing is written, started or kept: the
        config is read, the checks of :func:`hil.lifecycle.plan.check_end` run, a controller node builds
        the run's controller and fallback from the parameters and the plant's interface, and
        the run's Zenoh configuration is built as this end would open it."""
        from hil.config import ConfigError, from_mapping
        from hil.lifecycle.plan import check_end

        try:
            cfg = from_mapping(msg["config"], source="the launcher's run")
            check_end(cfg, self.role)
            if self.role == "controller":
                from hil.lifecycle.process_main import build_controller, builtin_policy

                params = msg.get("params")
                info = dict(msg["plant_info"], **({"params": params} if params is not None else {}))
                if not cfg.controller:  # a plug-in was built by check_end
                    build_controller(cfg, info, params)
                builtin_policy(cfg.fallback_policy, cfg.task, params)
            if cfg.link in ("zenoh", "both"):
                from transport.links import ZenohConfig
                from transport.zenoh_link import session_config

                session_config(ZenohConfig(protocol=cfg.zenoh_protocol, user_config=msg.get("zenoh_config")),
                               listen=self.role == "plant")
        except (ConfigError, ValueError, KeyError, TypeError) as exc:
            return f"the {self.role} node at {self.endpoint}: {exc}"
        except Exception as exc:  # whatever building its end raised: still one line, naming it
            return f"the {self.role} node at {self.endpoint}: {type(exc).__name__}: {exc}"
        return None

    def check(self, run_dir: Path) -> None:
        """Refuse, with one line, a run this node cannot fly: a task, policy or controller
        this host lacks, or an option that cannot act here."""
        from hil.config import from_mapping
        from hil.lifecycle.plan import check_end

        cfg = from_mapping(json.loads((run_dir / "config.json").read_text()), source="the launcher's run")
        check_end(cfg, self.role)

    def _free_port(self, udp: bool = False) -> int:
        from hil.lifecycle.pair import free_port

        port = free_port(self.endpoint.host, self.ports, udp=udp)
        if port is None:
            raise ValueError(f"no free port in --ports {self.ports[0]}-{self.ports[1]} on {self.endpoint.host}")
        return port

    def _fly(self, run_id: str, run_dir: Path, stop: threading.Event, in_place: bool, channel: Channel | None) -> None:
        """Fly one run in this (the main) thread, its output in its own log, progress to the
        launcher that sent it (``channel``); its logs are sent to that launcher, or kept here."""
        try:
            self._fly_one(run_id, run_dir, stop, in_place, channel)
        finally:
            self._idle.set()

    def _fly_one(self, run_id: str, run_dir: Path, stop: threading.Event, in_place: bool, channel: Channel | None) -> None:
        from hil.lifecycle.pair import output_to, process_state_kept
        from hil.lifecycle.process_main import run_one

        done = threading.Event()
        if not in_place:  # in the launcher's own folder the launcher reads the progress file itself
            threading.Thread(target=self._progress, args=(run_dir, done, channel), name="progress", daemon=True).start()
        try:
            with output_to(run_dir / f"{self.role}.log"), process_state_kept():
                rc = run_one(self.role, run_dir, stop, session_file=f"ports-{self.role}.json" if in_place else None)
        finally:
            done.set()
            self._current = None
            if in_place:
                (run_dir / f"ports-{self.role}.json").unlink(missing_ok=True)
        if in_place:
            self.send({"done": run_id, "rc": rc}, to=channel)
        elif self._send_files(run_id, to=channel) and self.send({"done": run_id, "rc": rc}, to=channel):
            shutil.rmtree(run_dir, ignore_errors=True)
        else:
            origin = _read_json(run_dir / "origin.json")
            _write_private(run_dir / "origin.json", dict(origin, rc=rc))
            log.warning("run %s ended with no launcher to take its logs: kept in %s (the next launcher to pair takes "
                        "them into %s if it still holds that run, or `hil node fetch`)", run_id, run_dir,
                        origin.get("folder") or "its run folder")

    def _progress(self, run_dir: Path, done: threading.Event, channel: Channel | None) -> None:
        """Send the run's progress to the launcher while it flies (until ``done``)."""
        last = None
        while not done.wait(PROGRESS_EVERY_S):
            try:
                text = (run_dir / "progress").read_text().split()
            except OSError:
                continue
            if text != last and len(text) == 2:
                last = text
                self.send({"progress": [int(text[0]), int(text[1])]}, to=channel)

    def _send_files(self, run_id: str, kept: bool = False, to: Channel | None = None) -> bool:
        """Send every file of the run's folder but its inputs; False if the launcher (``to``) is gone."""
        try:
            run_dir = self._run_dir(run_id)
        except ValueError:
            return False
        if not run_dir.is_dir():
            return self.send({"file": None, "run": run_id, "error": f"no run {run_id!r} kept here"}, to=to)
        for path in sorted(run_dir.iterdir()):
            if path.name in INPUTS or not path.is_file():
                continue
            if not self.send({"file": path.name, "run": run_id, "data": base64.b64encode(path.read_bytes()).decode()}, to=to):
                return False
        if kept:
            self.send({"file": None, "run": run_id, "config": json.loads((run_dir / "config.json").read_text())}, to=to)
        return True

    def kept_runs(self) -> list[dict]:
        """Runs flown here whose launcher went away before it took their logs: ``run`` (its id),
        and from ``origin.json`` the launcher's ``folder`` for it, the run's ``rig``, the
        SHA-256 of its run key (``key_sha256``: the launcher matches its folder's ports.json
        against it, so a folder that holds another run now is never written into) and ``rc``."""
        current = self._current
        return [dict(_read_json(p / "origin.json"), run=p.name) for p in sorted((self.home / "runs").iterdir())
                if p.is_dir() and (current is None or current[0] != p.name)]


def _read_json(path: Path) -> dict:
    try:
        d = json.loads(path.read_text())
    except (OSError, ValueError):
        return {}
    return d if isinstance(d, dict) else {}


def _write_private(path: Path, content) -> None:
    """``content`` as JSON in ``path``, readable by its owner only (a session holds the run key),
    replaced at once so that no reader sees half of it."""
    tmp = path.with_name(path.name + ".tmp")
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "w") as f:
        json.dump(content, f, indent=2)
        f.write("\n")
    os.replace(tmp, path)


def fetch_main(endpoint: Endpoint, key: bytes, out: Path) -> int:
    """``hil node fetch``: copy every run the node kept into ``out/RUN`` and let it forget them."""
    from hil.lifecycle.pair import fetch_run  # the launcher's side of the session
    from hil.lifecycle.session import connect

    try:
        channel = connect(endpoint, key)
    except SessionError as exc:
        print(f"error: --node {str(endpoint)!r}: {exc}", file=sys.stderr)
        return 2
    try:
        ready = channel.recv(30)
        kept = (ready or {}).get("kept", [])
        for run_id in kept:
            got = fetch_run(channel, run_id, out / run_id)
            channel.send({"forget": run_id})
            print(f"{out / run_id}: {len(got)} files from the {channel.peer.get('hello')} node")
        if not kept:
            print(f"the node at {endpoint} keeps no runs")
    finally:
        channel.close()
    return 0


if __name__ == "__main__":  # python -m hil.lifecycle.node ROLE ... (how a launcher starts its local nodes)
    parser = argparse.ArgumentParser(prog="python -m hil.lifecycle.node")
    add_arguments(parser)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s node %(name)s %(levelname)s: %(message)s")
    sys.exit(main(parser.parse_args()))
