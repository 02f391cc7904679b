"""The DBC frame codec: agrees with cantools, quantises as documented, rejects bad frames by reason."""

from __future__ import annotations

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from transport.can_codec import DBC_PATH, CanCodec, Reassembler, crc8_j1850, default_codec
from transport.messages import Command, MessageError, State

codec = default_codec()
STEP = 1e-4
values = st.floats(min_value=-838.86, max_value=838.86, allow_nan=False)
states = st.builds(State, seq=st.integers(0, 2**32 - 1), t_mono_ns=st.integers(0, 2**56 - 1),
                   t_sim_ns=st.integers(0, 2**48 - 1), x=st.lists(values, max_size=16).map(tuple), failsafe=st.booleans())
commands = st.builds(Command, seq=st.integers(0, 2**32 - 1), t_mono_ns=st.integers(0, 2**56 - 1),
                     state_seq=st.integers(0, 2**32 - 1), u=st.lists(values, max_size=6).map(tuple))


def vec(msg):
    return msg.x if isinstance(msg, State) else msg.u


def test_crc8_check_value():
    assert crc8_j1850(b"123456789") == 0x4B


def test_layout_covers_the_rigs():
    assert codec.state.max_values >= 16 and codec.command.max_values >= 5
    assert max(codec.command.ids) < min(codec.state.ids)  # commands win arbitration
    assert len(codec.encode(State(seq=0, t_mono_ns=0, t_sim_ns=0, x=(0.0,) * 10), {})) == 8  # cargo: 3 + 5


@settings(max_examples=150, deadline=None)
@given(st.one_of(states, commands))
def test_round_trip_exact_integers_and_quantised_values(msg):
    frames = codec.encode(msg, {})
    reasm = Reassembler(codec, type(msg))
    out = [reasm.feed(fid, data) for fid, data in frames]
    assert all(o is None for o in out[:-1])
    got = out[-1]
    assert (got.seq, got.t_mono_ns) == (msg.seq, msg.t_mono_ns)
    assert (got.t_sim_ns, got.failsafe) == (msg.t_sim_ns, msg.failsafe) if isinstance(msg, State) else got.state_seq == msg.state_seq
    assert len(vec(got)) == len(vec(msg))
    for a, b in zip(vec(got), vec(msg)):
        assert abs(a - b) <= STEP / 2 + 1e-9


@settings(max_examples=100, deadline=None)
@given(st.one_of(states, commands))
def test_frames_decode_identically_with_cantools(msg):
    """The DBC is the contract: cantools reading our frames sees the same fields."""
    for fid, data in codec.encode(msg, {}):
        fields = codec.db.decode_message(fid, data)
        name = codec.names[fid]
        if name.endswith("_HDR"):
            assert fields["SEQ"] == msg.seq
            assert fields["T_MONO_NS_HI"] == msg.t_mono_ns >> 48 << 48
        elif name.endswith("_TMONO"):
            assert fields["T_MONO_NS_LO"] == msg.t_mono_ns & (2**48 - 1)
        elif name == "STATE_TSIM":
            assert fields["T_SIM_NS"] == msg.t_sim_ns
        elif name == "CMD_REF":
            assert fields["STATE_SEQ"] == msg.state_seq
        else:
            for sig, v in fields.items():
                if sig[0] in "XU" and sig[1:].isdigit() and int(sig[1:]) < len(vec(msg)):
                    assert v == pytest.approx(vec(msg)[int(sig[1:])], abs=STEP / 2 + 1e-9)
        assert fields["SEQ_FRAG"] == msg.seq & 0xF
        # and cantools re-encoding the decoded fields gives back our bytes
        assert codec.db.encode_message(fid, fields) == data


def test_cantools_encoded_frames_are_accepted():
    db = codec.db
    frames = [
        (0x080, db.encode_message("CMD_HDR", {"SEQ": 17, "N_U": 3, "T_MONO_NS_HI": 0, "COUNTER": 0, "SEQ_FRAG": 1, "CRC": 0})),
        (0x081, db.encode_message("CMD_TMONO", {"T_MONO_NS_LO": 123456789, "COUNTER": 0, "SEQ_FRAG": 1, "CRC": 0})),
        (0x082, db.encode_message("CMD_REF", {"STATE_SEQ": 16, "COUNTER": 0, "SEQ_FRAG": 1, "CRC": 0})),
        (0x083, db.encode_message("CMD_U0_1", {"U0": 1.5, "U1": -2.25, "COUNTER": 0, "SEQ_FRAG": 1, "CRC": 0})),
        (0x084, db.encode_message("CMD_U2_3", {"U2": 0.0001, "U3": 0, "COUNTER": 0, "SEQ_FRAG": 1, "CRC": 0})),
    ]
    from transport.can_codec import frame_crc

    reasm = Reassembler(codec, Command)
    out = None
    for fid, data in frames:
        out = reasm.feed(fid, data[:7] + bytes([frame_crc(fid, data[:7])]))
    assert out == Command(seq=17, t_mono_ns=123456789, state_seq=16, u=(1.5, -2.25, 0.0001))


