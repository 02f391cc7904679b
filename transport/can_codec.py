"""Messages as CAN frames, laid out by the DBC file shipped beside this module (``hil.dbc``),
or by a task's own DBC made from it (:mod:`transport.dbc`: the same frames and bits, the
value signals named after the task's components, with units).

The DBC is the contract: it is read once with cantools and the frame IDs and signal
positions, lengths, signedness and scales used here all come from it (a test checks
that every frame this module builds decodes identically with cantools). Encoding
and decoding then use plain integer bit operations, cheaper than cantools' own
``encode``/``decode`` per tick (docs/decisions/2026-12-17-transport-waits.md).

Every frame is 8 bytes::

    bytes 0-5   payload (48 bits)
    byte 6      COUNTER (bits 48-51): alive counter, +1 mod 16 per transmission of this ID
                SEQ_FRAG (bits 52-55): low 4 bits of the message's seq
    byte 7      CRC: CRC-8/SAE-J1850 over the frame ID (2 bytes, little-endian) and bytes 0-6,
                XORed with the run's key byte (:func:`key_byte`; 0, the plain CRC, without a key)

A Command is ``CMD_HDR`` (seq, n, t_mono_ns bits 48-55), ``CMD_TMONO`` (t_mono_ns bits
0-47), ``CMD_REF`` (state_seq) and ``ceil(n/2)`` ``CMD_U`` frames; a State is
``STATE_HDR`` (seq, n, failsafe, t_mono_ns bits 48-55), ``STATE_TMONO``, ``STATE_TSIM``
(t_sim_ns) and ``ceil(n/2)`` ``STATE_X`` frames. Command IDs (0x080-) are below State
IDs (0x100-) so a command wins arbitration. Vector values are signed 24-bit fixed
point, 1e-4 per bit (0.1 mm for positions, 1e-4 rad for angles), range ±838.8607;
a value outside the range is refused with :class:`MessageError`, never saturated.
Integer fields are exact: t_mono_ns up to 2^56 ns (2.28 years of uptime), t_sim_ns up
to 2^48 ns (78 h of simulated time).

The receiver (:class:`Reassembler`) rejects and counts, by reason: ``unknown_id``
(an ID not in the DBC, or an extended one), ``wrong_direction`` (a frame this end
sends, not receives), ``bad_dlc`` (not 8 bytes), ``bad_crc``, ``bad_counter`` (an alive
counter repeating the previous one of its ID: a stale or replayed frame),
``remote_frame`` / ``error_frame``, ``bad_length`` (more values than the layout
carries), ``bad_seq_frag``, ``bad_field``, and ``incomplete`` (a message some of whose
frames never arrived). Counter jumps (frames lost on the way) are counted, not
rejected. With a run key, a frame whose CRC is right for the plain DBC but not for
the key is ``foreign``: a node that speaks the DBC but is not this run's other end
(another rig on the same bus, a tool replaying frames). A bus has no real
authentication: one key byte only keeps apart nodes that do not know it; a node that
can read the bus can find it from one frame.
"""

from __future__ import annotations

import collections
import logging
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

from transport import dbc
from transport.dbc import DBC_PATH, CanSignals, build_database
from transport.messages import Command, DecodeError, MessageError, State

log = logging.getLogger(__name__)

FRAME_BYTES = 8
MAX_PARTIALS = 4  # messages being reassembled at once; older ones are given up as incomplete
STALE_AFTER = 2  # a partial message is given up once this many others completed after it began


def _crc8_table() -> tuple[int, ...]:
    table = []
    for byte in range(256):
        crc = byte
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1D) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
        table.append(crc)
    return tuple(table)


_CRC8 = _crc8_table()


def crc8_j1850(data: bytes, crc: int = 0xFF) -> int:
    """CRC-8/SAE-J1850: poly 0x1D, init 0xFF, no reflection, xorout 0xFF (check "123456789" -> 0x4B)."""
    for byte in data:
        crc = _CRC8[crc ^ byte]
    return crc ^ 0xFF


