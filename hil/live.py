"""``hil run --live [PORT]``: watch a run as it flies, in Foxglove (its live WebSocket connection).

The launcher serves the run on ``ws://127.0.0.1:PORT`` (Foxglove SDK, loopback only) with
the channels of ``hil export``'s MCAP file, in its message layout (:func:`document`): ``/plant/state`` (plant ticks: true state,
input in force, failsafe, and with models on what the sensor gave and the realised input),
``/controller/tick`` (controller ticks: compute, deadline met, action), ``/scene`` and
``/tf`` (the 3-D scene). The two processes send their rows as telemetry datagrams
(:mod:`transport.telemetry`): at most 50 per second per topic, plus every failsafe tick
and every deadline miss, on a non-blocking socket from the loop's own thread, so a
viewer never holds up a loop; a slow one loses telemetry, never ticks.
"""

from __future__ import annotations

import json
import logging
import socket
import threading
import time

log = logging.getLogger(__name__)

TOPICS = ("/plant/state", "/controller/tick")


def document(row: dict) -> dict:
    """A log row as ``hil export`` writes it: ``x_`` / ``u_`` columns grouped under ``x`` / ``u``,
    the "did not happen" sentinels (-1 stamps, NaN) left out."""
    doc: dict = {}
    for name, value in row.items():
        if value is None or (isinstance(value, float) and value != value) or (name.endswith("_ns") and value == -1):
            continue
        if name[:2] in ("x_", "u_"):
            doc.setdefault(name[0], {})[name[2:]] = value
        else:
            doc[name] = value
    return doc


class LiveView:
    """The Foxglove server of one run and the telemetry receiver feeding it."""

    def __init__(self, port: int, task: str) -> None:
        import foxglove

        from hil.export.scene import geometry

        if isinstance(port, bool) or not isinstance(port, int) or not 1 <= port <= 65535:
            raise ValueError(f"--live {port!r}: expected a TCP port in [1, 65535]")
        self.task = task
        self._ctx = foxglove.Context()
        try:
            self._server = foxglove.start_server(name="hil run", host="127.0.0.1", port=port, context=self._ctx)
        except Exception as exc:  # the SDK raises its own error for a port in use
            raise ValueError(f"--live {port}: cannot serve on 127.0.0.1:{port} ({exc})") from None
        self.port = port
        self._channels = {t: foxglove.Channel(t, schema={"title": f"hil{t.replace('/', '.')}", "type": "object"},
                                              message_encoding="json", context=self._ctx) for t in TOPICS}
        self._geo = geometry(task)  # None: a task without a scene
        self._scene = self._tf = None
        if self._geo is not None:
            from foxglove.channels import FrameTransformsChannel, SceneUpdateChannel

            self._scene = SceneUpdateChannel("/scene", context=self._ctx)
            self._tf = FrameTransformsChannel("/tf", context=self._ctx)
        self._obs_names: list[str] | None = None
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 22)
        self._sock.bind(("127.0.0.1", 0))
        self._sock.settimeout(0.2)
        self.counts = {"received": 0, "bad": 0}
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="live-view", daemon=True)
        self._thread.start()
        log.info("live view on ws://127.0.0.1:%d (Foxglove: Open connection -> Foxglove WebSocket)", port)

    @property
    def telemetry_port(self) -> int:
        return self._sock.getsockname()[1]

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                data = self._sock.recv(65536)
            except socket.timeout:
                continue
            except OSError:
                return
            try:
                msg = json.loads(data)
                topic, row = msg["topic"], msg["data"]
            except (ValueError, KeyError, TypeError):
                self.counts["bad"] += 1
                continue
            self.counts["received"] += 1
            now = time.time_ns()
            channel = self._channels.get(topic)
            if channel is None:
                self.counts["bad"] += 1
                continue
            channel.log(document(row), log_time=now)
            if topic == "/plant/state" and self._scene is not None:
                self._draw(row, now)

    def _draw(self, row: dict, now: int) -> None:
        from hil.export.scene import tick

        x = {k[2:]: v for k, v in row.items() if k.startswith("x_")}
        try:
            scene, tf = tick(self.task, self._geo, x, now)
        except (KeyError, TypeError, ValueError) as exc:  # a row without the observation the scene needs
            log.debug("live view: no scene for this row (%s)", exc)
            return
        self._scene.log(scene, log_time=now)
        self._tf.log(tf, log_time=now)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(2.0)
        self._sock.close()
        try:
            self._server.stop()
        except Exception as exc:
            log.debug("live view: server stop failed: %s", exc)


def watch(port: int, stop: threading.Event, on_message, connect_timeout_s: float = 60.0) -> None:
    """A minimal client of Foxglove's WebSocket protocol (``foxglove.sdk.v1``) for scripts and
    tests: connect to ``ws://127.0.0.1:port`` (retrying until ``connect_timeout_s``), subscribe
    to every advertised channel, and call ``on_message(topic, payload_bytes)`` for each
    message until ``stop`` is set or the server goes away. Needs the ``websockets`` package
    (the test extra)."""
    import struct

    from websockets.exceptions import InvalidHandshake
    from websockets.sync.client import connect

    t_end = time.monotonic() + connect_timeout_s
    while not stop.is_set() and time.monotonic() < t_end:
        try:
            ws = connect(f"ws://127.0.0.1:{port}", subprotocols=["foxglove.sdk.v1"], open_timeout=1)
            break
        except (OSError, InvalidHandshake):
            time.sleep(0.02)
    else:
        return
    topics: dict[int, str] = {}
    with ws:
        while not stop.is_set():
            try:
                frame = ws.recv(timeout=0.2)
            except TimeoutError:
                continue
            except Exception:  # the server went away with the run
                return
            if isinstance(frame, str):
                msg = json.loads(frame)
                if msg.get("op") == "advertise":
                    subs = []
                    for ch in msg["channels"]:
                        topics[len(topics)] = ch["topic"]
                        subs.append({"id": len(topics) - 1, "channelId": ch["id"]})
                    ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))
            elif frame[0] == 1:  # message data: opcode, subscription id (u32), log time (u64), payload
                sub_id, _ = struct.unpack_from("<IQ", frame, 1)
                on_message(topics.get(sub_id, "?"), frame[13:])
