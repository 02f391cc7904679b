"""Telemetry for a live view: fire-and-forget JSON datagrams to 127.0.0.1, at most ``max_hz``.

A loop calls :meth:`TelemetrySender.put` with a topic and its tick's row. Rows go out as
UDP datagrams ``{"topic": ..., "data": {...}}`` to the live view (``hil.live``), at most
``max_hz`` per topic (a viewer needs no more to draw), plus every row the caller marks
``urgent`` (a deadline miss, a failsafe tick), so what matters is never thinned out.

The datagram is encoded and sent in the caller's thread, on a non-blocking socket: a
helper thread would hold the interpreter lock at the mercy of the OS scheduler, and a
realtime loop waiting for that lock is late (a telemetry thread under load cost failsafe
ticks at 500 Hz; ``benchmarks/live_view_cost.py`` measures the live view's cost). Nothing waits on the receiver: if nobody listens or its
buffer is full, the datagram is counted as ``dropped``; the loop goes on.
"""

from __future__ import annotations

import json
import logging
import socket
import time

log = logging.getLogger(__name__)

MAX_DATAGRAM = 60_000


class TelemetrySender:
    """Sends ``put(topic, data)`` to ``host:port`` from the caller's thread, never blocking."""

    def __init__(self, port: int, host: str = "127.0.0.1", max_hz: float = 50.0) -> None:
        if isinstance(port, bool) or not isinstance(port, int) or not 1 <= port <= 65535:
            raise ValueError(f"port={port!r}: expected a UDP port in [1, 65535]")
        if not max_hz > 0:
            raise ValueError(f"max_hz={max_hz!r}: expected a rate > 0")
        self._addr = (host, port)
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._sock.setblocking(False)
        self._gap_ns = int(1e9 / max_hz)
        self._next_ns: dict[str, int] = {}
        self.counts = {"offered": 0, "sent": 0, "thinned": 0, "dropped": 0}

    def put(self, topic: str, data: dict, urgent: bool = False) -> None:
        """Send ``data`` unless this topic sent one less than 1/max_hz ago (``urgent`` always goes)."""
        self.counts["offered"] += 1
        now = time.monotonic_ns()
        if not urgent and now < self._next_ns.get(topic, 0):
            self.counts["thinned"] += 1
            return
        self._next_ns[topic] = now + self._gap_ns
        payload = json.dumps({"topic": topic, "data": data}).encode()
        if len(payload) > MAX_DATAGRAM:
            self.counts["dropped"] += 1
            return
        try:
            self._sock.sendto(payload, self._addr)
            self.counts["sent"] += 1
        except OSError:  # nobody listening, or its buffer is full: telemetry is best effort
            self.counts["dropped"] += 1

    def close(self) -> None:
        self._sock.close()
