"""The shared-memory link: the Zenoh link's payloads (:mod:`transport.zenoh_codec`) through iceoryx2 on one host.

Both ends on one host may pass the bytes through shared memory instead of a socket
without changing what a run means: the timing a run mimics comes from the channel model
(:mod:`transport.channel`, :mod:`transport.faults`), not the bytes' path. So this link
carries exactly the Zenoh link's signed payload (same schema, the run key's MAC, the
same rejections by reason), and its faults draw from the Zenoh link's fault streams
(``plant/zenoh``, ``controller/zenoh``): one seed gives the same faults to the same
messages over either link, and a lockstep run over shm equals the same run over Zenoh.

iceoryx2 does the shared memory (do not hand-write it): one publish-subscribe service per
direction, ``hil/<rig>/state`` and ``hil/<rig>/cmd``, whose samples are byte slices of at
most ``ShmConfig.segment_bytes``, and one event service beside each that the sender
notifies after every sample. The rig names a run, so two runs at once never share a
service. iceoryx2 removes a dead node's segments (a ``kill -9``) when the next node on
the host is created (its ``cleanup_dead_nodes_on_creation``, on in the default config this
link passes): the next run on the host, or the launcher's next run, leaves none behind.

Waiting: a receiver polls ``Subscriber.receive()`` only inside a bounded window and
sleeps outside it. The window opens ``poll_s`` before the next expected message (the last
arrival plus the last inter-arrival gap; at once when none is known or it is already due)
and lasts ``2 * poll_s``, so no wait spins longer than that whatever its timeout. Each
poll yields the core (``sched_yield``): on a loaded two-core machine a poll that does not
yield keeps the sender it waits for off the core and costs more than it saves. Outside
the window a wait of 2 ms or more blocks in an iceoryx2 ``WaitSet`` on the event
``Listener``, which the sender's notify ends; the WaitSet's timeout has a resolution of
1 ms (epoll) and the listener's own ``timed_wait`` one of the kernel's socket timeouts
(4-8 ms here), so a shorter wait sleeps in slices of ``SLICE_S`` instead (a message that
comes then waits for the slice's end). The figures: docs/benchmarks.md.

A payload longer than the segment is refused on send (``MessageError``) and counted as
``oversize_refused``; nothing is ever truncated.
"""

from __future__ import annotations

import ctypes
import logging
import os
import time
from os import sched_yield as yield_cpu

from transport.link import LinkBase, LinkConfig
from transport.messages import DecodeError, MessageError
from transport.zenoh_codec import decode, encode

log = logging.getLogger(__name__)

SHM_DIR = "/dev/shm"
# the shortest wait worth sleeping for; shorter ones poll
MIN_BLOCK_S = 50e-6
# waits shorter than this sleep in slices (the WaitSet's timeout rounds up to whole ms) ...
WAITSET_MIN_S = 2e-3
# ... of at most this long
SLICE_S = 100e-6
# what one run's four services take in /dev/shm, with room to spare (a run uses well under this)
SHM_NEEDED_BYTES = 4 << 20


def keys(rig: str) -> dict[str, str]:
    """The run's service names, one per direction (as the Zenoh link's key expressions)."""
    return {"state": f"hil/{rig}/state", "cmd": f"hil/{rig}/cmd"}


def check_shm(path: str | None = None, needed: int = SHM_NEEDED_BYTES) -> None:
    """Raise ConnectionError with one line if ``path`` (default ``SHM_DIR``, ``/dev/shm``) is missing or has
    under ``needed`` bytes free."""
    path = SHM_DIR if path is None else path
    try:
        st = os.statvfs(path)
    except OSError as exc:
        raise ConnectionError(f"shared memory: {path} is not there ({exc.strerror}); the shm link needs a tmpfs "
                              f"mounted at {path} (or use --link zenoh)") from None
    free = st.f_bavail * st.f_frsize
    if free < needed:
        raise ConnectionError(f"shared memory: {path} has {free // 1024} KiB free, the shm link needs at least "
                              f"{needed // 1024} KiB (free some, or use --link zenoh)")


_quiet = False


