"""Sub-100 µs sleeps for the threads that model wire and link timing.

Linux adds up to the thread's *timer slack* (50 µs by default) to every sleep and
``select`` timeout so it can batch wake-ups, which would blur the wire's timing
(docs/decisions/2026-12-17-transport-waits.md). The slack is per thread, so the virtual CAN bus loop and the fault delay thread set
it for themselves; other threads are unaffected.
"""

from __future__ import annotations

import ctypes
import logging
import sys

log = logging.getLogger(__name__)

_PR_SET_TIMERSLACK = 29


def reduce_timer_slack(slack_ns: int = 1) -> bool:
    """Set the calling thread's timer slack to ``slack_ns``; False where the OS has no such knob."""
    if not sys.platform.startswith("linux"):
        return False
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        ok = libc.prctl(_PR_SET_TIMERSLACK, ctypes.c_ulong(slack_ns), 0, 0, 0) == 0
    except (OSError, AttributeError) as exc:
        log.debug("prctl(PR_SET_TIMERSLACK) unavailable: %s", exc)
        return False
    if not ok:
        log.debug("prctl(PR_SET_TIMERSLACK) refused (errno %d)", ctypes.get_errno())
    return ok
