"""``hil bench transport``: round trips between two processes, harness links against raw libraries.

Every row is a ping-pong between this process and an echo process (spawned fresh),
measured with ``perf_counter_ns`` from send to the answer's arrival, after a
handshake and a warm-up. The payloads are the harness's own: a cargo State
(10 values, 108 Zenoh bytes or 8 CAN frames) answered by a Command (3 values,
52 bytes or 5 frames). The raw rows move the same bytes or frames without the
harness (no codec, sequence tracking or fault layer), in the same run:

* ``zenoh raw``: plain zenoh pub/sub with ``Subscriber.recv()``, same session config;
* ``zenoh raw+codec``: the same, both ends also building, encoding and decoding the
  State and Command (what typed, validated messages cost, without the link);
* ``zenoh link``: ``open_link(kind="zenoh")`` on both sides;
* ``rx ...`` (``--rows rx``, not run by default): raw bytes over plain zenoh with both
  ends receiving by one mechanism each (see ``_ZenohRx``), against ``rx recv``;
* ``socketcand echo``: python-can's socketcand client to a bare echo server (one
  frame each way, no wire model): the floor of the TCP + python-can path;
* ``vbus raw 1+1``: one frame each way through the virtual bus (in its own process);
* ``vbus raw 8+5``: the State's 8 frames and the Command's 5 frames, plain python-can;
* ``can link``: ``open_link(kind="can")`` on both sides over the same virtual bus;
* ``shm floor``: the machine's floor for two Python processes: a POSIX shared-memory segment
  and one POSIX semaphore each way (``posix_ipc``), the State's and Command's byte counts,
  blocking waits;
* ``shm raw``: the same bytes through iceoryx2 pub/sub (a byte-slice service each way, an
  event notified after each sample), received as the shm link receives (a bounded poll, then
  the event listener): the bytes' path of the shm link, no harness;
* ``shm link``: ``open_link(kind="shm")`` on both sides (codec, MAC, sequence tracking).

``x floor`` is every row's p50 over the ``shm floor`` row's, when that row ran.

``--gap-ms G`` sleeps G ms before every round trip (untimed), as a loop at 1000/G Hz idles
between messages: a process woken from a long sleep pays for it (its core's idle state, its
caches), and the raw rows show how much of that Zenoh or the bus pays by itself, without the
harness. A realtime run's harness overhead (``hil report``) counts the transport's own one-way
time too, so a raw row at the run's period is the floor to read it against.

``wire us`` is the time the modelled wire needs for the frames of one round trip
(stuffing included, at ``--bitrate``); the bus honours the bitrate when no round
trip is shorter than that. Ratios compare p50 (and p99) with the row's baseline.

Re-run: ``hil bench transport [--realtime] [--n 2000] [--gap-ms 20] [--rows zenoh,shm,can,codec,rx] [--bitrate 1000000]
[--out results.json]``.
The machine is shared with other work: absolute numbers move from run to run; the
ratios, measured in the same run, move less.

Why one module: each row is the two ends of one ping-pong, the row class that times it and
the echo process it spawns, and the rows share one interleaved timing loop and one set of
payloads; apart, either end would be read without the other.
"""

from __future__ import annotations

import json
import socket
import sys
import time

HELP = "round-trip latency of the Zenoh, shm and CAN links against the raw libraries (two processes)"

STATE_X = tuple(0.25 * i - 1.0 for i in range(10))  # cargo state: 10 values
CMD_N = 3


def add_arguments(parser) -> None:
    parser.add_argument("--n", type=int, default=2000, help="measured round trips per row (default 2000)")
    parser.add_argument("--warmup", type=int, default=200, help="round trips discarded first (default 200)")
    parser.add_argument("--bitrate", type=int, default=1_000_000, help="virtual CAN bus bitrate, bit/s")
    parser.add_argument("--block", type=int, default=100, help="round trips per row before switching rows (default 100)")
    parser.add_argument("--rows", default="zenoh,shm,can,codec",
                        help="which groups to run: zenoh, shm, can, codec, rx (Zenoh receive mechanisms on raw bytes)")
    parser.add_argument("--realtime", action="store_true",
                        help="run this process and the echo processes under SCHED_FIFO (less noise from other load)")
    parser.add_argument("--gap-ms", type=float, default=0.0,
                        help="sleep this long before each round trip, as a loop at 1000/GAP Hz idles between "
                             "messages (default 0: back to back)")
    parser.add_argument("--out", help="write the results as JSON here")


# -- helpers ---------------------------------------------------------------------------
def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _ctx():
    import multiprocessing as mp

    return mp.get_context("spawn")


def _summary(rtt_ns: list[int]) -> dict:
    import numpy as np

    a = np.asarray(rtt_ns, dtype=float) / 1e3
    return {"n": int(a.size), "p50_us": float(np.percentile(a, 50)), "p99_us": float(np.percentile(a, 99)),
            "max_us": float(a.max()), "min_us": float(a.min()), "mean_us": float(a.mean())}


