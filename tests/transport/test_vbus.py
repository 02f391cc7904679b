"""The virtual CAN bus: socketcand handshake, broadcast, wire timing, arbitration, bad clients.

No test sleeps to let the bus catch up: a python-can client is a node in raw mode once its
constructor returns, frames reach a new node after its join grace (held, not lost), and
anything else a test needs first is a condition it waits on (:func:`wait_for`).
"""

from __future__ import annotations

import logging
import os
import signal
import socket
import struct
import subprocess
import sys
import threading
import time
from pathlib import Path

import can
import cantools
import pytest

import transport
from tests.transport.peers import (hil_vbus, inet_sockets, is_blocked, is_loopback, sigint_as_from_a_terminal, unread_bytes, wait_for,
                                   wait_for_line)
from transport.can_wire import frame_bits
from transport.vbus import VirtualCanBus


def client(port: int, channel: str = "vcan0") -> can.BusABC:
    return can.Bus(interface="socketcand", host="127.0.0.1", port=port, channel=channel, tcp_tune=True)


def recv_n(bus, n: int, timeout_s: float = 10.0) -> list[tuple[int, can.Message]]:
    """Up to n frames as (monotonic ns at receipt, frame)."""
    out = []
    t_end = time.monotonic() + timeout_s
    while len(out) < n and time.monotonic() < t_end:
        msg = bus.recv(timeout=0.2)
        if msg is not None:
            out.append((time.monotonic_ns(), msg))
    return out


def channel(vbus: VirtualCanBus, name: str = "vcan0") -> dict:
    return vbus.stats()["channels"][name]


def blocker_on_wire(vbus: VirtualCanBus) -> bool:
    """The first frame is on the wire and has not ended yet."""
    ch = channel(vbus)
    return ch["on_wire"] == 1 and ch["frames"] == 0


def frames_unread(sock: socket.socket) -> int:
    """Frames waiting, unread, in the receive buffer of our end of a raw connection."""
    timeout = sock.gettimeout()
    sock.settimeout(0)  # a peek that does not wait
    try:
        return sock.recv(1 << 20, socket.MSG_PEEK).count(b"< frame ")
    except BlockingIOError:
        return 0
    finally:
        sock.settimeout(timeout)


def raw_socket(port: int) -> socket.socket:
    s = socket.create_connection(("127.0.0.1", port), timeout=5)
    s.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
    return s


def read_until(s: socket.socket, marker: bytes, timeout_s: float = 5.0) -> bytes:
    s.settimeout(timeout_s)
    buf = b""
    while marker not in buf:
        chunk = s.recv(4096)
        if not chunk:
            break
        buf += chunk
    return buf


def test_socketcand_handshake_and_frame_format():
    with VirtualCanBus(port=0, join_grace_s=0.02) as vbus:
        s = raw_socket(vbus.port)
        assert s.recv(64) == b"< hi >"
        s.sendall(b"< open vcan0 >")
        assert s.recv(64) == b"< ok >"
        s.sendall(b"< rawmode >")
        assert s.recv(64) == b"< ok >"
        with client(vbus.port) as sender:
            sender.send(can.Message(arbitration_id=0x100, data=bytes([1, 2, 3, 4, 0xAA, 0x55, 0x0F, 0xF0]), is_extended_id=False))
            sender.send(can.Message(arbitration_id=0x1ABCDEF, data=b"\x07", is_extended_id=True))
            text = read_until(s, b"1ABCDEF").decode()
        s.close()
    frames = [part.strip() for part in text.split(">") if part.strip()]
    assert frames[0].startswith("< frame 100 ") and frames[0].endswith(" 01020304AA550FF0")
    assert frames[1].startswith("< frame 01ABCDEF ") and frames[1].endswith(" 07")
    float(frames[0].split()[3])  # the timestamp is SECONDS.USECONDS


