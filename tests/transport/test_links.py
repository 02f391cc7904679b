"""Links end to end: two processes exchanging State and Command over Zenoh, CAN, both and shm;
faults visible at the receiver; malformed input rejected and counted; loopback only."""

from __future__ import annotations

import dataclasses
import json
import os
import time
import uuid

import can
import pytest

from tests.transport.peers import Peer, controller_echo, controller_sink, free_port, inet_sockets, is_loopback
from transport.can_codec import default_codec
from transport.faults import FaultConfig, parse_faults
from transport.links import CanConfig, LinkConfig, ZenohConfig, open_link
from transport.messages import Command, MessageError, State
from transport.vbus import VirtualCanBus
from transport.zenoh_codec import encode

CAN_STEP = 1e-4  # DBC resolution of vector values


@pytest.fixture
def vbus():
    with VirtualCanBus(host="127.0.0.1", port=0, bitrate=1_000_000) as bus:
        yield bus


def make_cfg(kind: str, vbus=None, faults: FaultConfig | None = None) -> LinkConfig:
    return LinkConfig(
        kind=kind,
        rig=f"t{uuid.uuid4().hex[:10]}",
        zenoh=ZenohConfig(port=free_port()),
        can=CanConfig(interface="socketcand", channel="vcan0", host="127.0.0.1", port=vbus.port if vbus else 29536),
        faults=faults or FaultConfig(),
    )


def state(seq: int, n: int = 10) -> State:
    return State(seq=seq, t_mono_ns=time.monotonic_ns(), t_sim_ns=seq * 20_000_000,
                 x=tuple(round(0.001 * seq + 0.37 * i - 1.0, 4) for i in range(n)), failsafe=seq % 7 == 0)


def handshake(plant, t_max_s: float = 30.0) -> int:
    """Send states until the controller answers one; returns the next seq to use."""
    seq = 0
    t_end = time.monotonic() + t_max_s
    while time.monotonic() < t_end:
        plant.send(state(seq))
        seq += 1
        if plant.recv(timeout_s=0.1) is not None:
            while plant.recv(timeout_s=0.2) is not None:  # answers to the earlier resends
                pass
            return seq
    raise AssertionError("the controller process never answered")


@pytest.mark.parametrize("kind", ["zenoh", "can", "both", "shm"])
def test_round_trip_between_two_processes(kind, vbus):
    cfg = make_cfg(kind, vbus)
    with open_link(cfg, role="plant") as plant, Peer(controller_echo, cfg) as peer:
        seq = handshake(plant)
        sent = {}
        for k in range(seq, seq + 40):
            msg = state(k)
            sent[k] = msg
            plant.send(msg)
            reply = plant.recv(timeout_s=5.0)
            while reply is not None and reply.state_seq < k:
                reply = plant.recv(timeout_s=5.0)
            assert reply is not None, f"no answer to state {k}"
            assert isinstance(reply, Command) and reply.state_seq == k
            tol = 0.0 if kind in ("zenoh", "shm") else CAN_STEP / 2 + 1e-12
            assert reply.u == pytest.approx(msg.x[:3], abs=tol)
        result = peer.finish()
        plant_stats = plant.stats()
    ctrl = result["stats"]
    assert ctrl["received"] >= 40 and ctrl["rejected_total"] == 0 and ctrl["duplicates"] == 0
    assert plant_stats["rejected_total"] == 0 and plant_stats["duplicates"] == 0
    assert plant_stats["kind"] == kind
    if kind == "both":
        assert (plant_stats["send_over"], plant_stats["recv_over"]) == ("zenoh", "can")
        assert (ctrl["send_over"], ctrl["recv_over"]) == ("can", "zenoh")


def stream_with_faults(kind: str, vbus, faults: FaultConfig, n: int = 300):
    """Plant streams states; the controller answers each over a faulty link. Returns
    (plant stats, controller stats, what the plant sent by seq, commands received)."""
    cfg = make_cfg(kind, vbus)
    peer_cfg = LinkConfig(kind=cfg.kind, rig=cfg.rig, zenoh=cfg.zenoh, can=cfg.can, faults=faults)
    received = []
    with open_link(cfg, role="plant") as plant, Peer(controller_echo, peer_cfg) as peer:
        seq = handshake(plant)
        sent = {}
        for k in range(seq, seq + n):
            sent[k] = state(k)
            plant.send(sent[k])
            time.sleep(0.001)
            while (cmd := plant.recv(timeout_s=0)) is not None:
                received.append(cmd)
        while (cmd := plant.recv(timeout_s=1.0)) is not None:
            received.append(cmd)
        ctrl = peer.finish()["stats"]
        while (cmd := plant.recv(timeout_s=0.5)) is not None:
            received.append(cmd)
        return plant.stats(), ctrl, sent, received


