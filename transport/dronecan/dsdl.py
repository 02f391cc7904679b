"""Payload layouts generated from DSDL: the standard types the profile uses and the vendor
types shipped in ``dsdl/hil/`` beside this module.

The ``dronecan`` package parses the DSDL (the one description of each type); from its
parse this module builds a :class:`Layout` per type (each field's byte offset, width and
kind) and packs and unpacks payloads with plain integer and ``struct`` operations: the
per-tick cost the control loop pays, a few microseconds, against tens for ``dronecan``'s
own bit-string serialisation (docs/dronecan.md). Only layouts the profile needs are
supported: byte-aligned fields, sub-byte fields that fill whole bytes (NodeStatus'
health / mode / sub_mode), and a last dynamic array under tail array optimisation (no
length prefix; DroneCAN applies it to the last field of a top-level type whose elements
are at least 8 bits). A type outside that is refused when its layout is built. Every
layout is tested bit for bit against ``dronecan`` (tests/transport/test_dronecan.py).

Integers are little-endian; bits within a byte are filled from the most significant one.
float16 is encoded as libuavcan does (the conversion ``dronecan`` uses too: round the
float32 to the nearest half, ties away from zero, saturating to infinity).
"""

from __future__ import annotations

import struct
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

from transport.messages import MessageError

DSDL_DIR = Path(__file__).with_name("dsdl")
VENDOR_NAMESPACE = DSDL_DIR / "hil"
VENDOR_DTID_RANGE = (20000, 21000)  # DroneCAN's vendor-specific message type IDs

_F32 = struct.Struct("<f")
_U32 = struct.Struct("<I")


def f16_bits(value: float) -> int:
    """The float16 bits libuavcan (and ``dronecan``) send for ``value``: through float32,
    rounded half away from zero, overflowing to infinity; NaN stays NaN."""
    try:
        u = _U32.unpack(_F32.pack(value))[0]
    except OverflowError:
        u = 0x7F800000 | (0x80000000 if value < 0 else 0)
    sign = u & 0x80000000
    u ^= sign
    if u >= 0x7F800000:
        out = 0x7FFF if u > 0x7F800000 else 0x7C00
    else:
        u &= ~0xFFF & 0xFFFFFFFF
        f = _F32.unpack(_U32.pack(u))[0] * 2.0 ** -112  # magic: 15 << 23 as a float32 is 2**-112
        u = _U32.unpack(_F32.pack(f))[0] + 0x1000  # libuavcan: u -= ~0xFFF (mod 2**32)
        if u > 0x0F800000:  # 31 << 23: beyond the largest half
            u = 0x0F800000
        out = (u >> 13) & 0xFFFF
    return out | (sign >> 16)


_F16 = struct.Struct("<e")


def f16_value(bits: int) -> float:
    """The value of float16 ``bits`` (exact)."""
    return _F16.unpack(bits.to_bytes(2, "little"))[0]


@dataclass(frozen=True, slots=True)
class Field:
    """One field of a layout: ``kind`` is ``u`` / ``i`` (integer of ``bits``), ``f16``, ``f32``,
    or ``group`` (sub-byte unsigned fields ``parts`` = ((name, bits), ...) filling whole bytes)."""

    name: str
    kind: str
    bits: int
    parts: tuple[tuple[str, int], ...] = ()

    @property
    def nbytes(self) -> int:
        return self.bits // 8