@settings(max_examples=100, deadline=None)
@given(commands, st.data())
def test_any_single_bit_flip_in_any_frame_is_caught(msg, data):
    frames = codec.encode(msg, {})
    k = data.draw(st.integers(0, len(frames) - 1))
    bit = data.draw(st.integers(0, 63))
    fid, raw = frames[k]
    flipped = bytearray(raw)
    flipped[bit // 8] ^= 1 << (bit % 8)
    frames[k] = (fid, bytes(flipped))
    reasm = Reassembler(codec, Command)
    assert all(reasm.feed(f, d) is None for f, d in frames)
    assert reasm.rejected == {"bad_crc": 1}


def test_malformed_frames_are_rejected_by_reason():
    counters = {}
    reasm = Reassembler(codec, Command)
    cmd = Command(seq=33, t_mono_ns=99, state_seq=32, u=(1.0, 2.0, 3.0))
    frames = codec.encode(cmd, counters)
    assert reasm.feed(0x7FF, bytes(8)) is None
    assert reasm.feed(0x080, bytes(8), extended=True) is None
    assert reasm.feed(frames[0][0], frames[0][1][:6]) is None
    assert reasm.feed(0x100, bytes(8)) is None
    assert reasm.feed(0x080, bytes(8), remote=True) is None
    assert reasm.feed(0x080, bytes(8), error=True) is None
    for fid, data in frames:
        out = reasm.feed(fid, data)
    assert out == Command(seq=33, t_mono_ns=99, state_seq=32, u=(1.0, 2.0, 3.0))
    assert reasm.feed(*frames[2]) is None  # replayed: its alive counter repeats
    assert dict(reasm.rejected) == {"unknown_id": 2, "bad_dlc": 1, "wrong_direction": 1, "remote_frame": 1,
                                    "error_frame": 1, "bad_counter": 1}
    assert "repeats alive counter" in str(reasm.last_error)


def test_lost_frames_make_the_message_incomplete_and_counters_jump():
    counters = {}
    reasm = Reassembler(codec, State)
    msgs = [State(seq=k, t_mono_ns=k, t_sim_ns=k, x=(0.5,) * 4) for k in range(8)]
    delivered = []
    for k, msg in enumerate(msgs):
        for i, (fid, data) in enumerate(codec.encode(msg, counters)):
            if k == 2 and i == 3:
                continue  # one value frame of message 2 lost on the way
            if k == 4:
                continue  # message 4 lost entirely
            out = reasm.feed(fid, data)
            if out is not None:
                delivered.append(out.seq)
    assert delivered == [0, 1, 3, 5, 6, 7]
    assert reasm.rejected["incomplete"] == 1  # given up once newer messages filled the slots
    assert reasm.counter_jumps == 5 + 1  # every ID jumps after message 4; the lost frame's ID after 2


def test_interleaved_messages_reassemble():
    counters = {}
    a = codec.encode(Command(seq=1, t_mono_ns=1, state_seq=0, u=(1.0, 2.0)), counters)
    b = codec.encode(Command(seq=2, t_mono_ns=2, state_seq=1, u=(3.0, 4.0)), counters)
    reasm = Reassembler(codec, Command)
    out = [reasm.feed(*f) for pair in zip(b, a) for f in pair]
    assert [o.seq for o in out if o is not None] == [2, 1]
    assert not reasm.rejected


def test_values_outside_the_signal_range_are_refused_not_saturated():
    with pytest.raises(MessageError, match=r"x\[1\]=-900.0: outside the CAN signal range \[-838.8608, 838.8607\] of X1"):
        codec.payloads(State(seq=0, t_mono_ns=0, t_sim_ns=0, x=(0.0, -900.0)))
    with pytest.raises(MessageError, match="u has 7 values"):
        codec.payloads(Command(seq=0, t_mono_ns=0, state_seq=0, u=(0.0,) * 7))
    with pytest.raises(MessageError, match="t_sim_ns"):
        codec.payloads(State(seq=0, t_mono_ns=0, t_sim_ns=2**48, x=()))
    with pytest.raises(MessageError, match="t_mono_ns"):
        codec.payloads(State(seq=0, t_mono_ns=2**56, t_sim_ns=0, x=()))


def test_empty_command_is_three_frames():
    frames = codec.encode(Command(seq=9, t_mono_ns=5, state_seq=8, u=()), {})
    assert len(frames) == 3
    reasm = Reassembler(codec, Command)
    assert [reasm.feed(*f) for f in frames][-1] == Command(seq=9, t_mono_ns=5, state_seq=8, u=())


def test_a_dbc_without_the_expected_signals_is_refused(tmp_path):
    text = DBC_PATH.read_text().replace("SG_ SEQ_FRAG : 52|4@1+ (1,0) [0|15] \"\" CONTROLLER", "", 1)
    bad = tmp_path / "bad.dbc"
    bad.write_text(text)
    with pytest.raises(ValueError, match="SEQ_FRAG"):
        CanCodec(bad)
    with pytest.raises(ValueError, match="cannot be read"):
        CanCodec(tmp_path / "missing.dbc")