def test_frames_reach_every_other_node_of_the_channel_only():
    with VirtualCanBus(port=0) as vbus, client(vbus.port) as a, client(vbus.port) as b, \
            client(vbus.port) as c, client(vbus.port, channel="vcan1") as other:
        a.send(can.Message(arbitration_id=0x123, data=b"\x01\x02", is_extended_id=False))
        for node in (b, c):
            got = recv_n(node, 1)
            assert [(m.arbitration_id, bytes(m.data)) for _, m in got] == [(0x123, b"\x01\x02")]
        assert a.recv(timeout=0.2) is None  # no echo of its own frame
        assert other.recv(timeout=0.2) is None  # another channel is another wire
        stats = vbus.stats()
    assert stats["channels"]["vcan0"]["frames"] == 1 and stats["channels"]["vcan1"]["frames"] == 0
    assert stats["channels"]["vcan0"]["bits"] == frame_bits(0x123, b"\x01\x02").total


def test_frames_held_for_a_joining_node_keep_their_order_when_the_bus_loop_wakes_late():
    """A frame that ends during a node's join grace is held for it; the next one may be
    delivered by a loop pass that wakes after the grace (a stall on a loaded machine). It
    must not overtake the held one: a DroneCAN transfer whose first frame came second was
    lost that way (the plant heard an ArrayCommand's end before its start). The loop's
    passes are driven here with chosen times, so the late wake-up is certain."""
    from transport.vbus import _Client, _Frame, _NodeStats, _Wire

    vbus = VirtualCanBus(port=0, join_grace_s=0.05)
    t0 = time.monotonic()
    wire = vbus._wires["vcan0"] = _Wire("vcan0", vbus.bitrate, t0, t0)
    a_sock, _a_peer = socket.socketpair()
    b_sock, b_peer = socket.socketpair()
    sender = _Client(sock=a_sock, name="a", state="raw", wire=wire, node=_NodeStats())
    joiner = _Client(sock=b_sock, name="b", state="raw", wire=wire, node=_NodeStats(), deliver_after=t0 + 0.05)
    wire.nodes += [sender, joiner]
    vbus._clients.update({a_sock: sender, b_sock: joiner})
    try:
        for data, t_submit, wakes_at in ((b"\x01", t0 + 0.01, t0 + 0.02), (b"\x02", t0 + 0.04, t0 + 0.07)):
            sender.txq.append(_Frame(0x123, False, data, t_submit, sender))
            vbus._advance(t_submit)  # read: the frame goes on the wire
            vbus._advance(wakes_at)  # the pass after its last bit (the second one after the grace)
        b_peer.settimeout(2.0)
        got = b""
        while got.count(b"< frame ") < 2:
            got += b_peer.recv(4096)
        assert [line.split()[4] for line in got.decode().split(">") if "frame" in line] == ["01", "02"]
    finally:
        for sock in (a_sock, _a_peer, b_sock, b_peer):
            sock.close()


def test_back_to_back_frames_take_at_least_their_wire_time():
    bitrate = 100_000
    n = 25
    frames = [can.Message(arbitration_id=0x200 + i, data=bytes([i, 0, 0xFF, i, 0, 0, 0, i]), is_extended_id=False)
              for i in range(n)]
    wire_ns = [frame_bits(m.arbitration_id, bytes(m.data)).total * 1e9 / bitrate for m in frames]
    with VirtualCanBus(port=0, bitrate=bitrate) as vbus, client(vbus.port) as tx, client(vbus.port) as rx:
        t0 = time.monotonic_ns()
        for m in frames:
            tx.send(m)
        got = recv_n(rx, n)
        stats = vbus.stats()["channels"]["vcan0"]
    assert [m.arbitration_id for _, m in got] == [m.arbitration_id for m in frames]
    arrivals = [t for t, _ in got]
    assert arrivals[-1] - t0 >= sum(wire_ns)  # N frames take at least N frame times
    stamps = [m.timestamp for _, m in got]  # the bus stamps each frame at its end of frame
    for k in range(1, n):
        assert stamps[k] - stamps[k - 1] >= wire_ns[k] / 1e9 - 2e-6
    assert stats["bits"] == sum(frame_bits(m.arbitration_id, bytes(m.data)).total for m in frames)
    assert stats["busy_s"] == pytest.approx(sum(wire_ns) / 1e9)


