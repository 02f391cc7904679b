"""A virtual CAN bus that python-can's ``socketcand`` client interface connects to.

For machines without kernel vcan: a TCP server on 127.0.0.1 speaking the socketcand
protocol (raw mode), so any python-can tool attaches unchanged::

    with VirtualCanBus(host="127.0.0.1", port=0, bitrate=1_000_000) as vbus:
        bus = can.Bus(interface="socketcand", host="127.0.0.1", port=vbus.port, channel="vcan0")

    python -m can.logger -i socketcand -c vcan0 --bus-kwargs host=127.0.0.1 port=29536

Every client that opens the same channel name is a node on the same bus; each
channel is a separate wire. A frame a node sends is delivered to every *other* node
of its channel (socketcand does not echo a node's own frames), the way a bus does.

The wire model (see :mod:`transport.can_wire`):

* one frame on the wire at a time; a frame takes ``frame_bits(...).total / bitrate``
  seconds, stuff bits and the 3-bit intermission included, and is delivered when its
  last bit has been sent (receivers see a frame at its end of frame);
* each node transmits its own frames in the order it sent them (one FIFO per node, as
  SocketCAN's queue does); when the wire is free, the node heads that were pending
  at that moment arbitrate and the lowest arbitration field wins;
* the wire keeps an ideal timeline: a frame starts at ``max(wire free, frame
  submitted)``, so if this process is late it catches up, and no frame is ever
  delivered before the wire could have carried it.

Protocol (socketcand, see the linux-can/socketcand README): the server greets with
``< hi >``; the client sends ``< open CHANNEL >`` and ``< rawmode >``, each answered by
``< ok >``; then ``< send ID DLC B0 B1 ... >`` from the client and
``< frame ID SECONDS.USECONDS DATAHEX >`` to it (data as one unspaced hex string, a
3-character ID for a standard frame, 8 for an extended one). python-can reads the
``< ok >`` of rawmode with a single ``recv`` and fails if a frame arrives in the same
read, so frames reach a new raw-mode node only ``join_grace_s`` after its ``< ok >``
(they are held, not lost). A node that sends anything else (bytes outside ``< >``,
non-ASCII, an unknown command, a malformed send) or disconnects mid-element is dropped
with a log line; the bus keeps serving the others.

Capture: ``VirtualCanBus(capture="bus.blf")`` writes every frame delivered on every
channel (any node's, foreign nodes' included) with python-can's writer for the file's
suffix (:data:`CAPTURE_SUFFIXES`: Vector ASC and BLF, candump log), each stamped with its
bus timestamp (its end of frame, as receivers see it). A writer thread does the disk
I/O, so the serve loop never waits on it; :meth:`VirtualCanBus.stop` writes what is
queued and closes the file.

Per-node statistics: ``stats()["channels"][ch]["per_node"]`` holds, for every node that
ever opened the channel (departed ones kept), keyed by its name (the client's TCP peer
address ``host:port``, which is the local address of its socket), the frames it put on
the wire, its transmit-queue drops, its arbitration losses, its bits and wire time, and
when its first and last frames ended (seconds since the bus started).

Why one module: the wire model, the socketcand server and the statistics run on one serve
thread, one monotonic clock and one lock (``stats()`` reads under it what the serve loop
writes), so the timeline above (no frame delivered before the wire could have carried it)
is kept in one place.
"""

from __future__ import annotations

import collections
import ipaddress
import logging
import os
import queue
import select
import socket
import threading
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

from transport.can_wire import arbitration_key, frame_bits
from transport.timer_slack import reduce_timer_slack

log = logging.getLogger(__name__)

DEFAULT_PORT = 29536  # socketcand's default
MAX_ELEMENT_CHARS = 256
MAX_OUTBUF_BYTES = 1 << 20
DEFAULT_MAX_QUEUE = 4096
# capture file suffix -> the python-can writer ``can.Logger`` picks for it
CAPTURE_SUFFIXES = {".asc": "can.ASCWriter (Vector ASC)", ".blf": "can.BLFWriter (Vector BLF)",
                    ".log": "can.CanutilsLogWriter (candump -L)"}


