"""The DroneCAN profile: a run's State and Command as DroneCAN transfers (docs/dronecan.md).

Mapping (one transfer per message, or two for a command)::

    Command  -> uavcan.equipment.actuator.ArrayCommand (1010): one Command per input axis,
                actuator_id = the axis' index, COMMAND_TYPE_UNITLESS, command_value =
                the input scaled from its box [lo, hi] to [-1, 1], float16 on the wire;
             -> then hil.CommandRef (20801, vendor): seq, state_seq, t_mono_ns and a tag
                keyed with the run's key over the CommandRef and the ArrayCommand payload
                it completes. The plant applies a command only when its CommandRef verifies.
    State    -> hil.State (20800, vendor): seq, t_mono_ns, t_sim_ns, failsafe, keyed tag, x
                as float32[<=32].
    each node-> uavcan.protocol.NodeStatus (341) every second: uptime, health (WARNING while
                the plant applies its failsafe), mode OPERATIONAL.

Priorities (0 is the highest): commands 8, states 12, NodeStatus 24, so a command wins
arbitration over a state, and both over the heartbeats. Quantisation is part of the run:
the plant applies the float16 value of each axis (lo + (v + 1) (hi - lo) / 2), which is
what its received-command log records.

A tag is the first 4 bytes of BLAKE2b keyed with the run's key over the data type ID
(2 bytes, little-endian), the source node ID and the payload with tag 0 (for a
CommandRef, followed by the ArrayCommand payload). Without a key the tag is unkeyed: it
still catches corruption, but any node can make it.
"""

from __future__ import annotations

import collections
import hashlib
import logging
import time

from transport.can_codec import ProfileEnd
from transport.dronecan.dsdl import types
from transport.dronecan.wire import TransferReceiver, message_id, transfer_frames
from transport.messages import Command, DecodeError, MessageError, State

log = logging.getLogger(__name__)

NODE_STATUS = "uavcan.protocol.NodeStatus"
ARRAY_COMMAND = "uavcan.equipment.actuator.ArrayCommand"
STATE = "hil.State"
COMMAND_REF = "hil.CommandRef"
PRIORITY = {ARRAY_COMMAND: 8, COMMAND_REF: 8, STATE: 12, NODE_STATUS: 24}
HEARTBEAT_PERIOD_S = 1.0
UNITLESS = 0  # ArrayCommand's COMMAND_TYPE_UNITLESS
HEALTH_OK, HEALTH_WARNING = 0, 1
TAG_BYTES = 4
T_MONO_BITS, T_SIM_BITS = 56, 48

# task -> what carries its messages (docs/dronecan.md); a task not listed is refused
MAPPINGS: dict[str, str] = {
    "cargo": "commands as ArrayCommand (3 acceleration axes, unitless over the ±3 m/s² box), state as hil.State",
    "ground": "commands as ArrayCommand (2 acceleration axes, unitless over the box), state as hil.State",
    "rendezvous": "commands as ArrayCommand (5 acceleration axes, unitless over the box), state as hil.State",
}


def task_refusal(task: str) -> str | None:
    """Why the dronecan profile cannot carry ``task``'s messages, or None when it can."""
    if task in MAPPINGS:
        return None
    return (f"the dronecan profile has no mapping for task {task!r} (it maps {', '.join(MAPPINGS)}: inputs in a box "
            "as uavcan.equipment.actuator.ArrayCommand); use --can-profile dbc")


def tag(key: bytes, dtid: int, src: int, body: bytes, extra: bytes = b"") -> bytes:
    """A transfer's keyed tag (see the module docstring)."""
    h = hashlib.blake2b(digest_size=TAG_BYTES, key=key)
    h.update(bytes((dtid & 0xFF, dtid >> 8, src)))
    h.update(body)
    h.update(extra)
    return h.digest()


def _with_tag(body: bytes, at: int, value: bytes) -> bytes:
    return body[:at] + value + body[at + TAG_BYTES:]


def _tag_check(key: bytes, dtid: int, src: int, payload: bytes, at: int, extra: bytes = b"") -> str | None:
    """None when ``payload``'s tag is the run's, else the rejection reason: ``foreign`` (a valid
    unkeyed tag: a node that speaks the profile but does not hold the key) or ``bad_tag``."""
    got = payload[at:at + TAG_BYTES]
    body = _with_tag(payload, at, bytes(TAG_BYTES))
    if tag(key, dtid, src, body, extra) == got:
        return None
    return "foreign" if key and tag(b"", dtid, src, body, extra) == got else "bad_tag"