BLOCKER = can.Message(arbitration_id=0x400, data=bytes(8), is_extended_id=False)
SLOW_BITRATE = 500  # the blocker takes 0.25 s on the wire: time enough to queue contenders behind it


def test_lowest_id_wins_arbitration_among_pending_frames():
    with VirtualCanBus(port=0, bitrate=SLOW_BITRATE) as vbus, client(vbus.port) as a, client(vbus.port) as b, \
            client(vbus.port) as c, client(vbus.port) as listener:
        a.send(BLOCKER)
        assert wait_for(lambda: blocker_on_wire(vbus), 5)
        b.send(can.Message(arbitration_id=0x300, data=b"\x00", is_extended_id=False))
        c.send(can.Message(arbitration_id=0x050, data=b"\x00", is_extended_id=False))  # later, but lower ID
        got = recv_n(listener, 3)
        stats = channel(vbus)
    assert [m.arbitration_id for _, m in got] == [0x400, 0x050, 0x300]
    assert stats["arbitrations_contested"] == 1 and stats["arbitration_losses"] == 1


def test_a_node_sends_its_own_frames_in_order():
    """Per-node FIFO (as SocketCAN's queue): a node's high ID sent first is not overtaken by its own low ID."""
    with VirtualCanBus(port=0, bitrate=2_000) as vbus, client(vbus.port) as a, client(vbus.port) as listener:
        for fid in (0x500, 0x010, 0x300):
            a.send(can.Message(arbitration_id=fid, data=b"", is_extended_id=False))
        got = recv_n(listener, 3)
    assert [m.arbitration_id for _, m in got] == [0x500, 0x010, 0x300]


@pytest.mark.parametrize("garbage, why", [
    (b"hello there\n", "bytes outside < >"),
    (b"< open vcan0 >< sing a song >", "unsupported command"),
    (b"< open vcan0 >< send 12345 1 00 >", "3 hex digits"),
    (b"< open vcan0 >< send 100 3 01 02 >", "DLC 3 but 2"),
    (b"< open vcan0 >\xff\xfe", "non-ASCII"),
    (b"< send 100 1 00 >", "expected '< open CHANNEL >' first"),
])
def test_garbage_client_is_dropped_and_the_bus_keeps_serving(garbage, why, caplog):
    with caplog.at_level(logging.INFO, logger="transport.vbus"):
        with VirtualCanBus(port=0) as vbus, client(vbus.port) as a, client(vbus.port) as b:
            bad = raw_socket(vbus.port)
            assert bad.recv(64) == b"< hi >"
            bad.sendall(garbage)
            bad.settimeout(5)
            tail = b""
            while True:  # the server closes the connection
                chunk = bad.recv(4096)
                if not chunk:
                    break
                tail += chunk
            bad.close()  # the bus closed it first: the drop is counted
            a.send(can.Message(arbitration_id=0x42, data=b"ok", is_extended_id=False))
            got = recv_n(b, 1)
            assert [bytes(m.data) for _, m in got] == [b"ok"]
            stats = vbus.stats()
    assert stats["clients_dropped"] == 1
    assert any("dropping client" in r.getMessage() and why in r.getMessage() for r in caplog.records)


