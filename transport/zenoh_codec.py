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
length, version, CRC, kind and flags, then builds the message (which validates its
fields); anything wrong raises :class:`DecodeError` with a ``reason`` key.
"""

from __future__ import annotations

import struct
import zlib

from transport.messages import MAX_VECTOR, Command, DecodeError, MessageError, State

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
    try:
        if kind == KIND_STATE:
            if flags & ~1:
                raise DecodeError("bad_flags", f"flags 0x{flags:02X}: only bit 0 (failsafe) is defined")
            msg: State | Command = State(seq=seq, t_mono_ns=t_mono_ns, t_sim_ns=third, x=values, failsafe=bool(flags & 1))
        elif kind == KIND_COMMAND:
            if flags:
                raise DecodeError("bad_flags", f"flags 0x{flags:02X}: a Command defines none")
            msg = Command(seq=seq, t_mono_ns=t_mono_ns, state_seq=third, u=values)
        else:
            raise DecodeError("bad_kind", f"message kind {kind}: expected 1 (State) or 2 (Command)")
    except DecodeError:
        raise
    except MessageError as exc:
        raise DecodeError("bad_field", str(exc)) from None
    if expect is not None and type(msg) is not expect:
        raise DecodeError("wrong_type", f"got a {_KIND_NAMES[kind]}, this end receives {expect.__name__}")
    return msg
