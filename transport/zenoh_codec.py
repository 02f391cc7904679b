"""The Zenoh payload: one message as a compact little-endian binary record.

Layout (``struct`` notation, little-endian, no padding)::

    offset  size  field
    0       1     version        B   = 2
    1       1     kind           B   1 = State, 2 = Command
    2       1     flags          B   bit 0: State.failsafe; other bits must be 0
    3       1     n              B   vector length (<= MAX_VECTOR)
    4       4     seq            I
    8       8     t_mono_ns      Q
    16      8     t_sim_ns       Q   (State)  |  state_seq (Command)
    24      8n    x or u         d * n   IEEE-754 float64, exact
    24+8n   8     mac            8s  BLAKE2b-64 of bytes [0, 24 + 8n), keyed by the run's key
    32+8n   4     crc32          I   zlib.crc32 of bytes [0, 32 + 8n)

A cargo State (10 values) is 116 bytes. :func:`decode` checks, in order, the
length, version, CRC (``bad_crc``: corrupted on the way), the MAC (``foreign``: a
well-formed message that the run's key did not sign, i.e. not from this run's
other end), kind, flags, expected type and the field ranges the layout does not
already guarantee, then builds the message without validating it a second time;
anything wrong raises :class:`DecodeError` with a ``reason`` key.

The key is a per-run secret the launcher hands to both processes (``key=b""``, the
default, still checks integrity but any sender can sign). The MAC binds every field
including ``seq``, so a replayed message is only ever a duplicate of one already
received. What it does not protect against: a process that can read the run folder
(where the key is kept), and denial of service (flooding the subscriber).
"""

from __future__ import annotations

import hashlib
import struct
from math import isfinite
from zlib import crc32

from transport.messages import (MAX_VECTOR, T_MAX, UINT32_MAX, Command, DecodeError, State, trusted_command,
                                trusted_state)

VERSION = 2
KIND_STATE = 1
KIND_COMMAND = 2
_HEADER = struct.Struct("<BBBBIQQ")
HEADER_BYTES = _HEADER.size  # 24
MAC_BYTES = 8
CRC_BYTES = 4
TRAILER_BYTES = MAC_BYTES + CRC_BYTES
MIN_BYTES = HEADER_BYTES + TRAILER_BYTES
_CRC = struct.Struct("<I")
_VALUES = [struct.Struct(f"<{n}d") for n in range(MAX_VECTOR + 1)]
_BODY = [struct.Struct(f"<BBBBIQQ{n}d") for n in range(MAX_VECTOR + 1)]  # header and values, no trailer
_BODY_BY_SIZE = {body.size + TRAILER_BYTES: body for body in _BODY}
_CRC_RESIDUE = 0x2144DF1C  # zlib.crc32(data + struct.pack("<I", zlib.crc32(data))), for any data


def encoded_size(n_values: int) -> int:
    """Bytes of a message carrying ``n_values`` floats."""
    return MIN_BYTES + 8 * n_values


def _mac(body: bytes, key: bytes) -> bytes:
    return hashlib.blake2b(body, digest_size=MAC_BYTES, key=key).digest()


def encode(msg: State | Command, key: bytes = b"") -> bytes:
    """The payload bytes of ``msg``, signed with ``key``."""
    if type(msg) is State:
        values = msg.x
        n = len(values)
        body = _BODY[n].pack(VERSION, KIND_STATE, 1 if msg.failsafe else 0, n, msg.seq, msg.t_mono_ns, msg.t_sim_ns,
                             *values)
    elif type(msg) is Command:
        values = msg.u
        n = len(values)
        body = _BODY[n].pack(VERSION, KIND_COMMAND, 0, n, msg.seq, msg.t_mono_ns, msg.state_seq, *values)
    else:
        raise TypeError(f"expected a State or a Command, got {type(msg).__name__}")
    signed = body + hashlib.blake2b(body, digest_size=MAC_BYTES, key=key).digest()
    return signed + _CRC.pack(crc32(signed))


