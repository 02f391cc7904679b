"""The link contract: its configuration, the :class:`Link` protocol and the shared machinery.

One small protocol (as python-can hides adapters behind ``can.Bus``)::

    with open_link(LinkConfig(kind="zenoh"), role="plant") as link:
        link.send(State(...))               # never blocks on faults or the network
        cmd = link.recv(timeout_s=0.01)     # next valid Command, or None on timeout
        link.stats()                        # counters (see Link.stats)

``kind`` selects what carries the messages:

* ``"zenoh"``: both directions over Eclipse Zenoh (:mod:`transport.zenoh_link`);
* ``"can"``: both directions as DBC frames on a python-can bus (:mod:`transport.can_link`);
* ``"both"``: the hardware-like split: State over Zenoh (the network), Command over
  CAN (the actuator bus);
* ``"shm"``: both directions through shared memory on one host (:mod:`transport.shm_link`):
  the Zenoh link's payloads and faults on a shorter path.

The kinds are registered in :mod:`transport.links` (``BACKENDS``), which opens them.

The plant sends :class:`~transport.messages.State` and receives
:class:`~transport.messages.Command`; the controller the reverse. Faults
(:mod:`transport.faults`) apply on each sending side. On receipt a malformed payload
is rejected and counted by reason, never returned, and a duplicate (a seq already
seen) is dropped and counted (:mod:`transport.sequence`).
"""

from __future__ import annotations

import collections
from collections.abc import Mapping
import logging
import re
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Protocol

from transport.dbc import CanSignals
from transport.faults import FaultConfig, FaultInjector
from transport.messages import Command, MessageError, State
from transport.sequence import DUPLICATE, SeqTracker

log = logging.getLogger(__name__)

KINDS = ("zenoh", "can", "both", "shm")
ROLES = ("plant", "controller")
_RIG = re.compile(r"^[A-Za-z0-9_-]{1,64}$")


def _check_port(name: str, port: object, lo: int) -> None:
    if isinstance(port, bool) or not isinstance(port, int) or not lo <= port <= 65535:
        raise ValueError(f"{name}={port!r}: expected a TCP port in [{lo}, 65535]")


@dataclass(frozen=True)
class ZenohConfig:
    """Zenoh session settings.

    port:         the plant listens on ``PROTOCOL/HOST:port``; the controller connects there.
                  Multicast and gossip scouting are off, so nothing reaches another address.
    host:         the plant's address: 127.0.0.1, or the address its node listens on when
                  the controller runs on another host (hil.lifecycle.node).
    protocol:     ``"tcp"`` (nothing lost on a cut link, the queued samples then arrive late,
                  after TCP's retransmission backoff) or ``"udp"`` (best effort: what a cut
                  loses is lost, and the stream resumes as soon as the link is back).
    lease_ms:     the session's lease (how long a silent link lives); 0: Zenoh's default
                  (10 s). With UDP a dead link is only noticed when the lease runs out, and a
                  lease shorter than a cut ends the session: 1000 ms recovered a 200 ms cut
                  at once across a veth (benchmarks/zenoh_link_cut.py).
    user_config:  a run's user configuration (a parsed Zenoh JSON5 file, ``hil run
                  --zenoh-config``), laid under this endpoint: its settings are kept, the
                  loopback defaults fill in what it does not set, and its endpoints are
                  replaced by ``PROTOCOL/HOST:port`` (:func:`transport.zenoh_link.overlay`).
                  Both ends get the same content, so they agree on the transport settings.
    config_file:  a Zenoh JSON5 config file used *instead* of all of the above (a library
                  user's: it names its own endpoints). Each process passes its own file;
                  both must agree on the transport settings (the default enables
                  ``transport.unicast.lowlatency`` with QoS off).
    """

    port: int = 7447
    config_file: str | Path | None = None
    host: str = "127.0.0.1"
    protocol: str = "tcp"
    lease_ms: int = 0
    user_config: Mapping | None = None

    def __post_init__(self) -> None:
        _check_port("zenoh.port", self.port, 1)
        if self.config_file is not None and not isinstance(self.config_file, (str, Path)):
            raise ValueError(f"zenoh.config_file={self.config_file!r}: expected a path to a JSON5 file or None")
        if self.user_config is not None and not isinstance(self.user_config, Mapping):
            raise ValueError(f"zenoh.user_config={self.user_config!r}: expected a Zenoh configuration as a mapping or None")
        if self.user_config is not None and self.config_file is not None:
            raise ValueError("zenoh.user_config and zenoh.config_file: expected one (the file replaces everything)")


