"""Helpers for the transport tests: free ports, socket and process inspection, waiting on a
condition, and the far end of a link run in a separate process (``multiprocessing`` spawn
context, so the child is a fresh interpreter, as the real controller process is)."""

from __future__ import annotations

import contextlib
import ipaddress
import multiprocessing as mp
import os
import select
import signal
import socket
import subprocess
import sys
import time
from dataclasses import dataclass

SPAWN = mp.get_context("spawn")


def sigint_as_from_a_terminal() -> None:
    """``preexec_fn`` for a child a test stops with SIGINT: a shell starts background jobs
    with SIGINT ignored, and the child would inherit that (``pytest ... &`` or a CI runner)."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)


@dataclass
class VbusProcess:
    """A ``hil vbus`` child (:func:`hil_vbus`): its first line and port; after it stopped, its
    exit code and what it printed after the first line."""

    proc: subprocess.Popen
    first: str
    port: int
    returncode: int | None = None
    out: str = ""
    err: str = ""


@contextlib.contextmanager
def hil_vbus(*args: str):
    """``hil vbus --port 0 ARGS`` as a child process, stopped with SIGTERM on the way out (and
    killed if it does not stop): yields a :class:`VbusProcess` whose ``returncode``, ``out``
    and ``err`` are filled in once it has stopped."""
    proc = subprocess.Popen([sys.executable, "-m", "hil", "vbus", "--port", "0", *args], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    try:
        first = proc.stdout.readline()
        vbus = VbusProcess(proc, first, int(first.split("127.0.0.1:")[1].split()[0]) if "127.0.0.1:" in first else 0)
        yield vbus
        proc.send_signal(signal.SIGTERM)
        vbus.out, vbus.err = proc.communicate(timeout=20)
        vbus.returncode = proc.returncode
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(5)


def wait_for(pred, timeout_s: float = 10.0, poll_s: float = 0.005) -> bool:
    """Poll ``pred()`` until it is true or ``timeout_s`` has passed; its last answer.

    Tests wait on the condition they need rather than sleep for a guessed time, so that
    they hold on a loaded machine: the deadline is far beyond what the condition takes on
    an idle one, and it is only reached when the condition never comes.
    """
    t_end = time.monotonic() + timeout_s
    while not pred():
        if time.monotonic() >= t_end:
            return bool(pred())
        time.sleep(poll_s)
    return True


def wait_for_line(stream, text: str, timeout_s: float = 10.0) -> str | None:
    """Read lines of the text pipe ``stream`` until one contains ``text``; that line, or None
    when the pipe closed or ``timeout_s`` passed first (the writer must flush each line,
    e.g. ``python -u``)."""
    t_end = time.monotonic() + timeout_s
    while True:
        left = t_end - time.monotonic()
        if left <= 0 or not select.select([stream], [], [], left)[0]:
            return None
        line = stream.readline()
        if not line:
            return None
        if text in line:
            return line


def unread_bytes(pid: int) -> int:
    """Bytes that have arrived on the process's TCP sockets and that it has not read yet."""
    inodes = _socket_inodes(pid)
    total = 0
    for proto in ("tcp", "tcp6"):
        with contextlib.suppress(FileNotFoundError), open(f"/proc/{pid}/net/{proto}") as f:
            next(f)
            for line in f:
                cols = line.split()
                if int(cols[9]) in inodes:
                    total += int(cols[4].split(":")[1], 16)  # tx_queue:rx_queue
    return total


def is_blocked(pid: int) -> bool:
    """The process's main thread is asleep in the kernel (waiting in select, a read, a sleep)."""
    with open(f"/proc/{pid}/stat") as f:
        return f.read().rsplit(")", 1)[1].split()[0] == "S"


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _socket_inodes(pid: int) -> set[int]:
    inodes = set()
    fd_dir = f"/proc/{pid}/fd"
    for fd in os.listdir(fd_dir):
        with contextlib.suppress(OSError):
            target = os.readlink(f"{fd_dir}/{fd}")
            if target.startswith("socket:["):
                inodes.add(int(target[8:-1]))
    return inodes


