"""An in-process link pair: two ends joined by thread-safe queues.

For running the plant and controller loops in one process (fast in-process learning,
unit tests of the loops). It carries the same message objects the network links
decode and offers the same ``send`` / ``recv(timeout_s)`` / ``stats`` / ``close``.
"""

from __future__ import annotations

import queue
from dataclasses import dataclass, field

from transport.messages import Command, State

_WAKE = object()  # what interrupt() queues: recv returns None for it, as on a timeout


@dataclass
class InprocLink:
    _tx: queue.SimpleQueue
    _rx: queue.SimpleQueue
    send_type: type
    _counts: dict = field(default_factory=lambda: {"sent": 0, "received": 0})
    _closed: bool = False

    def send(self, msg) -> None:
        if self._closed:
            raise RuntimeError("send on a closed link")
        if not isinstance(msg, self.send_type):
            raise TypeError(f"this end sends {self.send_type.__name__}, got {type(msg).__name__}")
        self._counts["sent"] += 1
        self._tx.put(msg)

    def recv(self, timeout_s: float | None = None):
        try:
            if timeout_s is not None and timeout_s <= 0:
                msg = self._rx.get_nowait()
            else:
                msg = self._rx.get(timeout=timeout_s)
        except queue.Empty:
            return None
        if msg is _WAKE:
            return None
        self._counts["received"] += 1
        return msg

    def interrupt(self) -> None:
        """End a ``recv`` waiting on this end now (it returns None, as on a timeout), so a loop
        that has been told to stop sees it at once."""
        self._rx.put(_WAKE)

    def stats(self) -> dict:
        return dict(self._counts, kind="inproc")

    def close(self) -> None:
        self._closed = True

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def inproc_pair() -> tuple[InprocLink, InprocLink]:
    """Return (plant end, controller end)."""
    to_ctrl: queue.SimpleQueue = queue.SimpleQueue()
    to_plant: queue.SimpleQueue = queue.SimpleQueue()
    return InprocLink(to_ctrl, to_plant, State), InprocLink(to_plant, to_ctrl, Command)