def _wait_ready(ready, proc, timeout_s: float = 60.0) -> None:
    t_end = time.monotonic() + timeout_s
    while not ready.wait(0.1):
        if not proc.is_alive() or time.monotonic() > t_end:
            raise RuntimeError(f"echo process {proc.name} did not start (exit code {proc.exitcode})")


def _measure(roundtrip, n: int, warmup: int, gap_s: float = 0.0) -> list[int]:
    """``warmup + n`` round trips, the last ``n`` timed (ns); each after ``gap_s`` of sleep (not timed)."""
    perf = time.perf_counter_ns
    out = []
    for k in range(warmup + n):
        if gap_s:
            time.sleep(gap_s)
        t0 = perf()
        roundtrip(k)
        dt = perf() - t0
        if k >= warmup:
            out.append(dt)
    return out


def raw_zenoh_round_trips_ns(n: int = 1000, warmup: int = 200) -> list[int]:
    """``n`` round trips of a State-sized payload over plain zenoh (the ``zenoh raw`` row: the
    same session configuration as the link, no harness), each in ns: the floor any two-process
    loop over Zenoh pays per tick on this machine."""
    return _raw_round_trips_ns(_ZenohRaw(), n, warmup)


def raw_shm_round_trips_ns(n: int = 1000, warmup: int = 200) -> list[int]:
    """``n`` round trips of the State's and Command's byte counts through iceoryx2 (the ``shm raw``
    row: the shm link's bytes' path, no harness), each in ns."""
    return _raw_round_trips_ns(_ShmRaw(), n, warmup)


def _raw_round_trips_ns(row, n: int, warmup: int) -> list[int]:
    row.start()
    try:
        return _measure(row.roundtrip, n, warmup)
    finally:
        row.stop()


def _cargo_messages():
    from transport.messages import Command, State

    state = State(seq=0, t_mono_ns=time.monotonic_ns(), t_sim_ns=0, x=STATE_X)
    cmd = Command(seq=0, t_mono_ns=time.monotonic_ns(), state_seq=0, u=STATE_X[:CMD_N])
    return state, cmd


def _cargo_frames():
    from transport.can_codec import default_codec

    state, cmd = _cargo_messages()
    codec = default_codec()
    return codec.encode(state, {}), codec.encode(cmd, {})


def _link_cfg(kind: str, zenoh_port: int, can_port: int, rig: str, channel: str):
    from transport.links import CanConfig, LinkConfig, ZenohConfig

    return LinkConfig(kind=kind, rig=rig, zenoh=ZenohConfig(port=zenoh_port),
                      can=CanConfig(interface="socketcand", channel=channel, host="127.0.0.1", port=can_port))


# -- echo processes (spawned) ------------------------------------------------------------
def _zenoh_raw_echo(port: int, key: str, codec: bool, ready) -> None:
    """Plain zenoh: answer every 108-byte ping with a 52-byte pong (a Command's size);
    with ``codec``, decode the State and encode a Command as the link does, no link."""
    import zenoh

    from transport import zenoh_codec
    from transport.messages import Command
    from transport.zenoh_link import loopback_config

    session = zenoh.open(zenoh.Config.from_json5(json.dumps(loopback_config(port, listen=False))))
    pub = session.declare_publisher(f"{key}/pong", express=True)
    sub = session.declare_subscriber(f"{key}/ping")
    pong = bytes(52)
    ready.set()
    while True:
        payload = sub.recv().payload.to_bytes()
        if payload == b"stop":
            break
        if codec:
            state = zenoh_codec.decode(payload)
            pong = zenoh_codec.encode(Command(seq=state.seq, t_mono_ns=time.monotonic_ns(), state_seq=state.seq,
                                              u=state.x[:CMD_N]))
        pub.put(pong)
    session.close()


RX_MECHANISMS = ("recv", "waker", "ring", "callback", "spin150")


def _rx_receiver(session, key: str, mech: str):
    """``receive(timeout_s) -> bytes | None`` on ``key`` by one of RX_MECHANISMS (see _ZenohRx)."""
    import os
    import queue

    import zenoh

    if mech == "ring":
        sub = session.declare_subscriber(key, zenoh.handlers.RingChannel(64))
    elif mech == "callback":
        q: queue.SimpleQueue = queue.SimpleQueue()
        sub = session.declare_subscriber(key, (q.put, q))
    else:
        sub = session.declare_subscriber(key)

    if mech in ("recv", "ring"):
        return lambda timeout_s: sub.recv().payload.to_bytes()
    if mech == "callback":
        def receive(timeout_s):
            try:
                return q.get(timeout=timeout_s).payload.to_bytes()
            except queue.Empty:
                return None
        receive.subscriber = sub  # held: a dropped subscriber is undeclared
        return receive
    if mech == "waker":
        from transport.zenoh_link import _Waker  # the link's own mechanism, measured on raw bytes

        waker = _Waker(session, key)

        def receive(timeout_s):
            deadline = time.monotonic() + timeout_s
            waker.arm(deadline)
            while True:
                sample = sub.recv()
                payload = sample.payload.to_bytes()
                if payload or not waker.is_wake(sample):
                    return payload
                if time.monotonic() >= deadline:
                    return None
        return receive
    if mech == "spin150":
        def receive(timeout_s):
            t_spin = time.perf_counter() + 150e-6
            while time.perf_counter() < t_spin:
                sample = sub.try_recv()
                if sample is not None:
                    return sample.payload.to_bytes()
                os.sched_yield()
            return sub.recv().payload.to_bytes()  # no timeout here: the bench always answers
        return receive
    raise ValueError(f"mech={mech!r}: expected one of {', '.join(RX_MECHANISMS)}")


