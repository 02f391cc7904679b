"""The CAN link: State and Command as CAN frames on a python-can bus, laid out by the run's CAN
profile: the project's DBC (:mod:`transport.can_codec`, the default) or DroneCAN
(:mod:`transport.dronecan`), chosen by ``CanConfig.profile``.

The bus is ``can.Bus(interface=..., channel=..., **options)`` from
:class:`~transport.links.CanConfig`, so the package's virtual bus
(``interface="socketcand"``, see :mod:`transport.vbus`), a kernel ``vcan0``
(``interface="socketcan"``) or a real adapter work unchanged. One rig per CAN
channel: the frame IDs are fixed by the DBC (under DroneCAN: by the node IDs).

Each message is encoded (and range-checked) in the caller's thread; the alive
counters and CRCs are filled in when its frames are transmitted, so the counters
advance in wire order even when faults delay or reorder messages. A corrupt fault
flips one bit of one frame after its CRC was computed, as noise on the wire would.
Every CRC is keyed with the run's key byte (:func:`~transport.can_codec.key_byte`),
so frames of another rig or a tool on the same bus are refused as ``foreign``; under
DroneCAN each transfer carries a keyed tag instead (:mod:`transport.dronecan.profile`).

A profile with a heartbeat (DroneCAN's NodeStatus, once a second) gets a thread that
sends it, on either kind of end (``tx`` or ``rx`` only, as on ``--link both``): each
process is a node of the bus. One lock keeps its frames and the link's own whole.

Recording (``CanConfig.record``, set when the launcher does not run the bus, so that no bus
capture exists): every frame this end sends (``T``) and receives (``R``) goes into a
python-can log file, stamped with this host's CLOCK_MONOTONIC when the link saw it. The
link's own thread only appends ``(t, id, extended, data, rx)`` to a bounded buffer
(:data:`RECORD_MAX_PENDING`; beyond it frames are counted, ``stats()["record"]["dropped"]``,
never waited for); a writer thread of its own does python-can's formatting and the disk
I/O. On close the frames the adapter still holds are read and recorded, so frames that
arrived after this end's last read are in the file too; an end that only sends (the
controller on ``--link both``) never reads the bus and records only what it sends. The
open and the close each log one line with the recording's span (from when the end began
to attach, and when it had attached, to its close), which the bus report reads
(:mod:`hil.logs.bus`).
"""

from __future__ import annotations

import collections
import logging
import os
import threading
import time

from transport.can_codec import open_profile
from transport.link import LinkBase, LinkConfig

log = logging.getLogger(__name__)

RECORD_MAX_PENDING = 65536  # frames waiting for the writer; more are dropped and counted
RECORD_CHUNK = 32  # frames the writer formats between handing the GIL back (~3 µs each)
RECORD_DRAIN_MAX = 100_000  # frames read from the adapter at close, at most