@pytest.mark.parametrize("kind", ["zenoh", "can", "shm"])
def test_drops_duplicates_and_reordering_are_counted_at_the_receiver(kind, vbus):
    faults = parse_faults("drop=0.05,duplicate=0.05,reorder=0.05", seed=7)
    plant, ctrl, sent, received = stream_with_faults(kind, vbus, faults)
    assert ctrl["fault_dropped"] >= 1 and ctrl["fault_duplicated"] >= 1 and ctrl["fault_reordered"] >= 1
    assert plant["duplicates"] == ctrl["fault_duplicated"]
    assert plant["reordered"] == ctrl["fault_reordered"]
    assert plant["received"] == ctrl["sent"] - ctrl["fault_dropped"]
    assert plant["missing"] == plant["gaps"] - plant["reordered"]
    assert 0 < plant["missing"] <= ctrl["fault_dropped"]
    assert plant["rejected_total"] == 0
    seqs = [c.seq for c in received]
    assert len(seqs) == len(set(seqs)), "a duplicate reached the caller"
    assert any(b < a for a, b in zip(seqs, seqs[1:])), "no reordered delivery seen"


@pytest.mark.parametrize("kind", ["zenoh", "can", "shm"])
def test_corrupted_messages_are_rejected_never_applied(kind, vbus):
    faults = parse_faults("corrupt=0.2", seed=3)
    plant, ctrl, sent, received = stream_with_faults(kind, vbus, faults, n=200)
    assert ctrl["fault_corrupted"] >= 10
    assert plant["received"] == ctrl["sent"] - ctrl["fault_corrupted"]
    if kind in ("zenoh", "shm"):  # the same codec: its CRC catches the flipped bit
        assert plant["rejected_total"] == ctrl["fault_corrupted"]
    else:  # one flipped bit in one frame per corrupted message; its CRC catches it
        assert plant["rejected"]["bad_crc"] == ctrl["fault_corrupted"]
    tol = 0.0 if kind in ("zenoh", "shm") else CAN_STEP / 2 + 1e-12
    checked = 0
    for cmd in received:  # every command that got through carries exactly what was answered
        if cmd.state_seq in sent:  # (not one of the handshake states)
            assert cmd.u == pytest.approx(sent[cmd.state_seq].x[:3], abs=tol)
            checked += 1
    assert checked >= 100


@pytest.mark.parametrize("kind", ["zenoh", "shm"])
def test_latency_fault_delays_every_message(kind):
    cfg = make_cfg(kind)
    slow = LinkConfig(kind=kind, rig=cfg.rig, zenoh=cfg.zenoh, faults=parse_faults("latency=20ms,jitter=5ms", seed=1))
    with open_link(slow, role="plant") as plant, open_link(cfg, role="controller") as ctrl:
        handshake_deadline = time.monotonic() + 20
        while time.monotonic() < handshake_deadline:  # wait until the sessions see each other
            plant.send(state(0))
            if ctrl.recv(timeout_s=0.2) is not None:
                break
        sends = {}
        for k in range(1, 21):
            sends[k] = time.monotonic_ns()
            plant.send(state(k))
        arrivals = {}
        t_end = time.monotonic() + 10
        while len(arrivals) < 20 and time.monotonic() < t_end:
            msg = ctrl.recv(timeout_s=0.5)
            if msg is not None and msg.seq in sends:
                arrivals[msg.seq] = time.monotonic_ns()
    assert len(arrivals) == 20
    assert all(arrivals[k] - sends[k] >= 15_000_000 for k in arrivals)  # latency - jitter
    assert list(arrivals) == sorted(arrivals), "jitter must not reorder"
    assert plant.stats()["fault_delayed"] >= 20


