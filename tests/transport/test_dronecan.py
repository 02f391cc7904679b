"""The DroneCAN profile: bit for bit what the ``dronecan`` package makes and reads, the
mapping of State / Command onto transfers, keyed tags, rejections by reason, and the
accounting of a capture."""

from __future__ import annotations

import random

import dronecan
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from transport.can_codec import PROFILES, account, open_profile
from transport.dronecan.dsdl import VENDOR_DTID_RANGE, f16_bits, load_dsdl, types
from transport.dronecan.profile import ARRAY_COMMAND, COMMAND_REF, NODE_STATUS, STATE, DroneCanEnd
from transport.dronecan.profile import account as dc_account
from transport.dronecan.wire import crc16, crc16_reference, message_id, transfer_frames
from transport.link import CanConfig
from transport.messages import Command, MessageError, State

load_dsdl()  # dronecan now knows hil.State / hil.CommandRef as a tool would
KEY = bytes(range(16))
BOX = ((-3.0, -3.0, -3.0), (3.0, 3.0, 3.0))
CFG = CanConfig(profile="dronecan", cmd_lo=BOX[0], cmd_hi=BOX[1])


def ends(key=KEY, cfg=CFG):
    return DroneCanEnd("plant", key, cfg), DroneCanEnd("controller", key, cfg)


def dronecan_frames(payload, src, tid, prio):
    t = dronecan.transport.Transfer(transfer_id=tid, source_node_id=src, payload=payload, transfer_priority=prio)
    return [(f.message_id, bytes(f.bytes)) for f in t.to_frames()]


def dronecan_decode(frames):
    """Every transfer of ``frames`` as ``dronecan``'s own transfer assembly reads it."""
    tm, out = dronecan.transport.TransferManager(), []
    for can_id, data in frames:
        got = tm.receive_frame(dronecan.transport.Frame(can_id, data))
        if got:
            t = dronecan.transport.Transfer()
            t.from_frames(got)  # raises TransferError on a bad CRC, toggle, ...
            out.append(t)
    return out


def test_profiles_registry_matches_the_config_vocabulary():
    from hil.config import CAN_PROFILES

    assert tuple(PROFILES) == CAN_PROFILES


def test_crc16_check_value_and_the_c_implementation_agree():
    assert crc16_reference(b"123456789") == crc16(b"123456789") == 0x29B1
    data = bytes(random.Random(0).randrange(256) for _ in range(300))
    assert crc16_reference(data, 0x1234) == crc16(data, 0x1234)


def test_vendor_types_load_in_dronecan_in_the_vendor_range():
    for name in (STATE, COMMAND_REF):
        t = dronecan.TYPENAMES[name]
        assert VENDOR_DTID_RANGE[0] <= t.default_dtid <= VENDOR_DTID_RANGE[1]
        assert dronecan.DATATYPES[(t.default_dtid, t.KIND_MESSAGE)] is t
        assert types()[name].signature == t.get_data_type_signature()


@settings(max_examples=300, deadline=None)
@given(st.floats(allow_nan=True, allow_infinity=True, width=32))  # dronecan itself overflows beyond float32
def test_float16_bits_are_libuavcan_s(v):
    assert f16_bits(v) == dronecan.transport.f16_from_f32(v)


@settings(max_examples=100, deadline=None)
@given(st.lists(st.floats(-1, 1), min_size=1, max_size=15), st.integers(1, 127), st.integers(0, 31), st.integers(0, 31))
def test_array_command_frames_are_dronecan_s_bit_for_bit(values, src, tid, prio):
    lay = types()[ARRAY_COMMAND]
    payload = lay.pack((), [(i, 0, v) for i, v in enumerate(values)])
    ref = dronecan.uavcan.equipment.actuator.ArrayCommand(commands=[
        dronecan.uavcan.equipment.actuator.Command(actuator_id=i, command_type=0, command_value=v) for i, v in enumerate(values)])
    ours = [(message_id(prio, lay.dtid, src), d) for d in transfer_frames(payload, lay.crc_seed, tid)]
    assert ours == dronecan_frames(ref, src, tid, prio)
    (t,) = dronecan_decode(ours)
    assert [c.command_value for c in t.payload.commands] == [v for _, _, v in lay.unpack(payload)[1]]