class _Recorder:
    """This end's frames into a python-can log file, written by a thread of its own (see
    the module docstring). :meth:`put` is all the link's thread does per frame."""

    def __init__(self, path: str, channel: str, role: str, t_open: float) -> None:
        import can

        self.path = path
        self._can = can
        self._writer = can.Logger(path)  # python-can's writer for the suffix; creates the file now
        self._channel = channel
        self._pending: collections.deque = collections.deque()
        self.frames = self.dropped = self.errors = 0
        self.t_open = t_open  # when the end began to attach: a frame ending later may be read later
        self.t_attached = time.monotonic()  # attached: every frame ending later reaches this end
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name=f"can-record:{role}", daemon=True)
        self._thread.start()

    def put(self, can_id: int, extended: bool, data: bytes, rx: bool) -> None:
        if len(self._pending) < RECORD_MAX_PENDING:
            self._pending.append((time.monotonic(), can_id, extended, data, rx))
        else:
            self.dropped += 1

    def _run(self) -> None:
        try:  # a thread made by a SCHED_FIFO thread inherits FIFO; disk I/O has no deadline
            os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
        except (AttributeError, OSError):
            pass
        message, write, pending = self._can.Message, self._writer.on_message_received, self._pending
        while True:
            stopping = self._stop.wait(0.05)
            while pending:
                t, can_id, extended, data, rx = pending.popleft()
                try:
                    write(message(timestamp=t, arbitration_id=can_id, is_extended_id=extended, data=data,
                                  channel=self._channel, is_rx=rx))
                    self.frames += 1
                    # hand the GIL back every RECORD_CHUNK frames: the link's thread, back from
                    # its socket, waits at most one chunk (not a switch interval, 5 ms) for
                    # this thread, and the two do not trade the GIL at every frame
                    if self.frames % RECORD_CHUNK == 0:
                        time.sleep(0)
                except Exception:  # a full disk: count it, say it once, keep draining
                    self.errors += 1
                    if self.errors == 1:
                        log.exception("can link: recording %s: writing a frame failed", self.path)
            if stopping:
                break
        try:
            self._writer.stop()
        except Exception:
            self.errors += 1
            log.exception("can link: recording %s: closing the file failed", self.path)

    def close(self, timeout_s: float = 30.0) -> None:
        self._stop.set()
        self._thread.join(timeout_s)
        if self._thread.is_alive():
            log.warning("can link: recording %s: the writer did not finish within %.0f s", self.path, timeout_s)