def _addr(hex_addr: str) -> str:
    ip_hex, port_hex = hex_addr.split(":")
    raw = bytes.fromhex(ip_hex)
    if len(raw) == 4:
        ip = ipaddress.IPv4Address(raw[::-1])
    else:  # four little-endian 32-bit words
        ip = ipaddress.IPv6Address(b"".join(raw[i:i + 4][::-1] for i in range(0, 16, 4)))
    return f"{ip}:{int(port_hex, 16)}"


def inet_sockets(pid: int) -> list[tuple[str, str]]:
    """(protocol, local address) of every TCP/UDP socket the process holds."""
    inodes = _socket_inodes(pid)
    out = []
    for proto in ("tcp", "tcp6", "udp", "udp6"):
        with contextlib.suppress(FileNotFoundError), open(f"/proc/{pid}/net/{proto}") as f:
            next(f)
            for line in f:
                cols = line.split()
                if int(cols[9]) in inodes:
                    out.append((proto, _addr(cols[1])))
    return out


def is_loopback(addr: str) -> bool:
    ip = ipaddress.ip_address(addr.rsplit(":", 1)[0])
    if isinstance(ip, ipaddress.IPv6Address) and ip.ipv4_mapped is not None:
        ip = ip.ipv4_mapped
    return ip.is_loopback


def controller_echo(cfg, ready, stop, results, max_s: float = 60.0) -> None:
    """The controller side: answer every State with a Command echoing x[:3]; report stats."""
    from transport.links import open_link
    from transport.messages import Command

    try:
        with open_link(cfg, role="controller") as link:
            ready.set()
            t_end = time.monotonic() + max_s
            seq = 0
            while not stop.is_set() and time.monotonic() < t_end:
                state = link.recv(timeout_s=0.05)
                if state is None:
                    continue
                link.send(Command(seq=seq, t_mono_ns=time.monotonic_ns(), state_seq=state.seq, u=state.x[:3]))
                seq += 1
            results.put({"stats": link.stats(), "pid": os.getpid()})
    except BaseException as exc:  # report, so the test fails with the cause
        results.put({"error": repr(exc)})
        raise


def controller_sink(cfg, ready, stop, results, sockets_q=None, max_s: float = 60.0) -> None:
    """The controller side: receive States until told to stop; report seqs seen and stats."""
    from transport.links import open_link

    try:
        with open_link(cfg, role="controller") as link:
            ready.set()
            seqs = []
            t_end = time.monotonic() + max_s
            while not stop.is_set() and time.monotonic() < t_end:
                state = link.recv(timeout_s=0.05)
                if state is not None:
                    seqs.append(state.seq)
            results.put({"stats": link.stats(), "seqs": seqs, "sockets": inet_sockets(os.getpid())})
    except BaseException as exc:
        results.put({"error": repr(exc)})
        raise


class Peer:
    """Run one of the functions above in a spawned process; always stopped on exit."""

    def __init__(self, target, cfg, **kwargs) -> None:
        self.ready = SPAWN.Event()
        self.stop = SPAWN.Event()
        self.results = SPAWN.Queue()
        self.proc = SPAWN.Process(target=target, args=(cfg, self.ready, self.stop, self.results), kwargs=kwargs,
                                  daemon=True)

    def __enter__(self) -> "Peer":
        self.proc.start()
        if not self.ready.wait(30):
            self.kill()
            raise RuntimeError("peer process did not open its link within 30 s")
        return self

    def finish(self, timeout_s: float = 20.0) -> dict:
        self.stop.set()
        result = self.results.get(timeout=timeout_s)
        self.proc.join(timeout_s)
        if "error" in result:
            raise RuntimeError(f"peer process failed: {result['error']}")
        return result

    def kill(self) -> None:
        if self.proc.is_alive():
            self.proc.terminate()
            self.proc.join(5)
        if self.proc.is_alive():
            self.proc.kill()
            self.proc.join(5)

    def __exit__(self, *exc) -> None:
        self.stop.set()
        self.proc.join(10)
        self.kill()
