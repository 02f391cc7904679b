"""What a classical CAN frame costs on the wire: bit count with stuffing, and arbitration order.

A classical data frame is, in order (ISO 11898-1):

    SOF(1) ID(11) RTR(1) IDE(1) r0(1) DLC(4) DATA(8*n) CRC(15)       <- bit-stuffed
    CRC delimiter(1) ACK slot(1) ACK delimiter(1) EOF(7) IFS(3)       <- fixed form

so an 8-byte standard frame is 19 + 64 + 15 = 98 stuffable bits plus a 13-bit fixed
tail: 111 bits without stuffing (counting the 3-bit intermission that separates it
from the next frame). An extended
frame replaces ``ID RTR`` by ``ID(11) SRR(1) IDE(1) ID(18) RTR(1) r1(1)`` (131 bits
unstuffed at 8 bytes). After five equal bits the transmitter inserts one of the
opposite level (the stuff bit counts towards the next run), from SOF to the end of
the CRC; for 8 data bytes that adds 0 to 24 bits (111-135 bits, 111-135 µs at
1 Mbit/s).

Arbitration: while several nodes transmit, a dominant (0) bit overwrites a recessive
(1) one, so the frame whose arbitration field is numerically lowest wins. A standard
frame beats an extended frame with the same 11-bit base ID (its IDE bit is dominant).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

CRC15_POLY = 0x4599  # x^15 + x^14 + x^10 + x^8 + x^7 + x^4 + x^3 + 1
FIXED_TAIL_BITS = 1 + 1 + 1 + 7 + 3  # CRC delimiter, ACK slot, ACK delimiter, EOF, intermission
MAX_STANDARD_ID = 0x7FF
MAX_EXTENDED_ID = 0x1FFFFFFF


@dataclass(frozen=True, slots=True)
class FrameBits:
    """Bits one frame occupies on the wire.

    total:  every bit including stuff bits and the 3-bit intermission.
    stuff:  how many of them are stuff bits.
    """

    total: int
    stuff: int


def crc15(bits: str) -> int:
    """CAN CRC-15 over a string of '0'/'1' characters (SOF to the end of the data field)."""
    crc = 0
    for b in bits:
        top = ((crc >> 14) & 1) ^ (b == "1")
        crc = (crc << 1) & 0x7FFF
        if top:
            crc ^= CRC15_POLY
    return crc


def count_stuff_bits(bits: str) -> int:
    """Stuff bits a transmitter inserts into ``bits`` (one after every run of five equal bits)."""
    stuff = 0
    run = 0
    last = ""
    for b in bits:
        if b == last:
            run += 1
        else:
            last, run = b, 1
        if run == 5:
            stuff += 1
            # the inserted bit has the opposite level and starts the next run
            last = "1" if b == "0" else "0"
            run = 1
    return stuff


def unstuffed_bits(arbitration_id: int, data: bytes, is_extended_id: bool = False) -> str:
    """The stuffable part of a data frame (SOF up to and including the CRC) as '0'/'1' text."""
    n = len(data)
    if not 0 <= n <= 8:
        raise ValueError(f"data has {n} bytes: a classical CAN frame carries 0 to 8")
    if is_extended_id:
        if not 0 <= arbitration_id <= MAX_EXTENDED_ID:
            raise ValueError(f"arbitration_id=0x{arbitration_id:X}: expected an extended ID in [0, 0x1FFFFFFF]")
        base, ext = arbitration_id >> 18, arbitration_id & 0x3FFFF
        head = "0" + format(base, "011b") + "11" + format(ext, "018b") + "000"  # SOF ID SRR IDE ID RTR r1 r0
    else:
        if not 0 <= arbitration_id <= MAX_STANDARD_ID:
            raise ValueError(f"arbitration_id=0x{arbitration_id:X}: expected a standard ID in [0, 0x7FF]")
        head = "0" + format(arbitration_id, "011b") + "000"  # SOF ID RTR IDE r0
    body = head + format(n, "04b") + "".join(format(byte, "08b") for byte in data)
    return body + format(crc15(body), "015b")


def _crc15_table() -> tuple[int, ...]:
    table = []
    for byte in range(256):
        crc = byte << 7
        for _ in range(8):
            crc = ((crc << 1) ^ CRC15_POLY) & 0x7FFF if crc & 0x4000 else (crc << 1) & 0x7FFF
        table.append(crc)
    return tuple(table)


_CRC15_TABLE = _crc15_table()


@lru_cache(maxsize=4096)
def _head(arbitration_id: int, n: int, is_extended_id: bool) -> tuple[str, int]:
    """The bits before the data field and the CRC register after them."""
    body = unstuffed_bits(arbitration_id, bytes(n), is_extended_id)[: -15 - 8 * n]
    return body, crc15(body)


def frame_bits(arbitration_id: int, data: bytes, is_extended_id: bool = False) -> FrameBits:
    """Bits the data frame occupies on the wire, stuffing and intermission included.

    Equal to :func:`frame_bits_reference` (a test checks it) and about 3x faster: the
    CRC register after the ID and DLC is cached, and a byte-wise table runs it over
    the data.
    """
    data = bytes(data)
    head, crc = _head(arbitration_id, len(data), is_extended_id)
    table = _CRC15_TABLE
    for byte in data:
        crc = ((crc << 8) & 0x7FFF) ^ table[((crc >> 7) ^ byte) & 0xFF]
    stuffable = head + "".join(format(byte, "08b") for byte in data) + format(crc, "015b")
    stuff = count_stuff_bits(stuffable)
    return FrameBits(total=len(stuffable) + stuff + FIXED_TAIL_BITS, stuff=stuff)


def frame_bits_reference(arbitration_id: int, data: bytes, is_extended_id: bool = False) -> FrameBits:
    """:func:`frame_bits` the slow, obvious way (bit-serial CRC, bit-by-bit stuffing)."""
    stuffable = unstuffed_bits(arbitration_id, bytes(data), is_extended_id)
    stuff = count_stuff_bits(stuffable)
    return FrameBits(total=len(stuffable) + stuff + FIXED_TAIL_BITS, stuff=stuff)


def arbitration_key(arbitration_id: int, is_extended_id: bool) -> tuple[int, int, int]:
    """Sort key of the arbitration field: the lowest key wins the bus."""
    if is_extended_id:
        return (arbitration_id >> 18, 1, arbitration_id & 0x3FFFF)
    return (arbitration_id, 0, 0)