def _iox():
    """iceoryx2, with its own start-up chatter off the terminal (its log level Error unless its
    environment variable says otherwise; and a config given to every node, so it never looks for
    a config file and says so)."""
    global _quiet
    import iceoryx2

    if not _quiet:
        iceoryx2.set_log_level_from_env_or(iceoryx2.LogLevel.Error)
        _quiet = True
    return iceoryx2


def _node(iox):
    return (iox.NodeBuilder.new().config(iox.config.default())
            .signal_handling_mode(iox.SignalHandlingMode.Disabled)  # the processes handle their own signals
            .create(iox.ServiceType.Ipc))


class ShmLink(LinkBase):
    """One end of the shared-memory link (see the module docstring)."""

    kind = "shm"
    fault_stream = "zenoh"  # the shm link stands in for the network link on one host: same faults per seed

    def __init__(self, cfg: LinkConfig, role: str, *, tx: bool = True, rx: bool = True) -> None:
        super().__init__(cfg, role, tx=tx, rx=rx)
        self._key = cfg.key
        self._segment = cfg.shm.segment_bytes
        self._poll_s = cfg.shm.poll_s
        self.counts.update(bytes_transmitted=0, oversize_refused=0)
        self._pub = self._sub = self._notifier = self._listener = self._waker = None
        self._waitset = self._guard = None
        self._direct = False  # send() may skip LinkBase: set once open, sending and unfaulted
        self._interrupted = False
        self._last_arrival: float | None = None
        self._gap_s: float | None = None
        names = keys(cfg.rig)
        send_key, recv_key = ("state", "cmd") if role == "plant" else ("cmd", "state")
        try:
            check_shm()
            iox = _iox()
            self._iox = iox
            try:
                self._node = _node(iox)
                if tx:
                    self._pub = (self._pubsub(names[send_key]).publisher_builder()
                                 .initial_max_slice_len(self._segment).create())
                    self._notifier = self._event(names[send_key]).notifier_builder().create()
                if rx:
                    self._sub = self._pubsub(names[recv_key]).subscriber_builder().create()
                    ev = self._event(names[recv_key])
                    self._listener = ev.listener_builder().create()
                    self._waker = ev.notifier_builder().create()  # interrupt(): our own listener's notifier
                    self._waitset = (iox.WaitSetBuilder.new().signal_handling_mode(iox.SignalHandlingMode.Disabled)
                                     .create(iox.ServiceType.Ipc))
                    self._guard = self._waitset.attach_notification(self._listener)
            except Exception as exc:  # iceoryx2's own errors name what failed
                raise ConnectionError(f"shm link ({role}, service hil/{cfg.rig}) cannot open: "
                                      f"{type(exc).__name__}: {exc}") from None
        except BaseException:
            self.close()  # what did open, closed again
            raise
        self._direct = tx and not self._faulty
        log.info("shm link %s: -> %s, <- %s", role, names[send_key] if tx else "-", names[recv_key] if rx else "-")

    # -- the hot path ------------------------------------------------------------------
    def send(self, msg) -> None:
        """See :meth:`LinkBase.send`; without faults, done here in one frame (same checks, counters, errors)."""
        if not self._direct or type(msg) is not self.send_type:  # faults, closed, receive-only, wrong type
            return super().send(msg)
        payload = self._prepare(msg)
        counts = self.counts
        counts["sent"] += 1
        try:
            self._transmit(payload, None)
        except Exception as exc:  # as LinkBase.send names it
            raise ConnectionError(f"shm link ({self.role}): send failed: {exc}") from exc
        counts["transmitted"] += 1

    def _pubsub(self, name: str):
        iox = self._iox
        return (self._node.service_builder(iox.ServiceName.new(name))
                .publish_subscribe(iox.Slice[ctypes.c_uint8])
                .subscriber_max_buffer_size(self.cfg.shm.buffer)
                .enable_safe_overflow(True)  # a full buffer loses its oldest sample, never blocks the sender
                .history_size(0)
                .open_or_create())

    def _event(self, name: str):
        iox = self._iox
        return self._node.service_builder(iox.ServiceName.new(name + "/ready")).event().open_or_create()

    # -- LinkBase hooks ----------------------------------------------------------------
    def _prepare(self, msg) -> bytes:
        payload = encode(msg, self._key)
        if len(payload) > self._segment:
            self.counts["oversize_refused"] += 1
            raise MessageError(f"{type(msg).__name__} {msg.seq}: {len(payload)} bytes, larger than the shm "
                               f"segment's {self._segment} (shm.segment_bytes); refused, not truncated")
        return payload

    def _transmit(self, payload: bytes, corrupt: int | None) -> None:
        if corrupt is not None:
            corrupted = bytearray(payload)
            bit = corrupt % (8 * len(corrupted))
            corrupted[bit // 8] ^= 1 << (bit % 8)
            payload = bytes(corrupted)
        n = len(payload)
        sample = self._pub.loan_slice_uninit(n)
        ctypes.memmove(sample.payload_ptr, payload, n)
        sample.assume_init().send()
        self._notifier.notify()
        self.counts["bytes_transmitted"] += n

    def _take(self) -> bytes | None:
        sample = self._sub.receive()
        if sample is None:
            return None
        try:
            return ctypes.string_at(sample.payload_ptr, sample.header.number_of_elements)
        finally:
            sample.delete()  # back to the publisher's pool at once

    def _recv_one(self, deadline: float | None):
        expect, key = self.recv_type, self._key
        start = time.monotonic()
        poll_from = start
        if self._gap_s is not None and self._last_arrival is not None:
            poll_from = max(start, self._last_arrival + self._gap_s - self._poll_s)
        poll_until = poll_from + 2 * self._poll_s
        while True:
            payload = self._take()
            if payload is not None:
                now = time.monotonic()
                if self._last_arrival is not None:
                    self._gap_s = now - self._last_arrival
                self._last_arrival = now
                try:
                    return decode(payload, expect, key)
                except DecodeError as exc:
                    self._reject(exc.reason, str(exc))
                    continue
            if self._interrupted:
                self._interrupted = False
                return None
            now = time.monotonic()
            if deadline is not None and now >= deadline:
                return None
            if poll_from <= now < poll_until:
                yield_cpu()  # inside the bounded window: poll, giving the core to whoever is runnable
                continue
            # outside it: sleep until a notify, the window's opening, or the deadline
            until = poll_from if now < poll_from else deadline
            if deadline is not None and until > deadline:  # never past the caller's deadline
                until = deadline
            self._sleep(1.0 if until is None else min(1.0, until - now))

    def _sleep(self, wait_s: float) -> None:
        """Wait about ``wait_s`` (never much longer), ending early on a notify when the wait is long
        enough to block for (see the module docstring)."""
        if wait_s < MIN_BLOCK_S:
            yield_cpu()
        elif wait_s < WAITSET_MIN_S:
            time.sleep(min(wait_s, SLICE_S))
        else:
            whole_ms = int(wait_s * 1000) - 1  # epoll rounds a timeout up to the next ms
            try:
                woke, _ = self._waitset.wait_and_process_with_timeout(self._iox.Duration.from_millis(whole_ms))
                if woke:
                    self._listener.try_wait()  # consume the notifications, or the WaitSet stays ready
            except Exception as exc:
                if "Interrupt" in str(exc):  # a signal arrived (a stop, a debugger): its handler runs now
                    return
                raise ConnectionError(f"shm wait failed: {exc}") from None

    def interrupt(self) -> None:
        """See :meth:`LinkBase.interrupt`: a notify on our own listener ends the wait."""
        if self._waker is not None and not self._closed:
            self._interrupted = True
            try:
                self._waker.notify()
            except Exception as exc:
                log.debug("shm interrupt notify failed: %s", exc)

    def stats(self) -> dict:
        out = super().stats()
        out["segment_bytes"] = self._segment
        return out

    def _close(self) -> None:
        self._direct = False
        self._guard = None  # detached before the listener goes
        self._waitset = None
        for name in ("_waker", "_listener", "_sub", "_notifier", "_pub"):
            port = getattr(self, name, None)
            if port is not None:
                try:
                    port.delete()
                except Exception as exc:
                    log.debug("shm %s delete failed: %s", name, exc)
                setattr(self, name, None)
        self._node = None  # a node is released (its segments removed) when the last reference goes