def decode(payload: bytes, expect: type | None = None, key: bytes = b"") -> State | Command:
    """The message in ``payload``; ``expect`` (State or Command) rejects the other kind,
    ``key`` any message it did not sign (reason ``foreign``).

    Raises :class:`DecodeError` (a ``MessageError``) naming what is wrong.
    """
    # Fast path: a well-formed payload passes every check of _decode_checked in a few
    # C calls (one unpack of header and values; the CRC-32 of a record that ends in its
    # own CRC is a constant). Anything it does not accept takes the full path, which
    # finds the first thing wrong, so the result and the error are the same either way.
    body = _BODY_BY_SIZE.get(len(payload))
    if body is not None and crc32(payload) == _CRC_RESIDUE:
        fields = body.unpack_from(payload)
        version, kind, flags, n, seq, t_mono_ns, third = fields[:7]
        values = fields[7:]
        end = body.size
        if (version == VERSION and n == len(values) and t_mono_ns <= T_MAX and isfinite(sum(values))
                and hashlib.blake2b(payload[:end], digest_size=MAC_BYTES, key=key).digest() == payload[end:end + MAC_BYTES]):
            if kind == KIND_STATE and flags <= 1 and third <= T_MAX and (expect is None or expect is State):
                return trusted_state(seq, t_mono_ns, third, values, flags == 1)
            if kind == KIND_COMMAND and not flags and third <= UINT32_MAX and (expect is None or expect is Command):
                return trusted_command(seq, t_mono_ns, third, values)
    return _decode_checked(payload, expect, key)


def _decode_checked(payload: bytes, expect: type | None, key: bytes) -> State | Command:
    """:func:`decode` one check at a time, in the order the layout reads: the first problem is the one named."""
    size = len(payload)
    if size < MIN_BYTES:
        raise DecodeError("truncated", f"payload has {size} bytes, a message has at least {MIN_BYTES}")
    version, kind, flags, n, seq, t_mono_ns, third = _HEADER.unpack_from(payload)
    if version != VERSION:
        raise DecodeError("bad_version", f"payload version {version}, this decoder reads version {VERSION}")
    if n > MAX_VECTOR:
        raise DecodeError("bad_length", f"vector length {n} exceeds {MAX_VECTOR}")
    want = encoded_size(n)
    if size != want:
        reason = "truncated" if size < want else "bad_length"
        raise DecodeError(reason, f"payload has {size} bytes, {want} expected for {n} values")
    (crc,) = _CRC.unpack_from(payload, want - CRC_BYTES)
    if crc32(memoryview(payload)[: want - CRC_BYTES]) != crc:
        raise DecodeError("bad_crc", "CRC-32 mismatch: the payload was corrupted")
    body_end = want - TRAILER_BYTES
    if _mac(bytes(payload[:body_end]), key) != bytes(payload[body_end:body_end + MAC_BYTES]):
        raise DecodeError("foreign", "MAC mismatch: a well-formed message not signed with this run's key")
    values = _VALUES[n].unpack_from(payload, HEADER_BYTES)
    if kind == KIND_STATE:
        if flags & ~1:
            raise DecodeError("bad_flags", f"flags 0x{flags:02X}: only bit 0 (failsafe) is defined")
        if expect is not None and expect is not State:
            raise DecodeError("wrong_type", f"got a State, this end receives {expect.__name__}")
        _check_fields(t_mono_ns, third, T_MAX, "t_sim_ns", values)
        return trusted_state(seq, t_mono_ns, third, values, bool(flags & 1))
    if kind == KIND_COMMAND:
        if flags:
            raise DecodeError("bad_flags", f"flags 0x{flags:02X}: a Command defines none")
        if expect is not None and expect is not Command:
            raise DecodeError("wrong_type", f"got a Command, this end receives {expect.__name__}")
        _check_fields(t_mono_ns, third, UINT32_MAX, "state_seq", values)
        return trusted_command(seq, t_mono_ns, third, values)
    raise DecodeError("bad_kind", f"message kind {kind}: expected 1 (State) or 2 (Command)")


def _check_fields(t_mono_ns: int, third: int, third_max: int, third_name: str, values: tuple[float, ...]) -> None:
    """What the struct layout does not already guarantee (seq is a uint32 by construction)."""
    if t_mono_ns > T_MAX:
        raise DecodeError("bad_field", f"t_mono_ns={t_mono_ns}: expected an integer in [0, {T_MAX}]")
    if third > third_max:
        raise DecodeError("bad_field", f"{third_name}={third}: expected an integer in [0, {third_max}]")
    if not all(map(isfinite, values)):
        bad = next(i for i, v in enumerate(values) if not isfinite(v))
        raise DecodeError("bad_field", f"value [{bad}]={values[bad]!r}: expected a finite float")
