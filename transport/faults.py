"""Fault injection on the send side of a link: latency, jitter, drop, duplicate, reorder, corrupt.

Configured by :class:`FaultConfig` (all zero: no faults) or from a string such as
``"latency=2ms,jitter=1ms,drop=0.01,duplicate=0.01,reorder=0.01,corrupt=0.001"``
(:func:`parse_faults`). Per message sent, in this order:

* **drop** with probability ``drop``: the message is not transmitted at all;
* **corrupt** with probability ``corrupt``: one bit of what goes on the wire is
  flipped (a bit of the Zenoh payload, or a bit of one CAN frame); the receiver's
  CRC catches it and the message is rejected, never applied;
* **duplicate** with probability ``duplicate``: an uncorrupted copy follows it;
* **latency / jitter**: it is transmitted ``latency_s + U(-jitter_s, +jitter_s)``
  (at least 0) after ``send`` by a delay thread; jitter never reorders (a message
  leaves no earlier than the one before it), that is what ``reorder`` is for;
* **reorder** with probability ``reorder``: it is held back and transmitted right
  after the next message (or after ``reorder_hold_s`` if no next message comes).

Decisions come from ``random.Random`` seeded by ``seed`` and the link direction, and
every message draws the same number of random values whatever the probabilities,
so a run with a given seed injects the same faults into the same messages.
"""

from __future__ import annotations

import heapq
import logging
import math
import random
import re
import threading
import time
from dataclasses import dataclass, fields
from typing import Callable

from transport.spec import parse_spec
from transport.timer_slack import reduce_timer_slack

log = logging.getLogger(__name__)


