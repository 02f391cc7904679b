"""Real-time pacing shared by the plant and controller processes.

``sleep_until`` sleeps until shortly before a monotonic deadline and then spins on the
clock, because ``time.sleep`` alone wakes too late for a realtime tick
(docs/decisions/2026-12-17-transport-waits.md). ``try_realtime`` asks the OS for
SCHED_FIFO and reports what it got, for the log header.
"""

from __future__ import annotations

import logging
import os
import threading
import time
from dataclasses import asdict, dataclass

log = logging.getLogger(__name__)

DEFAULT_SPIN_NS = 400_000


def sleep_until(t_mono_ns: int, spin_ns: int = DEFAULT_SPIN_NS) -> int:
    """Block until ``time.monotonic_ns() >= t_mono_ns``; return the lateness in ns (>= 0)."""
    remaining = t_mono_ns - time.monotonic_ns()
    if remaining > spin_ns:
        time.sleep((remaining - spin_ns) / 1e9)
    while True:
        now = time.monotonic_ns()
        if now >= t_mono_ns:
            return now - t_mono_ns


@dataclass(frozen=True)
class RealtimeInfo:
    """What the process got from the OS; written to the log header."""

    requested: bool
    sched: str
    priority: int
    spin_us: int
    note: str = ""

    def as_dict(self) -> dict:
        return asdict(self)


def try_realtime(enable: bool, priority: int = 50, spin_ns: int = DEFAULT_SPIN_NS) -> RealtimeInfo:
    """Switch this process to SCHED_FIFO at ``priority`` when ``enable`` and the OS allows it."""
    spin_us = spin_ns // 1000
    if not enable:
        return RealtimeInfo(False, "SCHED_OTHER", 0, spin_us, "not requested")
    if not hasattr(os, "sched_setscheduler"):
        return RealtimeInfo(True, "SCHED_OTHER", 0, spin_us, "os.sched_setscheduler unavailable")
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except (PermissionError, OSError) as exc:
        log.info("SCHED_FIFO refused (%s); staying on SCHED_OTHER", exc)
        return RealtimeInfo(True, "SCHED_OTHER", 0, spin_us, f"SCHED_FIFO refused: {exc}")
    return RealtimeInfo(True, "SCHED_FIFO", priority, spin_us)


def normal_scheduling() -> None:
    """Put the calling *thread* on SCHED_OTHER. Threads inherit SCHED_FIFO from a realtime
    loop's thread; a helper thread (a log writer) must not compete with the loop it serves.
    Does nothing where the OS has no per-thread scheduling call."""
    try:
        os.sched_setscheduler(threading.get_native_id(), os.SCHED_OTHER, os.sched_param(0))
    except (AttributeError, OSError):
        pass