def test_client_disconnecting_mid_frame_is_dropped_with_a_log_line(caplog):
    with caplog.at_level(logging.INFO, logger="transport.vbus"):
        with VirtualCanBus(port=0) as vbus, client(vbus.port) as a, client(vbus.port) as b:
            bad = raw_socket(vbus.port)
            bad.recv(64)
            bad.sendall(b"< open vcan0 >")
            bad.recv(64)
            bad.sendall(b"< send 100 8 01 02")
            bad.close()  # the bus reads the partial element before the end of the stream
            assert wait_for(lambda: vbus.stats()["clients_dropped"] == 1, 5)
            a.send(can.Message(arbitration_id=0x42, data=b"ok", is_extended_id=False))
            assert len(recv_n(b, 1)) == 1
    assert any("mid-frame" in r.getMessage() for r in caplog.records)


def test_python_can_logger_attaches_and_sees_the_traffic(tmp_path):
    log_file = tmp_path / "bus.log"
    # No join grace: can.logger says when it has read its rawmode < ok >, and the frames go
    # out only after that, so they reach its socket as soon as they leave the wire.
    with VirtualCanBus(port=0, join_grace_s=0.0) as vbus:
        logger = subprocess.Popen(
            [sys.executable, "-u", "-m", "can.logger", "-i", "socketcand", "-c", "vcan0", "--bus-kwargs",
             "host=127.0.0.1", f"port={vbus.port}", "tcp_tune=True", "-f", str(log_file)],
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, preexec_fn=sigint_as_from_a_terminal)
        try:
            assert wait_for_line(logger.stdout, "Connected to", 30), "can.logger did not connect"
            assert vbus.stats()["clients"] == 1
            with client(vbus.port) as tx:
                for i in range(3):
                    tx.send(can.Message(arbitration_id=0x321, data=bytes([0xDE, 0xAD, i]), is_extended_id=False))
                assert wait_for(lambda: vbus.stats()["frames"] == 3, 5)
            # it has read all the bus sent it and waits in select again: the frames are with its writer
            assert wait_for(lambda: unread_bytes(logger.pid) == 0 and is_blocked(logger.pid), 10)
        finally:
            logger.send_signal(signal.SIGINT)
            try:
                logger.wait(15)
            except subprocess.TimeoutExpired:
                logger.kill()
                logger.wait(5)
    text = log_file.read_text()
    assert text.count("321#DEAD") == 3, text + logger.stderr.read()


def test_bus_listens_on_loopback_only_and_validates_its_arguments():
    with VirtualCanBus(port=0) as vbus:
        listening = [addr for _, addr in inet_sockets(os.getpid()) if addr.endswith(f":{vbus.port}")]
        assert listening and all(is_loopback(a) for a in listening)
    with pytest.raises(ValueError, match="bitrate=0"):
        VirtualCanBus(bitrate=0)
    with pytest.raises(ValueError, match="port=-1"):
        VirtualCanBus(port=-1)
    with pytest.raises(ValueError, match="host='localhost:1'"):
        VirtualCanBus(host="localhost:1")


def test_port_in_use_is_a_clear_error():
    with VirtualCanBus(port=0) as vbus:
        with pytest.raises(OSError, match=f"127.0.0.1:{vbus.port}"):
            VirtualCanBus(port=vbus.port).start()


def test_hil_vbus_cli_serves_until_interrupted():
    proc = subprocess.Popen([sys.executable, "-c", "import sys; from hil.commands.vbus import main, add_arguments; "
                             "import argparse; p = argparse.ArgumentParser(); add_arguments(p); "
                             "sys.exit(main(p.parse_args(sys.argv[1:])))", "--port", "0", "--bitrate", "500000"],
                            stdout=subprocess.PIPE, text=True, preexec_fn=sigint_as_from_a_terminal)
    try:
        first = proc.stdout.readline()
        assert "listening on 127.0.0.1:" in first and "500000 bit/s" in first
        port = int(first.split("127.0.0.1:")[1].split()[0])
        with client(port) as a, client(port) as b:
            a.send(can.Message(arbitration_id=0x7, data=b"\x01", is_extended_id=False))
            assert len(recv_n(b, 1)) == 1
        proc.send_signal(signal.SIGINT)
        out, _ = proc.communicate(timeout=10)
        assert proc.returncode == 0 and "frames 1" in out
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(5)


