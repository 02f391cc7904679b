"""The Zenoh payload codec: exact round trips, and every malformed payload rejected by reason."""

from __future__ import annotations

import struct

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from transport.messages import MAX_VECTOR, Command, DecodeError, State
from transport.zenoh_codec import decode, encode, encoded_size

finite = st.floats(allow_nan=False, allow_infinity=False, width=64)
u32 = st.integers(0, 2**32 - 1)
i63 = st.integers(0, 2**63 - 1)
states = st.builds(State, seq=u32, t_mono_ns=i63, t_sim_ns=i63, x=st.lists(finite, max_size=MAX_VECTOR).map(tuple),
                   failsafe=st.booleans())
commands = st.builds(Command, seq=u32, t_mono_ns=i63, state_seq=u32, u=st.lists(finite, max_size=MAX_VECTOR).map(tuple))


@settings(max_examples=150, deadline=None)
@given(st.one_of(states, commands))
def test_round_trip_is_exact(msg):
    payload = encode(msg)
    assert len(payload) == encoded_size(len(msg.x if isinstance(msg, State) else msg.u))
    assert decode(payload) == msg
    assert decode(payload, expect=type(msg)) == msg


def test_cargo_state_is_116_bytes():
    assert len(encode(State(seq=1, t_mono_ns=2, t_sim_ns=3, x=(0.0,) * 10))) == 116


@settings(max_examples=100, deadline=None)
@given(states, st.data())
def test_any_single_bit_flip_is_rejected(msg, data):
    payload = bytearray(encode(msg))
    bit = data.draw(st.integers(0, 8 * len(payload) - 1))
    payload[bit // 8] ^= 1 << (bit % 8)
    with pytest.raises(DecodeError) as err:
        decode(bytes(payload))
    assert err.value.reason in {"bad_crc", "bad_version", "bad_length", "truncated"}


@settings(max_examples=100, deadline=None)
@given(commands, st.data())
def test_any_truncation_is_rejected(msg, data):
    payload = encode(msg)
    cut = data.draw(st.integers(0, len(payload) - 1))
    with pytest.raises(DecodeError) as err:
        decode(payload[:cut])
    assert err.value.reason in {"truncated", "bad_length"}


@settings(max_examples=200, deadline=None)
@given(st.binary(max_size=300))
def test_random_bytes_never_crash_the_decoder(blob):
    try:
        decode(blob)
    except DecodeError:
        pass


def reseal(body: bytes, key: bytes = b"") -> bytes:
    import hashlib
    import zlib

    signed = body + hashlib.blake2b(body, digest_size=8, key=key).digest()
    return signed + struct.pack("<I", zlib.crc32(signed))


def test_each_reason_names_what_is_wrong():
    good = encode(Command(seq=1, t_mono_ns=2, state_seq=3, u=(1.0,)))
    body = bytearray(good[:-12])
    cases = {}
    cases["truncated"] = good[:10]
    cases["bad_version"] = bytes([1]) + good[1:]
    nan = bytearray(body)
    nan[24:32] = struct.pack("<d", float("nan"))
    cases["bad_field"] = reseal(bytes(nan))
    flags = bytearray(body)
    flags[2] = 0x80
    cases["bad_flags"] = reseal(bytes(flags))
    kind = bytearray(body)
    kind[1] = 7
    cases["bad_kind"] = reseal(bytes(kind))
    big = bytearray(body)
    big[3] = MAX_VECTOR + 1
    cases["bad_length"] = reseal(bytes(big))
    seq = bytearray(body)
    seq[16:24] = struct.pack("<Q", 2**40)  # state_seq beyond uint32
    cases["bad_field_seq"] = reseal(bytes(seq))
    for reason, payload in cases.items():
        with pytest.raises(DecodeError) as err:
            decode(payload)
        assert err.value.reason == reason.removesuffix("_seq"), (reason, str(err.value))
    with pytest.raises(DecodeError, match="wrong_type: got a Command, this end receives State"):
        decode(good, expect=State)
    with pytest.raises(DecodeError, match="bad_crc"):
        decode(good[:-1] + bytes([good[-1] ^ 1]))


def test_a_message_signed_with_another_key_is_foreign_and_one_with_the_run_key_decodes():
    msg = Command(seq=1, t_mono_ns=2, state_seq=3, u=(1.0, 2.0))
    signed = encode(msg, b"run-key")
    assert decode(signed, Command, b"run-key") == msg
    for key in (b"", b"run-kez", b"another run's key"):
        with pytest.raises(DecodeError) as err:
            decode(signed, Command, key)
        assert err.value.reason == "foreign"
    # a forger who rebuilds the CRC after editing a field still lacks the key
    body = bytearray(signed[:-12])
    body[16:24] = struct.pack("<Q", 999)  # answer a different state
    with pytest.raises(DecodeError) as err:
        decode(reseal(bytes(body), b"guess"), Command, b"run-key")
    assert err.value.reason == "foreign"


def test_encode_refuses_other_objects():
    with pytest.raises(TypeError, match="State or a Command"):
        encode("hello")
