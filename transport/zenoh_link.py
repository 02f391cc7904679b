"""The Zenoh link: State and Command as :mod:`transport.zenoh_codec` payloads over Zenoh pub/sub.

Sessions are peers on loopback by default: the plant listens on
``tcp/127.0.0.1:PORT``, the controller connects to it and listens on nothing;
multicast and gossip scouting are off and ``scouting.delay`` is 0 (without it
``open()`` can block 500 ms). The unicast transport runs in low-latency mode with
QoS off, which shortens a round trip (docs/decisions/2026-12-17-transport-waits.md). A run's
user configuration (``hil run --zenoh-config FILE``, :attr:`ZenohConfig.user_config`) is laid
under the run's endpoint (:func:`overlay`): its settings are kept, the defaults above fill
in only what it does not set, and its endpoints are replaced by the run's. A library user's
``ZenohConfig.config_file`` replaces all of this instead. Either side may start first: the
connecting side retries in the background.

Key expressions: ``hil/<rig>/state`` (plant -> controller) and ``hil/<rig>/cmd``
(controller -> plant). Any peer that reaches the session can publish on them, so
every payload is signed with the run's key (:mod:`transport.zenoh_codec`) and a
payload that is not is refused and counted as ``foreign``.

Receiving uses the subscriber's FIFO channel and its blocking ``recv()``. The Python
API has no ``recv(timeout)``, so a waker thread delivers an empty sample tagged with
a random attachment to our own subscriber (session-local) when a wait's deadline
passes. It costs about what a plain ``recv()`` does, where a Python queue with a
timeout costs more and spinning keeps a core busy while waiting (the comparison:
docs/decisions/2026-12-17-transport-waits.md).

Sending and receiving without faults are the hot path of every control tick, so
:meth:`ZenohLink.send` and :meth:`ZenohLink.recv` do LinkBase's work in one frame each
(same checks, counters and errors); anything else goes through LinkBase.
"""

from __future__ import annotations

import copy
import json
import logging
import os
import threading
import time
from collections.abc import Mapping
from pathlib import Path

from transport.link import LinkBase, LinkConfig, ZenohConfig
from transport.messages import Command, DecodeError, State
from transport.sequence import DUPLICATE
from transport.zenoh_codec import decode, encode

log = logging.getLogger(__name__)

def loopback_config(port: int, listen: bool, host: str = "127.0.0.1", protocol: str = "tcp", lease_ms: int = 0) -> dict:
    """The peer configuration with one explicit endpoint (as a dict for ``zenoh.Config.from_json5``):
    on loopback by default, or the plant's address when the controller is on another host;
    over ``protocol`` (tcp or udp) with the session's lease ``lease_ms`` (0: Zenoh's default)."""
    endpoint = f"{protocol}/[{host}]:{port}" if ":" in host else f"{protocol}/{host}:{port}"
    cfg = {
        "mode": "peer",
        "listen": {"endpoints": [endpoint] if listen else []},
        # Zenoh retries a refused connect after 1 s by default; the controller usually starts
        # before the plant listens, so the first retry would come most of a second late.
        "connect": {"endpoints": [] if listen else [endpoint],
                    "retry": {"period_init_ms": 20, "period_max_ms": 1000, "period_increase_factor": 1.5}},
        "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}, "delay": 0},
        "transport": {"unicast": {"lowlatency": True, "qos": {"enabled": False}}},
    }
    if lease_ms:
        cfg["transport"]["link"] = {"tx": {"lease": int(lease_ms), "keep_alive": 4}}
    if protocol == "udp":  # a session the lease ended is connected again soon after the link is back
        cfg["connect"]["retry"]["period_max_ms"] = 200
    return cfg


def _fill(tree: dict, defaults: dict, path: str = "") -> None:
    """Put into ``tree`` what ``defaults`` sets and ``tree`` does not (recursively), but
    ``transport.unicast``'s ``lowlatency`` and ``qos`` as one: a file that sets either keeps
    both as it says (Zenoh refuses low-latency mode with QoS on)."""
    for key, value in defaults.items():
        here = f"{path}/{key}" if path else key
        if here == "transport/unicast" and isinstance(tree.get(key), dict) and (
                {"lowlatency", "qos"} & set(tree[key])):
            value = {k: v for k, v in value.items() if k not in ("lowlatency", "qos")}
        if key not in tree:
            tree[key] = copy.deepcopy(value)
        elif isinstance(tree[key], dict) and isinstance(value, dict):
            _fill(tree[key], value, here)