@dataclass(frozen=True)
class Layout:
    """A DSDL message type as the profile packs it: fixed fields, then an optional tail array."""

    full_name: str
    dtid: int
    signature: int
    crc_seed: int  # transfer CRC seed (wire.base_crc of the signature)
    fields: tuple[Field, ...]
    tail: tuple[Field, ...] | None  # the elements' fields of the last dynamic array (TAO), or None
    tail_name: str | None
    tail_max: int

    @property
    def fixed_bytes(self) -> int:
        return sum(f.nbytes for f in self.fields)

    @property
    def tail_item_bytes(self) -> int:
        return sum(f.nbytes for f in self.tail) if self.tail else 0

    def offset(self, name: str) -> int:
        """Byte offset of fixed field ``name``."""
        at = 0
        for f in self.fields:
            if f.name == name:
                return at
            at += f.nbytes
        raise KeyError(name)

    def pack(self, values: tuple, items: list | tuple = ()) -> bytes:
        """The payload of fixed field ``values`` (in field order; a group's value is a tuple of
        its parts) and tail ``items`` (each a tuple of the element's field values). Raises
        MessageError for a value its field cannot hold (never saturated)."""
        out = bytearray()
        for f, v in zip(self.fields, values):
            _put(out, f, v, self.full_name)
        if items:
            if len(items) > self.tail_max:
                raise MessageError(f"{self.full_name}.{self.tail_name}: {len(items)} items, the type carries at most {self.tail_max}")
            if self.tail_f32:
                try:
                    out += struct.pack(f"<{len(items)}f", *(v for (v,) in items))
                    return bytes(out)
                except OverflowError:
                    pass  # the loop below names the value
            for item in items:
                for f, v in zip(self.tail, item):
                    _put(out, f, v, self.full_name)
        return bytes(out)

    def unpack(self, payload: bytes) -> tuple[tuple, list]:
        """(fixed values, tail items) of ``payload``; MessageError if its length fits no payload of the type."""
        n_fixed = self.fixed_bytes
        rest = len(payload) - n_fixed
        step = self.tail_item_bytes
        if rest < 0 or (step == 0 and rest) or (step and (rest % step or rest // step > self.tail_max)):
            raise MessageError(f"{self.full_name}: a payload of {len(payload)} bytes fits no message of the type")
        values, at = [], 0
        for f in self.fields:
            values.append(_get(payload, at, f))
            at += f.bits >> 3
        if not rest:
            return tuple(values), []
        if self.tail_f32:  # a float32 array: one struct call
            return tuple(values), [(v,) for v in struct.unpack_from(f"<{rest // 4}f", payload, at)]
        items = []
        while at < len(payload):
            item = []
            for f in self.tail:
                item.append(_get(payload, at, f))
                at += f.bits >> 3
            items.append(tuple(item))
        return tuple(values), items

    @property
    def tail_f32(self) -> bool:
        return self.tail is not None and len(self.tail) == 1 and self.tail[0].kind == "f32"


def _put(out: bytearray, f: Field, v, type_name: str) -> None:
    kind = f.kind
    if kind == "u":
        if not 0 <= v < 1 << f.bits:
            raise MessageError(f"{type_name}.{f.name}={v}: outside [0, {(1 << f.bits) - 1}] of uint{f.bits}")
        out += v.to_bytes(f.nbytes, "little")
    elif kind == "i":
        if not -(1 << (f.bits - 1)) <= v < 1 << (f.bits - 1):
            raise MessageError(f"{type_name}.{f.name}={v}: outside the range of int{f.bits}")
        out += (v & ((1 << f.bits) - 1)).to_bytes(f.nbytes, "little")
    elif kind == "f32":
        try:
            out += _F32.pack(v)
        except OverflowError:
            raise MessageError(f"{type_name}.{f.name}={v!r}: outside the float32 range") from None
    elif kind == "f16":
        out += f16_bits(v).to_bytes(2, "little")
    else:  # group: sub-byte fields from the most significant bit
        word, used = 0, 0
        for (name, bits), part in zip(f.parts, v):
            if not 0 <= part < 1 << bits:
                raise MessageError(f"{type_name}.{name}={part}: outside [0, {(1 << bits) - 1}] of uint{bits}")
            word = (word << bits) | part
            used += bits
        out += word.to_bytes(f.nbytes, "big")


def _get(payload: bytes, at: int, f: Field):
    kind = f.kind
    if kind == "u":
        return int.from_bytes(payload[at:at + f.nbytes], "little")
    if kind == "i":
        raw = int.from_bytes(payload[at:at + f.nbytes], "little")
        return raw - (1 << f.bits) if raw >> (f.bits - 1) else raw
    if kind == "f32":
        return _F32.unpack_from(payload, at)[0]
    if kind == "f16":
        return f16_value(payload[at] | (payload[at + 1] << 8))
    word = int.from_bytes(payload[at:at + f.nbytes], "big")
    parts, shift = [], f.bits
    for _, bits in f.parts:
        shift -= bits
        parts.append((word >> shift) & ((1 << bits) - 1))
    return tuple(parts)


def _fields(dtype, where: str) -> tuple[tuple[Field, ...], tuple | None, str | None, int]:
    """The layout fields of a parsed DSDL compound type (see the module docstring)."""
    from dronecan.dsdl.parser import ArrayType, PrimitiveType, Type

    out: list[Field] = []
    group: list[tuple[str, int]] = []
    tail = tail_name = None
    tail_max = 0
    fields = list(dtype.fields)
    for i, fld in enumerate(fields):
        t = fld.type
        if t.category == Type.CATEGORY_ARRAY:
            if i != len(fields) - 1 or t.mode != ArrayType.MODE_DYNAMIC or group:
                raise ValueError(f"{where}.{fld.name}: only a last dynamic array is supported")
            vt = t.value_type
            if vt.category == Type.CATEGORY_COMPOUND:
                inner, inner_tail, _, _ = _fields(vt, f"{where}.{fld.name}")
                if inner_tail is not None:
                    raise ValueError(f"{where}.{fld.name}: nested arrays are not supported")
                tail = inner
            else:
                tail = (_primitive(vt, fld.name, f"{where}.{fld.name}"),)
            if sum(f.bits for f in tail) < 8:
                raise ValueError(f"{where}.{fld.name}: elements under 8 bits get no tail array optimisation")
            tail_name, tail_max = fld.name, t.max_size
            continue
        if t.category != Type.CATEGORY_PRIMITIVE:
            raise ValueError(f"{where}.{fld.name}: only primitive fields are supported")
        if t.bitlen % 8 or group:
            if t.kind not in (PrimitiveType.KIND_UNSIGNED_INT, PrimitiveType.KIND_BOOLEAN) or t.bitlen >= 8 and group:
                raise ValueError(f"{where}.{fld.name}: a sub-byte field must be unsigned and fill a byte with its neighbours")
            group.append((fld.name, t.bitlen))
            total = sum(b for _, b in group)
            if total % 8 == 0:
                out.append(Field("+".join(n for n, _ in group), "group", total, tuple(group)))
                group = []
            continue
        out.append(_primitive(t, fld.name, where))
    if group:
        raise ValueError(f"{where}: sub-byte fields {[n for n, _ in group]} do not fill a whole byte")
    return tuple(out), tail, tail_name, tail_max


def _primitive(t, name: str, where: str) -> Field:
    from dronecan.dsdl.parser import PrimitiveType

    if t.kind == PrimitiveType.KIND_FLOAT:
        if t.bitlen not in (16, 32):
            raise ValueError(f"{where}: float{t.bitlen} is not supported")
        return Field(name, f"f{t.bitlen}", t.bitlen)
    if t.bitlen % 8:
        raise ValueError(f"{where}: a {t.bitlen}-bit field is not byte-aligned")
    return Field(name, "i" if t.kind == PrimitiveType.KIND_SIGNED_INT else "u", t.bitlen)


def layout_of(dtype) -> Layout:
    """The :class:`Layout` of a parsed DSDL message type (``dronecan``'s CompoundType)."""
    from transport.dronecan.wire import base_crc

    fields, tail, tail_name, tail_max = _fields(dtype, dtype.full_name)
    sig = dtype.get_data_type_signature()
    return Layout(dtype.full_name, dtype.default_dtid, sig, base_crc(sig), fields, tail, tail_name, tail_max)


@lru_cache(maxsize=1)
def types() -> dict[str, Layout]:
    """The layouts the profile uses, by full name: the standard ones from the DSDL the
    ``dronecan`` package ships, the vendor ones from ``dsdl/hil/`` (parsed on their own,
    so this process's ``dronecan`` namespace is left as it was)."""
    import dronecan
    from dronecan.dsdl import parse_namespaces

    std = {name: dronecan.TYPENAMES[name] for name in (
        "uavcan.protocol.NodeStatus", "uavcan.equipment.actuator.ArrayCommand", "uavcan.equipment.esc.RawCommand")}
    vendor = {t.full_name: t for t in parse_namespaces([str(VENDOR_NAMESPACE)])}
    for t in vendor.values():
        if not VENDOR_DTID_RANGE[0] <= (t.default_dtid or -1) <= VENDOR_DTID_RANGE[1]:
            raise ValueError(f"{t.full_name}: data type ID {t.default_dtid} outside the vendor range {VENDOR_DTID_RANGE}")
    out = {}
    for name, t in {**std, **vendor}.items():
        if name == "uavcan.equipment.esc.RawCommand":
            continue  # int14 elements: listed for the mapping table (docs/dronecan.md), not packed here
        out[name] = layout_of(t)
    return out


def load_dsdl() -> None:
    """Make ``dronecan`` (a tool, a test, a GUI) decode our vendor types too: its own
    ``dronecan.load_dsdl`` with the standard DSDL and ``dsdl/hil/``."""
    import dronecan

    dronecan.load_dsdl(str(VENDOR_NAMESPACE))