def test_garbage_zenoh_payloads_are_rejected_and_counted():
    import zenoh

    from transport.zenoh_link import loopback_config

    cfg = make_cfg("zenoh")
    with open_link(cfg, role="plant") as plant:
        session = zenoh.open(zenoh.Config.from_json5(json.dumps(loopback_config(cfg.zenoh.port, listen=False))))
        try:
            pub = session.declare_publisher(f"hil/{cfg.rig}/cmd")
            t_end = time.monotonic() + 20
            while not pub.matching_status.matching and time.monotonic() < t_end:
                time.sleep(0.02)
            good = encode(Command(seq=5, t_mono_ns=1, state_seq=4, u=(1.0, 2.0)))
            flipped = bytearray(good)
            flipped[30] ^= 0x10
            wrong_version = bytes([9]) + good[1:]
            for payload in (b"", b"\x01\x02", b"garbage" * 9, good[:-3], good + b"\x00", bytes(flipped),
                            wrong_version, encode(state(3))):
                pub.put(payload)
            pub.put(good)
            msg = plant.recv(timeout_s=10)
            assert msg == Command(seq=5, t_mono_ns=1, state_seq=4, u=(1.0, 2.0))
            assert plant.recv(timeout_s=0.2) is None
        finally:
            session.close()
        stats = plant.stats()
    assert stats["rejected"] == {"truncated": 3, "bad_version": 2, "bad_length": 1, "bad_crc": 1, "wrong_type": 1}
    assert stats["received"] == 1


def test_malformed_can_frames_are_rejected_and_counted(vbus):
    cfg = make_cfg("can", vbus)
    codec = default_codec()
    with open_link(cfg, role="plant") as plant, can.Bus(interface="socketcand", host="127.0.0.1", port=vbus.port,
                                                         channel="vcan0", tcp_tune=True) as raw:
        time.sleep(0.2)  # both nodes past the join grace
        counters: dict[int, int] = {}
        good = codec.encode(Command(seq=0, t_mono_ns=10, state_seq=0, u=(0.5, -0.25, 3.0)), counters)
        for fid, data in good:
            raw.send(can.Message(arbitration_id=fid, data=data, is_extended_id=False))
        assert plant.recv(timeout_s=5).u == (0.5, -0.25, 3.0)

        bad = [
            can.Message(arbitration_id=0x7FF, data=bytes(8), is_extended_id=False),           # unknown ID
            can.Message(arbitration_id=0x080, data=bytes(8), is_extended_id=True),            # extended
            can.Message(arbitration_id=0x080, data=good[0][1][:5], is_extended_id=False),     # wrong DLC
            can.Message(arbitration_id=good[0][0], data=good[0][1], is_extended_id=False),    # replay: same counter
            can.Message(arbitration_id=0x100, data=bytes(8), is_extended_id=False),           # a State frame
        ]
        nxt = codec.encode(Command(seq=1, t_mono_ns=20, state_seq=1, u=(1.0, 1.0, 1.0)), counters)
        corrupted = bytearray(nxt[1][1])
        corrupted[2] ^= 0x04
        bad.append(can.Message(arbitration_id=nxt[1][0], data=bytes(corrupted), is_extended_id=False))
        for msg in bad:
            raw.send(msg)
        final = codec.encode(Command(seq=2, t_mono_ns=30, state_seq=2, u=(2.0, 2.0, 2.0)), counters)
        for fid, data in final:
            raw.send(can.Message(arbitration_id=fid, data=data, is_extended_id=False))
        msg = plant.recv(timeout_s=5)
        assert msg is not None and msg.seq == 2 and msg.u == (2.0, 2.0, 2.0)
        stats = plant.stats()
    assert stats["rejected"] == {"unknown_id": 2, "bad_dlc": 1, "bad_counter": 1, "wrong_direction": 1, "bad_crc": 1}
    assert stats["received"] == 2 and stats["gaps"] == 1  # seq 1 never completed


def test_nothing_binds_to_a_non_loopback_address(vbus):
    cfg = make_cfg("both", vbus)
    with open_link(cfg, role="plant") as plant, Peer(controller_sink, cfg) as peer:
        for k in range(5):
            plant.send(state(k))
        ours = inet_sockets(os.getpid())
        theirs = peer.finish()["sockets"]
    assert ours and theirs
    bad = [s for s in ours + theirs if not is_loopback(s[1])]
    assert not bad, f"sockets bound off loopback: {bad}"
    listening_ports = {int(addr.rsplit(':', 1)[1]) for _, addr in ours}
    assert cfg.zenoh.port in listening_ports and vbus.port in listening_ports


def test_zenoh_config_file_overrides_the_endpoints(tmp_path):
    from transport.zenoh_link import loopback_config

    port = free_port()  # different from cfg.zenoh.port: only the files know it
    files = {}
    for role, listen in (("plant", True), ("controller", False)):
        files[role] = tmp_path / f"{role}.json5"
        files[role].write_text("// user config\n" + json.dumps(loopback_config(port, listen), indent=2))
    base = make_cfg("zenoh")
    links = {role: open_link(LinkConfig(kind="zenoh", rig=base.rig, zenoh=ZenohConfig(port=base.zenoh.port, config_file=f)),
                             role=role) for role, f in files.items()}
    try:
        t_end = time.monotonic() + 20
        got, seq = None, 0
        while got is None and time.monotonic() < t_end:
            links["plant"].send(state(seq))
            seq += 1
            got = links["controller"].recv(timeout_s=0.2)
        assert got is not None
        assert port in {int(a.rsplit(":", 1)[1]) for _, a in inet_sockets(os.getpid())}
    finally:
        for link in links.values():
            link.close()