class DroneCanEnd(ProfileEnd):
    """One node of the DroneCAN profile (see the module docstring).

    ``can_cfg`` (a :class:`~transport.link.CanConfig`) gives the two node IDs and the
    command box. A node hears every transfer on the bus; it takes its messages only from
    the other end's node ID, and counts what else it hears (``nodestatus_heard`` per node;
    a transfer from its own node ID, which only another node can have sent, as
    ``node_id_clash`` in ``rejected``, with one warning).
    """

    name = "dronecan"
    heartbeat_period_s = HEARTBEAT_PERIOD_S

    def __init__(self, role: str, key: bytes, can_cfg) -> None:
        super().__init__(role, key, can_cfg)
        self.key = key
        t = types()
        self.t_status, self.t_array, self.t_state, self.t_ref = t[NODE_STATUS], t[ARRAY_COMMAND], t[STATE], t[COMMAND_REF]
        ids = {"plant": can_cfg.plant_node_id, "controller": can_cfg.controller_node_id}
        self.node_id = ids[role]
        self.peer_id = ids["controller" if role == "plant" else "plant"]
        lo, hi = tuple(can_cfg.cmd_lo), tuple(can_cfg.cmd_hi)
        if not lo or len(lo) != len(hi) or not all(h > low for low, h in zip(lo, hi)):
            raise ValueError(f"can profile dronecan: cmd_lo={lo} / cmd_hi={hi}: expected the command box, lo < hi per axis")
        if len(lo) > self.t_array.tail_max:
            raise ValueError(f"can profile dronecan: {len(lo)} input axes, ArrayCommand carries at most {self.t_array.tail_max}")
        self.mid = tuple((h + low) / 2 for low, h in zip(lo, hi))
        self.half = tuple((h - low) / 2 for low, h in zip(lo, hi))
        self.box = (lo, hi)
        self._tids: dict[int, int] = {}
        expects = (self.t_array, self.t_ref) if role == "plant" else (self.t_state,)
        self._rx = TransferReceiver({lay.dtid: lay.crc_seed for lay in (self.t_status, *expects)})
        self._rejected: collections.Counter[str] = collections.Counter()
        self._pending: tuple[bytes, list[float]] | None = None  # the ArrayCommand awaiting its CommandRef
        self.transfers_received = 0
        self.nodestatus_heard: collections.Counter[int] = collections.Counter()
        self._t0 = time.monotonic()
        self._failsafe = False
        self._state_tag_at = self.t_state.offset("tag")
        self._ref_tag_at = self.t_ref.offset("tag")

    # -- sending -------------------------------------------------------------------------
    def prepare(self, msg):
        if type(msg) is State:
            return self._prepare_state(msg)
        return self._prepare_command(msg)

    def _prepare_state(self, msg: State):
        if msg.t_mono_ns >> T_MONO_BITS or msg.t_sim_ns >> T_SIM_BITS:
            raise MessageError(f"t_mono_ns={msg.t_mono_ns} / t_sim_ns={msg.t_sim_ns}: above the {T_MONO_BITS}- / "
                               f"{T_SIM_BITS}-bit fields of {STATE}")
        if len(msg.x) > self.t_state.tail_max:
            raise MessageError(f"x has {len(msg.x)} values: {STATE} carries at most {self.t_state.tail_max}")
        lay = self.t_state
        body = lay.pack((msg.seq, msg.t_mono_ns, msg.t_sim_ns, 1 if msg.failsafe else 0, 0), [(v,) for v in msg.x])
        self._failsafe = msg.failsafe
        return ((lay, _with_tag(body, self._state_tag_at, tag(self.key, lay.dtid, self.node_id, body))),)

    def _prepare_command(self, msg: Command):
        n = len(self.mid)
        if len(msg.u) != n:
            raise MessageError(f"u has {len(msg.u)} values: the run's command box (and its ArrayCommand) has {n} axes")
        items = []
        for i, (u, mid, half) in enumerate(zip(msg.u, self.mid, self.half)):
            v = (u - mid) / half
            if not -1.0 - 1e-9 <= v <= 1.0 + 1e-9:
                raise MessageError(f"u[{i}]={u!r}: outside the input box [{self.box[0][i]}, {self.box[1][i]}] that "
                                   f"{ARRAY_COMMAND} carries as unitless [-1, 1]")
            items.append((i, UNITLESS, min(1.0, max(-1.0, v))))
        if msg.t_mono_ns >> T_MONO_BITS:
            raise MessageError(f"t_mono_ns={msg.t_mono_ns}: above the {T_MONO_BITS}-bit field of {COMMAND_REF}")
        array = self.t_array.pack((), items)
        ref = self.t_ref.pack((msg.seq, msg.state_seq, msg.t_mono_ns, 0))
        ref = _with_tag(ref, self._ref_tag_at, tag(self.key, self.t_ref.dtid, self.node_id, ref, array))
        return ((self.t_array, array), (self.t_ref, ref))

    def frames(self, prepared):
        out = []
        for lay, payload in prepared:
            tid = self._tids.get(lay.dtid, -1) + 1 & 0x1F
            self._tids[lay.dtid] = tid
            can_id = message_id(PRIORITY[lay.full_name], lay.dtid, self.node_id)
            out += [(can_id, data, True) for data in transfer_frames(payload, lay.crc_seed, tid)]
        return out

    def heartbeat(self, health_warning: bool = False):
        health = HEALTH_WARNING if (health_warning or self._failsafe) else HEALTH_OK
        uptime = int(time.monotonic() - self._t0)
        payload = self.t_status.pack((uptime, (health, 0, 0), 0))
        return self.frames(((self.t_status, payload),))

    # -- receiving -----------------------------------------------------------------------
    @property
    def rejected(self) -> collections.Counter:
        return self._rx.rejected + self._rejected

    @property
    def last_error(self):
        return self._rx.last_reason

    def feed(self, frame_id, data, *, extended=False, remote=False, error=False):
        t = self._rx.feed(frame_id, bytes(data), extended=extended, remote=remote, error=error)
        if t is None:
            return None
        if t.src == self.node_id:  # the bus does not echo our own frames: another node has our ID
            if not self._rejected["node_id_clash"]:
                log.warning("dronecan: another node on the bus uses this %s's node ID %d", self.role, self.node_id)
            self._rejected["node_id_clash"] += 1
            return None
        if t.dtid == self.t_status.dtid:
            self.nodestatus_heard[t.src] += 1
            return None
        if t.src != self.peer_id:
            self._rejected["foreign_node"] += 1  # our types from a node that is not the run's other end
            return None
        self.transfers_received += 1
        try:
            if t.dtid == self.t_state.dtid:
                return self._state(t.payload)
            if t.dtid == self.t_array.dtid:
                return self._array(t.payload)
            return self._ref(t.payload)
        except DecodeError as exc:
            self._rejected[exc.reason] += 1
            return None

    def _state(self, payload: bytes) -> State | None:
        lay = self.t_state
        try:
            (seq, t_mono, t_sim, flags, _), items = lay.unpack(payload)
        except MessageError as exc:
            raise DecodeError("bad_length", str(exc)) from None
        why = _tag_check(self.key, lay.dtid, self.peer_id, payload, self._state_tag_at)
        if why:
            raise DecodeError(why, f"{STATE} seq {seq}: tag not made with this run's key")
        try:
            return State(seq=seq, t_mono_ns=t_mono, t_sim_ns=t_sim, x=[v for (v,) in items], failsafe=bool(flags & 1))
        except MessageError as exc:
            raise DecodeError("bad_field", str(exc)) from None

    def _array(self, payload: bytes) -> None:
        try:
            _, items = self.t_array.unpack(payload)
        except MessageError as exc:
            raise DecodeError("bad_length", str(exc)) from None
        if self._pending is not None:
            self._rejected["unbound"] += 1  # an ArrayCommand whose CommandRef never came
        self._pending = None
        n = len(self.mid)
        if len(items) != n or any(a != i or ct != UNITLESS for i, (a, ct, _) in enumerate(items)):
            raise DecodeError("bad_field", f"{ARRAY_COMMAND}: expected actuators 0..{n - 1}, unitless, got "
                              f"{[(a, ct) for a, ct, _ in items]}")
        u = [mid + v * half for (_, _, v), mid, half in zip(items, self.mid, self.half)]
        self._pending = (payload, u)
        return None

    def _ref(self, payload: bytes) -> Command | None:
        lay = self.t_ref
        try:
            (seq, state_seq, t_mono, _), _ = lay.unpack(payload)
        except MessageError as exc:
            raise DecodeError("bad_length", str(exc)) from None
        pending, self._pending = self._pending, None
        if pending is None:
            raise DecodeError("unbound", f"{COMMAND_REF} seq {seq} completes no {ARRAY_COMMAND}")
        why = _tag_check(self.key, lay.dtid, self.peer_id, payload, self._ref_tag_at, pending[0])
        if why:
            raise DecodeError(why, f"{COMMAND_REF} seq {seq}: tag not made with this run's key over its ArrayCommand")
        try:
            return Command(seq=seq, t_mono_ns=t_mono, state_seq=state_seq, u=pending[1])
        except MessageError as exc:
            raise DecodeError("bad_field", str(exc)) from None

    def stats(self) -> dict:
        return {"frames_received": self._rx.frames_ok, "counter_jumps": 0, "transfers_received": self.transfers_received,
                "frames_before_start": self._rx.frames_before_start,
                "node_id": self.node_id, "nodestatus_heard": {str(k): v for k, v in sorted(self.nodestatus_heard.items())}}



