"""The Zenoh payload: one message as a compact little-endian binary record.

Layout (``struct`` notation, little-endian, no padding)::

    offset  size  field
    0       1     version        B   = 1
    1       1     kind           B   1 = State, 2 = Command
    2       1     flags          B   bit 0: State.failsafe; other bits must be 0
    3       1     n              B   vector length (<= MAX_VECTOR)
    4       4     seq            I
    8       8     t_mono_ns      Q
    16      8     t_sim_ns       Q   (State)  |  state_seq (Command)
    24      8n    x or u         d * n   IEEE-754 float64, exact
    24+8n   4     crc32          I   zlib.crc32 of bytes [0, 24 + 8n)

A cargo State (10 values) is 108 bytes. :func:`decode` checks, in order, the
length, version, CRC, kind, flags, expected type and the field ranges the layout
does not already guarantee, then builds the message without validating it a second
time; anything wrong raises :class:`DecodeError` with a ``reason`` key.
"""

from __future__ import annotations

import math
import struct
import zlib

from transport.messages import MAX_VECTOR, UINT32_MAX, Command, DecodeError, State, trusted_command, trusted_state

T_MAX = 2**63 - 1

VERSION = 1
KIND_STATE = 1
KIND_COMMAND = 2
_HEADER = struct.Struct("<BBBBIQQ")
HEADER_BYTES = _HEADER.size  # 24
CRC_BYTES = 4
MIN_BYTES = HEADER_BYTES + CRC_BYTES
_CRC = struct.Struct("<I")
_VALUES = [struct.Struct(f"<{n}d") for n in range(MAX_VECTOR + 1)]
_KIND_NAMES = {KIND_STATE: "State", KIND_COMMAND: "Command"}


def encoded_size(n_values: int) -> int:
    """Bytes of a message carrying ``n_values`` floats."""
    return MIN_BYTES + 8 * n_values


def encode(msg: State | Command) -> bytes:
    """The payload bytes of ``msg``."""
    if type(msg) is State:
        values = msg.x
        head = _HEADER.pack(VERSION, KIND_STATE, 1 if msg.failsafe else 0, len(values), msg.seq, msg.t_mono_ns, msg.t_sim_ns)
    elif type(msg) is Command:
        values = msg.u
        head = _HEADER.pack(VERSION, KIND_COMMAND, 0, len(values), msg.seq, msg.t_mono_ns, msg.state_seq)
    else:
        raise TypeError(f"expected a State or a Command, got {type(msg).__name__}")
    body = head + _VALUES[len(values)].pack(*values)
    return body + _CRC.pack(zlib.crc32(body))


def decode(payload: bytes, expect: type | None = None) -> State | Command:
    """The message in ``payload``; ``expect`` (State or Command) rejects the other kind.

    Raises :class:`DecodeError` (a ``MessageError``) naming what is wrong.
    """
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
    if zlib.crc32(memoryview(payload)[: want - CRC_BYTES]) != crc:
        raise DecodeError("bad_crc", "CRC-32 mismatch: the payload was corrupted")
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
    if not all(map(math.isfinite, values)):
        bad = next(i for i, v in enumerate(values) if not math.isfinite(v))
        raise DecodeError("bad_field", f"value [{bad}]={values[bad]!r}: expected a finite float")