def overlay(user: Mapping, port: int, listen: bool, host: str = "127.0.0.1", protocol: str = "tcp",
            lease_ms: int = 0) -> dict:
    """A run's session configuration from the user's (``user``, a parsed Zenoh JSON5 file): the
    user's settings are kept; what it does not set comes from :func:`loopback_config` (peer
    mode, multicast and gossip scouting off, the connect retry, low-latency mode with QoS off,
    the run's lease); and ``listen.endpoints`` / ``connect.endpoints`` are the run's, whatever
    the file says: the plant listens on the agreed endpoint, the controller connects to it."""
    run = loopback_config(port, listen, host, protocol, lease_ms)
    tree = copy.deepcopy(dict(user))
    _fill(tree, run)
    for side in ("listen", "connect"):
        if not isinstance(tree.get(side), dict):
            tree[side] = {}
        tree[side]["endpoints"] = run[side]["endpoints"]
    return tree


def _leaves(tree: Mapping, path: str = ""):
    for key, value in tree.items():
        here = f"{path}/{key}" if path else str(key)
        if isinstance(value, Mapping) and value:
            yield from _leaves(value, here)
        else:
            yield here


def kept_settings(user: Mapping, conf) -> str:
    """The user's settings as the session's configuration ``conf`` holds them (read back from
    it), but the endpoints the run replaced: ``transport/link/tx/lease=4321, ...``."""
    out = []
    for path in _leaves(user):
        if path in ("listen/endpoints", "connect/endpoints"):
            continue
        try:
            out.append(f"{path}={conf.get_json(path)}")
        except Exception:  # a key Zenoh reads back only as part of its parent
            continue
    return ", ".join(out)


def read_user_config(path: str | Path) -> dict:
    """The user's Zenoh JSON5 file (``--zenoh-config``) as a JSON object, checked: a file that
    cannot be read, is not JSON5, or that Zenoh refuses (an unknown key, a bad value) under
    the run's endpoint raises ValueError naming it. Only the launcher reads it; the run
    carries its content to both ends."""
    import json5
    import zenoh

    path = Path(path)
    name = f"zenoh.config_file={str(path)!r}"
    if not path.is_file():
        raise ValueError(f"{name}: no such file")
    try:
        tree = json5.loads(path.read_text())
    except OSError as exc:
        raise ValueError(f"{name}: cannot read it ({exc.strerror})") from None
    except ValueError as exc:
        raise ValueError(f"{name}: not JSON5 ({exc})") from None
    if not isinstance(tree, dict):
        raise ValueError(f"{name}: expected a JSON5 object {{...}}, found {type(tree).__name__}")
    for listen in (True, False):
        try:
            zenoh.Config.from_json5(json.dumps(overlay(tree, 7447, listen)))
        except Exception as exc:  # zenoh raises its own ZError for unknown keys / bad values
            raise ValueError(f"{name}: not a valid Zenoh config ({exc})") from None
    return tree


def session_config(cfg: ZenohConfig, listen: bool):
    """The ``zenoh.Config`` for one side: the user's configuration under the run's endpoint
    (:func:`overlay`), a library user's whole file, or the loopback default."""
    import zenoh

    if cfg.user_config is not None:
        tree = overlay(cfg.user_config, cfg.port, listen, cfg.host, cfg.protocol, cfg.lease_ms)
        try:
            return zenoh.Config.from_json5(json.dumps(tree))
        except Exception as exc:
            raise ValueError(f"zenoh.user_config: not a valid Zenoh config ({exc})") from None
    if cfg.config_file is not None:
        path = Path(cfg.config_file)
        if not path.is_file():
            raise ValueError(f"zenoh.config_file={str(path)!r}: no such file")
        try:
            return zenoh.Config.from_file(str(path))
        except Exception as exc:  # zenoh raises its own ZError for bad JSON5 / unknown keys
            raise ValueError(f"zenoh.config_file={str(path)!r}: not a valid Zenoh config ({exc})") from None
    return zenoh.Config.from_json5(json.dumps(loopback_config(cfg.port, listen, cfg.host, cfg.protocol, cfg.lease_ms)))