@settings(max_examples=100, deadline=None)
@given(st.integers(0, 2**32 - 1), st.integers(0, 2**56 - 1), st.integers(0, 2**48 - 1), st.integers(0, 255),
       st.integers(0, 2**32 - 1), st.lists(st.floats(-1e6, 1e6, width=32), max_size=32), st.integers(1, 127))
def test_vendor_state_frames_are_dronecan_s_bit_for_bit(seq, t_mono, t_sim, flags, tag, x, src):
    lay = types()[STATE]
    payload = lay.pack((seq, t_mono, t_sim, flags, tag), [(v,) for v in x])
    ref = dronecan.thirdparty.hil.State(seq=seq, t_mono_ns=t_mono, t_sim_ns=t_sim, flags=flags, tag=tag, x=x)
    ours = [(message_id(12, lay.dtid, src), d) for d in transfer_frames(payload, lay.crc_seed, 7)]
    assert ours == dronecan_frames(ref, src, 7, 12)
    (t,) = dronecan_decode(ours)
    assert (t.payload.seq, t.payload.t_mono_ns, t.payload.t_sim_ns, list(t.payload.x)) == (seq, t_mono, t_sim, x)


@given(st.integers(0, 2**32 - 1), st.integers(0, 3), st.integers(0, 7), st.integers(0, 7), st.integers(0, 2**16 - 1))
def test_node_status_frames_are_dronecan_s_bit_for_bit(uptime, health, mode, sub_mode, vendor):
    lay = types()[NODE_STATUS]
    payload = lay.pack((uptime, (health, mode, sub_mode), vendor))
    ref = dronecan.uavcan.protocol.NodeStatus(uptime_sec=uptime, health=health, mode=mode, sub_mode=sub_mode,
                                              vendor_specific_status_code=vendor)
    assert [(message_id(24, 341, 5), d) for d in transfer_frames(payload, lay.crc_seed, 3)] == dronecan_frames(ref, 5, 3, 24)
    assert lay.unpack(payload)[0] == (uptime, (health, mode, sub_mode), vendor)


def test_command_ref_frames_are_dronecan_s_bit_for_bit():
    lay = types()[COMMAND_REF]
    payload = lay.pack((5, 4, 2**56 - 1, 0xDEADBEEF))
    ref = dronecan.thirdparty.hil.CommandRef(seq=5, state_seq=4, t_mono_ns=2**56 - 1, tag=0xDEADBEEF)
    assert [(message_id(8, lay.dtid, 20), d) for d in transfer_frames(payload, lay.crc_seed, 31)] == \
        dronecan_frames(ref, 20, 31, 8)


def test_a_command_crosses_quantised_to_float16_with_its_sequence_and_reference():
    plant, ctrl = ends()
    cmd = Command(seq=9, t_mono_ns=123_456_789, state_seq=8, u=(1.2345, -2.9, 0.001))
    frames = ctrl.frames(ctrl.prepare(cmd))
    assert all(ext for _, _, ext in frames) and len(frames) == 2 + 3  # ArrayCommand 2 frames, CommandRef 3
    got = [plant.feed(i, d, extended=e) for i, d, e in frames]
    assert got[:-1] == [None] * 4 and plant.rejected == {}
    out = got[-1]
    assert (out.seq, out.state_seq, out.t_mono_ns) == (9, 8, 123_456_789)
    for u, q in zip(cmd.u, out.u):  # the plant applies lo + (v + 1)(hi - lo)/2 of the float16 v
        assert q == 3.0 * dronecan.transport.f32_from_f16(f16_bits(u / 3.0))
        assert abs(q - u) <= 3.0 * 2**-11
    decoded = dronecan_decode([(i, d) for i, d, _ in frames])
    assert [dronecan.get_dronecan_data_type(t.payload).full_name for t in decoded] == [ARRAY_COMMAND, COMMAND_REF]
    assert [t.source_node_id for t in decoded] == [CFG.controller_node_id] * 2


