"""The CAN link: State and Command as DBC frames (:mod:`transport.can_codec`) on a python-can bus.

The bus is ``can.Bus(interface=..., channel=..., **options)`` from
:class:`~transport.links.CanConfig`, so the package's virtual bus
(``interface="socketcand"``, see :mod:`transport.vbus`), a kernel ``vcan0``
(``interface="socketcan"``) or a real adapter work unchanged. One rig per CAN
channel: the frame IDs are fixed by the DBC.

Each message is encoded (and range-checked) in the caller's thread; the alive
counters and CRCs are filled in when its frames are transmitted, so the counters
advance in wire order even when faults delay or reorder messages. A corrupt fault
flips one bit of one frame after its CRC was computed, as noise on the wire would.
Every CRC is keyed with the run's key byte (:func:`~transport.can_codec.key_byte`),
so frames of another rig or a tool on the same bus are refused as ``foreign``.
"""

from __future__ import annotations

import logging
import time

from transport.can_codec import Reassembler, default_codec, key_byte
from transport.link import LinkBase, LinkConfig

log = logging.getLogger(__name__)


class CanLink(LinkBase):
    """One end of the CAN link (see the module docstring)."""

    kind = "can"

    def __init__(self, cfg: LinkConfig, role: str, *, tx: bool = True, rx: bool = True) -> None:
        super().__init__(cfg, role, tx=tx, rx=rx)
        import can

        self._can = can
        self._codec = default_codec()
        self._counters: dict[int, int] = {}
        self._key_byte = key_byte(cfg.key)
        self._reasm = Reassembler(self._codec, self.recv_type, self._key_byte)
        self.counts.update(frames_transmitted=0)
        c = cfg.can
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
        log.info("can link %s on %s", role, where)

    def _prepare(self, msg) -> list[tuple[int, int]]:
        return self._codec.payloads(msg)

    def _transmit(self, payloads: list[tuple[int, int]], corrupt: int | None) -> None:
        frames = []
        for frame_id, word in payloads:
            counter = (self._counters.get(frame_id, -1) + 1) & 0xF
            self._counters[frame_id] = counter
            frames.append((frame_id, self._codec.seal(frame_id, word, counter, self._key_byte)))
        if corrupt is not None:
            k = corrupt % len(frames)
            bit = (corrupt // len(frames)) % 64
            frame_id, data = frames[k]
            flipped = bytearray(data)
            flipped[bit // 8] ^= 1 << (bit % 8)
            frames[k] = (frame_id, bytes(flipped))
        Message = self._can.Message
        for frame_id, data in frames:
            self._bus.send(Message(arbitration_id=frame_id, data=data, is_extended_id=False))
        self.counts["frames_transmitted"] += len(frames)

    def _recv_one(self, deadline: float | None):
        bus, reasm = self._bus, self._reasm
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
        rejected = dict(self._reasm.rejected)
        out["rejected"] = rejected
        out["rejected_total"] = sum(rejected.values())
        out["frames_received"] = self._reasm.frames_ok
        out["counter_jumps"] = self._reasm.counter_jumps
        out["node"] = self.node
        return out

    def _close(self) -> None:
        bus = getattr(self, "_bus", None)
        if bus is not None:
            try:
                bus.shutdown()
            except Exception as exc:
                log.debug("CAN bus shutdown failed: %s", exc)
