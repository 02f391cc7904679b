"""A task's DBC (transport.dbc): cantools reads and round-trips it, its signals carry the task's
names and units, and the frames it lays out are byte for byte hil.dbc's, so the wire does not
change; the codec reads either DBC by frame position and refuses one that breaks the layout."""

from __future__ import annotations

import cantools
import pytest

from transport.can_codec import DbcEnd, CanCodec, Reassembler, codec_for, default_codec
from transport.dbc import DBC_PATH, NAME_MAX, CanSignals, build_database, dbc_names, dbc_text, write_dbc
from transport.link import CanConfig
from transport.messages import Command, MessageError, State

# a made-up robot: odd counts in both directions, a name that is not an identifier, a unit with a quote
ARM = CanSignals(task="arm", state_names=("q1", "q2", "q.3", "dq1", "dq2"), state_units=("rad", "rad", "rad", "rad/s", 'in"'),
                 command_names=("tau1", "tau2", "tau3"), command_units=("N m",) * 3,
                 command_lo=(-2.0, -1.0, -0.5), command_hi=(2.0, 1.0, 0.5))
CARGO_LIKE = CanSignals(task="cargo", state_names=tuple(f"s{i}" for i in range(10)), state_units=("m",) * 10,
                        command_names=("ax", "ay", "az"), command_units=("m/s^2",) * 3)


def _signals(db, frame_name):
    return [s.name for s in db.get_message_by_name(frame_name).signals if s.name not in ("COUNTER", "SEQ_FRAG", "CRC")]


def test_the_dbc_loads_in_cantools_and_round_trips():
    text = dbc_text(ARM)
    db = cantools.database.load_string(text, database_format="dbc")
    again = cantools.database.load_string(db.as_dbc_string(), database_format="dbc")
    assert again.as_dbc_string() == text
    for a, b in zip(db.messages, again.messages, strict=True):
        assert (a.frame_id, a.name, a.comment) == (b.frame_id, b.name, b.comment)
        assert [(s.name, s.start, s.length, s.is_signed, s.scale, s.minimum, s.maximum, s.unit) for s in a.signals] == \
               [(s.name, s.start, s.length, s.is_signed, s.scale, s.minimum, s.maximum, s.unit) for s in b.signals]
    assert "Task arm" in db.buses[0].comment and "q1" in db.buses[0].comment


def test_value_signals_carry_the_tasks_names_units_and_box():
    db = build_database(ARM)
    assert [m.name for m in db.messages] == ["CMD_HDR", "CMD_TMONO", "CMD_REF", "CMD_U0_1", "CMD_U2", "STATE_HDR",
                                             "STATE_TMONO", "STATE_TSIM", "STATE_X0_1", "STATE_X2_3", "STATE_X4"]
    assert _signals(db, "STATE_X0_1") == ["q1", "q2"]
    assert _signals(db, "STATE_X2_3") == ["q_3", "dq1"]  # made an identifier
    assert _signals(db, "STATE_X4") == ["dq2"]
    assert db.get_message_by_name("STATE_X4").get_signal_by_name("dq2").unit == "in'"  # a quote would end the string
    tau3 = db.get_message_by_name("CMD_U2").get_signal_by_name("tau3")
    assert (tau3.minimum, tau3.maximum, tau3.unit, tau3.scale) == (-0.5, 0.5, "N m", 0.0001)
    q1 = db.get_message_by_name("STATE_X0_1").get_signal_by_name("q1")
    assert (q1.minimum, q1.maximum) == (-838.8608, 838.8607)  # a state value: the fixed-point range
    assert "q.3" in db.get_message_by_name("STATE_X2_3").get_signal_by_name("q_3").comment  # the declared name kept


def test_a_command_box_wider_than_the_fixed_point_range_is_clipped_to_it():
    wide = CanSignals(task="t", state_names=(), state_units=(), command_names=("u",), command_units=("",),
                      command_lo=(-1e6,), command_hi=(5.0,))
    u = build_database(wide).get_message_by_name("CMD_U0").get_signal_by_name("u")
    assert (u.minimum, u.maximum) == (-838.8608, 5.0)