def test_a_state_crosses_as_float32_and_heartbeats_are_heard_not_delivered():
    plant, ctrl = ends()
    st_ = State(seq=3, t_mono_ns=99, t_sim_ns=20_000_000, x=[0.1 * i for i in range(10)], failsafe=True)
    frames = plant.frames(plant.prepare(st_))
    assert len(frames) == 10  # 22 + 40 payload bytes + the transfer CRC, 7 a frame
    out = [ctrl.feed(i, d, extended=e) for i, d, e in frames][-1]
    assert out.seq == 3 and out.failsafe and out.x == pytest.approx(st_.x, rel=1e-7)
    for i, d, e in plant.heartbeat():
        assert ctrl.feed(i, d, extended=e) is None
    assert ctrl.nodestatus_heard == {CFG.plant_node_id: 1}
    (t,) = dronecan_decode([(i, d) for i, d, _ in plant.heartbeat()])
    assert t.payload.health == 1  # WARNING: the last state sent was a failsafe one


def test_transfers_another_key_made_are_foreign_and_corruption_is_caught():
    plant, _ = ends()
    _, stranger = ends(key=b"")  # speaks the profile, holds no key
    cmd = Command(seq=1, t_mono_ns=1, state_seq=0, u=(0.0, 0.0, 0.0))
    for i, d, e in stranger.frames(stranger.prepare(cmd)):
        assert plant.feed(i, d, extended=e) is None
    assert plant.rejected["foreign"] == 1
    _, ctrl = ends()
    frames = ctrl.frames(ctrl.prepare(cmd))
    i, d, e = frames[3]
    frames[3] = (i, bytes((d[0] ^ 0x10,)) + d[1:], e)  # noise in the CommandRef's second frame
    assert [plant.feed(*f[:2], extended=True) for f in frames][-1] is None
    assert plant.rejected["bad_crc"] == 3
    frames = ctrl.frames(ctrl.prepare(Command(seq=2, t_mono_ns=1, state_seq=0, u=(1.0, 0.0, 0.0))))
    # the ArrayCommand never came: the CommandRef's tag is over other values than the pending ones
    assert [plant.feed(*f[:2], extended=True) for f in frames[2:]][-1] is None
    assert plant.rejected["bad_tag"] == 1
    assert [plant.feed(*f[:2], extended=True) for f in frames[2:]][-1] is None  # now nothing is pending at all
    assert plant.rejected["unbound"] == 1
    assert plant.feed(0x123, bytes(8), extended=False) is None and plant.rejected["not_extended"] == 1


def test_a_node_that_joins_mid_transfer_ignores_its_tail_and_takes_the_next():
    plant, ctrl = ends()
    st_ = State(seq=1, t_mono_ns=1, t_sim_ns=0, x=[0.0] * 10)
    first, second = plant.frames(plant.prepare(st_)), plant.frames(plant.prepare(st_.__class__(
        seq=2, t_mono_ns=2, t_sim_ns=0, x=[0.0] * 10)))
    for i, d, e in first[4:]:  # joined while frame 4 of 10 was on the wire
        assert ctrl.feed(i, d, extended=e) is None
    assert ctrl.rejected == {} and ctrl.stats()["frames_before_start"] == 6
    assert [ctrl.feed(i, d, extended=e) for i, d, e in second][-1].seq == 2
    for i, d, e in first[4:]:  # after a start: a transfer without its first frames is refused
        assert ctrl.feed(i, d, extended=e) is None
    assert ctrl.rejected["bad_tail"] == 6


def test_only_the_other_end_s_node_is_listened_to():
    plant, _ = ends()
    other = DroneCanEnd("controller", KEY, CanConfig(profile="dronecan", cmd_lo=BOX[0], cmd_hi=BOX[1],
                                                     controller_node_id=33))
    for i, d, e in other.frames(other.prepare(Command(seq=1, t_mono_ns=1, state_seq=0, u=(0.0,) * 3))):
        assert plant.feed(i, d, extended=e) is None
    assert plant.rejected["foreign_node"] == 2
    twin = DroneCanEnd("plant", KEY, CFG)  # a second node with the plant's ID
    for i, d, e in twin.heartbeat():
        assert plant.feed(i, d, extended=e) is None
    assert plant.rejected["node_id_clash"] == 1 and not plant.nodestatus_heard


