"""Receiver-side sequence tracking: what sequence numbers say about the link.

Every sender numbers its messages 0, 1, 2, ... (``seq``). The receiver keeps the
highest seq seen and which of the last ``window`` seqs arrived, and classifies each
arrival (``start`` is the first seq expected: 0 by the message contract, so losses
before the first arrival count too; ``start=None`` lets the first arrival define it,
for a receiver joining a stream late):

* ``new``:        above every seq seen so far; seqs skipped on the way count as ``gaps``
                  and as ``missing`` until (if ever) they arrive;
* ``late``:       below the highest but not seen before: delivered, counted as
                  ``reordered`` (and no longer ``missing``);
* ``duplicate``:  seen before: dropped, counted;
* ``restart``:    more than ``window`` below the highest: the sender started over
                  (a new process), tracking restarts from it, counted;
* ``jump``:       more than ``window`` above the highest: delivered and counted
                  (``jumps``) but not believed yet, so one stray or forged seq never
                  makes the genuine stream look old; only when the next arrival
                  continues from the jumped-to seq does tracking move there (a
                  ``restart``, with no gaps counted for the seqs jumped over).

A receiver cannot see losses after the last message it received: ``missing`` counts
the seqs between ``start`` and the highest seen that never arrived.
"""

from __future__ import annotations

from dataclasses import dataclass

NEW, LATE, DUPLICATE, RESTART, JUMP = "new", "late", "duplicate", "restart", "jump"


@dataclass
class SeqTracker:
    """Classifies arriving sequence numbers; see the module docstring."""

    window: int = 4096
    start: int | None = 0
    first: int | None = None
    highest: int | None = None
    gaps: int = 0
    missing: int = 0
    reordered: int = 0
    duplicates: int = 0
    restarts: int = 0
    jumps: int = 0

    def __post_init__(self) -> None:
        self._seen: set[int] = set()
        self._jump: int | None = None  # the last jumped-to seq, not yet believed

    def accept(self, seq: int) -> str:
        """Classify ``seq``; the caller delivers it unless the answer is ``duplicate``."""
        top = self.highest
        if top is not None and seq > top + self.window:
            jump = self._jump
            if jump is not None and jump < seq <= jump + self.window:  # the stream really moved on
                self._jump = None
                self.restarts += 1
                self.first, self.highest = jump, seq
                self._seen = {jump, seq}
                return RESTART
            self._jump = seq
            self.jumps += 1
            return JUMP
        if top is not None and seq > top:  # new, and almost always the next one (no gap): tested first
            if seq != top + 1:
                skipped = seq - top - 1
                self.gaps += skipped
                self.missing += skipped
            self.highest = seq
            seen = self._seen
            seen.add(seq)
            if len(seen) > 2 * self.window:
                floor = seq - self.window
                self._seen = {s for s in seen if s > floor}
            return NEW
        if top is None:
            first = seq if self.start is None or seq < self.start else self.start
            self.gaps = self.missing = seq - first
            self.first, self.highest = first, seq
            self._seen = {seq}
            return NEW
        if seq in self._seen:
            self.duplicates += 1
            return DUPLICATE
        if seq > top - self.window:
            self._seen.add(seq)
            self.reordered += 1
            if seq >= self.first:  # it had been counted missing when a later seq overtook it
                self.missing -= 1
            return LATE
        self.restarts += 1
        self.first = self.highest = seq
        self._seen = {seq}
        return RESTART

    def counts(self) -> dict[str, int]:
        return {"gaps": self.gaps, "missing": self.missing, "reordered": self.reordered,
                "duplicates": self.duplicates, "restarts": self.restarts, "jumps": self.jumps}