def test_bad_config_file_is_refused_naming_it(tmp_path):
    missing = tmp_path / "nope.json5"
    with pytest.raises(ValueError, match="nope.json5"):
        open_link(LinkConfig(kind="zenoh", zenoh=ZenohConfig(config_file=missing)), role="plant")
    bad = tmp_path / "bad.json5"
    bad.write_text('{"mode": "peer", "not_a_zenoh_key": 1}')
    with pytest.raises(ValueError, match="bad.json5"):
        open_link(LinkConfig(kind="zenoh", zenoh=ZenohConfig(config_file=bad)), role="plant")


@pytest.mark.parametrize("kind", ["zenoh", "shm"])
def test_recv_times_out_and_send_checks_the_message_type(kind):
    cfg = make_cfg(kind)
    with open_link(cfg, role="controller") as ctrl:
        t0 = time.monotonic()
        assert ctrl.recv(timeout_s=0.05) is None
        assert time.monotonic() - t0 >= 0.05
        assert ctrl.recv(timeout_s=0) is None
        with pytest.raises(MessageError, match="controller sends Command"):
            ctrl.send(state(0))
    with pytest.raises(RuntimeError, match="closed"):
        ctrl.send(Command(seq=0, t_mono_ns=0, state_seq=0, u=()))


@pytest.mark.parametrize("kind", ["zenoh", "shm"])
def test_interrupt_ends_a_waiting_recv_from_another_thread_and_only_that_one(kind):
    import threading

    cfg = make_cfg(kind)
    with open_link(cfg, role="plant") as plant, open_link(cfg, role="controller") as ctrl:
        got, t_back = [], []

        def wait():
            got.append(ctrl.recv(timeout_s=60.0))  # no message comes: only the interrupt can end this soon
            t_back.append(time.monotonic())

        waiter = threading.Thread(target=wait)
        waiter.start()
        time.sleep(0.2)  # let it block (the interrupt is ordered after the wait began)
        t0 = time.monotonic()
        ctrl.interrupt()
        waiter.join(30.0)
        assert not waiter.is_alive() and got == [None]
        assert t_back[0] - t0 < 30.0  # far short of the 60 s timeout
        # the interrupt was used up: the next wait times out on its own, then messages flow as before
        t1 = time.monotonic()
        assert ctrl.recv(timeout_s=0.1) is None and time.monotonic() - t1 >= 0.1
        msg = None
        for seq in range(100):  # until the subscription has reached the publisher
            plant.send(state(seq))
            msg = ctrl.recv(timeout_s=0.1)
            if msg is not None:
                break
        assert msg is not None and msg.x == state(msg.seq).x


def test_can_link_refuses_values_outside_the_signal_range(vbus):
    cfg = make_cfg("can", vbus)
    with open_link(cfg, role="plant") as plant:
        with pytest.raises(MessageError, match=r"x\[2\]=900.0"):
            plant.send(State(seq=0, t_mono_ns=1, t_sim_ns=0, x=(0.0, 1.0, 900.0)))
        assert plant.stats()["sent"] == 0


def test_can_link_with_an_unknown_interface_fails_clearly():
    cfg = LinkConfig(kind="can", can=CanConfig(interface="no_such_interface"))
    with pytest.raises(ConnectionError, match="no_such_interface"):
        open_link(cfg, role="plant")


def test_can_bus_kwargs_follow_python_can_conventions():
    assert CanConfig(port=1234).bus_kwargs() == {"host": "127.0.0.1", "port": 1234, "tcp_tune": True}
    assert CanConfig(interface="socketcan", options={"fd": False}).bus_kwargs() == {"fd": False}
    assert CanConfig(options={"tcp_tune": False}).bus_kwargs()["tcp_tune"] is False


@pytest.mark.parametrize("kwargs, match", [
    ({"kind": "udp"}, "kind='udp'"),
    ({"rig": "a/b"}, "rig='a/b'"),
    ({"zenoh": ZenohConfig(port=7447), "faults": "drop=0.1"}, "faults="),
])
def test_link_config_validation(kwargs, match):
    with pytest.raises(ValueError, match=match):
        LinkConfig(**kwargs)