def test_a_client_that_leaves_with_frames_unread_is_a_disconnect_not_a_drop(caplog):
    """What every run's processes do when they stop: close with frames still queued, which
    resets the connection. The bus logs it at INFO and does not count it as a dropped client."""
    with caplog.at_level(logging.INFO, logger="transport.vbus"):
        with VirtualCanBus(port=0) as vbus, client(vbus.port) as a:
            leaver = raw_socket(vbus.port)
            read_until(leaver, b"< hi >")
            leaver.sendall(b"< open vcan0 >")
            read_until(leaver, b"< ok >")
            leaver.sendall(b"< rawmode >")
            read_until(leaver, b"< ok >")
            for k in range(50):
                a.send(can.Message(arbitration_id=0x100 + k, data=b"12345678", is_extended_id=False))
            assert wait_for(lambda: frames_unread(leaver) == 50, 10)  # in its receive buffer, unread
            leaver.setsockopt(socket.SOL_SOCKET, socket.SO_LINGER, struct.pack("ii", 1, 0))  # close = reset
            leaver.close()
            assert wait_for(lambda: vbus.stats()["clients"] == 1, 5)
            stats = vbus.stats()
    assert stats["clients_dropped"] == 0
    assert any("connection reset" in r.getMessage() and r.levelno == logging.INFO for r in caplog.records)
    assert not any(r.levelno >= logging.WARNING for r in caplog.records)


# -- captures and per-node statistics ------------------------------------------------------

DBC = cantools.database.load_file(str(Path(transport.__file__).parent / "hil.dbc"))
FOREIGN_ID = 0x010  # not in the DBC: a foreign node's frame


def local_name(bus: can.BusABC) -> str:
    """The name the vbus gives a python-can socketcand client: its socket's local address."""
    host, port = bus._SocketCanDaemonBus__socket.getsockname()
    return f"{host}:{port}"


def dbc_frames(n: int) -> list[tuple[int, bytes, dict]]:
    """n frames of the project's DBC, cycling through its messages, each with signal values from its index."""
    out = []
    for i in range(n):
        msg = DBC.messages[i % len(DBC.messages)]
        values = {}
        for sig in msg.signals:
            plain = sig.scale == 1 and sig.offset == 0 and not sig.is_float and sig.length >= 4
            values[sig.name] = (i % 7) if plain else 0
        out.append((msg.frame_id, msg.encode(values), values))
    return out


@pytest.mark.parametrize("suffix", [".asc", ".blf", ".log"])
def test_capture_holds_every_frame_on_the_wire_with_its_bus_timestamp(tmp_path, suffix):
    path = tmp_path / f"bus{suffix}"
    ours = dbc_frames(40)
    n_foreign = 15
    with VirtualCanBus(port=0, capture=path) as vbus, client(vbus.port) as tx, client(vbus.port) as rx:
        foreign = raw_socket(vbus.port)
        read_until(foreign, b"< hi >")
        foreign.sendall(b"< open vcan0 >")
        read_until(foreign, b"< ok >")
        for k, (fid, data, _) in enumerate(ours):
            tx.send(can.Message(arbitration_id=fid, data=data, is_extended_id=False))
            if k < n_foreign:
                foreign.sendall(f"< send 010 2 {k:x} ff >".encode())
        got = recv_n(rx, len(ours) + n_foreign)
        assert wait_for(lambda: vbus.stats()["channels"]["vcan0"]["frames"] == len(ours) + n_foreign, 5)
        foreign.close()
    stats = vbus.stats()
    assert stats["capture"] == {"path": str(path), "frames_written": len(ours) + n_foreign, "errors": 0}
    with can.LogReader(path) as reader:
        captured = list(reader)
    assert len(captured) == len(got) == len(ours) + n_foreign
    # the capture is the wire: same frames in the same order as a receiving node saw them
    assert [(m.arbitration_id, bytes(m.data)) for m in captured] == [(m.arbitration_id, bytes(m.data)) for _, m in got]
    stamps = [m.timestamp for m in captured]
    assert all(b > a for a, b in zip(stamps, stamps[1:]))
    seen = [m.timestamp for _, m in got]  # the bus timestamps the receiving node got
    offset = 0.0 if suffix != ".asc" else seen[0] - stamps[0]  # ASC stamps count from the file's start
    assert [s + offset for s in stamps] == pytest.approx(seen, abs=2e-6)
    decoded = [DBC.decode_message(m.arbitration_id, m.data) for m in captured if m.arbitration_id != FOREIGN_ID]
    assert decoded == [values for _, _, values in ours]
    assert sum(m.arbitration_id == FOREIGN_ID for m in captured) == n_foreign