class ProtocolError(ValueError):
    """A client sent something that is not the socketcand protocol."""


@dataclass(slots=True)
class _Frame:
    can_id: int
    extended: bool
    data: bytes
    t_submit: float  # monotonic seconds when the server read it
    sender: "_Client"


@dataclass
class _NodeStats:
    """One node's share of a channel (a node that leaves keeps its record)."""

    frames_sent: int = 0  # frames of its that completed on the wire (delivered, and captured)
    frames_dropped_tx_overflow: int = 0
    arbitration_losses: int = 0  # contests its head frame lost
    bits: int = 0
    busy_s: float = 0.0
    first_s: float | None = None  # end of its first frame, s since the bus started
    last_s: float | None = None
    joined_s: float = 0.0
    left_s: float | None = None
    connected: bool = True


@dataclass(eq=False)
class _Client:
    sock: socket.socket
    name: str
    state: str = "hello"  # hello -> bcm (after open) -> raw
    wire: "_Wire | None" = None
    inbuf: str = ""
    outbuf: bytearray = field(default_factory=bytearray)
    txq: collections.deque = field(default_factory=collections.deque)
    held: list = field(default_factory=list)  # frames waiting for the join grace to pass
    deliver_after: float = 0.0
    rx_overflow: int = 0
    node: _NodeStats | None = None  # its record on the channel it opened


class _Wire:
    """One channel: its nodes, the frame on the wire and its statistics."""

    def __init__(self, name: str, bitrate: int, t0: float, bus_t0: float) -> None:
        self.name = name
        self.bus_t0 = bus_t0
        self.bitrate = bitrate
        self.nodes: list[_Client] = []
        self.in_flight: _Frame | None = None
        self.in_flight_end = 0.0
        self.t_free = t0
        self.t0 = t0
        self.frames = 0
        self.bits = 0
        self.stuff_bits = 0
        self.busy_s = 0.0
        self.contested = 0
        self.arbitration_losses = 0
        self.max_pending = 0
        self.tx_overflow = 0
        self.late_sum_s = 0.0
        self.late_max_s = 0.0
        self.per_node: dict[str, _NodeStats] = {}

    def pending(self) -> int:
        return sum(len(n.txq) for n in self.nodes)

    def start_next(self) -> None:
        """Put the next frame on the wire if the wire is free and a node has one."""
        heads = [n.txq[0] for n in self.nodes if n.txq]
        if self.in_flight is not None or not heads:
            return
        t_start = max(self.t_free, min(f.t_submit for f in heads))
        candidates = [f for f in heads if f.t_submit <= t_start]
        winner = min(candidates, key=lambda f: arbitration_key(f.can_id, f.extended))
        if len(candidates) > 1:
            self.contested += 1
            self.arbitration_losses += len(candidates) - 1
            for f in candidates:
                if f is not winner and f.sender.node is not None:
                    f.sender.node.arbitration_losses += 1
        winner.sender.txq.popleft()
        fb = frame_bits(winner.can_id, winner.data, winner.extended)
        duration = fb.total / self.bitrate
        self.in_flight = winner
        self.in_flight_end = t_start + duration
        self.t_free = self.in_flight_end
        self.bits += fb.total
        self.stuff_bits += fb.stuff
        self.busy_s += duration
        node = winner.sender.node
        if node is not None:
            node.bits += fb.total
            node.busy_s += duration

    def completed(self, frame: _Frame, t_end: float) -> None:
        """Count ``frame``, whose last bit has gone, as a frame of the wire and of its node:
        ``frames`` are the frames delivered (a frame still on the wire when the bus stops
        never completes; ``on_wire`` says whether there is one)."""
        self.frames += 1
        node = frame.sender.node
        if node is not None:
            node.frames_sent += 1
            end_s = t_end - self.bus_t0
            if node.first_s is None:
                node.first_s = end_s
            node.last_s = end_s

    def stats(self, now: float) -> dict:
        elapsed = max(now - self.t0, 1e-9)
        return {
            "nodes": len(self.nodes),
            "frames": self.frames,
            "bits": self.bits,
            "stuff_bits": self.stuff_bits,
            "busy_s": self.busy_s,
            "elapsed_s": elapsed,
            "load_pct": 100.0 * min(self.busy_s, elapsed) / elapsed,
            "arbitrations_contested": self.contested,
            "arbitration_losses": self.arbitration_losses,
            "pending": self.pending(),
            "on_wire": int(self.in_flight is not None),
            "max_pending": self.max_pending,
            "tx_overflow": self.tx_overflow,
            "rx_overflow": sum(n.rx_overflow for n in self.nodes),
            "delivery_late_mean_us": 1e6 * self.late_sum_s / self.frames if self.frames else 0.0,
            "delivery_late_max_us": 1e6 * self.late_max_s,
            "per_node": {name: asdict(n) for name, n in self.per_node.items()},
        }