def _zenoh_rx_echo(port: int, key: str, mech: str, ready) -> None:
    """Plain zenoh, receiving by ``mech``: answer every 108-byte ping with 52 bytes."""
    import zenoh

    from transport.zenoh_link import loopback_config

    session = zenoh.open(zenoh.Config.from_json5(json.dumps(loopback_config(port, listen=False))))
    pub = session.declare_publisher(f"{key}/pong", express=True)
    receive = _rx_receiver(session, f"{key}/ping", mech)
    pong = bytes(52)
    ready.set()
    while True:
        payload = receive(0.1)
        if payload is None:
            continue
        if payload == b"stop":
            break
        pub.put(pong)
    session.close()


def _link_echo(cfg, stop, ready) -> None:
    from transport.links import open_link
    from transport.messages import Command

    with open_link(cfg, role="controller") as link:
        ready.set()
        seq = 0
        while True:
            state = link.recv(timeout_s=0.1)
            if state is None:  # the bench stops sending before it sets stop: look only when idle, as the raw echo
                if stop.is_set():
                    break
                continue
            link.send(Command(seq=seq, t_mono_ns=time.monotonic_ns(), state_seq=state.seq, u=state.x[:CMD_N]))
            seq += 1


SHM_PING, SHM_PONG = 24 + 8 * len(STATE_X) + 12, 24 + 8 * CMD_N + 12  # zenoh_codec.encoded_size: State, Command


def _floor_echo(name: str, ready) -> None:
    """The shared-memory floor's far end: wait on the ping semaphore, answer through the pong one."""
    import mmap

    import posix_ipc

    shm = posix_ipc.SharedMemory(name)
    buf = mmap.mmap(shm.fd, shm.size)
    shm.close_fd()
    ping, pong = posix_ipc.Semaphore(name + "-ping"), posix_ipc.Semaphore(name + "-pong")
    answer = bytes(SHM_PONG)
    ready.set()
    while True:
        ping.acquire()
        if buf[0] == 0xFF:  # stop
            break
        bytes(buf[:SHM_PING])
        buf[SHM_PING:SHM_PING + SHM_PONG] = answer
        pong.release()
    buf.close()


def _iox_ports(rig: str, send: str, recv: str):
    """iceoryx2 ports for the raw row: (publisher, notifier, subscriber, listener, node), as the shm
    link declares them."""
    import ctypes

    from transport.shm_link import _iox, _node

    iox = _iox()
    node = _node(iox)

    def pubsub(name):
        return (node.service_builder(iox.ServiceName.new(name)).publish_subscribe(iox.Slice[ctypes.c_uint8])
                .subscriber_max_buffer_size(16).enable_safe_overflow(True).history_size(0).open_or_create())

    def event(name):
        return node.service_builder(iox.ServiceName.new(name + "/ready")).event().open_or_create()

    pub = pubsub(f"{rig}/{send}").publisher_builder().initial_max_slice_len(512).create()
    notifier = event(f"{rig}/{send}").notifier_builder().create()
    sub = pubsub(f"{rig}/{recv}").subscriber_builder().create()
    listener = event(f"{rig}/{recv}").listener_builder().create()
    return pub, notifier, sub, listener, node


def _iox_send(pub, notifier, payload: bytes) -> None:
    import ctypes

    sample = pub.loan_slice_uninit(len(payload))
    ctypes.memmove(sample.payload_ptr, payload, len(payload))
    sample.assume_init().send()
    notifier.notify()


def _iox_receive(sub, listener, duration, poll_s: float = 400e-6) -> bytes:
    """The next sample's bytes: polled for up to ``poll_s``, then waited for on the listener (as the link)."""
    import ctypes
    import os

    t_poll = time.perf_counter() + poll_s
    while True:
        sample = sub.receive()
        if sample is not None:
            data = ctypes.string_at(sample.payload_ptr, sample.header.number_of_elements)
            sample.delete()
            return data
        if time.perf_counter() > t_poll:
            listener.timed_wait(duration)
        else:
            os.sched_yield()