def test_per_node_statistics_add_up_and_keep_departed_nodes():
    with VirtualCanBus(port=0) as vbus, client(vbus.port) as a, client(vbus.port) as b, client(vbus.port) as listener:
        foreign = raw_socket(vbus.port)
        read_until(foreign, b"< hi >")
        foreign.sendall(b"< open vcan0 >")
        read_until(foreign, b"< ok >")
        foreign_name = "{}:{}".format(*foreign.getsockname())
        for i in range(7):
            a.send(can.Message(arbitration_id=0x100, data=bytes([i] * 8), is_extended_id=False))
        for i in range(3):
            b.send(can.Message(arbitration_id=0x200, data=bytes([i]), is_extended_id=False))
        foreign.sendall(b"< send 010 1 01 >< send 010 1 02 >")
        assert len(recv_n(listener, 12)) == 12
        foreign.close()
        assert wait_for(lambda: vbus.stats()["clients"] == 3, 5)
        ch = vbus.stats()["channels"]["vcan0"]
        names = {"a": local_name(a), "b": local_name(b), "listener": local_name(listener), "foreign": foreign_name}
    nodes = ch["per_node"]
    assert set(nodes) == set(names.values())
    assert {k: nodes[v]["frames_sent"] for k, v in names.items()} == {"a": 7, "b": 3, "listener": 0, "foreign": 2}
    assert sum(n["frames_sent"] for n in nodes.values()) == ch["frames"] == 12
    assert sum(n["bits"] for n in nodes.values()) == ch["bits"]
    assert sum(n["busy_s"] for n in nodes.values()) == pytest.approx(ch["busy_s"])
    assert nodes[names["a"]]["bits"] == sum(frame_bits(0x100, bytes([i] * 8)).total for i in range(7))
    assert nodes[names["foreign"]]["connected"] is False and nodes[names["a"]]["connected"] is True
    assert nodes[names["foreign"]]["left_s"] >= nodes[names["foreign"]]["last_s"] >= nodes[names["foreign"]]["first_s"] > 0
    assert nodes[names["listener"]]["first_s"] is None
    assert ch["nodes"] == 3  # the existing key: nodes on the channel now
    stopped = vbus.stats()["channels"]["vcan0"]["per_node"]
    assert not any(n["connected"] for n in stopped.values())  # stop() disconnects everyone