def key_byte(key: bytes) -> int:
    """The byte a run's key XORs into every frame's CRC: never 0 for a non-empty key."""
    if not key:
        return 0
    return key[0] or 0xA5


def frame_crc(frame_id: int, first7: bytes) -> int:
    """The CRC signal of a frame: over its ID (2 bytes, little-endian) then data bytes 0-6."""
    crc = _CRC8[0xFF ^ (frame_id & 0xFF)]
    crc = _CRC8[crc ^ ((frame_id >> 8) & 0xFF)]
    for byte in first7:
        crc = _CRC8[crc ^ byte]
    return crc ^ 0xFF


@dataclass(frozen=True, slots=True)
class Sig:
    """One DBC signal: little-endian, ``length`` bits from bit ``start`` of the 64-bit frame."""

    name: str
    start: int
    length: int
    signed: bool
    scale: float
    offset: float
    minimum: float | None
    maximum: float | None

    @property
    def mask(self) -> int:
        return (1 << self.length) - 1

    @property
    def raw_lo(self) -> int:
        return -(1 << (self.length - 1)) if self.signed else 0

    @property
    def raw_hi(self) -> int:
        return (1 << (self.length - 1)) - 1 if self.signed else (1 << self.length) - 1

    def get(self, word: int) -> int:
        raw = (word >> self.start) & self.mask
        if self.signed and raw >> (self.length - 1):
            raw -= 1 << self.length
        return raw

    def put(self, raw: int) -> int:
        return (raw & self.mask) << self.start