def check_node_ids(plant: object, controller: object) -> None:
    """ValueError unless both are DroneCAN node IDs (1-127) and differ."""
    for name, v in (("plant_node_id", plant), ("controller_node_id", controller)):
        if isinstance(v, bool) or not isinstance(v, int) or not 1 <= v <= 127:
            raise ValueError(f"{name}={v!r}: expected a DroneCAN node ID in 1..127")
    if plant == controller:
        raise ValueError(f"plant_node_id={plant!r}: the same as controller_node_id; expected two different DroneCAN node IDs")


@dataclass(frozen=True)
class CanConfig:
    """python-can bus settings: the bus is ``can.Bus(interface=..., channel=..., **options)``.

    interface:  any python-can interface name (``socketcand`` for the virtual bus,
                ``socketcan`` for a kernel vcan0/can0, ``virtual`` in one process...).
    channel:    the interface's channel (``vcan0``).
    host, port: where the socketcand server listens; passed only when interface is
                ``socketcand`` (``tcp_tune=True`` is added unless options say otherwise).
    options:    further keyword arguments for ``can.Bus``.
    profile:    how messages become frames: ``dbc`` (the project's DBC) or ``dronecan``
                (:mod:`transport.can_codec` ``PROFILES``).
    plant_node_id, controller_node_id: the two DroneCAN nodes (1-127, different).
    cmd_lo, cmd_hi: the command box, which DroneCAN's unitless actuator commands scale to.
    signals:    the task's names, units and command box for the ``dbc`` profile's DBC
                (:class:`transport.dbc.CanSignals`; :mod:`transport.dbc` makes the DBC);
                None: the generic ``hil.dbc``. The wire is the same either way.
    record:     a python-can log file (``.log``, candump -L) this end writes every frame it
                sends and receives into, stamped with its own CLOCK_MONOTONIC
                (:mod:`transport.can_link`); "" none.
    """

    interface: str = "socketcand"
    channel: str = "vcan0"
    host: str = "127.0.0.1"
    port: int = 29536
    options: dict = field(default_factory=dict)
    profile: str = "dbc"
    plant_node_id: int = 10
    controller_node_id: int = 20
    cmd_lo: tuple[float, ...] = ()
    cmd_hi: tuple[float, ...] = ()
    signals: CanSignals | None = None
    record: str = ""

    def __post_init__(self) -> None:
        check_node_ids(self.plant_node_id, self.controller_node_id)
        if self.signals is not None and not isinstance(self.signals, CanSignals):
            raise ValueError(f"can.signals={self.signals!r}: expected a transport.dbc.CanSignals or None")
        if not isinstance(self.interface, str) or not self.interface:
            raise ValueError(f"can.interface={self.interface!r}: expected a python-can interface name such as 'socketcand'")
        if not isinstance(self.channel, str) or not self.channel:
            raise ValueError(f"can.channel={self.channel!r}: expected a channel name such as 'vcan0'")
        if not isinstance(self.host, str) or not self.host:
            raise ValueError(f"can.host={self.host!r}: expected a host address such as '127.0.0.1'")
        _check_port("can.port", self.port, 1)
        if not isinstance(self.options, dict) or not all(isinstance(k, str) for k in self.options):
            raise ValueError(f"can.options={self.options!r}: expected a dict of can.Bus keyword arguments")

    def bus_kwargs(self) -> dict:
        kwargs = dict(self.options)
        if self.interface == "socketcand":
            kwargs.setdefault("host", self.host)
            kwargs.setdefault("port", self.port)
            kwargs.setdefault("tcp_tune", True)  # without it Nagle + delayed ACKs hold frames (docs/decisions/)
        return kwargs