def _iox_raw_echo(rig: str, ready) -> None:
    from transport.shm_link import _iox

    pub, notifier, sub, listener, node = _iox_ports(rig, "pong", "ping")
    duration = _iox().Duration.from_millis(100)
    answer = bytes(SHM_PONG)
    ready.set()
    while _iox_receive(sub, listener, duration) != b"stop":
        _iox_send(pub, notifier, answer)
    for port in (listener, sub, notifier, pub):
        port.delete()
    del node  # a node is released when dropped


def _bare_socketcand_echo(conn) -> None:
    """A minimal socketcand server: handshake, then every sent frame straight back to its sender."""
    listener = socket.socket()
    listener.bind(("127.0.0.1", 0))
    listener.listen(1)
    conn.send(listener.getsockname()[1])
    sock, _ = listener.accept()
    sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
    sock.sendall(b"< hi >")
    buf = b""
    while True:
        chunk = sock.recv(4096)
        if not chunk:
            break
        buf += chunk
        while b">" in buf:
            element, _, buf = buf.partition(b">")
            words = element.strip(b"< ").split()
            if not words:
                continue
            if words[0] in (b"open", b"rawmode"):
                sock.sendall(b"< ok >")
            elif words[0] == b"send":
                data = bytes(int(b, 16) for b in words[3:]).hex().upper()
                sock.sendall(b"< frame %s %.6f %s >" % (words[1].upper().zfill(3), time.time(), data.encode()))
    sock.close()
    listener.close()


def _vbus_process(conn, bitrate: int) -> None:
    from transport.vbus import VirtualCanBus

    with VirtualCanBus(host="127.0.0.1", port=0, bitrate=bitrate) as vbus:
        conn.send(vbus.port)
        conn.recv()  # told to stop
        conn.send(vbus.stats())


def _can_raw_echo(port: int, channel: str, n_in: int, frames_out, stop, ready) -> None:
    import can

    bus = can.Bus(interface="socketcand", host="127.0.0.1", port=port, channel=channel, tcp_tune=True)
    msgs = [can.Message(arbitration_id=fid, data=data, is_extended_id=False) for fid, data in frames_out]
    ready.set()
    got = 0
    while not stop.is_set():
        if bus.recv(timeout=0.1) is None:
            continue
        got += 1
        if got == n_in:
            got = 0
            for m in msgs:
                bus.send(can.Message(arbitration_id=m.arbitration_id, data=m.data, is_extended_id=False))
    bus.shutdown()


# -- rows ----------------------------------------------------------------------------------
class _Row:
    """One kind of round trip: ``start`` spawns its echo and warms up, ``roundtrip`` does one."""

    name = ""
    baseline: str | None = None
    wire_frames: list | None = None

    def __init__(self) -> None:
        self.procs: list = []
        self.stop_event = None

    def _spawn(self, target, *args) -> None:
        ctx = _ctx()
        ready = ctx.Event()
        proc = ctx.Process(target=target, args=(*args, ready), name=self.name, daemon=True)
        proc.start()
        self.procs.append(proc)
        _wait_ready(ready, proc)

    def start(self) -> None:
        raise NotImplementedError

    def roundtrip(self, k: int) -> None:
        raise NotImplementedError

    def stop(self) -> None:
        if self.stop_event is not None:
            self.stop_event.set()
        for proc in self.procs:
            proc.join(5)
            if proc.is_alive():
                proc.kill()
                proc.join(5)


class _ZenohRaw(_Row):
    """Plain zenoh pub/sub; with ``codec`` both ends also build, encode and decode the messages."""

    def __init__(self, codec: bool = False) -> None:
        super().__init__()
        self.codec = codec
        self.name = "zenoh raw+codec" if codec else "zenoh raw"
        self.baseline = "zenoh raw" if codec else None

    def start(self) -> None:
        import zenoh

        from transport.zenoh_link import loopback_config

        port = _free_port()
        key = "bench/codec" if self.codec else "bench/raw"
        self.session = zenoh.open(zenoh.Config.from_json5(json.dumps(loopback_config(port, listen=True))))
        self.pub = self.session.declare_publisher(f"{key}/ping", express=True)
        self.sub = self.session.declare_subscriber(f"{key}/pong")
        self._spawn(_zenoh_raw_echo, port, key, self.codec)
        t_end = time.monotonic() + 30
        while not self.pub.matching_status.matching:
            if time.monotonic() > t_end or not self.procs[0].is_alive():
                raise RuntimeError("zenoh raw echo never subscribed")
            time.sleep(0.01)
        time.sleep(0.2)
        self.ping = bytes(108)
        from transport import zenoh_codec
        from transport.messages import State

        self.encode, self.decode, self.State = zenoh_codec.encode, zenoh_codec.decode, State

    def roundtrip(self, k: int) -> None:
        if self.codec:
            self.pub.put(self.encode(self.State(seq=k, t_mono_ns=time.monotonic_ns(), t_sim_ns=k, x=STATE_X)))
            self.decode(self.sub.recv().payload.to_bytes())
        else:  # the payload read as bytes, as any receiver must (and as the echo does)
            self.pub.put(self.ping)
            self.sub.recv().payload.to_bytes()

    def stop(self) -> None:
        self.pub.put(b"stop")
        super().stop()
        self.session.close()