def test_what_the_profile_cannot_carry_is_refused():
    _, ctrl = ends()
    with pytest.raises(MessageError, match="outside the input box"):
        ctrl.prepare(Command(seq=1, t_mono_ns=1, state_seq=0, u=(3.5, 0.0, 0.0)))
    with pytest.raises(MessageError, match="3 axes"):
        ctrl.prepare(Command(seq=1, t_mono_ns=1, state_seq=0, u=(0.0, 0.0)))
    with pytest.raises(ValueError, match="command box"):
        open_profile("dronecan", "plant", KEY, CanConfig(profile="dronecan"))
    with pytest.raises(ValueError, match="expected one of dbc, dronecan"):
        open_profile("cyphal", "plant", KEY, CFG)
    with pytest.raises(ValueError, match="node ID"):
        CanConfig(plant_node_id=0)
    with pytest.raises(ValueError, match="different"):
        CanConfig(plant_node_id=7, controller_node_id=7)


def test_capture_accounting_by_key_tells_ours_foreign_replayed_and_corrupt():
    plant, ctrl = ends()
    _, stranger = ends(key=b"other key")
    st_ = State(seq=0, t_mono_ns=1, t_sim_ns=0, x=[0.0] * 10)
    cmd = Command(seq=0, t_mono_ns=2, state_seq=0, u=(0.5, 0.0, -0.5))
    state_frames = plant.frames(plant.prepare(st_))
    cmd_frames = ctrl.frames(ctrl.prepare(cmd))
    foreign = stranger.frames(stranger.prepare(Command(seq=1, t_mono_ns=3, state_seq=0, u=(0.0,) * 3)))
    broken = ctrl.frames(ctrl.prepare(Command(seq=2, t_mono_ns=4, state_seq=0, u=(0.0,) * 3)))[:-1]  # cut off
    orphan = ctrl.frames(ctrl.prepare(Command(seq=3, t_mono_ns=5, state_seq=0, u=(0.0,) * 3)))[2:]  # its ArrayCommand lost
    wire = state_frames + cmd_frames + plant.heartbeat() + state_frames + foreign + orphan + broken
    a = dc_account([(i, e, d) for i, d, e in wire], KEY, (10, 20))
    assert a["frames"] == len(wire) == a["ours"] + a["foreign"] + a["replayed"] + a["corrupt"]
    assert (a["ours"], a["replayed"], a["foreign"]) == (10 + 5 + 1, 10, 5)
    # a CommandRef whose ArrayCommand was lost; a CommandRef cut off, and the ArrayCommand it would have bound
    assert a["corrupt"] == len(orphan) + len(broken)
    assert a["frames_per_transfer"][STATE] == 10 and a["nodestatus"] == {"10": 1}


def test_dbc_capture_accounting_by_key():
    dbc_p, dbc_c = open_profile("dbc", "plant", KEY), open_profile("dbc", "controller", KEY)
    stranger = open_profile("dbc", "controller", b"\x01")
    st_ = State(seq=0, t_mono_ns=1, t_sim_ns=0, x=[0.0] * 10)
    a_state = dbc_p.frames(dbc_p.prepare(st_))
    cmd = dbc_c.frames(dbc_c.prepare(Command(seq=0, t_mono_ns=2, state_seq=0, u=(0.1, 0.2, 0.3))))
    other = stranger.frames(stranger.prepare(Command(seq=0, t_mono_ns=2, state_seq=0, u=(0.1, 0.2, 0.3))))
    resent = dbc_p.frames(dbc_p.prepare(st_))  # the same seq again: a replay, with fresh alive counters
    noisy = [(a_state[0][0], bytes((a_state[0][1][0] ^ 1,)) + a_state[0][1][1:], False)]
    wire = a_state + cmd + other + resent + noisy + [(0x010, bytes(8), False)]
    a = account([(i, e, d) for i, d, e in wire], KEY)
    assert (a["ours"], a["replayed"]) == (len(a_state) + len(cmd), len(resent))
    assert a["corrupt"] == 1 + len(other)  # noise, and frames sealed with another rig's key
    assert a["foreign"] == 1  # not a DBC frame
    assert sum(a.values()) == len(wire)