@pytest.mark.parametrize("signals", [ARM, CARGO_LIKE], ids=["arm", "cargo-like"])
def test_frames_are_byte_for_byte_those_of_hil_dbc(signals):
    ours, generic = CanCodec(signals), default_codec()
    n_x, n_u = len(signals.state_names), len(signals.command_names)
    for k in range(20):
        state = State(seq=k * 7919, t_mono_ns=123_456_789_012 + k, t_sim_ns=20_000_000 * k,
                      x=tuple((-1) ** i * (0.1234 * i + 0.5 * k) for i in range(n_x)), failsafe=k % 3 == 0)
        cmd = Command(seq=k, t_mono_ns=987_654_321 + k, state_seq=k * 7919, u=tuple(0.25 * i - 0.1 * k for i in range(n_u)))
        for msg, expect in ((state, State), (cmd, Command)):
            a, b = ours.encode(msg, {}, key=0x5C), generic.encode(msg, {}, key=0x5C)
            assert a == b
            read = []
            for codec, frames in ((ours, b), (generic, a)):  # each reads the other's frames
                reasm = Reassembler(codec, expect, key=0x5C)
                read.append([reasm.feed(fid, data) for fid, data in frames])
            assert read[0] == read[1] and all(m is None for m in read[0][:-1])
            decoded = read[0][-1]
            values = decoded.x if expect is State else decoded.u
            assert values == pytest.approx(msg.x if expect is State else msg.u, abs=1e-4)
            assert decoded.seq == msg.seq


def test_cantools_decodes_our_frames_under_the_tasks_names():
    db = build_database(ARM)
    x = (0.5, -0.25, 1.0, 2.5, -3.0)
    frames = CanCodec(ARM).encode(State(seq=3, t_mono_ns=10, t_sim_ns=20, x=x), {})
    fields = {}
    for fid, data in frames:
        fields.update(db.decode_message(fid, data))
    assert {k: fields[k] for k in ("q1", "q2", "q_3", "dq1", "dq2")} == pytest.approx(dict(zip(("q1", "q2", "q_3", "dq1", "dq2"), x)))
    assert fields["N_X"] == 5 and fields["SEQ"] == 3


def test_a_task_dbc_carries_no_more_values_than_the_task_has():
    codec = CanCodec(ARM)
    assert codec.state.max_values == 5 and codec.command.max_values == 3
    with pytest.raises(MessageError, match="carries at most 3"):
        codec.payloads(Command(seq=0, t_mono_ns=0, state_seq=0, u=(0.0,) * 4))
    reasm = Reassembler(codec, State)
    six = default_codec().encode(State(seq=1, t_mono_ns=0, t_sim_ns=0, x=(0.0,) * 6), {})  # hil.dbc carries six
    assert [reasm.feed(fid, data) for fid, data in six] == [None] * 6
    assert reasm.rejected == {"bad_length": 1}  # its header announces 6 values, the task's DBC carries 5


def test_more_values_than_the_layout_carries_are_refused():
    big = CanSignals(task="big", state_names=tuple(f"x{i}" for i in range(17)), state_units=("",) * 17,
                     command_names=(), command_units=())
    with pytest.raises(ValueError, match="17 state values.*at most 16"):
        build_database(big)


def test_names_become_unique_dbc_identifiers_deterministically():
    taken = {"SEQ", "CRC"}
    names = ("p.x", "1st", "", "a", "a", "A", "seq", "BO_", "x" * 40, "x" * 40)
    out = dbc_names(names, set(taken))
    assert out == dbc_names(names, set(taken))
    assert out[:8] == ["p_x", "s_1st", "s_", "a", "a_2", "A_3", "seq_2", "s_BO_"]
    assert out[8] == "x" * NAME_MAX and out[9] == "x" * (NAME_MAX - 2) + "_2"
    assert all(n.replace("_", "a").isalnum() and not n[0].isdigit() and len(n) <= NAME_MAX for n in out)