def keys(rig: str) -> dict[str, str]:
    return {"state": f"hil/{rig}/state", "cmd": f"hil/{rig}/cmd"}


class _Waker:
    """Ends a blocking ``Subscriber.recv()`` at a deadline by publishing a tagged empty sample locally.

    ``arm(deadline)`` before each blocking wait; there is no disarm: a deadline that
    passes after its wait returned leaves one stale wake-up in the queue, which the next
    wait skips. Waits arm later and later deadlines, so the thread sleeps until the
    earliest one it was told of, finds a later one and sleeps again (about one wake-up
    per timeout period), and is notified only when a deadline comes earlier than that.
    """

    def __init__(self, session, key: str) -> None:
        import zenoh

        self.tag = os.urandom(16)
        self._pub = session.declare_publisher(key, allowed_destination=zenoh.Locality.SESSION_LOCAL)
        self._lock = threading.Lock()  # a plain lock: cheaper than the default RLock
        self._cond = threading.Condition(self._lock)
        self._deadline: float | None = None
        self._waiting_until: float | None = None
        self._closed = False
        self._thread = threading.Thread(target=self._run, name=f"zenoh-waker:{key}", daemon=True)
        self._thread.start()

    def arm(self, deadline: float) -> None:
        with self._lock:  # the condition's own lock, taken directly: Condition.__enter__ is Python code
            self._deadline = deadline
            if self._waiting_until is None or deadline < self._waiting_until:
                self._cond.notify()

    def wake_now(self) -> None:
        """Publish the wake-up from the caller's thread, now (whatever deadline is armed)."""
        try:
            self._pub.put(b"", attachment=self.tag)
        except Exception as exc:  # session closing
            log.debug("waker put failed: %s", exc)

    def is_wake(self, sample) -> bool:
        att = sample.attachment
        return att is not None and att.to_bytes() == self.tag

    def _run(self) -> None:
        with self._cond:
            while not self._closed:
                deadline = self._deadline
                if deadline is None:
                    self._waiting_until = None
                    self._cond.wait()
                    continue
                now = time.monotonic()
                if now >= deadline:
                    self._deadline = None
                    try:
                        self._pub.put(b"", attachment=self.tag)
                    except Exception as exc:  # session closing
                        log.debug("waker put failed: %s", exc)
                    continue
                self._waiting_until = deadline
                self._cond.wait(deadline - now)

    def close(self) -> None:
        with self._cond:
            self._closed = True
            self._cond.notify()
        self._thread.join(2.0)