def test_per_node_arbitration_losses_and_queue_drops():
    with VirtualCanBus(port=0, bitrate=SLOW_BITRATE, max_queue=2) as vbus, client(vbus.port) as a, \
            client(vbus.port) as b, client(vbus.port) as c, client(vbus.port) as listener:
        name_a, name_b, name_c = local_name(a), local_name(b), local_name(c)
        a.send(BLOCKER)
        assert wait_for(lambda: blocker_on_wire(vbus), 5)
        b.send(can.Message(arbitration_id=0x300, data=b"\x00", is_extended_id=False))
        c.send(can.Message(arbitration_id=0x050, data=b"\x00", is_extended_id=False))
        assert [m.arbitration_id for _, m in recv_n(listener, 3)] == [0x400, 0x050, 0x300]
        for i in range(6):  # 0.25 s a frame, a queue of 2: some of these cannot wait
            a.send(can.Message(arbitration_id=0x600, data=bytes([i] * 8), is_extended_id=False))
        assert wait_for(lambda: sum(n["frames_sent"] + n["frames_dropped_tx_overflow"] for n in
                                    vbus.stats()["channels"]["vcan0"]["per_node"].values()) == 9, 10)
        ch = vbus.stats()["channels"]["vcan0"]
    nodes = ch["per_node"]
    na, nb, nc = nodes[name_a], nodes[name_b], nodes[name_c]
    assert (nb["arbitration_losses"], nc["arbitration_losses"], na["arbitration_losses"]) == (1, 0, 0)
    assert sum(n["arbitration_losses"] for n in nodes.values()) == ch["arbitration_losses"] == 1
    assert na["frames_dropped_tx_overflow"] >= 1
    assert na["frames_sent"] + na["frames_dropped_tx_overflow"] == 7
    assert sum(n["frames_dropped_tx_overflow"] for n in nodes.values()) == ch["tx_overflow"]


def test_capture_writing_never_holds_up_the_wire(tmp_path, monkeypatch):
    """The writer is stuck (a slow disk): frames still reach the nodes; on stop() all are written."""
    release = threading.Event()
    written = []

    class StuckWriter:
        def on_message_received(self, msg):
            release.wait(30)
            written.append(msg)

        def stop(self):
            written.append("closed")

    monkeypatch.setattr(can, "Logger", lambda path: StuckWriter())
    with VirtualCanBus(port=0, capture=tmp_path / "bus.log") as vbus, client(vbus.port) as tx, \
            client(vbus.port) as rx:
        for i in range(20):
            tx.send(can.Message(arbitration_id=0x123, data=bytes([i]), is_extended_id=False))
        got = recv_n(rx, 20)
        assert len(got) == 20 and written == []  # delivered while the writer is stuck on the first
        release.set()
    assert len(written) == 21 and written[-1] == "closed"
    assert [m.data[0] for m in written[:-1]] == list(range(20))
    assert [m.timestamp for m in written[:-1]] == pytest.approx([m.timestamp for _, m in got], abs=2e-6)


def test_capture_file_is_checked():
    with pytest.raises(ValueError, match=r"capture='bus\.pcap': expected a file ending in \.asc, \.blf, \.log"):
        VirtualCanBus(capture="bus.pcap")
    bus = VirtualCanBus(port=0, capture="/nonexistent-dir/bus.asc")
    with pytest.raises(OSError, match="/nonexistent-dir/bus.asc"):
        bus.start()


def test_hil_vbus_stops_on_sigterm_with_final_stats_and_a_complete_capture(tmp_path):
    log_file = tmp_path / "bus.log"
    with hil_vbus("--log", str(log_file)) as vbus:
        assert "listening on 127.0.0.1:" in vbus.first and f"capturing to {log_file}" in vbus.first
        with client(vbus.port) as a, client(vbus.port) as b:
            names = local_name(a), local_name(b)
            for i in range(5):
                a.send(can.Message(arbitration_id=0x7, data=bytes([i]), is_extended_id=False))
            assert len(recv_n(b, 5)) == 5
    out = vbus.out
    assert vbus.returncode == 0, vbus.err
    lines = out.splitlines()
    assert "frames 5" in lines[1]
    vcan0 = next(line for line in lines if line.startswith("vcan0: "))
    assert "frames 5 " in vcan0 and f"{names[0]}=5-" in vcan0 and f"{names[1]}=0-" in vcan0
    assert f"capture {log_file}: 5 frames" in out
    with can.LogReader(log_file) as reader:
        assert [m.data[0] for m in reader] == list(range(5))