class CanLink(LinkBase):
    """One end of the CAN link (see the module docstring)."""

    kind = "can"

    def __init__(self, cfg: LinkConfig, role: str, *, tx: bool = True, rx: bool = True) -> None:
        super().__init__(cfg, role, tx=tx, rx=rx)
        import can

        self._can = can
        c = cfg.can
        try:
            self._profile = open_profile(c.profile, role, cfg.key, c)
        except Exception:
            self._closed = True
            if self._injector is not None:
                self._injector.close()
            raise
        self._send_lock = threading.Lock()
        self.counts.update(frames_transmitted=0)
        where = f"{c.interface}:{c.channel}" + (f" at {c.host}:{c.port}" if c.interface == "socketcand" else "")
        t_attach = time.monotonic()  # frames that end on the wire from now on may reach this end
        try:
            self._bus = can.Bus(interface=c.interface, channel=c.channel, **c.bus_kwargs())
        except Exception as exc:  # python-can raises CanError, OSError, TimeoutError, ImportError...
            self._closed = True
            if self._injector is not None:
                self._injector.close()
            hint = " (start the virtual bus with `hil vbus --port PORT`)" if c.interface == "socketcand" else ""
            raise ConnectionError(f"CAN bus {where} cannot open: {exc}{hint}") from None
        self._where = where
        # where this node is on the bus (for a socketcand bus: the TCP address the bus
        # names the node by), so a run's bus figures can tell its own nodes from others
        sock = getattr(self._bus, "_SocketCanDaemonBus__socket", None)
        try:
            self.node = "%s:%d" % sock.getsockname()[:2] if sock is not None else None
        except OSError:
            self.node = None
        # the node's bus address goes into the process's log at once: the bus report tells
        # our frames from others' by it, also when this process dies before its log header
        log.info("can link %s on %s (profile %s) as node %s", role, where, c.profile, self.node)
        self._rec = None
        if c.record:
            try:
                self._rec = _Recorder(c.record, c.channel, role, t_attach)
            except Exception as exc:  # python-can's writer could not open the file
                self._closed = True
                self._bus.shutdown()
                if self._injector is not None:
                    self._injector.close()
                raise ConnectionError(f"CAN link {role}: cannot record into {c.record!r}: {exc}") from None
            log.info("can link %s recording the frames it sends and receives into %s from t_mono %.6f s "
                     "(attached at t_mono %.6f s)", role, os.path.basename(c.record), self._rec.t_open, self._rec.t_attached)
        self._beat_stop = threading.Event()
        self._beat = None
        if self._profile.heartbeat_period_s:
            self._beat = threading.Thread(target=self._heartbeats, name=f"can-heartbeat:{role}", daemon=True)
            self._beat.start()

    def _heartbeats(self) -> None:
        period = self._profile.heartbeat_period_s
        while True:
            try:
                self._send_frames(self._profile.heartbeat())
            except Exception as exc:  # the bus went away: the link's own calls report it
                log.debug("CAN heartbeat not sent: %s", exc)
            if self._beat_stop.wait(period):
                return

    def _send_frames(self, frames: list[tuple[int, bytes, bool]]) -> None:
        Message, rec = self._can.Message, self._rec
        with self._send_lock:
            for frame_id, data, extended in frames:
                self._bus.send(Message(arbitration_id=frame_id, data=data, is_extended_id=extended))
                if rec is not None:
                    rec.put(frame_id, extended, data, False)

    def _prepare(self, msg):
        return self._profile.prepare(msg)

    def _transmit(self, prepared, corrupt: int | None) -> None:
        frames = self._profile.frames(prepared)
        if corrupt is not None:
            k = corrupt % len(frames)
            frame_id, data, extended = frames[k]
            bit = (corrupt // len(frames)) % (8 * len(data))
            flipped = bytearray(data)
            flipped[bit // 8] ^= 1 << (bit % 8)
            frames[k] = (frame_id, bytes(flipped), extended)
        self._send_frames(frames)
        self.counts["frames_transmitted"] += len(frames)

    def _recv_one(self, deadline: float | None):
        bus, reasm, rec = self._bus, self._profile, self._rec
        while True:
            timeout = None if deadline is None else max(0.0, deadline - time.monotonic())
            try:
                frame = bus.recv(timeout=timeout)
            except self._can.CanError as exc:
                raise ConnectionError(f"CAN bus {self._where} failed: {exc}") from None
            if frame is None:
                return None
            if rec is not None and not frame.is_error_frame:
                rec.put(frame.arbitration_id, frame.is_extended_id, bytes(frame.data), True)
            msg = reasm.feed(frame.arbitration_id, frame.data, extended=frame.is_extended_id,
                             remote=frame.is_remote_frame, error=frame.is_error_frame)
            if msg is not None:
                return msg

    def stats(self) -> dict:
        out = super().stats()
        rejected = dict(self._profile.rejected)
        out["rejected"] = rejected
        out["rejected_total"] = sum(rejected.values())
        out.update(self._profile.stats())
        out["profile"] = self._profile.name
        out["node"] = self.node
        if self._rec is not None:
            out["record"] = {"file": os.path.basename(self._rec.path), "frames": self._rec.frames,
                             "dropped": self._rec.dropped, "errors": self._rec.errors}
        return out

    def _close(self) -> None:
        self._beat_stop.set()
        if self._beat is not None:
            self._beat.join(timeout=2.0)
        bus = getattr(self, "_bus", None)
        rec = getattr(self, "_rec", None)
        if rec is not None and bus is not None and self._rx:  # an end that only sends never reads the bus
            self._drain(bus, rec)
        if bus is not None:
            try:
                bus.shutdown()
            except Exception as exc:
                log.debug("CAN bus shutdown failed: %s", exc)
        if rec is not None:
            rec.close()
            log.info("can link %s recorded %d frames into %s until t_mono %.6f s (%d dropped)", self.role,
                     rec.frames, os.path.basename(rec.path), time.monotonic(), rec.dropped)

    def _drain(self, bus, rec: _Recorder) -> None:
        """Record the frames the adapter holds that this end never read (bounded)."""
        for _ in range(RECORD_DRAIN_MAX):
            try:
                frame = bus.recv(timeout=0)
            except Exception:  # the bus is already gone: nothing more to read
                return
            if frame is None:
                return
            if not frame.is_error_frame:
                rec.put(frame.arbitration_id, frame.is_extended_id, bytes(frame.data), True)