class _Capture:
    """Every delivered frame into a python-can log file, written by a thread of its own.

    The serve loop only puts ``(timestamp, id, extended, data, channel)`` on a queue; the
    thread builds the ``can.Message`` and calls the writer. ``close`` writes what is queued,
    then closes the file.
    """

    def __init__(self, path: Path) -> None:
        import can  # python-can's writers; only a bus that captures needs them

        self.path = path
        self._can = can
        self._writer = can.Logger(path)  # the writer of the suffix; opens (creates) the file now
        self._queue: queue.SimpleQueue = queue.SimpleQueue()
        self.frames = 0
        self.errors = 0
        self._thread = threading.Thread(target=self._run, name=f"vbus-capture:{path.name}", daemon=True)

    def start(self) -> None:
        self._thread.start()

    def put(self, frame: tuple) -> None:
        self._queue.put(frame)

    def _run(self) -> None:
        # A thread created by a SCHED_FIFO thread inherits FIFO; disk I/O has no deadline.
        try:
            os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
        except (AttributeError, OSError):
            pass
        message, write = self._can.Message, self._writer.on_message_received
        try:
            while True:
                item = self._queue.get()
                if item is None:
                    return
                t, can_id, extended, data, channel = item
                try:
                    write(message(timestamp=t, arbitration_id=can_id, is_extended_id=extended, data=data,
                                  channel=channel, is_rx=True))
                    self.frames += 1
                    # Hand the GIL back after every frame: the serve loop, waking from select,
                    # would otherwise wait for the interpreter's switch interval (5 ms) while
                    # this thread works through a backlog.
                    time.sleep(0)
                except Exception:  # a full disk: count it, say it once, keep draining the queue
                    self.errors += 1
                    if self.errors == 1:
                        log.exception("vbus: capture %s: writing a frame failed", self.path)
        finally:
            try:
                self._writer.stop()
            except Exception:
                self.errors += 1
                log.exception("vbus: capture %s: closing the file failed", self.path)

    def close(self, timeout_s: float = 60.0) -> None:
        self._queue.put(None)
        if self._thread.is_alive():
            self._thread.join(timeout_s)
            if self._thread.is_alive():
                log.warning("vbus: capture %s: the writer did not finish within %.0f s", self.path, timeout_s)
        else:  # never started: close the file from here
            self._writer.stop()

    def stats(self) -> dict:
        return {"path": str(self.path), "frames_written": self.frames, "errors": self.errors}


def _parse_send(words: list[str]) -> tuple[int, bool, bytes]:
    """``send ID DLC B0 ...`` -> (id, extended, data); ProtocolError if malformed."""
    if len(words) < 3:
        raise ProtocolError(f"send needs an ID and a DLC, got {' '.join(words)!r}")
    id_text, dlc_text, byte_texts = words[1], words[2], words[3:]
    try:
        can_id = int(id_text, 16)
        dlc = int(dlc_text, 16)
        data = bytes(int(b, 16) for b in byte_texts)
    except ValueError:
        raise ProtocolError(f"send with non-hex fields: {' '.join(words)!r}") from None
    if len(id_text) <= 3:
        extended = False
        if can_id > 0x7FF:
            raise ProtocolError(f"send: standard ID {id_text!r} above 0x7FF")
    elif len(id_text) == 8:
        extended = True
        if can_id > 0x1FFFFFFF:
            raise ProtocolError(f"send: extended ID {id_text!r} above 0x1FFFFFFF")
    else:
        raise ProtocolError(f"send: ID {id_text!r} must have 3 hex digits (standard) or 8 (extended)")
    if not 0 <= dlc <= 8:
        raise ProtocolError(f"send: DLC {dlc_text!r} outside 0..8")
    if len(data) != dlc or any(len(b) > 2 for b in byte_texts):
        raise ProtocolError(f"send: DLC {dlc} but {len(byte_texts)} data bytes ({' '.join(byte_texts)!r})")
    return can_id, extended, data