class _ZenohRx(_Row):
    """Raw bytes (108 out, 52 back) over plain zenoh, both ends receiving by one mechanism:
    ``recv`` (FIFO, blocking, no timeout possible), ``waker`` (the link's: FIFO + a thread
    that ends the wait at a deadline), ``ring`` (RingChannel), ``callback`` (a Python
    callback into a queue.SimpleQueue, ``get(timeout=)``), ``spin150`` (try_recv +
    sched_yield for up to 150 µs, then block: keeps a core busy while it waits)."""

    def __init__(self, mech: str) -> None:
        super().__init__()
        self.mech = mech
        self.name = f"rx {mech}"
        self.baseline = None if mech == "recv" else "rx recv"

    def start(self) -> None:
        import zenoh

        from transport.zenoh_link import loopback_config

        port = _free_port()
        key = f"bench/rx{self.mech}"
        self.session = zenoh.open(zenoh.Config.from_json5(json.dumps(loopback_config(port, listen=True))))
        self.pub = self.session.declare_publisher(f"{key}/ping", express=True)
        self.receive = _rx_receiver(self.session, f"{key}/pong", self.mech)
        self._spawn(_zenoh_rx_echo, port, key, self.mech)
        t_end = time.monotonic() + 30
        while not self.pub.matching_status.matching:
            if time.monotonic() > t_end or not self.procs[0].is_alive():
                raise RuntimeError(f"{self.name}: the echo never subscribed")
            time.sleep(0.01)
        time.sleep(0.2)
        self.ping = bytes(108)

    def roundtrip(self, k: int) -> None:
        self.pub.put(self.ping)
        if self.receive(2.0) is None:
            raise RuntimeError(f"{self.name}: no answer")

    def stop(self) -> None:
        self.pub.put(b"stop")
        super().stop()
        self.session.close()


class _LinkRow(_Row):
    def __init__(self, kind: str, can_port: int = 29536, channel: str = "vcan0", baseline: str | None = None) -> None:
        super().__init__()
        self.kind = kind
        self.name = f"{kind} link"
        self.baseline = baseline
        self.cfg = _link_cfg(kind, zenoh_port=_free_port(), can_port=can_port, rig=f"bench{kind}", channel=channel)
        if kind == "can":
            self.wire_frames = [f for pair in _cargo_frames() for f in pair]

    def start(self) -> None:
        from transport.links import open_link
        from transport.messages import State

        self.link = open_link(self.cfg, role="plant")
        self.stop_event = _ctx().Event()
        self._spawn(_link_echo, self.cfg, self.stop_event)
        seq = 0
        t_end = time.monotonic() + 30
        while True:  # handshake: the far end may still be connecting
            if time.monotonic() > t_end:
                raise RuntimeError(f"{self.name}: the echo process never answered")
            self.link.send(State(seq=seq, t_mono_ns=time.monotonic_ns(), t_sim_ns=0, x=STATE_X))
            seq += 1
            if self.link.recv(timeout_s=0.2) is not None:
                break
        while self.link.recv(timeout_s=0.3) is not None:
            pass
        self.base = seq
        self.State = State  # not imported per round trip: an import statement costs as much as a check

    def roundtrip(self, k: int) -> None:
        s = self.base + k
        self.link.send(self.State(seq=s, t_mono_ns=time.monotonic_ns(), t_sim_ns=s, x=STATE_X))
        while True:
            cmd = self.link.recv(timeout_s=2.0)
            if cmd is None:
                raise RuntimeError(f"{self.name}: no answer to state {s}")
            if cmd.state_seq == s:
                return

    def stop(self) -> None:
        self.stats = self.link.stats()
        super().stop()
        self.link.close()


class _ShmFloor(_Row):
    """POSIX shared memory + one POSIX semaphore each way (``posix_ipc``): the machine's floor."""

    name = "shm floor"

    def start(self) -> None:
        import mmap
        import os

        import posix_ipc

        self.ipc = posix_ipc
        self.key = f"/hil-bench-floor-{os.getpid()}"
        shm = posix_ipc.SharedMemory(self.key, posix_ipc.O_CREX, size=SHM_PING + SHM_PONG)
        self.buf = mmap.mmap(shm.fd, shm.size)
        shm.close_fd()
        self.sem_ping = posix_ipc.Semaphore(self.key + "-ping", posix_ipc.O_CREX)
        self.sem_pong = posix_ipc.Semaphore(self.key + "-pong", posix_ipc.O_CREX)
        self.ping = bytes(range(SHM_PING))
        try:
            self._spawn(_floor_echo, self.key)
        finally:  # both ends have them open (or the echo failed): the names can go, nothing leaks
            self._unlink()

    def roundtrip(self, k: int) -> None:
        self.buf[:SHM_PING] = self.ping
        self.sem_ping.release()
        self.sem_pong.acquire(2.0)
        bytes(self.buf[SHM_PING:SHM_PING + SHM_PONG])

    def stop(self) -> None:
        self.buf[0] = 0xFF
        self.sem_ping.release()
        super().stop()
        self.buf.close()

    def _unlink(self) -> None:
        for unlink, name in ((self.ipc.unlink_shared_memory, self.key), (self.ipc.unlink_semaphore, self.key + "-ping"),
                             (self.ipc.unlink_semaphore, self.key + "-pong")):
            try:
                unlink(name)
            except self.ipc.ExistentialError:
                pass