def account(frames, key: bytes, node_ids) -> dict:
    """Whose are the frames of a bus capture, judged by the run's ``key`` and node IDs, so a
    sender that died before it could name itself is still ours. ``frames`` yields (CAN ID,
    extended, data) in wire order; ``node_ids`` are the run's two nodes.

    Frame counts: ``ours`` (transfers whose tag the key made, the ArrayCommands their
    CommandRef binds, and NodeStatus from our node IDs), ``replayed`` (tagged with the key
    but repeating a seq already seen, with the ArrayCommand they bind), ``foreign`` (anything
    else that assembles: another node's types, tags not made with the key, an ArrayCommand
    from another node that no CommandRef binds), ``corrupt`` (frames that assemble into no
    transfer: a bad transfer CRC, a broken toggle sequence, a transfer cut off, as when a
    sender dies in the middle of one; and, from our node IDs, an ArrayCommand whose
    CommandRef never came or a CommandRef whose ArrayCommand did not). Also ``transfers`` and
    ``frames_per_transfer`` by type name, and ``nodestatus`` by node ID.
    """
    t = types()
    by_dtid = {lay.dtid: lay for lay in t.values()}
    rx = TransferReceiver({lay.dtid: lay.crc_seed for lay in t.values()})
    ours_ids = set(node_ids)
    out: collections.Counter[str] = collections.Counter()
    transfers: collections.Counter[str] = collections.Counter()
    frames_of: collections.Counter[str] = collections.Counter()
    status: collections.Counter[int] = collections.Counter()
    seen: dict[int, set] = collections.defaultdict(set)
    pending: dict[int, int] = {}  # src -> frames of its ArrayCommand awaiting a CommandRef
    pending_payload: dict[int, bytes] = {}
    total = 0
    state_at, ref_at = t[STATE].offset("tag"), t[COMMAND_REF].offset("tag")
    for can_id, extended, data in frames:
        total += 1
        before = sum(rx.rejected.values())
        tr = rx.feed(can_id, bytes(data), extended=extended)
        lost = sum(rx.rejected.values()) - before
        if lost:
            reason = rx.last_reason
            out["foreign" if reason in ("not_extended", "service", "anonymous", "unknown_type") else "corrupt"] += lost
        if tr is None:
            continue
        lay = by_dtid[tr.dtid]
        transfers[lay.full_name] += 1
        frames_of[lay.full_name] += tr.frames
        if lay.full_name == NODE_STATUS:
            status[tr.src] += 1
            out["ours" if tr.src in ours_ids else "foreign"] += tr.frames
        elif lay.full_name == ARRAY_COMMAND:
            if tr.src in pending:  # bound by no CommandRef
                out["corrupt" if tr.src in ours_ids else "foreign"] += pending[tr.src]
            pending[tr.src], pending_payload[tr.src] = tr.frames, tr.payload
        elif lay.full_name in (STATE, COMMAND_REF):
            bound = pending.pop(tr.src, 0) if lay.full_name == COMMAND_REF else 0
            extra = pending_payload.pop(tr.src, b"") if bound else b""
            at = state_at if lay.full_name == STATE else ref_at
            if lay.full_name == COMMAND_REF and not bound:  # its ArrayCommand was lost: the tag cannot be checked
                out["corrupt" if tr.src in ours_ids else "foreign"] += tr.frames
                continue
            if _tag_check(key, lay.dtid, tr.src, tr.payload, at, extra):
                out["foreign"] += tr.frames + bound
                continue
            seq = int.from_bytes(tr.payload[:4], "little")
            verdict = "replayed" if seq in seen[lay.dtid] else "ours"
            seen[lay.dtid].add(seq)
            out[verdict] += tr.frames + bound
        else:
            out["foreign"] += tr.frames
    for src, n in pending.items():
        out["corrupt" if src in ours_ids else "foreign"] += n
    out["corrupt"] += rx.pending_frames() + rx.frames_before_start
    return {"frames": total, **{k: out[k] for k in ("ours", "foreign", "replayed", "corrupt")},
            "transfers": dict(sorted(transfers.items())),
            "frames_per_transfer": {k: frames_of[k] / n for k, n in sorted(transfers.items())},
            "nodestatus": {str(k): v for k, v in sorted(status.items())}}