@dataclass(frozen=True)
class ShmConfig:
    """Shared-memory link settings (:mod:`transport.shm_link`).

    segment_bytes:  the largest payload one sample holds; a longer one is refused on send
                    (the default holds the longest message the codec makes).
    poll_s:         half the bounded window in which a receiver polls before it blocks; the
                    window opens this long before the next expected message.
    buffer:         samples a receiver keeps unread before the oldest is lost.
    """

    segment_bytes: int = 24 + 8 * 32 + 12  # transport.zenoh_codec.encoded_size(MAX_VECTOR)
    poll_s: float = 200e-6
    buffer: int = 16

    def __post_init__(self) -> None:
        if isinstance(self.segment_bytes, bool) or not isinstance(self.segment_bytes, int) or not 36 <= self.segment_bytes <= 1 << 20:
            raise ValueError(f"shm.segment_bytes={self.segment_bytes!r}: expected bytes in [36, 1048576] (36: an empty message)")
        if not isinstance(self.poll_s, (int, float)) or not 0.0 <= self.poll_s <= 0.01:
            raise ValueError(f"shm.poll_s={self.poll_s!r}: expected seconds in [0, 0.01] (a bounded poll)")
        if isinstance(self.buffer, bool) or not isinstance(self.buffer, int) or not 1 <= self.buffer <= 1024:
            raise ValueError(f"shm.buffer={self.buffer!r}: expected a sample count in [1, 1024]")


@dataclass(frozen=True)
class LinkConfig:
    """Which link carries the messages of one rig, and what goes wrong on it.

    kind:    ``"zenoh"``, ``"can"``, ``"both"`` (State over Zenoh, Command over CAN) or
             ``"shm"`` (shared memory, both ends on this host).
    rig:     names the key expressions ``hil/<rig>/state``, ``hil/<rig>/cmd``
             (letters, digits, ``_`` and ``-``).
    zenoh, can, shm: settings of each transport.
    faults:  faults injected on the sending side (all zero: none).
    key:     the run's secret (up to 64 bytes) that binds its two ends: Zenoh payloads
             carry a MAC made with it, CAN frames a CRC keyed with its first byte; a
             message without it is refused as ``foreign``. Empty: no binding.
    """

    kind: str = "zenoh"
    rig: str = "default"
    zenoh: ZenohConfig = field(default_factory=ZenohConfig)
    can: CanConfig = field(default_factory=CanConfig)
    shm: ShmConfig = field(default_factory=ShmConfig)
    faults: FaultConfig = field(default_factory=FaultConfig)
    key: bytes = field(default=b"", repr=False)

    def __post_init__(self) -> None:
        if self.kind not in KINDS:
            raise ValueError(f"kind={self.kind!r}: expected one of {', '.join(KINDS)}")
        if not isinstance(self.rig, str) or not _RIG.match(self.rig):
            raise ValueError(f"rig={self.rig!r}: expected 1-64 letters, digits, '_' or '-' (it becomes a Zenoh key chunk)")
        for name, typ in (("zenoh", ZenohConfig), ("can", CanConfig), ("shm", ShmConfig), ("faults", FaultConfig)):
            if not isinstance(getattr(self, name), typ):
                raise ValueError(f"{name}={getattr(self, name)!r}: expected a {typ.__name__}")
        if not isinstance(self.key, bytes) or len(self.key) > 64:
            raise ValueError(f"key: expected at most 64 bytes, got {type(self.key).__name__} of length {len(self.key) if hasattr(self.key, '__len__') else '?'}")