class _ShmRaw(_Row):
    """The same bytes through iceoryx2, no harness: the shm link's bytes' path."""

    name = "shm raw"
    baseline = "shm floor"

    def start(self) -> None:
        import os

        from transport.shm_link import _iox

        rig = f"bench/shmraw{os.getpid()}"
        self.pub, self.notifier, self.sub, self.listener, self.node = _iox_ports(rig, "ping", "pong")
        self.duration = _iox().Duration.from_millis(100)
        self._spawn(_iox_raw_echo, rig)
        self.ping = bytes(SHM_PING)
        t_end = time.monotonic() + 30
        while True:  # until the echo's subscriber is connected
            _iox_send(self.pub, self.notifier, self.ping)
            if self.sub.has_samples() or _wait_sample(self.sub, 0.1):
                break
            if time.monotonic() > t_end:
                raise RuntimeError("shm raw echo never answered")
        time.sleep(0.1)
        while self.sub.receive() is not None:
            pass

    def roundtrip(self, k: int) -> None:
        _iox_send(self.pub, self.notifier, self.ping)
        _iox_receive(self.sub, self.listener, self.duration)

    def stop(self) -> None:
        _iox_send(self.pub, self.notifier, b"stop")
        super().stop()
        for port in (self.listener, self.sub, self.notifier, self.pub):
            port.delete()
        self.node = None  # a node is released when dropped


def _wait_sample(sub, timeout_s: float) -> bool:
    t_end = time.monotonic() + timeout_s
    while time.monotonic() < t_end:
        if sub.has_samples():
            return True
        time.sleep(0.001)
    return False


class _BareEcho(_Row):
    name = "socketcand echo"

    def start(self) -> None:
        import can

        ctx = _ctx()
        parent, child = ctx.Pipe()
        proc = ctx.Process(target=_bare_socketcand_echo, args=(child,), name=self.name, daemon=True)
        proc.start()
        self.procs.append(proc)
        if not parent.poll(60):
            raise RuntimeError("bare socketcand echo did not start")
        self.bus = can.Bus(interface="socketcand", host="127.0.0.1", port=parent.recv(), channel="vcan0", tcp_tune=True)
        self.frame = _cargo_frames()[0][0]
        self.can = can

    def roundtrip(self, k: int) -> None:
        fid, data = self.frame
        self.bus.send(self.can.Message(arbitration_id=fid, data=data, is_extended_id=False))
        if self.bus.recv(timeout=2.0) is None:
            raise RuntimeError("bare socketcand echo: no answer")

    def stop(self) -> None:
        self.bus.shutdown()
        super().stop()


class _VbusRaw(_Row):
    def __init__(self, name: str, port: int, channel: str, frames_out, frames_back, baseline: str | None) -> None:
        super().__init__()
        self.name, self.port, self.channel, self.baseline = name, port, channel, baseline
        self.frames_out, self.frames_back = frames_out, frames_back
        self.wire_frames = frames_out + frames_back

    def start(self) -> None:
        import can

        self.can = can
        self.bus = can.Bus(interface="socketcand", host="127.0.0.1", port=self.port, channel=self.channel, tcp_tune=True)
        self.stop_event = _ctx().Event()
        self._spawn(_can_raw_echo, self.port, self.channel, len(self.frames_out), self.frames_back, self.stop_event)
        time.sleep(0.3)  # both nodes past the bus's join grace

    def roundtrip(self, k: int) -> None:
        Message = self.can.Message
        for fid, data in self.frames_out:
            self.bus.send(Message(arbitration_id=fid, data=data, is_extended_id=False))
        for _ in self.frames_back:
            if self.bus.recv(timeout=2.0) is None:
                raise RuntimeError(f"{self.name}: no answer")

    def stop(self) -> None:
        super().stop()
        self.bus.shutdown()