def test_config_field_validation():
    with pytest.raises(ValueError, match="zenoh.port=0"):
        ZenohConfig(port=0)
    with pytest.raises(ValueError, match="can.port=70000"):
        CanConfig(port=70000)
    with pytest.raises(ValueError, match="role='robot'"):
        open_link(LinkConfig(), role="robot")


def test_zenoh_refuses_what_the_run_key_did_not_sign():
    import zenoh

    from transport.zenoh_link import session_config

    cfg = dataclasses.replace(make_cfg("zenoh"), key=b"run-key-0123456789")
    with open_link(cfg, role="plant") as plant:
        session = zenoh.open(session_config(cfg.zenoh, listen=False))  # a foreign peer on the plant's port
        try:
            pub = session.declare_publisher(f"hil/{cfg.rig}/cmd")
            time.sleep(0.5)
            for k in range(5):  # well-formed commands, but signed with no key / another run's key
                pub.put(encode(Command(seq=1_000_000 + k, t_mono_ns=1, state_seq=1_000_000, u=(1.0,)), b""))
                pub.put(encode(Command(seq=2_000_000 + k, t_mono_ns=1, state_seq=0, u=(1.0,)), b"other-run"))
            pub.put(encode(Command(seq=0, t_mono_ns=1, state_seq=0, u=(0.5,)), cfg.key))  # this run's
            msg = plant.recv(timeout_s=10)
            assert msg is not None and msg.seq == 0 and msg.u == (0.5,)
            assert plant.recv(timeout_s=0.2) is None
        finally:
            session.close()
        stats = plant.stats()
    assert stats["rejected"] == {"foreign": 10} and stats["received"] == 1
    assert stats["gaps"] == 0 and stats["restarts"] == 0 and stats["jumps"] == 0  # the forged seqs never reached tracking


def test_can_refuses_frames_sealed_without_the_run_key(vbus):
    from transport.can_codec import key_byte

    cfg = dataclasses.replace(make_cfg("can", vbus), key=b"\x42run-key")
    codec = default_codec()
    with open_link(cfg, role="plant") as plant, can.Bus(interface="socketcand", host="127.0.0.1", port=vbus.port,
                                                         channel="vcan0", tcp_tune=True) as raw:
        time.sleep(0.2)  # both nodes past the join grace
        plain: dict[int, int] = {}
        for fid, data in codec.encode(Command(seq=5, t_mono_ns=10, state_seq=9, u=(9.0,)), plain):  # DBC, no key
            raw.send(can.Message(arbitration_id=fid, data=data, is_extended_id=False))
        raw.send(can.Message(arbitration_id=0x010, data=bytes(8), is_extended_id=False))  # a foreign node's own ID
        keyed: dict[int, int] = {}
        for fid, data in codec.encode(Command(seq=0, t_mono_ns=10, state_seq=0, u=(0.5,)), keyed, key_byte(cfg.key)):
            raw.send(can.Message(arbitration_id=fid, data=data, is_extended_id=False))
        msg = plant.recv(timeout_s=5)
        assert msg is not None and msg.seq == 0 and msg.u == (0.5,)
        stats = plant.stats()
    assert stats["rejected"] == {"foreign": 4, "unknown_id": 1} and stats["received"] == 1


def test_send_on_a_dead_bus_is_a_connection_error(vbus):
    cfg = make_cfg("can", vbus)
    link = open_link(cfg, role="plant")
    try:
        link._bus.shutdown()  # the bus goes away under the link (a cable pulled)
        with pytest.raises(ConnectionError, match="can link \\(plant\\): send failed"):
            link.send(state(0))
    finally:
        link.close()


def test_the_loopback_config_stays_on_loopback_and_retries_a_refused_connect_quickly():
    from transport.zenoh_link import loopback_config

    plant, ctrl = loopback_config(7447, listen=True), loopback_config(7447, listen=False)
    assert plant["listen"]["endpoints"] == ["tcp/127.0.0.1:7447"] and plant["connect"]["endpoints"] == []
    assert ctrl["connect"]["endpoints"] == ["tcp/127.0.0.1:7447"] and ctrl["listen"]["endpoints"] == []
    for cfg in (plant, ctrl):
        assert cfg["scouting"]["multicast"]["enabled"] is False and cfg["scouting"]["gossip"]["enabled"] is False
    # the controller usually starts before the plant listens: Zenoh's default first retry
    # after 1 s cost every run ~0.9 s (hil bench loop's lockstep row shows it)
    assert ctrl["connect"]["retry"]["period_init_ms"] <= 50