@pytest.mark.parametrize("kw, named", [
    (dict(state_units=("m",)), "state_units"),
    (dict(command_lo=(1.0, 0.0, 0.0)), "command_lo"),
    (dict(command_hi=(1.0,)), "command_hi"),
    (dict(command_lo=(), command_hi=(1.0, 1.0, 1.0)), "command_lo"),
    (dict(task=""), "task"),
    (dict(state_names="px"), "state_names"),
])
def test_bad_signals_are_refused_naming_the_field(kw, named):
    base = dict(task="t", state_names=("a", "b"), state_units=("m", "m"), command_names=("u", "v", "w"),
                command_units=("", "", ""), command_lo=(0.0, 0.0, 0.0), command_hi=(0.5, 0.5, 0.5))
    with pytest.raises(ValueError, match=named):
        CanSignals(**{**base, **kw})


def test_signals_from_a_plant_interface():
    info = {"task": "g", "obs_names": ["px", "vx"], "obs_units": ["m", "m/s"], "cmd_names": ["ax"], "cmd_units": ["m/s^2"],
            "cmd_lo": [-1.5], "cmd_hi": [1.5], "physics_hz": 240.0}
    s = CanSignals.of(info)
    assert s == CanSignals("g", ("px", "vx"), ("m", "m/s"), ("ax",), ("m/s^2",), (-1.5,), (1.5,))
    assert hash(s) == hash(CanSignals.of(dict(info)))  # a cache key
    with pytest.raises(ValueError, match="cmd_units"):
        CanSignals.of({k: v for k, v in info.items() if k != "cmd_units"})


def test_the_dbc_profile_uses_the_tasks_dbc_when_given():
    assert DbcEnd("plant", b"k", CanConfig()).codec is default_codec()
    end = DbcEnd("plant", b"k", CanConfig(signals=ARM))
    assert end.codec is codec_for(ARM) and "q1" in _signals(end.codec.db, "STATE_X0_1")
    with pytest.raises(ValueError, match="can.signals"):
        CanConfig(signals={"task": "arm"})


def test_a_written_dbc_is_read_by_the_codec(tmp_path):
    path = write_dbc(ARM, tmp_path / "arm.dbc")
    codec = CanCodec(path)
    assert codec.state.value_ids == CanCodec(ARM).state.value_ids == (0x103, 0x104, 0x105)
    assert codec.command.value_ids == (0x083, 0x084)


def _edit(tmp_path, old, new):
    text = DBC_PATH.read_text()
    assert old in text
    bad = tmp_path / "bad.dbc"
    bad.write_text(text.replace(old, new, 1))
    return bad


@pytest.mark.parametrize("old, new, named", [
    # a third value signal in a frame
    (' SG_ X1 : 24|24@1- (0.0001,0) [-838.8608|838.8607] "" CONTROLLER\n',
     ' SG_ X1 : 24|16@1- (0.0001,0) [-3.2768|3.2767] "" CONTROLLER\n SG_ XX : 40|8@1+ (1,0) [0|255] "" CONTROLLER\n',
     "STATE_X0_1 carries"),
    # a value frame with one value that is not the last
    (' SG_ X3 : 24|24@1- (0.0001,0) [-838.8608|838.8607] "" CONTROLLER\n', "", "STATE_X2_3 carries"),
    # a frame that follows no layout
    ("BO_ 266 STATE_X14_15: 8 PLANT", "BO_ 300 STATE_X14_15: 8 PLANT", "neither layout"),
])
def test_a_dbc_that_breaks_the_layout_is_refused(tmp_path, old, new, named):
    with pytest.raises(ValueError, match=named):
        CanCodec(_edit(tmp_path, old, new))