def _run_interleaved(rows: list[_Row], n: int, warmup: int, block: int, gap_s: float = 0.0) -> dict[str, list[int]]:
    """Round trips of every row in alternating blocks, so load drift on a shared machine hits all alike.

    The rows take their turns in a freshly shuffled (seeded) order each round: a fixed
    order gave a row's p50 a bias of up to ~10% from its place alone (which row ran
    just before it), measured with identical rows."""
    import random

    samples: dict[str, list[int]] = {r.name: [] for r in rows}
    for row in rows:
        _measure(row.roundtrip, 0, warmup)
    order = random.Random(0)
    done = 0
    k = warmup
    while done < n:
        size = min(block, n - done)
        for row in order.sample(rows, len(rows)):
            samples[row.name] += _measure(lambda j: row.roundtrip(k + j), size, 0, gap_s)
        k += size
        done += size
    return samples


def _codec_rows(n: int = 3000) -> dict:
    """In-process cost of encoding and decoding one cargo State (µs per message)."""
    from transport import zenoh_codec
    from hil.commands.dbc import task_signals
    from transport.can_codec import Reassembler, codec_for, default_codec
    from transport.messages import State

    state, _ = _cargo_messages()
    codec = default_codec()
    perf = time.perf_counter_ns

    t0 = perf()
    for _ in range(n):
        zenoh_codec.decode(zenoh_codec.encode(state))
    zenoh_us = (perf() - t0) / n / 1e3

    def can_us(codec) -> float:
        counters: dict[int, int] = {}
        reasm = Reassembler(codec, State)
        t0 = perf()
        for k in range(n):
            msg = State(seq=k, t_mono_ns=state.t_mono_ns, t_sim_ns=k, x=STATE_X)
            for fid, data in codec.encode(msg, counters):
                reasm.feed(fid, data)
        return (perf() - t0) / n / 1e3

    task = codec_for(task_signals("cargo"))  # what a cargo run over CAN uses (bus.dbc)
    ours_us, task_us = can_us(codec), can_us(task)

    frames = codec.encode(state, {})
    db = codec.db
    decoded = [(fid, db.decode_message(fid, data)) for fid, data in frames]
    t0 = perf()
    for _ in range(n // 3):
        for fid, fields in decoded:
            db.decode_message(fid, db.encode_message(fid, fields))
    cantools_us = (perf() - t0) / (n // 3) / 1e3
    return {"zenoh_codec_us": zenoh_us, "can_codec_us": ours_us, "can_codec_task_dbc_us": task_us,
            "cantools_us": cantools_us, "frames": len(frames)}


def _realtime(enable: bool) -> str:
    """SCHED_FIFO for this process (the spawned echo processes inherit it)."""
    if not enable:
        return "off"
    from transport.pacing import try_realtime

    return try_realtime(True).sched


def _wire_us(frames, bitrate: int) -> float:
    from transport.can_wire import frame_bits

    return sum(frame_bits(fid, data).total for fid, data in frames) / bitrate * 1e6


# -- main ----------------------------------------------------------------------------------
def main(args) -> int:
    if args.n < 10 or args.warmup < 0:
        print("hil bench transport: --n must be >= 10 and --warmup >= 0", file=sys.stderr)
        return 2
    if not 0 <= args.gap_ms <= 1000:
        print(f"hil bench transport: --gap-ms {args.gap_ms:g}: expected 0 to 1000 ms", file=sys.stderr)
        return 2
    groups = {g.strip() for g in args.rows.split(",") if g.strip()}
    unknown = groups - {"zenoh", "shm", "can", "codec", "rx"}
    if unknown:
        print(f"hil bench transport: unknown --rows {sorted(unknown)}: expected zenoh, shm, can, codec, rx", file=sys.stderr)
        return 2
    if args.gap_ms and not groups - {"codec"}:
        print(f"hil bench transport: --gap-ms {args.gap_ms:g} applies to round trips (--rows zenoh, shm, can, rx); "
              "the codec rows time one process back to back", file=sys.stderr)
        return 2
    results: dict = {"n": args.n, "warmup": args.warmup, "block": args.block, "bitrate_bps": args.bitrate,
                      "gap_ms": args.gap_ms,
                      "realtime": _realtime(args.realtime), "rows": {}}
    rows = results["rows"]
    state_frames, cmd_frames = _cargo_frames()

    vproc = parent = None
    groups_rows: list[list[_Row]] = []
    if "zenoh" in groups:
        groups_rows.append([_ZenohRaw(), _ZenohRaw(codec=True), _LinkRow("zenoh", baseline="zenoh raw")])
    if "shm" in groups:
        groups_rows.append([_ShmFloor(), _ShmRaw(), _LinkRow("shm", baseline="shm floor")])
    if "rx" in groups:
        groups_rows.append([_ZenohRx(mech) for mech in RX_MECHANISMS])
    if "can" in groups:
        ctx = _ctx()
        parent, child = ctx.Pipe()
        vproc = ctx.Process(target=_vbus_process, args=(child, args.bitrate), name="vbus", daemon=True)
        vproc.start()
        if not parent.poll(60):
            raise RuntimeError("virtual CAN bus process did not start")
        port = parent.recv()
        one = state_frames[:1]
        groups_rows.append([  # each on its own channel: its own wire
            _BareEcho(),
            _VbusRaw("vbus raw 1+1", port, "vcan1", one, one, baseline="socketcand echo"),
            _VbusRaw("vbus raw 8+5", port, "vcan2", state_frames, cmd_frames, baseline=None),
            _LinkRow("can", can_port=port, channel="vcan0", baseline="vbus raw 8+5"),
        ])
    try:
        for group in groups_rows:
            print("starting: " + ", ".join(r.name for r in group), flush=True)
            started = []
            try:
                for row in group:
                    row.start()
                    started.append(row)
                print(f"measuring {args.n} round trips each, interleaved in blocks of {args.block} ...", flush=True)
                samples = _run_interleaved(group, args.n, args.warmup, args.block, args.gap_ms / 1000.0)
            finally:
                for row in reversed(started):
                    row.stop()
            for row in group:
                rows[row.name] = _summary(samples[row.name]) | {
                    "baseline": row.baseline,
                    "wire_us": _wire_us(row.wire_frames, args.bitrate) if row.wire_frames else None}
                if isinstance(row, _LinkRow):
                    rows[row.name]["link_rejected"] = row.stats["rejected_total"]
        if vproc is not None:
            parent.send("stop")
            results["vbus_stats"] = parent.recv()
    finally:
        if vproc is not None:
            vproc.join(5)
            if vproc.is_alive():
                vproc.kill()

    floor = rows.get("shm floor")
    for row in rows.values():
        if floor:
            row["x_floor_p50"] = row["p50_us"] / floor["p50_us"]
        base = rows.get(row["baseline"]) if row["baseline"] else None
        if base:
            row["ratio_p50"] = row["p50_us"] / base["p50_us"]
            row["ratio_p99"] = row["p99_us"] / base["p99_us"]
        if row["wire_us"] is not None:
            row["over_wire_p50_us"] = row["p50_us"] - row["wire_us"]
            row["honours_bitrate"] = row["min_us"] >= row["wire_us"]

    print()
    print(f"round trips between two processes, n={args.n} per row after {args.warmup} warm-up, rows interleaved in "
          f"blocks of {args.block}, CAN at {args.bitrate} bit/s, scheduling {results['realtime']}"
          + (f", each after {args.gap_ms:g} ms idle" if args.gap_ms else ", back to back"))
    print(f"{'row':16} {'p50 us':>8} {'p99 us':>8} {'max us':>9} {'min us':>8} {'wire us':>8} {'p50-wire':>9} "
          f"{'x p50':>6} {'x p99':>6} {'x floor':>7}  baseline")
    for name, r in rows.items():
        wire = f"{r['wire_us']:8.0f}" if r["wire_us"] is not None else f"{'-':>8}"
        over = f"{r['over_wire_p50_us']:9.0f}" if r["wire_us"] is not None else f"{'-':>9}"
        ratio = (f"{r['ratio_p50']:6.2f} {r['ratio_p99']:6.2f}" if "ratio_p50" in r else f"{'-':>6} {'-':>6}")
        x_floor = f"{r['x_floor_p50']:7.2f}" if "x_floor_p50" in r else f"{'-':>7}"
        print(f"{name:16} {r['p50_us']:8.1f} {r['p99_us']:8.1f} {r['max_us']:9.0f} {r['min_us']:8.1f} {wire} {over} "
              f"{ratio} {x_floor}  {r['baseline'] or ''}")
    if "vbus raw 1+1" in rows and "socketcand echo" in rows:
        r, b = rows["vbus raw 1+1"], rows["socketcand echo"]
        results["vbus_overhead_ratio"] = r["over_wire_p50_us"] / b["p50_us"]
        print(f"virtual bus beyond the wire time, 1+1 frames: (p50 - wire) / bare echo p50 = "
              f"{results['vbus_overhead_ratio']:.2f}")
    for name in ("vbus raw 1+1", "vbus raw 8+5", "can link"):
        if name in rows:
            print(f"{name}: bitrate honoured (no round trip shorter than the wire time): {rows[name]['honours_bitrate']}")

    if "codec" in groups:
        c = _codec_rows()
        results["codec"] = c
        print()
        print(f"codec, one cargo State encoded + decoded in-process: zenoh {c['zenoh_codec_us']:.1f} us; "
              f"CAN ({c['frames']} frames) {c['can_codec_us']:.1f} us vs cantools {c['cantools_us']:.1f} us "
              f"({c['cantools_us'] / c['can_codec_us']:.1f}x); with the cargo task's DBC "
              f"{c['can_codec_task_dbc_us']:.1f} us ({c['can_codec_task_dbc_us'] / c['can_codec_us']:.2f}x hil.dbc's)")
    print("\n(the machine is shared: absolute figures vary between runs; re-run with `hil bench transport`)")
    if args.out:
        with open(args.out, "w") as f:
            json.dump(results, f, indent=2, default=str)
            f.write("\n")
    return 0