class ZenohLink(LinkBase):
    """One end of the Zenoh link (see the module docstring)."""

    kind = "zenoh"

    def __init__(self, cfg: LinkConfig, role: str, *, tx: bool = True, rx: bool = True) -> None:
        super().__init__(cfg, role, tx=tx, rx=rx)
        import zenoh

        self._keys = keys(cfg.rig)
        send_key, recv_key = (("state", "cmd") if role == "plant" else ("cmd", "state"))
        self.counts["bytes_transmitted"] = 0
        self._pub = self._sub = self._waker = None
        self._key = cfg.key
        self._direct = False  # send() may skip LinkBase: set once open, sending and unfaulted
        self._interrupted = False
        try:
            conf = session_config(cfg.zenoh, listen=(role == "plant"))
            where = (cfg.zenoh.config_file if cfg.zenoh.user_config is None else None) or \
                f"{cfg.zenoh.protocol}/{cfg.zenoh.host}:{cfg.zenoh.port}"
            try:
                self._session = zenoh.open(conf)
            except Exception as exc:
                raise ConnectionError(f"Zenoh session ({role}, {where}) cannot open: {exc}") from None
            if tx:
                self._pub = self._session.declare_publisher(self._keys[send_key], express=True,
                                                            congestion_control=zenoh.CongestionControl.DROP)
            if rx:
                self._sub = self._session.declare_subscriber(self._keys[recv_key])
                self._waker = _Waker(self._session, self._keys[recv_key])
        except BaseException:
            self.close()  # what did open, closed again
            raise
        self._direct = tx and not self._faulty
        log.info("zenoh link %s: %s -> %s, <- %s", role, where, self._keys[send_key] if tx else "-",
                 self._keys[recv_key] if rx else "-")
        if cfg.zenoh.user_config is not None:  # what the session opened with, read back from its configuration
            log.info("zenoh link %s: %s the agreed endpoint, under the run's Zenoh config: %s", role,
                     "listening on" if role == "plant" else "connecting to", kept_settings(cfg.zenoh.user_config, conf)
                     or "(it sets nothing but endpoints)")

    # -- the hot path ------------------------------------------------------------------
    def send(self, msg: State | Command) -> None:
        """See :meth:`LinkBase.send`; without faults, done here in one frame."""
        if not self._direct or type(msg) is not self.send_type:  # faults, closed, receive-only, wrong type
            return super().send(msg)
        payload = encode(msg, self._key)
        counts = self.counts
        counts["sent"] += 1
        try:
            self._pub.put(payload)
        except Exception as exc:  # as LinkBase.send names it
            raise ConnectionError(f"zenoh link ({self.role}): send failed: {exc}") from exc
        counts["transmitted"] += 1
        counts["bytes_transmitted"] += len(payload)

    def recv(self, timeout_s: float | None = None) -> State | Command | None:
        """See :meth:`LinkBase.recv` (the same loop, with ``_recv_one`` written in)."""
        sub = self._sub
        if self._closed or sub is None:
            return super().recv(timeout_s)  # raises what LinkBase raises
        deadline = None if timeout_s is None else time.monotonic() + max(0.0, timeout_s)
        waker, expect, key = self._waker, self.recv_type, self._key
        while True:
            if deadline is not None and time.monotonic() >= deadline:
                sample = sub.try_recv()  # timeout 0, or the deadline passed: only what is queued
                if sample is None:
                    return None
            else:
                if deadline is not None:
                    waker.arm(deadline)
                try:
                    sample = sub.recv()  # returns at once when a sample is queued
                except Exception as exc:  # the session was closed under us
                    raise ConnectionError(f"zenoh subscriber failed: {exc}") from None
            payload = sample.payload.to_bytes()
            if not payload and waker.is_wake(sample):
                if self._interrupted:
                    self._interrupted = False
                    return None
                continue  # ours: the loop's first test returns None if the deadline has passed
            try:
                msg = decode(payload, expect, key)
            except DecodeError as exc:
                self._reject(exc.reason, str(exc))
                continue
            if self.tracker.accept(msg.seq) == DUPLICATE:
                continue
            self.counts["received"] += 1
            return msg

    def interrupt(self) -> None:
        """See :meth:`LinkBase.interrupt`: a wake-up published now ends the wait."""
        if self._waker is not None and not self._closed:
            self._interrupted = True
            self._waker.wake_now()

    # -- LinkBase hooks (the faulted send path) ------------------------------------------
    def _prepare(self, msg) -> bytes:
        return encode(msg, self._key)

    def _transmit(self, payload: bytes, corrupt: int | None) -> None:
        if corrupt is not None:
            corrupted = bytearray(payload)
            bit = corrupt % (8 * len(corrupted))
            corrupted[bit // 8] ^= 1 << (bit % 8)
            payload = bytes(corrupted)
        self._pub.put(payload)
        self.counts["bytes_transmitted"] += len(payload)

    def _close(self) -> None:
        self._direct = False
        if self._waker is not None:
            self._waker.close()
        for entity in (self._sub, self._pub):
            if entity is not None:
                try:
                    entity.undeclare()
                except Exception as exc:
                    log.debug("undeclare failed: %s", exc)
        session = getattr(self, "_session", None)
        if session is not None:
            try:
                session.close()
            except Exception as exc:
                log.debug("zenoh session close failed: %s", exc)
