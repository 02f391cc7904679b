"""DroneCAN (UAVCAN v0) transfers as classical CAN frames: the 29-bit ID, the tail byte,
multi-frame transfers with the transfer CRC, and a receiver that puts them back together.

A message transfer's CAN ID (extended, 29 bits)::

    bits 28-24  priority (0 highest, 31 lowest)
    bits 23-8   data type ID
    bit  7      service not message (0 here: message transfers only)
    bits 6-0    source node ID (1-127; 0 is an anonymous node, which we neither send nor accept)

Every frame ends in a tail byte: start of transfer (bit 7), end of transfer (bit 6),
toggle (bit 5, 0 in a transfer's first frame, alternating after it) and the 5-bit
transfer ID (+1 mod 32 per transfer of one data type from one node). A payload of up to
7 bytes is one frame; a longer one is preceded by the transfer CRC, CRC-16-CCITT-FALSE
seeded with the CRC of the data type's 64-bit signature (``base_crc``) over the payload,
little-endian, and cut into 7-byte pieces. Frames here are bit for bit what
``dronecan.transport.Transfer(...).to_frames()`` makes (tests/transport/test_dronecan.py).
"""

from __future__ import annotations

import binascii
import collections
import struct
from dataclasses import dataclass

MAX_NODE_ID = 127
FRAME_PAYLOAD = 7  # data bytes per classical frame besides the tail byte
TID_MASK = 0x1F


def _crc16_table() -> tuple[int, ...]:
    table = []
    for byte in range(256):
        crc = byte << 8
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1021) & 0xFFFF if crc & 0x8000 else (crc << 1) & 0xFFFF
        table.append(crc)
    return tuple(table)


_CRC16 = _crc16_table()


def crc16_reference(data: bytes, crc: int = 0xFFFF) -> int:
    """CRC-16-CCITT-FALSE: poly 0x1021, no reflection, no final XOR (check "123456789" -> 0x29B1 from 0xFFFF)."""
    for byte in data:
        crc = ((crc << 8) & 0xFFFF) ^ _CRC16[(crc >> 8) ^ byte]
    return crc


def crc16(data: bytes, crc: int = 0xFFFF) -> int:
    """:func:`crc16_reference`, computed by ``binascii.crc_hqx`` (the same CRC, in C)."""
    return binascii.crc_hqx(data, crc)


def base_crc(signature: int) -> int:
    """The transfer CRC's seed for a data type: CRC-16 of its 64-bit signature, little-endian."""
    return crc16(struct.pack("<Q", signature))


def message_id(priority: int, dtid: int, src: int) -> int:
    """The 29-bit CAN ID of a message transfer."""
    return ((priority & 0x1F) << 24) | ((dtid & 0xFFFF) << 8) | (src & 0x7F)


def transfer_frames(payload: bytes, crc_seed: int, transfer_id: int) -> list[bytes]:
    """The data bytes of each frame of one transfer (see the module docstring)."""
    tid = transfer_id & TID_MASK
    if len(payload) <= FRAME_PAYLOAD:
        return [bytes(payload) + bytes((0xC0 | tid,))]
    crc = crc16(payload, crc_seed)
    body = bytes((crc & 0xFF, crc >> 8)) + bytes(payload)
    n = (len(body) + FRAME_PAYLOAD - 1) // FRAME_PAYLOAD
    out = []
    for i in range(n):
        tail = (0x80 if i == 0 else 0) | (0x40 if i == n - 1 else 0) | (0x20 if i & 1 else 0) | tid
        out.append(body[i * FRAME_PAYLOAD:(i + 1) * FRAME_PAYLOAD] + bytes((tail,)))
    return out


@dataclass(frozen=True, slots=True)
class Transfer:
    """One reassembled message transfer: its ID fields, payload and how many frames it took."""

    dtid: int
    src: int
    priority: int
    transfer_id: int
    payload: bytes
    frames: int


class TransferReceiver:
    """Reassembles message transfers from frames, one in progress per (source node, data type).

    ``feed`` returns a complete :class:`Transfer` or None. Frames it cannot use are
    counted in ``rejected`` by reason: ``not_extended`` (a standard frame: not DroneCAN),
    ``service`` (a service transfer: our nodes offer none), ``anonymous`` (source node 0),
    ``unknown_type`` (a data type ``crc_seeds`` does not list), ``bad_dlc`` (no tail byte),
    ``bad_tail`` (a frame that neither starts a transfer nor continues the one in progress,
    with its transfer ID and toggle), ``incomplete`` (a transfer cut off by the start of
    the next one), ``bad_crc`` (the transfer CRC does not match) and ``remote_frame`` /
    ``error_frame``. ``frames_ok`` counts frames that went into completed transfers.
    A node that joins the bus in the middle of a transfer hears its last frames without its
    first: frames of a (source node, data type) before the first start of transfer heard
    from it are not rejected but counted in ``frames_before_start`` (libcanard ignores them
    the same way).
    """

    def __init__(self, crc_seeds: dict[int, int]) -> None:
        self.crc_seeds = dict(crc_seeds)  # data type ID -> base_crc
        self._partial: dict[tuple[int, int], list] = {}  # (src, dtid) -> [tid, next toggle, chunks, priority]
        self.rejected: collections.Counter[str] = collections.Counter()
        self.frames_ok = 0
        self.frames_before_start = 0
        self._started: set[tuple[int, int]] = set()
        self.last_reason: str | None = None

    def _reject(self, reason: str, frames: int = 1) -> None:
        self.rejected[reason] += frames
        self.last_reason = reason

    def feed(self, can_id: int, data: bytes, *, extended: bool = True, remote: bool = False,
             error: bool = False) -> Transfer | None:
        if error or remote:
            self._reject("error_frame" if error else "remote_frame")
            return None
        if not extended:
            self._reject("not_extended")
            return None
        if can_id & 0x80:
            self._reject("service")
            return None
        src, dtid = can_id & 0x7F, (can_id >> 8) & 0xFFFF
        if src == 0:
            self._reject("anonymous")
            return None
        seed = self.crc_seeds.get(dtid)
        if seed is None:
            self._reject("unknown_type")
            return None
        if not data:
            self._reject("bad_dlc")
            return None
        tail = data[-1]
        key = (src, dtid)
        start, end, toggle, tid = tail & 0x80, tail & 0x40, (tail >> 5) & 1, tail & TID_MASK
        part = self._partial.get(key)
        if start:
            self._started.add(key)
            if part is not None:
                del self._partial[key]
                self._reject("incomplete", len(part[2]))
            if toggle:
                self._reject("bad_tail")
                return None
            if end:
                self.frames_ok += 1
                return Transfer(dtid, src, (can_id >> 24) & 0x1F, tid, bytes(data[:-1]), 1)
            self._partial[key] = [tid, 1, [bytes(data[:-1])], (can_id >> 24) & 0x1F]
            return None
        if part is None and key not in self._started:
            self.frames_before_start += 1
            return None
        if part is None or part[0] != tid or part[1] != toggle:
            self._reject("bad_tail")
            return None
        part[2].append(bytes(data[:-1]))
        part[1] ^= 1
        if not end:
            return None
        del self._partial[key]
        body = b"".join(part[2])
        n = len(part[2])
        if len(body) < 2 or crc16(body[2:], seed) != body[0] | (body[1] << 8):
            self._reject("bad_crc", n)
            return None
        self.frames_ok += n
        return Transfer(dtid, src, part[3], tid, body[2:], n)

    def pending_frames(self) -> int:
        """Frames of transfers still in progress (at the end of a capture: cut off)."""
        return sum(len(p[2]) for p in self._partial.values())
