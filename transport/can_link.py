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
"""

from __future__ import annotations

import logging
import threading
import time

from transport.can_codec import open_profile
from transport.link import LinkBase, LinkConfig

log = logging.getLogger(__name__)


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
        Message = self._can.Message
        with self._send_lock:
            for frame_id, data, extended in frames:
                self._bus.send(Message(arbitration_id=frame_id, data=data, is_extended_id=extended))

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
        bus, reasm = self._bus, self._profile
        while True:
            timeout = None if deadline is None else max(0.0, deadline - time.monotonic())
            try:
                frame = bus.recv(timeout=timeout)
            except self._can.CanError as exc:
                raise ConnectionError(f"CAN bus {self._where} failed: {exc}") from None
            if frame is None:
                return None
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
        return out

    def _close(self) -> None:
        self._beat_stop.set()
        if self._beat is not None:
            self._beat.join(timeout=2.0)
        bus = getattr(self, "_bus", None)
        if bus is not None:
            try:
                bus.shutdown()
            except Exception as exc:
                log.debug("CAN bus shutdown failed: %s", exc)
