"""Bit-level cost of CAN frames: stuffing, CRC-15, frame length bounds, arbitration order."""

from __future__ import annotations

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from transport.can_wire import (
    CRC15_POLY,
    FIXED_TAIL_BITS,
    arbitration_key,
    count_stuff_bits,
    crc15,
    frame_bits,
    frame_bits_reference,
    unstuffed_bits,
)


def stuff(bits: str) -> str:
    """Reference stuffer written independently: insert the complement after five equal bits."""
    out = []
    run_bit, run = None, 0
    for b in bits:
        out.append(b)
        run = run + 1 if b == run_bit else 1
        run_bit = b
        if run == 5:
            comp = "1" if b == "0" else "0"
            out.append(comp)
            run_bit, run = comp, 1
    return "".join(out)


def destuff(bits: str) -> str:
    out = []
    run_bit, run, i = None, 0, 0
    while i < len(bits):
        b = bits[i]
        out.append(b)
        run = run + 1 if b == run_bit else 1
        run_bit = b
        i += 1
        if run == 5:
            i += 1  # skip the stuff bit
            run_bit, run = ("1" if b == "0" else "0"), 1
    return "".join(out)


def poly_mod(bits: str) -> int:
    """Remainder of bits * x^15 modulo the CAN polynomial, by long division over GF(2)."""
    value = int(bits, 2) << 15 if bits else 0
    divisor = (1 << 15) | CRC15_POLY
    for shift in range(value.bit_length() - 16, -1, -1):
        if value >> (shift + 15) & 1:
            value ^= divisor << shift
    return value


@settings(max_examples=200, deadline=None)
@given(st.text(alphabet="01", min_size=1, max_size=140))
def test_stuffing_matches_an_independent_stuffer(bits):
    stuffed = stuff(bits)
    assert len(stuffed) - len(bits) == count_stuff_bits(bits)
    assert "000000" not in stuffed and "111111" not in stuffed
    assert destuff(stuffed) == bits


@settings(max_examples=200, deadline=None)
@given(st.text(alphabet="01", min_size=1, max_size=120))
def test_crc15_is_the_polynomial_remainder(bits):
    assert crc15(bits) == poly_mod(bits)


def test_crc15_detects_any_single_bit_error():
    body = unstuffed_bits(0x123, bytes(range(8)))[:-15]
    crc = crc15(body)
    for i in range(len(body)):
        flipped = body[:i] + ("1" if body[i] == "0" else "0") + body[i + 1:]
        assert crc15(flipped) != crc


def test_an_8_byte_standard_frame_is_111_bits_plus_stuffing():
    fb = frame_bits(0x555, bytes([0x55] * 8))  # alternating bits: almost no stuffing
    assert fb.total == 111 + fb.stuff
    assert len(unstuffed_bits(0x555, bytes(8))) + FIXED_TAIL_BITS == 111
    zero = frame_bits(0x000, bytes(8))  # long runs of zeros: heavy stuffing
    assert zero.stuff > 10 and zero.total == 111 + zero.stuff


@settings(max_examples=300, deadline=None)
@given(st.integers(0, 0x7FF), st.binary(min_size=8, max_size=8))
def test_standard_8_byte_frames_take_111_to_135_bits(can_id, data):
    fb = frame_bits(can_id, data)
    assert 111 <= fb.total <= 135
    assert fb.total == 111 + fb.stuff


@settings(max_examples=100, deadline=None)
@given(st.integers(0, 0x7FF), st.binary(min_size=0, max_size=8))
def test_frame_length_grows_with_the_payload(can_id, data):
    n = len(data)
    fb = frame_bits(can_id, data)
    base = 47 + 8 * n  # 19 + 8n + 15 stuffable, 13 fixed
    assert base <= fb.total <= base + (34 + 8 * n - 1) // 4


def test_extended_frames_are_20_bits_longer_unstuffed():
    assert len(unstuffed_bits(0x1ABCDEF, bytes(8), True)) - len(unstuffed_bits(0x6B, bytes(8))) == 20


def test_bad_frames_are_refused():
    with pytest.raises(ValueError, match="0 to 8"):
        frame_bits(0x100, bytes(9))
    with pytest.raises(ValueError, match="standard ID"):
        frame_bits(0x800, bytes(1))
    with pytest.raises(ValueError, match="extended ID"):
        frame_bits(0x2000_0000, bytes(1), True)


def test_lowest_arbitration_field_wins():
    assert arbitration_key(0x050, False) < arbitration_key(0x300, False)
    # a standard frame beats an extended one with the same 11-bit base (IDE is dominant)
    assert arbitration_key(0x100, False) < arbitration_key(0x100 << 18, True)
    # but the base ID is compared first
    assert arbitration_key(0x0FF << 18 | 0x3FFFF, True) < arbitration_key(0x100, False)


@settings(max_examples=300, deadline=None)
@given(st.booleans(), st.integers(0, 0x1FFFFFFF), st.one_of(st.binary(max_size=8),
       st.lists(st.sampled_from([0x00, 0xFF, 0x55, 0xF0, 0x0F]), max_size=8).map(bytes)))
def test_fast_frame_bits_equals_the_reference(extended, can_id, data):
    can_id = can_id if extended else can_id & 0x7FF
    assert frame_bits(can_id, data, extended) == frame_bits_reference(can_id, data, extended)