@dataclass(frozen=True)
class MessageLayout:
    """How one message type maps onto frames."""

    msg_type: type
    hdr_id: int
    tmono_id: int
    third_id: int  # CMD_REF (state_seq) or STATE_TSIM (t_sim_ns)
    value_ids: tuple[int, ...]
    seq: Sig
    n: Sig
    failsafe: Sig | None
    t_mono_hi: Sig
    t_mono_lo: Sig
    third: Sig
    values: tuple[Sig, ...]  # in vector order, two per value frame
    max_values: int

    @property
    def ids(self) -> tuple[int, ...]:
        return (self.hdr_id, self.tmono_id, self.third_id, *self.value_ids)

    def ids_for(self, n_values: int) -> tuple[int, ...]:
        return (self.hdr_id, self.tmono_id, self.third_id, *self.value_ids[: (n_values + 1) // 2])


class CanCodec:
    """The frame layouts of a DBC, compiled from cantools' reading of it: the shipped
    :data:`DBC_PATH` (generic ``X0 .. X15``, ``U0 .. U5``), another DBC file, or a task's
    DBC made from its :class:`~transport.dbc.CanSignals` (:mod:`transport.dbc`).

    Which frames carry which values is told by position, not by name: the header frames
    by their names, the value frames are those whose IDs follow ``CMD_REF`` / ``STATE_TSIM``
    one by one (:func:`transport.dbc.value_frames`), two values each (the last may carry
    one), in start-bit order. A DBC that breaks the layout is refused with ValueError."""

    def __init__(self, source: Path | str | CanSignals = DBC_PATH) -> None:
        import cantools  # heavy; only links and tests need it

        if isinstance(source, CanSignals):
            self.dbc_path = None
            self.name = f"the DBC of task {source.task}"
            db = build_database(source)
        else:
            self.dbc_path = Path(source)
            self.name = self.dbc_path.name
            try:
                db = cantools.database.load_file(str(self.dbc_path))
            except (OSError, cantools.database.UnsupportedDatabaseFormatError) as exc:
                raise ValueError(f"DBC file {self.dbc_path}: cannot be read ({exc})") from None
        self.db = db
        self.command = self._layout(db, Command, "CMD_HDR", "CMD_TMONO", "CMD_REF", "STATE_SEQ", "N_U")
        self.state = self._layout(db, State, "STATE_HDR", "STATE_TMONO", "STATE_TSIM", "T_SIM_NS", "N_X")
        self.counter = self._sig(db, "STATE_HDR", "COUNTER")
        self.seq_frag = self._sig(db, "STATE_HDR", "SEQ_FRAG")
        self.crc = self._sig(db, "STATE_HDR", "CRC")
        if (self.counter.start, self.seq_frag.start, self.crc.start) != (48, 52, 56) or self.crc.length != 8:
            raise ValueError(f"DBC {self.name}: COUNTER/SEQ_FRAG/CRC must sit in bytes 6-7 of every frame")
        laid_out = set(self.command.ids) | set(self.state.ids)
        for frame in db.messages:
            if frame.length != FRAME_BYTES or frame.is_extended_frame:
                raise ValueError(f"DBC {self.name}: frame {frame.name} must be a standard 8-byte frame")
            if frame.frame_id not in laid_out:
                raise ValueError(f"DBC {self.name}: frame {frame.name} (0x{frame.frame_id:03X}) is in neither layout; "
                                 "expected value frames to follow CMD_REF / STATE_TSIM, one ID after the other")
            for name, ref in (("COUNTER", self.counter), ("SEQ_FRAG", self.seq_frag), ("CRC", self.crc)):
                if self._sig(db, frame.name, name) != ref:
                    raise ValueError(f"DBC {self.name}: {frame.name}.{name} differs from STATE_HDR.{name}")
        self.names = {frame.frame_id: frame.name for frame in db.messages}

    @staticmethod
    def _sig(db, frame_name: str, signal_name: str) -> Sig:
        try:
            s = db.get_message_by_name(frame_name).get_signal_by_name(signal_name)
        except KeyError:
            raise ValueError(f"the DBC has no signal {frame_name}.{signal_name}") from None
        if s.byte_order != "little_endian" or s.is_float:
            raise ValueError(f"DBC signal {frame_name}.{signal_name}: expected a little-endian integer signal")
        return Sig(s.name, s.start, s.length, s.is_signed, s.scale, s.offset, s.minimum, s.maximum)

    def _layout(self, db, msg_type, hdr, tmono, third, third_sig, n_sig) -> MessageLayout:
        try:
            value_frames = dbc.value_frames(db, third)
        except KeyError:
            raise ValueError(f"DBC {self.name}: has no frame {third}") from None
        values = []
        for k, frame in enumerate(value_frames):
            sigs = sorted((s for s in frame.signals if s.name not in dbc.TRAILER), key=lambda s: s.start)
            last = k == len(value_frames) - 1
            if not (len(sigs) == 2 or (last and len(sigs) == 1)) or any(s.start + s.length > 48 for s in sigs):
                raise ValueError(f"DBC {self.name}: value frame {frame.name} carries {[s.name for s in sigs]}; expected "
                                 "two value signals in bytes 0-5 (one in the last value frame)")
            values += [self._sig(db, frame.name, s.name) for s in sigs]
        n = self._sig(db, hdr, n_sig)
        hi, lo = self._sig(db, hdr, "T_MONO_NS_HI"), self._sig(db, tmono, "T_MONO_NS_LO")
        if hi.scale != 2**lo.length or hi.offset or lo.scale != 1 or lo.offset:
            raise ValueError(f"DBC {self.name}: T_MONO_NS_HI must scale by 2**{lo.length} over an unscaled T_MONO_NS_LO")
        max_values = min(len(values), int(n.maximum) if n.maximum is not None else n.raw_hi)
        return MessageLayout(
            msg_type=msg_type,
            hdr_id=db.get_message_by_name(hdr).frame_id,
            tmono_id=db.get_message_by_name(tmono).frame_id,
            third_id=db.get_message_by_name(third).frame_id,
            value_ids=tuple(m.frame_id for m in value_frames),
            seq=self._sig(db, hdr, "SEQ"),
            n=n,
            failsafe=self._sig(db, hdr, "FAILSAFE") if msg_type is State else None,
            t_mono_hi=hi,
            t_mono_lo=lo,
            third=self._sig(db, third, third_sig),
            values=tuple(values),
            max_values=max_values,
        )

    def layout_for(self, msg_type: type) -> MessageLayout:
        if msg_type is State:
            return self.state
        if msg_type is Command:
            return self.command
        raise TypeError(f"expected State or Command, got {msg_type!r}")

    # -- encoding --------------------------------------------------------------------
    def payloads(self, msg: State | Command) -> list[tuple[int, int]]:
        """The frames of ``msg`` as (frame ID, 64-bit word without COUNTER and CRC).

        Raises MessageError when a field does not fit its signal (the message is refused
        rather than sent with a wrong value).
        """
        lay = self.layout_for(type(msg))
        if type(msg) is State:
            values, vec_name, third = msg.x, "x", msg.t_sim_ns
        else:
            values, vec_name, third = msg.u, "u", msg.state_seq
        n = len(values)
        if n > lay.max_values:
            raise MessageError(f"{vec_name} has {n} values: the CAN layout ({self.name}) carries at most {lay.max_values}")
        t_mono = msg.t_mono_ns
        lo_bits = lay.t_mono_lo.length
        if t_mono >> (lo_bits + lay.t_mono_hi.length):
            raise MessageError(f"t_mono_ns={t_mono}: above the {lo_bits + lay.t_mono_hi.length}-bit range of the CAN layout")
        if not lay.third.raw_lo <= third <= lay.third.raw_hi:
            name = "t_sim_ns" if type(msg) is State else "state_seq"
            raise MessageError(f"{name}={third}: outside [0, {lay.third.raw_hi}] of CAN signal {lay.third.name}")
        frag = self.seq_frag.put(msg.seq & 0xF)
        hdr = lay.seq.put(msg.seq) | lay.n.put(n) | lay.t_mono_hi.put(t_mono >> lo_bits)
        if lay.failsafe is not None and msg.failsafe:
            hdr |= lay.failsafe.put(1)
        out = [
            (lay.hdr_id, hdr | frag),
            (lay.tmono_id, lay.t_mono_lo.put(t_mono) | frag),
            (lay.third_id, lay.third.put(third) | frag),
        ]
        word = 0
        for i, v in enumerate(values):
            sig = lay.values[i]
            raw = round((v - sig.offset) / sig.scale)
            if not sig.raw_lo <= raw <= sig.raw_hi:
                lo = sig.raw_lo * sig.scale + sig.offset
                hi = sig.raw_hi * sig.scale + sig.offset
                raise MessageError(f"{vec_name}[{i}]={v!r}: outside the CAN signal range [{lo:.4f}, {hi:.4f}] of {sig.name}")
            word |= sig.put(raw)
            if i % 2 == 1 or i == n - 1:
                out.append((lay.value_ids[i // 2], word | frag))
                word = 0
        return out

    def seal(self, frame_id: int, word: int, counter: int, key: int = 0) -> bytes:
        """The 8 data bytes of a frame: payload word plus alive counter and CRC (XOR ``key``, a :func:`key_byte`)."""
        first7 = (word | self.counter.put(counter)).to_bytes(FRAME_BYTES, "little")[:7]
        return first7 + bytes((frame_crc(frame_id, first7) ^ key,))

    def encode(self, msg: State | Command, counters: dict[int, int], key: int = 0) -> list[tuple[int, bytes]]:
        """The frames of ``msg`` as (frame ID, data); advances ``counters`` (frame ID -> last counter)."""
        frames = []
        for frame_id, word in self.payloads(msg):
            counter = (counters.get(frame_id, -1) + 1) & 0xF
            counters[frame_id] = counter
            frames.append((frame_id, self.seal(frame_id, word, counter, key)))
        return frames


@lru_cache(maxsize=4)
def default_codec(dbc_path: str = str(DBC_PATH)) -> CanCodec:
    """The codec of the shipped DBC, built once per process."""
    return CanCodec(dbc_path)


@lru_cache(maxsize=8)
def codec_for(signals: CanSignals | None) -> CanCodec:
    """The codec of a task's DBC (:mod:`transport.dbc`), built once per process; None: the
    shipped generic DBC."""
    return default_codec() if signals is None else CanCodec(signals)


class Reassembler:
    """Turns received frames back into messages of one type, rejecting bad frames.

    ``feed`` returns a complete message or None and never raises for bad input: every
    rejected frame is counted in ``rejected`` by reason (logged at debug level).
    """

    def __init__(self, codec: CanCodec, expect: type, key: int = 0) -> None:
        self.codec = codec
        self.key = key
        self.layout = codec.layout_for(expect)
        other = codec.state if expect is Command else codec.command
        self._own_ids = frozenset(self.layout.ids)
        self._other_ids = frozenset(other.ids)
        self._value_index = {fid: k for k, fid in enumerate(self.layout.value_ids)}
        self._last_counter: dict[int, int] = {}
        # seq fragment -> (messages completed when it began, frame ID -> word)
        self._partials: collections.OrderedDict[int, tuple[int, dict[int, int]]] = collections.OrderedDict()
        self._completed = 0
        self.rejected: collections.Counter[str] = collections.Counter()
        self.frames_ok = 0
        self.counter_jumps = 0
        self.last_error: DecodeError | None = None

    def feed(self, frame_id: int, data: bytes, *, extended: bool = False, remote: bool = False,
             error: bool = False) -> State | Command | None:
        try:
            return self._feed(frame_id, bytes(data), extended, remote, error)
        except DecodeError as exc:
            self.rejected[exc.reason] += 1
            self.last_error = exc
            log.debug("CAN frame rejected: %s", exc)
            return None

    def _give_up(self, frag: int) -> None:
        self._partials.pop(frag, None)
        self.rejected["incomplete"] += 1

    def _feed(self, frame_id: int, data: bytes, extended: bool, remote: bool, error: bool):
        if error:
            raise DecodeError("error_frame", f"error frame 0x{frame_id:X}")
        if remote:
            raise DecodeError("remote_frame", f"remote frame 0x{frame_id:X}: the DBC defines data frames only")
        if extended or frame_id not in self._own_ids:
            if not extended and frame_id in self._other_ids:
                raise DecodeError("wrong_direction", f"frame 0x{frame_id:03X} ({self.codec.names[frame_id]}) is one this end sends")
            kind = "extended" if extended else "standard"
            raise DecodeError("unknown_id", f"{kind} frame ID 0x{frame_id:X} is not in {self.codec.name}")
        name = self.codec.names[frame_id]
        if len(data) != FRAME_BYTES:
            raise DecodeError("bad_dlc", f"frame 0x{frame_id:03X} ({name}) has DLC {len(data)}, the DBC says {FRAME_BYTES}")
        crc = frame_crc(frame_id, data[:7])
        if crc ^ self.key != data[7]:
            if self.key and crc == data[7]:
                raise DecodeError("foreign", f"frame 0x{frame_id:03X} ({name}): a valid frame not sealed with this run's key")
            raise DecodeError("bad_crc", f"frame 0x{frame_id:03X} ({name}): CRC mismatch, the frame was corrupted")
        word = int.from_bytes(data, "little")
        counter = self.codec.counter.get(word)
        last = self._last_counter.get(frame_id)
        if last is not None:
            if counter == last:
                raise DecodeError("bad_counter", f"frame 0x{frame_id:03X} ({name}) repeats alive counter {counter}: stale or replayed")
            if counter != (last + 1) & 0xF:
                self.counter_jumps += 1
        self._last_counter[frame_id] = counter
        self.frames_ok += 1

        frag = self.codec.seq_frag.get(word)
        entry = self._partials.get(frag)
        if entry is not None and frame_id in entry[1]:
            self._give_up(frag)  # a newer message with the same seq fragment: the old one never completed
            entry = None
        if entry is None:
            entry = self._partials[frag] = (self._completed, {})
            while len(self._partials) > MAX_PARTIALS:
                self._give_up(next(iter(self._partials)))
        partial = entry[1]
        partial[frame_id] = word
        lay = self.layout
        hdr = partial.get(lay.hdr_id)
        if hdr is None:
            return None
        n = lay.n.get(hdr)
        if n > lay.max_values:
            del self._partials[frag]
            raise DecodeError("bad_length", f"{self.codec.names[lay.hdr_id]} announces {n} values, the layout carries {lay.max_values}")
        n_value_frames = (n + 1) // 2
        for fid in partial:
            k = self._value_index.get(fid)
            if k is not None and k >= n_value_frames:
                del self._partials[frag]
                raise DecodeError("bad_length", f"{self.codec.names[fid]} arrived but the message has only {n} values")
        if len(partial) < 3 + n_value_frames or lay.tmono_id not in partial or lay.third_id not in partial:
            return None
        del self._partials[frag]
        self._completed += 1
        # one sender's frames arrive in order: a message begun before two later ones completed lost frames
        for old in [f for f, (born, _) in self._partials.items() if self._completed - born >= STALE_AFTER]:
            self._give_up(old)
        return self._build(partial, hdr, n, frag)

    def _build(self, partial: dict[int, int], hdr: int, n: int, frag: int):
        lay = self.layout
        seq = lay.seq.get(hdr)
        if seq & 0xF != frag:
            raise DecodeError("bad_seq_frag", f"SEQ {seq} does not end in the frames' SEQ_FRAG {frag}")
        t_mono = (lay.t_mono_hi.get(hdr) << lay.t_mono_lo.length) | lay.t_mono_lo.get(partial[lay.tmono_id])
        third = lay.third.get(partial[lay.third_id])
        values = []
        for i in range(n):
            sig = lay.values[i]
            values.append(sig.get(partial[lay.value_ids[i // 2]]) * sig.scale + sig.offset)
        try:
            if lay.msg_type is State:
                return State(seq=seq, t_mono_ns=t_mono, t_sim_ns=third, x=values, failsafe=bool(lay.failsafe.get(hdr)))
            return Command(seq=seq, t_mono_ns=t_mono, state_seq=third, u=values)
        except MessageError as exc:
            raise DecodeError("bad_field", str(exc)) from None


# -- CAN profiles ----------------------------------------------------------------------
# A profile is how a run's messages become frames on one bus: the DBC above, or the bus a
# deployed multirotor carries (DroneCAN, :mod:`transport.dronecan`; Cyphal/UDRAL would be a
# third). A CAN link opens one end of its profile (:func:`open_profile`) and uses nothing
# else of it: the interface is :class:`ProfileEnd`.
PROFILES: dict[str, str] = {
    "dbc": "transport.can_codec:DbcEnd",
    "dronecan": "transport.dronecan.profile:DroneCanEnd",
}


class ProfileEnd:
    """One end (the plant's or the controller's) of a CAN profile.

    ``prepare(msg)``: encode in the caller's thread, raising MessageError for what the
    profile cannot carry; ``frames(prepared)``: the frames to put on the wire now, as
    (CAN ID, data, extended), advancing what advances per transmission (alive counters,
    transfer IDs); ``feed(...)``: one received frame, returning a complete message or None,
    never raising for bad input (rejected frames are counted in ``rejected`` by reason);
    ``heartbeat()``: the frames the end publishes every ``heartbeat_period_s`` on its own
    (None: nothing); ``stats()``: the profile's counters for the link's statistics.
    """

    name = "base"
    heartbeat_period_s: float | None = None

    def __init__(self, role: str, key: bytes, can_cfg) -> None:
        self.role = role

    def prepare(self, msg: State | Command):  # pragma: no cover - abstract
        raise NotImplementedError

    def frames(self, prepared) -> list[tuple[int, bytes, bool]]:  # pragma: no cover - abstract
        raise NotImplementedError

    def feed(self, frame_id: int, data: bytes, *, extended: bool = False, remote: bool = False,
             error: bool = False) -> State | Command | None:  # pragma: no cover - abstract
        raise NotImplementedError

    def heartbeat(self, health_warning: bool = False) -> list[tuple[int, bytes, bool]]:
        return []

    def stats(self) -> dict:  # pragma: no cover - abstract
        raise NotImplementedError


class DbcEnd(ProfileEnd):
    """The project's DBC (this module): standard 8-byte frames, CRC keyed with the run's key byte;
    the task's DBC when ``can_cfg.signals`` names the task's signals (:mod:`transport.dbc`),
    else the generic ``hil.dbc`` (the same wire either way)."""

    name = "dbc"

    def __init__(self, role: str, key: bytes, can_cfg=None) -> None:
        super().__init__(role, key, can_cfg)
        self.codec = codec_for(getattr(can_cfg, "signals", None))
        log.info("%s end: frames laid out by %s", role, self.codec.name)
        self._counters: dict[int, int] = {}
        self._key_byte = key_byte(key)
        self._reasm = Reassembler(self.codec, Command if role == "plant" else State, self._key_byte)

    def prepare(self, msg):
        return self.codec.payloads(msg)

    def frames(self, prepared):
        out = []
        for frame_id, word in prepared:
            counter = (self._counters.get(frame_id, -1) + 1) & 0xF
            self._counters[frame_id] = counter
            out.append((frame_id, self.codec.seal(frame_id, word, counter, self._key_byte), False))
        return out

    def feed(self, frame_id, data, *, extended=False, remote=False, error=False):
        return self._reasm.feed(frame_id, data, extended=extended, remote=remote, error=error)

    @property
    def rejected(self):
        return self._reasm.rejected

    def stats(self) -> dict:
        return {"frames_received": self._reasm.frames_ok, "counter_jumps": self._reasm.counter_jumps}


def open_profile(name: str, role: str, key: bytes, can_cfg=None) -> ProfileEnd:
    """``role``'s end of the CAN profile ``name`` (one of :data:`PROFILES`)."""
    import importlib

    if name not in PROFILES:
        raise ValueError(f"can profile {name!r}: expected one of {', '.join(PROFILES)}")
    module, _, cls = PROFILES[name].partition(":")
    return getattr(importlib.import_module(module), cls)(role, key, can_cfg)


def account(frames, key: bytes) -> collections.Counter:
    """Whose are the frames of a bus capture, judged by the run's ``key`` alone (so a sender
    that died before it could name itself is still ours): ``frames`` yields (CAN ID,
    extended, data) in wire order. Counts ``ours`` (sealed with the key), ``foreign`` (not
    a DBC frame, or a valid DBC frame not sealed with the key), ``corrupt`` (a DBC frame
    whose CRC is right for no key: noise, or a rig with another key) and ``replayed``
    (sealed with the key but repeating what was already on the bus: a frame identical to
    one of the last 15 of its ID, which a fresh one cannot be with the 4-bit alive counter,
    or any frame of a message whose header repeats a seq already seen)."""
    codec = default_codec()
    kb = key_byte(key)
    hdrs = {codec.command.hdr_id: codec.command, codec.state.hdr_id: codec.state}
    direction = {fid: lay.hdr_id for lay in (codec.command, codec.state) for fid in lay.ids}
    recent: dict[int, collections.deque] = {}
    seen: dict[int, set] = {hdr: set() for hdr in hdrs}
    replaying: dict[int, int | None] = {hdr: None for hdr in hdrs}  # direction -> SEQ_FRAG of a replayed message
    out: collections.Counter[str] = collections.Counter()
    for frame_id, extended, data in frames:
        data = bytes(data)
        if extended or frame_id not in direction or len(data) != FRAME_BYTES:
            out["foreign"] += 1
            continue
        crc = frame_crc(frame_id, data[:7])
        if crc ^ kb != data[7]:
            out["foreign" if kb and crc == data[7] else "corrupt"] += 1
            continue
        word = int.from_bytes(data, "little")
        frag, hdr = codec.seq_frag.get(word), direction[frame_id]
        window = recent.setdefault(frame_id, collections.deque(maxlen=15))
        replay = data in window
        if frame_id == hdr:
            seq = hdrs[hdr].seq.get(word)
            replaying[hdr] = frag if seq in seen[hdr] else None
            replay = replay or replaying[hdr] is not None
            seen[hdr].add(seq)
        elif replaying[hdr] == frag:
            replay = True
        window.append(data)
        out["replayed" if replay else "ours"] += 1
    return out
