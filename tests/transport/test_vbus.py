"""The virtual CAN bus: socketcand handshake, broadcast, wire timing, arbitration, bad clients."""

from __future__ import annotations

import logging
import os
import signal
import socket
import struct
import subprocess
import sys
import time

import can
import pytest

from tests.transport.peers import inet_sockets, is_loopback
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


def wait_for(pred, timeout_s: float = 10.0) -> bool:
    t_end = time.monotonic() + timeout_s
    while time.monotonic() < t_end:
        if pred():
            return True
        time.sleep(0.01)
    return pred()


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
            time.sleep(0.05)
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
        time.sleep(0.1)
        a.send(can.Message(arbitration_id=0x123, data=b"\x01\x02", is_extended_id=False))
        for node in (b, c):
            got = recv_n(node, 1)
            assert [(m.arbitration_id, bytes(m.data)) for _, m in got] == [(0x123, b"\x01\x02")]
        assert a.recv(timeout=0.2) is None  # no echo of its own frame
        assert other.recv(timeout=0.2) is None  # another channel is another wire
        stats = vbus.stats()
    assert stats["channels"]["vcan0"]["frames"] == 1 and stats["channels"]["vcan1"]["frames"] == 0
    assert stats["channels"]["vcan0"]["bits"] == frame_bits(0x123, b"\x01\x02").total


def test_back_to_back_frames_take_at_least_their_wire_time():
    bitrate = 100_000
    n = 25
    frames = [can.Message(arbitration_id=0x200 + i, data=bytes([i, 0, 0xFF, i, 0, 0, 0, i]), is_extended_id=False)
              for i in range(n)]
    wire_ns = [frame_bits(m.arbitration_id, bytes(m.data)).total * 1e9 / bitrate for m in frames]
    with VirtualCanBus(port=0, bitrate=bitrate) as vbus, client(vbus.port) as tx, client(vbus.port) as rx:
        time.sleep(0.1)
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


def test_lowest_id_wins_arbitration_among_pending_frames():
    bitrate = 2_000  # a frame takes ~50 ms: both contenders queue while the blocker is on the wire
    with VirtualCanBus(port=0, bitrate=bitrate) as vbus, client(vbus.port) as a, client(vbus.port) as b, \
            client(vbus.port) as c, client(vbus.port) as listener:
        time.sleep(0.15)
        a.send(can.Message(arbitration_id=0x400, data=b"\x00", is_extended_id=False))
        assert wait_for(lambda: vbus.stats()["channels"]["vcan0"]["frames"] == 1, 5)  # blocker on the wire
        b.send(can.Message(arbitration_id=0x300, data=b"\x00", is_extended_id=False))
        c.send(can.Message(arbitration_id=0x050, data=b"\x00", is_extended_id=False))  # later, but lower ID
        got = recv_n(listener, 3)
        stats = vbus.stats()["channels"]["vcan0"]
    assert [m.arbitration_id for _, m in got] == [0x400, 0x050, 0x300]
    assert stats["arbitrations_contested"] == 1 and stats["arbitration_losses"] == 1


def test_a_node_sends_its_own_frames_in_order():
    """Per-node FIFO (as SocketCAN's queue): a node's high ID sent first is not overtaken by its own low ID."""
    with VirtualCanBus(port=0, bitrate=2_000) as vbus, client(vbus.port) as a, client(vbus.port) as listener:
        time.sleep(0.15)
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
            bad.close()
            time.sleep(0.1)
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
            time.sleep(0.05)
            bad.close()
            assert wait_for(lambda: vbus.stats()["clients_dropped"] == 1, 5)
            time.sleep(0.1)
            a.send(can.Message(arbitration_id=0x42, data=b"ok", is_extended_id=False))
            assert len(recv_n(b, 1)) == 1
    assert any("mid-frame" in r.getMessage() for r in caplog.records)


def test_python_can_logger_attaches_and_sees_the_traffic(tmp_path):
    log_file = tmp_path / "bus.log"
    with VirtualCanBus(port=0) as vbus:
        logger = subprocess.Popen(
            [sys.executable, "-m", "can.logger", "-i", "socketcand", "-c", "vcan0", "--bus-kwargs",
             "host=127.0.0.1", f"port={vbus.port}", "tcp_tune=True", "-f", str(log_file)],
            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
        try:
            assert wait_for(lambda: vbus.stats()["clients"] == 1, 30), "can.logger did not connect"
            time.sleep(0.2)  # past the join grace
            with client(vbus.port) as tx:
                for i in range(3):
                    tx.send(can.Message(arbitration_id=0x321, data=bytes([0xDE, 0xAD, i]), is_extended_id=False))
                assert wait_for(lambda: vbus.stats()["frames"] == 3, 5)
                time.sleep(0.3)
        finally:
            logger.send_signal(signal.SIGINT)
            try:
                logger.wait(15)
            except subprocess.TimeoutExpired:
                logger.kill()
                logger.wait(5)
    text = log_file.read_text()
    assert text.count("321#DEAD") == 3, text + logger.stderr.read().decode()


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
    proc = subprocess.Popen([sys.executable, "-c", "import sys; from hil.vbus import main, add_arguments; "
                             "import argparse; p = argparse.ArgumentParser(); add_arguments(p); "
                             "sys.exit(main(p.parse_args(sys.argv[1:])))", "--port", "0", "--bitrate", "500000"],
                            stdout=subprocess.PIPE, text=True)
    try:
        first = proc.stdout.readline()
        assert "listening on 127.0.0.1:" in first and "500000 bit/s" in first
        port = int(first.split("127.0.0.1:")[1].split()[0])
        with client(port) as a, client(port) as b:
            time.sleep(0.1)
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
            time.sleep(0.3)  # the frames reach the leaver's receive buffer, unread
            leaver.setsockopt(socket.SOL_SOCKET, socket.SO_LINGER, struct.pack("ii", 1, 0))  # close = reset
            leaver.close()
            assert wait_for(lambda: vbus.stats()["clients"] == 1, 5)
            stats = vbus.stats()
    assert stats["clients_dropped"] == 0
    assert any("connection reset" in r.getMessage() and r.levelno == logging.INFO for r in caplog.records)
    assert not any(r.levelno >= logging.WARNING for r in caplog.records)