class Link(Protocol):
    """What every link offers (the plant and controller loops use nothing else)."""

    kind: str

    def send(self, msg: State | Command) -> None: ...

    def recv(self, timeout_s: float | None = None) -> State | Command | None: ...

    def stats(self) -> dict: ...

    def interrupt(self) -> None: ...

    def close(self) -> None: ...

    def __enter__(self) -> "Link": ...

    def __exit__(self, *exc) -> None: ...


def _types(role: str) -> tuple[type, type]:
    if role not in ROLES:
        raise ValueError(f"role={role!r}: expected 'plant' or 'controller'")
    return (State, Command) if role == "plant" else (Command, State)


class LinkBase:
    """Shared machinery: type checks, faults on send, decoding and seq tracking on receive.

    A subclass provides ``_prepare(msg)`` (encode in the caller's thread; may raise
    MessageError), ``_transmit(item, corrupt)`` (put one prepared message on the wire,
    flipping the bit ``corrupt`` selects unless it is None) and
    ``_recv_one(deadline_s)`` (the next decoded message before the monotonic deadline,
    None on timeout; rejected input is counted in ``self.rejected``). A subclass may
    instead override ``send`` / ``recv`` with an equivalent fast path (ZenohLink does).
    """

    kind = "base"
    fault_stream: str | None = None  # the kind the fault streams are named by (``role/kind``); None: ``kind``

    def __init__(self, cfg: LinkConfig, role: str, *, tx: bool = True, rx: bool = True) -> None:
        self.role = role
        self.send_type, self.recv_type = _types(role)
        self.cfg = cfg
        self._tx, self._rx = tx, rx
        self._closed = False
        self.rejected: collections.Counter[str] = collections.Counter()
        self.tracker = SeqTracker()
        self.counts = {"sent": 0, "transmitted": 0, "received": 0}
        self._injector = FaultInjector(cfg.faults, self._transmit_counted, stream=f"{role}/{self.fault_stream or self.kind}") if tx else None
        self._faulty = cfg.faults.active

    # -- sending -----------------------------------------------------------------------
    def send(self, msg: State | Command) -> None:
        """Send ``msg`` (non-blocking). Raises MessageError for a message this end cannot send
        (wrong type, a value outside the CAN layout) and ConnectionError when the transport
        fails; with faults configured, transport failures are counted as transmit_errors."""
        if self._closed:
            raise RuntimeError(f"send on a closed {self.kind} link")
        if self._injector is None:
            raise RuntimeError(f"this {self.kind} link only receives")
        if type(msg) is not self.send_type:
            raise MessageError(f"msg={type(msg).__name__}: the {self.role} sends {self.send_type.__name__} messages")
        prepared = self._prepare(msg)
        self.counts["sent"] += 1
        if self._faulty:
            self._injector.submit(prepared)
        else:  # the common case: straight onto the wire
            self._put_now(prepared, None)

    def _put_now(self, prepared, corrupt: int | None) -> None:
        try:
            self._transmit(prepared, corrupt)
        except Exception as exc:  # a socket or bus failure, named once here
            raise ConnectionError(f"{self.kind} link ({self.role}): send failed: {exc}") from exc
        self.counts["transmitted"] += 1

    def _transmit_counted(self, item, corrupt: int | None) -> None:
        self._transmit(item, corrupt)
        self.counts["transmitted"] += 1

    def transmit(self, msg: State | Command, corrupt: int | None = None) -> None:
        """Put ``msg`` on the wire now, bypassing this link's own faults, with the bit that
        ``corrupt`` (a random 32-bit value) selects flipped unless it is None. For a channel
        that decides faults itself (the lockstep channel, :mod:`transport.channel`)."""
        if self._closed or self._injector is None or type(msg) is not self.send_type:
            return self.send(msg)  # raises what send raises
        prepared = self._prepare(msg)
        self.counts["sent"] += 1
        self._put_now(prepared, corrupt)

    # -- receiving ---------------------------------------------------------------------
    def recv(self, timeout_s: float | None = None) -> State | Command | None:
        """The next valid, not yet seen message, or None after ``timeout_s`` (None: wait forever)."""
        if self._closed:
            raise RuntimeError(f"recv on a closed {self.kind} link")
        if not self._rx:
            raise RuntimeError(f"this {self.kind} link only sends")
        deadline = None if timeout_s is None else time.monotonic() + max(0.0, timeout_s)
        while True:
            msg = self._recv_one(deadline)
            if msg is None:
                return None
            if self.tracker.accept(msg.seq) == DUPLICATE:
                continue
            self.counts["received"] += 1
            return msg

    def interrupt(self) -> None:
        """End a ``recv`` waiting on this link now, from any thread: it returns None, as on a
        timeout, so a loop told to stop sees it at once. A link that cannot do it (CAN: python-can
        waits out the timeout it was given) leaves the wait to end by its timeout."""

    def _reject(self, reason: str, detail: str) -> None:
        self.rejected[reason] += 1
        log.debug("%s link rejected a payload: %s: %s", self.kind, reason, detail)

    # -- the rest ----------------------------------------------------------------------
    def stats(self) -> dict:
        """Counters: sent (accepted by send), transmitted (copies put on the wire),
        received (delivered by recv), rejected (by reason) and rejected_total, the
        sequence counters (duplicates, gaps, missing, reordered, restarts) and the
        injected faults (fault_dropped, fault_duplicated, fault_corrupted,
        fault_reordered, fault_delayed, transmit_errors)."""
        out = {"kind": self.kind, "role": self.role, **self.counts,
               "rejected": dict(self.rejected), "rejected_total": sum(self.rejected.values()),
               **self.tracker.counts()}
        if self._injector is not None:
            out.update(self._injector.counts)
        return out

    def close(self) -> None:
        if self._closed:
            return
        if self._injector is not None:
            self._injector.close()
        self._closed = True
        self._close()

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # subclass hooks
    def _prepare(self, msg):  # pragma: no cover - abstract
        raise NotImplementedError

    def _transmit(self, item, corrupt: int | None) -> None:  # pragma: no cover - abstract
        raise NotImplementedError

    def _recv_one(self, deadline: float | None):  # pragma: no cover - abstract
        raise NotImplementedError

    def _close(self) -> None:  # pragma: no cover - abstract
        raise NotImplementedError


