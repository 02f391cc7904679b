"""Telemetry for a live view: fire-and-forget JSON datagrams to 127.0.0.1, off the loop's thread.

A loop calls :meth:`TelemetrySender.put` with a topic and a dict of plain values once per
tick; that only appends to a queue. A SCHED_OTHER thread encodes and sends each as one
UDP datagram ``{"topic": ..., "data": {...}}`` to the live view (``hil.live``). Nothing
waits on the receiver: if nobody listens the datagrams are lost, and if the thread falls
behind, the oldest entries are dropped and counted (``dropped``), so the live view can
never cost the loop its deadline.
"""

from __future__ import annotations

import collections
import json
import logging
import socket
import threading

log = logging.getLogger(__name__)

MAX_QUEUE = 4096
MAX_DATAGRAM = 60_000


class TelemetrySender:
    """Sends ``put(topic, data)`` to ``127.0.0.1:port`` from a background thread."""

    def __init__(self, port: int, host: str = "127.0.0.1") -> None:
        if isinstance(port, bool) or not isinstance(port, int) or not 1 <= port <= 65535:
            raise ValueError(f"port={port!r}: expected a UDP port in [1, 65535]")
        self._addr = (host, port)
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._queue: collections.deque = collections.deque(maxlen=MAX_QUEUE)
        self._wake = threading.Event()
        self._closed = False
        self.counts = {"queued": 0, "sent": 0, "dropped": 0, "errors": 0}
        self._thread = threading.Thread(target=self._run, name="telemetry", daemon=True)
        self._thread.start()

    def put(self, topic: str, data: dict) -> None:
        """Queue one record (never blocks; the oldest is dropped when the queue is full)."""
        if len(self._queue) == MAX_QUEUE:
            self.counts["dropped"] += 1
        self._queue.append((topic, data))
        self.counts["queued"] += 1
        self._wake.set()

    def _run(self) -> None:
        from transport.pacing import normal_scheduling

        normal_scheduling()
        while True:
            self._wake.wait(0.5)
            self._wake.clear()
            while self._queue:
                topic, data = self._queue.popleft()
                payload = json.dumps({"topic": topic, "data": data}, allow_nan=True).encode()
                if len(payload) > MAX_DATAGRAM:
                    self.counts["errors"] += 1
                    continue
                try:
                    self._sock.sendto(payload, self._addr)
                    self.counts["sent"] += 1
                except OSError:  # nobody listening (ICMP refused) or the buffer is full: telemetry is best effort
                    self.counts["errors"] += 1
            if self._closed:
                return

    def close(self) -> None:
        self._closed = True
        self._wake.set()
        self._thread.join(2.0)
        self._sock.close()
