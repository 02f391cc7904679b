"""How a command ends when it is told to: Ctrl-C, ``kill`` (SIGTERM, what ``timeout``, CI
runners and systemd send) and a closed terminal (SIGHUP) all stop a run the same way.

:func:`as_exceptions` turns SIGTERM and SIGHUP into :class:`Stopped` (SIGINT already raises
KeyboardInterrupt), so the launcher stops both processes in order and writes ``run.json``
on every way out. :data:`ENDINGS` is the one vocabulary for how a run ended; whether the
task was completed is another question, answered by the report.

:func:`end_with_parent` is the other side: a process the launcher started ends its run
when the launcher dies (``kill -9`` included), flushing its logs, instead of running on.
"""

from __future__ import annotations

import contextlib
import logging
import os
import signal
import threading

log = logging.getLogger(__name__)

# how a run ended (run.json's "stopped_by"), in the words the terminal and report.md use
ENDINGS = {
    "duration": "ran its full duration",
    "success": "stopped on success (--stop-on-success)",
    "interrupted": "interrupted (Ctrl-C)",
    "terminated": "terminated (SIGTERM)",
    "hangup": "hung up (SIGHUP)",
    "timeout": "stopped at its wall-time limit",
    "plant_died": "the plant process died",
    "controller_failed_to_start": "the controller process failed before the run started",
    "no_controller": "no controller answered the first state",
    "state_unsendable": "stopped: the plant's state could not be sent (diverged physics)",
    "launcher_lost": "its launcher went away mid-run (a node's logs were taken later)",
}
AS_PLANNED = ("duration", "success")  # the run ended the way its configuration said it would
BY_SIGNAL = {signal.SIGINT: "interrupted", signal.SIGTERM: "terminated", signal.SIGHUP: "hangup"}


def describe(stopped_by: str | None) -> str:
    return ENDINGS.get(stopped_by or "", str(stopped_by))


def exit_code(stopped_by: str) -> int | None:
    """The shell's exit code for a run ended by a signal (128 + its number), else None."""
    for sig, word in BY_SIGNAL.items():
        if word == stopped_by:
            return 128 + int(sig)
    return None


class Stopped(BaseException):
    """SIGTERM or SIGHUP arrived (a BaseException, like KeyboardInterrupt, so that no
    ``except Exception`` swallows it)."""

    def __init__(self, signum: int) -> None:
        super().__init__(signal.Signals(signum).name)
        self.signum = signum

    @property
    def ending(self) -> str:
        return BY_SIGNAL[self.signum]

    @property
    def exit_code(self) -> int:
        return 128 + self.signum


def ending_of(exc: BaseException) -> str:
    """The ending a KeyboardInterrupt or :class:`Stopped` stands for."""
    return exc.ending if isinstance(exc, Stopped) else "interrupted"


def _raise(signum, _frame) -> None:
    raise Stopped(signum)


@contextlib.contextmanager
def as_exceptions():
    """Meanwhile, SIGTERM and SIGHUP raise :class:`Stopped` in the main thread (elsewhere: no change)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    old = {sig: signal.signal(sig, _raise) for sig in (signal.SIGTERM, signal.SIGHUP)}
    try:
        yield
    finally:
        for sig, handler in old.items():
            signal.signal(sig, handler)


@contextlib.contextmanager
def deferred():
    """Meanwhile (stopping processes, writing ``run.json``), SIGINT, SIGTERM and SIGHUP are
    held back and raised once the block ends, so cleanup is never cut short. Main thread only."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    pending: list[int] = []
    old = {sig: signal.signal(sig, lambda s, _f: pending.append(s)) for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)}
    try:
        yield
    finally:
        for sig, handler in old.items():
            signal.signal(sig, handler)
        if pending:
            if pending[0] == signal.SIGINT:
                raise KeyboardInterrupt
            raise Stopped(pending[0])


def end_with_parent(poll_s: float = 0.25, on_gone=None) -> threading.Thread | None:
    """Call ``on_gone()`` (default: send this process SIGTERM, which ends its run and flushes
    its logs) once the process that started it is gone: a daemon thread watches the parent's pid."""
    parent = os.getppid()
    if parent <= 1:
        return None

    def watch() -> None:
        stop = threading.Event()
        while not stop.wait(poll_s):
            if os.getppid() != parent:
                log.error("the launcher (pid %d) is gone; ending the run", parent)
                if on_gone is None:
                    os.kill(os.getpid(), signal.SIGTERM)
                else:
                    on_gone()
                return

    thread = threading.Thread(target=watch, name="parent-watch", daemon=True)
    thread.start()
    return thread