_SUMMED = ("sent", "transmitted", "received", "rejected_total", "duplicates", "gaps", "missing", "reordered", "restarts", "jumps")


class SplitLink:
    """``kind="both"``: sends over one link and receives over the other."""

    kind = "both"

    def __init__(self, tx_link: LinkBase, rx_link: LinkBase) -> None:
        self.tx_link, self.rx_link = tx_link, rx_link
        self.role = tx_link.role

    def send(self, msg: State | Command) -> None:
        self.tx_link.send(msg)

    def transmit(self, msg: State | Command, corrupt: int | None = None) -> None:
        self.tx_link.transmit(msg, corrupt)

    def recv(self, timeout_s: float | None = None) -> State | Command | None:
        return self.rx_link.recv(timeout_s)

    def interrupt(self) -> None:
        self.rx_link.interrupt()

    def stats(self) -> dict:
        tx, rx = self.tx_link.stats(), self.rx_link.stats()
        out = {"kind": "both", "role": self.role, "send_over": tx["kind"], "recv_over": rx["kind"]}
        for key in _SUMMED:
            out[key] = tx.get(key, 0) + rx.get(key, 0)
        rejected = collections.Counter(tx["rejected"]) + collections.Counter(rx["rejected"])
        out["rejected"] = dict(rejected)
        out.update({k: v for k, v in tx.items() if k.startswith("fault_") or k == "transmit_errors"})
        out[tx["kind"]] = tx
        out[rx["kind"]] = rx
        return out

    def close(self) -> None:
        try:
            self.tx_link.close()
        finally:
            self.rx_link.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()