@dataclass(frozen=True, slots=True)
class FaultConfig:
    """What goes wrong on a link, by configuration. All zero: nothing.

    latency_s:       added one-way delay, seconds.
    jitter_s:        half-width of the uniform spread around ``latency_s``, seconds.
    drop:            probability a message is lost.
    duplicate:       probability a message is delivered twice.
    reorder:         probability a message swaps places with the next one.
    corrupt:         probability one bit of a message is flipped on the wire.
    seed:            seed of the fault decisions (non-negative integer).
    reorder_hold_s:  longest a reordered message waits for a successor, seconds.
    """

    latency_s: float = 0.0
    jitter_s: float = 0.0
    drop: float = 0.0
    duplicate: float = 0.0
    reorder: float = 0.0
    corrupt: float = 0.0
    seed: int = 0
    reorder_hold_s: float = 0.05

    def __post_init__(self) -> None:
        for name in ("latency_s", "jitter_s", "reorder_hold_s"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or not 0 <= v <= 60:
                raise ValueError(f"{name}={v!r}: expected seconds in [0, 60]")
        for name in ("drop", "duplicate", "reorder", "corrupt"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not 0 <= v <= 1:
                raise ValueError(f"{name}={v!r}: expected a probability in [0, 1]")
        if isinstance(self.seed, bool) or not isinstance(self.seed, int) or self.seed < 0:
            raise ValueError(f"seed={self.seed!r}: expected a non-negative integer")

    @property
    def active(self) -> bool:
        """True when any fault is configured."""
        return any((self.latency_s, self.jitter_s, self.drop, self.duplicate, self.reorder, self.corrupt))

    @property
    def needs_delay_thread(self) -> bool:
        return bool(self.latency_s or self.jitter_s or self.reorder)


_DURATION = re.compile(r"^\s*([0-9]*\.?[0-9]+(?:[eE][-+]?[0-9]+)?)\s*(s|ms|us|µs|ns)?\s*$")
_UNIT_S = {"s": 1.0, "ms": 1e-3, "us": 1e-6, "µs": 1e-6, "ns": 1e-9}
_KEYS = {
    "latency": "latency_s",
    "jitter": "jitter_s",
    "drop": "drop",
    "duplicate": "duplicate",
    "reorder": "reorder",
    "corrupt": "corrupt",
    "seed": "seed",
    "reorder_hold": "reorder_hold_s",
}


def _duration(key: str, text: str) -> float:
    m = _DURATION.match(text)
    if not m:
        raise ValueError(f"faults: {key}={text!r}: expected a duration such as 2ms, 500us or 0.002s")
    value, unit = m.groups()
    if unit is None and float(value) != 0:
        raise ValueError(f"faults: {key}={text!r}: give a unit (s, ms, us or ns), e.g. {key}={value}ms")
    return float(value) * _UNIT_S[unit or "s"]


def _probability(key: str, text: str) -> float:
    t = text.strip()
    try:
        p = float(t[:-1]) / 100 if t.endswith("%") else float(t)
    except ValueError:
        raise ValueError(f"faults: {key}={text!r}: expected a probability such as 0.01 or 1%") from None
    if not 0 <= p <= 1:
        raise ValueError(f"faults: {key}={text!r}: expected a probability in [0, 1]")
    return p


def _seed(text: str) -> int:
    try:
        return int(text)
    except ValueError:
        raise ValueError(f"faults: seed={text!r}: expected a non-negative integer") from None


_PARSERS = {key: (lambda v, k=key: _duration(k, v)) if key in ("latency", "jitter", "reorder_hold")
            else _seed if key == "seed" else (lambda v, k=key: _probability(k, v)) for key in _KEYS}


def parse_faults(spec: str | None, seed: int | None = None) -> FaultConfig:
    """Parse ``"key=value,..."`` into a FaultConfig.

    Keys: latency, jitter, reorder_hold (durations with a unit: s, ms, us, ns), drop,
    duplicate, reorder, corrupt (probabilities, ``0.01`` or ``1%``) and seed (an
    integer; overrides the ``seed`` argument). An empty string or ``none`` means no
    faults. Raises ValueError naming the bad key or value.
    """
    values: dict[str, object] = {} if seed is None else {"seed": seed}
    for key, value in parse_spec("faults", spec, _PARSERS).items():
        values[_KEYS[key]] = value
    try:
        return FaultConfig(**values)
    except ValueError as exc:
        raise ValueError(f"faults: {exc} (in {spec!r})") from None


DIRECTIONS = {"state": "state", "cmd": "command", "command": "command"}


@dataclass(frozen=True, slots=True)
class ChannelFaults:
    """The faults of both directions of a plant-controller channel.

    state:    what goes wrong on the way plant -> controller (State messages).
    command:  what goes wrong on the way controller -> plant (Command messages).
    """

    state: FaultConfig = FaultConfig()
    command: FaultConfig = FaultConfig()

    @property
    def active(self) -> bool:
        return self.state.active or self.command.active

    def of(self, sender_role: str) -> FaultConfig:
        """The faults on what ``sender_role`` (``"plant"`` or ``"controller"``) sends."""
        if sender_role == "plant":
            return self.state
        if sender_role == "controller":
            return self.command
        raise ValueError(f"sender_role={sender_role!r}: expected 'plant' or 'controller'")


def parse_channel_faults(spec: str | None, seed: int | None = None) -> ChannelFaults:
    """Parse a fault spec for both directions of a channel.

    A key applies to both directions (``drop=0.01``), or to one when prefixed with
    ``state.`` or ``cmd.`` (``state.drop=0.1,cmd.latency=2ms``); a prefixed key overrides
    the unprefixed one for its direction. Keys and values as in :func:`parse_faults`.
    Raises ValueError naming the bad key or value.
    """
    text = (spec or "").strip()
    parts: dict[str, dict[str, str]] = {"both": {}, "state": {}, "command": {}}  # key -> its "key=value" part
    if text.lower() not in ("", "none", "off"):
        for part in (p.strip() for p in text.split(",")):
            if not part:
                continue
            key = part.partition("=")[0].strip()
            prefix, dot, name = key.partition(".")
            if dot and prefix not in DIRECTIONS:
                raise ValueError(f"faults: unknown direction {prefix!r} in {spec!r}: expected state.KEY or cmd.KEY")
            bucket = parts[DIRECTIONS[prefix]] if dot else parts["both"]
            name = name if dot else key
            if name in bucket:
                raise ValueError(f"faults: key {key!r} given twice in {spec!r}")
            bucket[name] = name + part[len(key):] if dot else part  # the part without its direction
    out = {}
    for direction in ("state", "command"):
        merged = ",".join({**parts["both"], **parts[direction]}.values())
        try:
            out[direction] = parse_faults(merged, seed=seed)
        except ValueError as exc:
            raise ValueError(f"{exc} (in {spec!r})" if spec and spec not in str(exc) else str(exc)) from None
    return ChannelFaults(**out)


def format_faults(cfg: FaultConfig) -> str:
    """The inverse of :func:`parse_faults` (non-default fields only)."""
    default = FaultConfig()
    parts = []
    for f in fields(cfg):
        v = getattr(cfg, f.name)
        if v == getattr(default, f.name):
            continue
        key = f.name[:-2] if f.name.endswith("_s") else f.name
        parts.append(f"{key}={v * 1e3:g}ms" if f.name.endswith("_s") else f"{key}={v}")
    return ",".join(parts)


@dataclass(frozen=True, slots=True)
class Decision:
    """What the channel does to one message (see the module docstring for the order).

    drop:       not delivered at all.
    corrupt:    None, or a random 32-bit value choosing the bit to flip.
    duplicate:  an uncorrupted copy follows it.
    reorder:    held back until the next message (at most ``reorder_hold_s``).
    delay_s:    added one-way delay, ``latency_s + U(-jitter_s, +jitter_s)``, at least 0.
    """

    drop: bool
    corrupt: int | None
    duplicate: bool
    reorder: bool
    delay_s: float


class FaultModel:
    """The seeded fault decisions of one direction of one link, independent of time.

    Both timing modes draw from this: the realtime :class:`FaultInjector` applies each
    :class:`Decision` in wall-clock time on the sending side, the lockstep channel
    (:mod:`transport.channel`) in simulated time. ``stream`` names the direction
    (``"plant/zenoh"``: what the plant sends over Zenoh), so a seed gives the same
    decisions to the same messages in either mode. Every message draws the same number
    of random values whatever the probabilities.
    """

    def __init__(self, cfg: FaultConfig, *, stream: str) -> None:
        self.cfg = cfg
        self.stream = stream
        self._rng = random.Random(f"{cfg.seed}/{stream}")

    def decide(self) -> Decision:
        cfg, rng = self.cfg, self._rng
        u_drop, u_corrupt, u_dup, u_reorder, u_jitter = rng.random(), rng.random(), rng.random(), rng.random(), rng.random()
        bits = rng.getrandbits(32)
        drop = u_drop < cfg.drop
        return Decision(
            drop=drop,
            corrupt=bits if (not drop and u_corrupt < cfg.corrupt) else None,
            duplicate=not drop and u_dup < cfg.duplicate,
            reorder=u_reorder < cfg.reorder,
            delay_s=max(0.0, cfg.latency_s + cfg.jitter_s * (2.0 * u_jitter - 1.0)),
        )


@dataclass(frozen=True, slots=True)
class Transmission:
    """One thing to put on the wire.

    item:       the (prepared) message.
    corrupt:    None, or a random 32-bit value the link uses to pick the bit to flip.
    """

    item: object
    corrupt: int | None = None


class FaultInjector:
    """Applies a FaultConfig to a stream of messages and hands them to ``transmit(item, corrupt)``
    (``corrupt``: None, or a random 32-bit value choosing the bit to flip).

    Without latency, jitter or reorder, ``transmit`` runs in the caller's thread inside
    :meth:`submit`; otherwise a delay thread runs it at each message's due time, so
    ``submit`` never blocks either way (beyond the transmit call itself).
    """

    def __init__(self, cfg: FaultConfig, transmit: Callable[[object, int | None], None], *, stream: str) -> None:
        self.cfg = cfg
        self._transmit = transmit
        self._model = FaultModel(cfg, stream=stream)
        self.counts = {"fault_dropped": 0, "fault_duplicated": 0, "fault_corrupted": 0, "fault_reordered": 0,
                       "fault_delayed": 0, "transmit_errors": 0}
        self._cond = threading.Condition(threading.Lock())  # a plain lock: cheaper than the default RLock
        self._heap: list[tuple[int, int, Transmission]] = []
        self._order = 0
        self._last_due_ns = 0
        self._held: tuple[list[Transmission], int] | None = None  # (transmissions, release-by ns)
        self._closing = False
        self._thread: threading.Thread | None = None
        if cfg.needs_delay_thread:
            self._thread = threading.Thread(target=self._run, name=f"faults:{stream}", daemon=True)
            self._thread.start()

    def submit(self, item: object) -> None:
        cfg = self.cfg
        d = self._model.decide()
        if d.drop:
            self.counts["fault_dropped"] += 1
            return
        if d.corrupt is not None:
            self.counts["fault_corrupted"] += 1
        txs = [Transmission(item, d.corrupt)]
        if d.duplicate:
            txs.append(Transmission(item, None))  # a clean copy
            self.counts["fault_duplicated"] += 1
        if self._thread is None:
            for tx in txs:
                self._send(tx)
            return
        delay_s = d.delay_s
        with self._cond:
            if self._closing:
                raise RuntimeError("send on a closed link")
            due = max(time.monotonic_ns() + round(delay_s * 1e9), self._last_due_ns)
            self._last_due_ns = due
            if delay_s > 0:
                self.counts["fault_delayed"] += 1
            if self._held is not None:
                held, _ = self._held
                self._held = None
                self._push(due, txs)
                self._push(due, held)
                self.counts["fault_reordered"] += 1
            elif d.reorder:
                self._held = (txs, due + round(cfg.reorder_hold_s * 1e9))
            else:
                self._push(due, txs)
            self._cond.notify()

    def _push(self, due_ns: int, txs: list[Transmission]) -> None:
        for tx in txs:
            self._order += 1
            heapq.heappush(self._heap, (due_ns, self._order, tx))

    def _send(self, tx: Transmission) -> None:
        try:
            self._transmit(tx.item, tx.corrupt)
        except Exception as exc:  # the link is closing or its socket failed: count, keep going
            self.counts["transmit_errors"] += 1
            log.warning("transmit failed: %s", exc)

    def _run(self) -> None:
        reduce_timer_slack()
        with self._cond:
            while True:
                now = time.monotonic_ns()
                if self._held is not None and now >= self._held[1]:
                    held, release = self._held
                    self._held = None
                    self._push(release, held)
                due = [self._heap[0][0]] if self._heap else []
                if self._held is not None:
                    due.append(self._held[1])
                if not due:
                    if self._closing:
                        return
                    self._cond.wait()
                    continue
                wait_ns = min(due) - now
                if wait_ns > 0:
                    self._cond.wait(wait_ns / 1e9)
                    continue
                ready = []
                while self._heap and self._heap[0][0] <= now:
                    ready.append(heapq.heappop(self._heap)[2])
                self._cond.release()
                try:
                    for tx in ready:
                        self._send(tx)
                finally:
                    self._cond.acquire()

    def pending(self) -> int:
        with self._cond:
            return len(self._heap) + (len(self._held[0]) if self._held else 0)

    def close(self, timeout_s: float | None = None) -> None:
        """Deliver what is still in flight (at its due time), then stop the delay thread."""
        if self._thread is None:
            return
        if timeout_s is None:
            timeout_s = self.cfg.latency_s + self.cfg.jitter_s + self.cfg.reorder_hold_s + 1.0
        with self._cond:
            self._closing = True
            if self._held is not None:  # nothing will follow it now
                held, _ = self._held
                self._held = None
                self._push(self._last_due_ns, held)
            self._cond.notify()
        self._thread.join(timeout_s)
        if self._thread.is_alive():
            log.warning("fault delay thread still delivering after %.2f s; %d messages abandoned", timeout_s, self.pending())
        self._thread = None


__all__ = ["ChannelFaults", "Decision", "FaultConfig", "FaultInjector", "FaultModel", "Transmission", "format_faults",
           "parse_channel_faults", "parse_faults"]