class VirtualCanBus:
    """A socketcand-protocol CAN bus server with a bit-timed wire.

    host, port:      where to listen (port 0 picks a free one; read it back from ``.port``).
    bitrate:         bits per second of every channel's wire (1 Mbit/s by default).
    join_grace_s:    how long after a node's rawmode ``< ok >`` frames are held for it.
    max_queue:       frames a node may have waiting for the wire; more are dropped
                     (counted as ``tx_overflow``), as a full transmit queue drops them.
    capture:         a file to write every delivered frame into (python-can's writer for
                     its suffix, one of :data:`CAPTURE_SUFFIXES`); created by :meth:`start`,
                     complete after :meth:`stop`. None: no capture.

    Use as a context manager (a background thread serves the bus) or call
    :meth:`start` / :meth:`stop`.
    """

    def __init__(self, host: str = "127.0.0.1", port: int = DEFAULT_PORT, bitrate: int = 1_000_000, *,
                 join_grace_s: float = 0.05, max_queue: int = DEFAULT_MAX_QUEUE,
                 capture: str | os.PathLike | None = None) -> None:
        if isinstance(bitrate, bool) or not isinstance(bitrate, int) or not 100 <= bitrate <= 1_000_000:
            raise ValueError(f"bitrate={bitrate!r}: expected an integer number of bits/s in [100, 1000000] "
                             "(classical CAN tops out at 1 Mbit/s)")
        if isinstance(port, bool) or not isinstance(port, int) or not 0 <= port <= 65535:
            raise ValueError(f"port={port!r}: expected an integer in [0, 65535] (0 picks a free port)")
        try:
            addr = ipaddress.ip_address(host)
        except ValueError:
            raise ValueError(f"host={host!r}: expected an IPv4 address such as 127.0.0.1") from None
        if addr.version != 4:
            raise ValueError(f"host={host!r}: expected an IPv4 address such as 127.0.0.1")
        if not addr.is_loopback:
            log.warning("virtual CAN bus listening on non-loopback address %s: reachable from other hosts", host)
        if not 0 <= join_grace_s <= 5:
            raise ValueError(f"join_grace_s={join_grace_s!r}: expected seconds in [0, 5]")
        if not isinstance(max_queue, int) or max_queue < 1:
            raise ValueError(f"max_queue={max_queue!r}: expected a positive integer")
        if capture is not None:
            capture = Path(capture)
            if capture.suffix.lower() not in CAPTURE_SUFFIXES:
                raise ValueError(f"capture={str(capture)!r}: expected a file ending in "
                                 f"{', '.join(CAPTURE_SUFFIXES)} ({'; '.join(CAPTURE_SUFFIXES.values())})")
        self.capture_path: Path | None = capture
        self._capture: _Capture | None = None
        self.host = host
        self.bitrate = bitrate
        self.join_grace_s = float(join_grace_s)
        self.max_queue = max_queue
        self._requested_port = port
        self._listener: socket.socket | None = None
        self._wake_r: socket.socket | None = None
        self._wake_w: socket.socket | None = None
        self._thread: threading.Thread | None = None
        self._running = False
        self._lock = threading.Lock()
        self._clients: dict[socket.socket, _Client] = {}
        self._wires: dict[str, _Wire] = {}
        self._t0 = time.monotonic()
        self._wall_minus_mono = time.time() - time.monotonic()
        self._clients_total = 0
        self._clients_dropped = 0
        self._error: BaseException | None = None

    # -- lifecycle ---------------------------------------------------------------------
    @property
    def port(self) -> int:
        if self._listener is None:
            raise RuntimeError("the virtual CAN bus is not started")
        return self._listener.getsockname()[1]

    def start(self) -> "VirtualCanBus":
        if self._listener is not None:
            raise RuntimeError("the virtual CAN bus is already started")
        listener = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        listener.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            listener.bind((self.host, self._requested_port))
        except OSError as exc:
            listener.close()
            raise OSError(f"virtual CAN bus cannot listen on {self.host}:{self._requested_port}: {exc}") from exc
        listener.listen(16)
        listener.setblocking(False)
        if self.capture_path is not None:
            try:
                self._capture = _Capture(self.capture_path)
            except OSError as exc:
                listener.close()
                raise OSError(f"virtual CAN bus cannot write its capture {str(self.capture_path)!r}: {exc}") from exc
            self._capture.start()
        self._listener = listener
        self._wake_r, self._wake_w = socket.socketpair()
        self._wake_r.setblocking(False)
        self._t0 = time.monotonic()
        self._running = True
        self._thread = threading.Thread(target=self._serve, name=f"vbus:{self.port}", daemon=True)
        self._thread.start()
        log.info("virtual CAN bus on %s:%d at %d bit/s", self.host, self.port, self.bitrate)
        return self

    def stop(self) -> None:
        if self._thread is None:
            return
        self._running = False
        try:
            self._wake_w.send(b"x")
        except OSError:
            pass
        self._thread.join(timeout=5.0)
        self._thread = None
        now = time.monotonic()
        for client in list(self._clients.values()):
            client.sock.close()
            if client.node is not None:
                client.node.connected, client.node.left_s = False, now - self._t0
        self._clients.clear()
        if self._capture is not None:
            self._capture.close()
        for s in (self._listener, self._wake_r, self._wake_w):
            if s is not None:
                s.close()
        self._listener = None
        log.info("virtual CAN bus stopped%s", f" (capture {self.capture_path}: "
                 f"{self._capture.frames} frames)" if self._capture is not None else "")

    def __enter__(self) -> "VirtualCanBus":
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()

    def stats(self) -> dict:
        """Counters: per channel (frames, bits, load %, arbitration...) and totals."""
        with self._lock:
            now = time.monotonic()
            channels = {name: wire.stats(now) for name, wire in self._wires.items()}
            clients = len(self._clients)
        out = {
            "bitrate_bps": self.bitrate,
            "clients": clients,
            "clients_total": self._clients_total,
            "clients_dropped": self._clients_dropped,
            "elapsed_s": time.monotonic() - self._t0,
            "wall_minus_mono_s": self._wall_minus_mono,  # a frame's bus timestamp minus this: CLOCK_MONOTONIC s
            "frames": sum(c["frames"] for c in channels.values()),
            "bits": sum(c["bits"] for c in channels.values()),
            "load_pct": max((c["load_pct"] for c in channels.values()), default=0.0),
            "channels": channels,
        }
        if self._capture is not None:
            out["capture"] = self._capture.stats()
        return out

    # -- the loop ----------------------------------------------------------------------
    def _serve(self) -> None:
        reduce_timer_slack()
        try:
            while self._running:
                timeout = self._next_timeout()
                readers = [self._listener, self._wake_r, *self._clients]
                writers = [c.sock for c in self._clients.values() if c.outbuf]
                try:
                    readable, writable, _ = select.select(readers, writers, [], timeout)
                except (OSError, ValueError):
                    # a client socket died between building the lists and select
                    self._drop_dead_sockets()
                    continue
                with self._lock:
                    now = time.monotonic()
                    for sock in readable:
                        if sock is self._listener:
                            self._accept(now)
                        elif sock is self._wake_r:
                            self._drain_wake()
                        elif sock in self._clients:
                            self._read(self._clients[sock], now)
                    for sock in writable:
                        client = self._clients.get(sock)
                        if client is not None:
                            self._flush(client)
                    self._advance(time.monotonic())
        except BaseException as exc:  # keep the error visible to the owner of the thread
            self._error = exc
            log.exception("virtual CAN bus loop failed")
            raise

    def _next_timeout(self) -> float | None:
        deadlines = [w.in_flight_end for w in self._wires.values() if w.in_flight is not None]
        deadlines += [c.deliver_after for c in self._clients.values() if c.held]
        if not deadlines:
            return None
        return max(0.0, min(deadlines) - time.monotonic())

    def _advance(self, now: float) -> None:
        # Frames due on every channel are delivered in end-of-frame order, so a capture's
        # timestamps never go backwards, across channels too.
        wires = list(self._wires.values())
        # a joining node's held frames go out before any frame delivered now: a loop that
        # wakes late (a loaded machine) must not let a later frame overtake them
        self._release_held(now)
        for wire in wires:
            if wire.in_flight is None:
                wire.start_next()
        while True:
            due = [w for w in wires if w.in_flight is not None and now >= w.in_flight_end]
            if not due:
                break
            wire = min(due, key=lambda w: w.in_flight_end) if len(due) > 1 else due[0]
            self._deliver(wire, wire.in_flight, wire.in_flight_end, now)
            wire.in_flight = None
            wire.start_next()

    def _release_held(self, now: float) -> None:
        for client in list(self._clients.values()):
            if client.held and now >= client.deliver_after:
                for line in client.held:
                    self._queue_out(client, line)
                client.held.clear()
                self._flush(client)

    def _deliver(self, wire: _Wire, frame: _Frame, t_end: float, now: float) -> None:
        wire.completed(frame, t_end)
        late = now - t_end
        wire.late_sum_s += late
        wire.late_max_s = max(wire.late_max_s, late)
        ident = f"{frame.can_id:08X}" if frame.extended else f"{frame.can_id:03X}"
        t_bus = t_end + self._wall_minus_mono
        line = f"< frame {ident} {t_bus:.6f} {frame.data.hex().upper()} >".encode("ascii")
        if self._capture is not None:
            self._capture.put((round(t_bus, 6), frame.can_id, frame.extended, frame.data, wire.name))
        for node in list(wire.nodes):
            if node is frame.sender or node.state != "raw":
                continue
            if now < node.deliver_after or node.held:
                node.held.append(line)
            else:
                self._queue_out(node, line)
                self._flush(node)

    # -- clients -----------------------------------------------------------------------
    def _accept(self, now: float) -> None:
        try:
            sock, addr = self._listener.accept()
        except (BlockingIOError, InterruptedError):
            return
        except OSError as exc:
            log.warning("vbus: accept failed: %s", exc)
            return
        sock.setblocking(False)
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        client = _Client(sock=sock, name=f"{addr[0]}:{addr[1]}")
        self._clients[sock] = client
        self._clients_total += 1
        log.info("vbus: client %s connected", client.name)
        self._queue_out(client, b"< hi >")
        self._flush(client)

    def _drain_wake(self) -> None:
        try:
            while self._wake_r.recv(4096):
                pass
        except BlockingIOError:
            pass

    def _read(self, client: _Client, now: float) -> None:
        try:
            chunk = client.sock.recv(65536)
        except (BlockingIOError, InterruptedError):
            return
        except ConnectionResetError:
            # a client that closes with frames still unread gets its socket reset: what every
            # run's processes do when they stop, so it is a disconnect, not a fault
            self._drop(client, "disconnected (connection reset)", warn=False)
            return
        except OSError as exc:
            self._drop(client, f"connection error: {exc}")
            return
        if not chunk:
            partial = client.inbuf.strip()
            if partial:
                self._drop(client, f"disconnected mid-frame (partial {partial[:60]!r} discarded)")
            else:
                self._drop(client, "disconnected", warn=False)
            return
        try:
            text = chunk.decode("ascii")
        except UnicodeDecodeError:
            self._drop(client, f"sent non-ASCII bytes {chunk[:40]!r}")
            return
        client.inbuf += text
        try:
            self._parse(client, now)
        except ProtocolError as exc:
            self._drop(client, f"protocol error: {exc}")

    def _parse(self, client: _Client, now: float) -> None:
        buf = client.inbuf
        while True:
            start = buf.find("<")
            if start < 0:
                if buf.strip():
                    raise ProtocolError(f"bytes outside < >: {buf[:60]!r}")
                buf = ""
                break
            if buf[:start].strip():
                raise ProtocolError(f"bytes outside < >: {buf[:start][:60]!r}")
            end = buf.find(">", start)
            if end < 0:
                if len(buf) - start > MAX_ELEMENT_CHARS:
                    raise ProtocolError(f"element longer than {MAX_ELEMENT_CHARS} characters without '>'")
                buf = buf[start:]
                break
            element = buf[start + 1:end]
            buf = buf[end + 1:]
            if "<" in element:
                raise ProtocolError(f"nested '<' in {element[:60]!r}")
            self._command(client, element.split(), now)
            if client.sock not in self._clients:
                return
        client.inbuf = buf

    def _command(self, client: _Client, words: list[str], now: float) -> None:
        if not words:
            raise ProtocolError("empty element '< >'")
        verb = words[0]
        if client.state == "hello":
            if verb != "open" or len(words) != 2:
                raise ProtocolError(f"expected '< open CHANNEL >' first, got {' '.join(words)!r}")
            wire = self._wires.get(words[1])
            if wire is None:
                wire = self._wires[words[1]] = _Wire(words[1], self.bitrate, now, self._t0)
            wire.nodes.append(client)
            client.wire = wire
            node = wire.per_node.get(client.name)
            if node is None:
                node = wire.per_node[client.name] = _NodeStats(joined_s=now - self._t0)
            node.connected, node.left_s = True, None  # the same address back: the same node
            client.node = node
            client.state = "bcm"
            log.info("vbus: client %s opened channel %s", client.name, words[1])
            self._queue_out(client, b"< ok >")
        elif verb == "rawmode" and len(words) == 1:
            client.state = "raw"
            client.deliver_after = now + self.join_grace_s
            self._queue_out(client, b"< ok >")
        elif verb == "bcmode" and len(words) == 1:
            client.state = "bcm"
            self._queue_out(client, b"< ok >")
        elif verb == "echo" and len(words) == 1:
            self._queue_out(client, b"< echo >")
        elif verb == "send":
            can_id, extended, data = _parse_send(words)
            wire = client.wire
            if len(client.txq) >= self.max_queue:
                wire.tx_overflow += 1
                client.node.frames_dropped_tx_overflow += 1
                return
            client.txq.append(_Frame(can_id, extended, data, now, client))
            wire.max_pending = max(wire.max_pending, wire.pending())
            # arbitration happens in _advance, after every socket readable now has been read
        else:
            raise ProtocolError(f"unsupported command {' '.join(words)[:60]!r} (this bus speaks raw mode only)")
        self._flush(client)

    def _queue_out(self, client: _Client, line: bytes) -> None:
        if len(client.outbuf) > MAX_OUTBUF_BYTES:
            client.rx_overflow += 1  # the node is not reading: its receive queue overflows
            return
        client.outbuf += line

    def _flush(self, client: _Client) -> None:
        if not client.outbuf:
            return
        try:
            sent = client.sock.send(client.outbuf)
        except (BlockingIOError, InterruptedError):
            return
        except (ConnectionResetError, BrokenPipeError):
            self._drop(client, "disconnected (connection reset)", warn=False)  # see _read
            return
        except OSError as exc:
            self._drop(client, f"connection error: {exc}")
            return
        del client.outbuf[:sent]

    def _drop(self, client: _Client, why: str, warn: bool = True) -> None:
        if client.sock not in self._clients:
            return
        del self._clients[client.sock]
        if client.wire is not None:
            client.wire.nodes.remove(client)
            client.node.connected, client.node.left_s = False, time.monotonic() - self._t0
        if warn:
            self._clients_dropped += 1
            log.warning("vbus: dropping client %s: %s", client.name, why)
        else:
            log.info("vbus: client %s %s", client.name, why)
        if client.txq:
            log.info("vbus: %d queued frames of %s discarded", len(client.txq), client.name)
        try:
            client.sock.close()
        except OSError:
            pass

    def _drop_dead_sockets(self) -> None:
        with self._lock:
            for client in list(self._clients.values()):
                if client.sock.fileno() < 0:
                    self._drop(client, "socket closed")
