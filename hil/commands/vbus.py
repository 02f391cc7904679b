"""``hil vbus``: run the virtual CAN bus (socketcand protocol) until interrupted (SIGINT or SIGTERM).

Attach any python-can tool, e.g.::

    hil vbus --port 29536 --log bus.blf &
    python -m can.logger -i socketcand -c vcan0 --bus-kwargs host=127.0.0.1 port=29536

``--log FILE`` captures every frame on the wire (foreign nodes' too) with its bus
timestamp, in the format of the suffix (``.asc``, ``.blf``, ``.log``: candump). On exit it
prints the final statistics: one line for the bus, then one per channel with each node's
frames. With ``--can-profile dronecan`` and a ``--log``, it also reads the capture as DroneCAN
transfers: one line per node with its transfers by type and its last NodeStatus.
"""

from __future__ import annotations

import argparse
import signal
import sys
import threading
import time

HELP = "run the virtual CAN bus (socketcand protocol, bit-timed wire) until interrupted"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--host", default="127.0.0.1", help="address to listen on (default 127.0.0.1, loopback only)")
    parser.add_argument("--port", type=int, default=29536, help="TCP port (default 29536, socketcand's; 0 picks a free one)")
    parser.add_argument("--bitrate", type=int, default=1_000_000, help="wire bitrate in bit/s (default 1000000)")
    parser.add_argument("--status-every", type=float, default=0.0, metavar="S",
                        help="print frames and bus load every S seconds (default: only at exit)")
    parser.add_argument("--log", metavar="FILE",
                        help="capture every frame on the wire into FILE (.asc Vector ASC, .blf Vector BLF, .log candump)")
    parser.add_argument("--can-profile", dest="can_profile", default="dbc",
                        help="dronecan: at exit, also read the --log capture as DroneCAN transfers, per node")


def _line(stats: dict, prev: dict | None, dt: float | None) -> str:
    text = (f"clients {stats['clients']}  frames {stats['frames']}  bits {stats['bits']}  "
            f"load {stats['load_pct']:.1f}% (since start)")
    if prev is not None and dt:
        busy = sum(c["busy_s"] for c in stats["channels"].values()) - sum(c["busy_s"] for c in prev["channels"].values())
        text += f"  {100 * busy / dt:.1f}% (last {dt:.0f} s)"
    if stats["clients_dropped"]:
        text += f"  dropped clients {stats['clients_dropped']}"
    return text


def channel_lines(stats: dict) -> list[str]:
    """One line per channel: frames, load, arbitration, and each node's frames (``-`` after a node that left)."""
    lines = []
    for name, ch in stats["channels"].items():
        nodes = "  ".join(f"{node}={n['frames_sent']}{'' if n['connected'] else '-'}"
                          for node, n in ch["per_node"].items())
        lines.append(f"{name}: frames {ch['frames']}  load {ch['load_pct']:.1f}%  "
                     f"contests {ch['arbitrations_contested']}  losses {ch['arbitration_losses']}  "
                     f"tx_overflow {ch['tx_overflow']}  nodes {nodes or 'none'}")
    return lines


def _interrupt(signum, frame) -> None:
    raise KeyboardInterrupt  # SIGTERM ends the loop the way Ctrl-C does


def dronecan_lines(capture) -> list[str]:
    """One line per DroneCAN node in ``capture``: its transfers by data type and its last
    NodeStatus (uptime, health, mode); then frames no transfer took, by reason."""
    import can

    from transport.dronecan.dsdl import types
    from transport.dronecan.profile import NODE_STATUS
    from transport.dronecan.wire import TransferReceiver

    lays = {lay.dtid: lay for lay in types().values()}
    rx = TransferReceiver({dtid: lay.crc_seed for dtid, lay in lays.items()})
    by_node: dict[int, dict[str, int]] = {}
    status: dict[int, tuple] = {}
    for msg in can.LogReader(str(capture)):
        t = rx.feed(msg.arbitration_id, bytes(msg.data), extended=msg.is_extended_id, remote=msg.is_remote_frame,
                    error=msg.is_error_frame)
        if t is None:
            continue
        name = lays[t.dtid].full_name
        counts = by_node.setdefault(t.src, {})
        counts[name] = counts.get(name, 0) + 1
        if name == NODE_STATUS:
            status[t.src] = lays[t.dtid].unpack(t.payload)[0]
    health = ("OK", "WARNING", "ERROR", "CRITICAL")
    lines = []
    for node, counts in sorted(by_node.items()):
        text = "  ".join(f"{k}={v}" for k, v in sorted(counts.items()))
        if node in status:
            uptime, (h, mode, _), _ = status[node]
            text += f"  (NodeStatus: uptime {uptime} s, health {health[h]}, mode {mode})"
        lines.append(f"dronecan node {node}: {text}")
    if rx.rejected:
        lines.append("dronecan: frames in no transfer: " + ", ".join(f"{k} {v}" for k, v in sorted(rx.rejected.items())))
    return lines or ["dronecan: no transfers on the bus"]


def main(args: argparse.Namespace) -> int:
    from transport.vbus import VirtualCanBus

    if args.can_profile not in ("dbc", "dronecan"):
        print(f"hil vbus: --can-profile {args.can_profile!r}: expected dbc or dronecan", file=sys.stderr)
        return 2
    if args.can_profile == "dronecan" and not args.log:
        print("hil vbus: --can-profile dronecan reads the bus's capture: give --log FILE too", file=sys.stderr)
        return 2
    try:
        bus = VirtualCanBus(host=args.host, port=args.port, bitrate=args.bitrate, capture=args.log)
        bus.start()
    except (ValueError, OSError) as exc:
        print(f"hil vbus: {exc}", file=sys.stderr)
        return 2
    capture = f"; capturing to {args.log}" if args.log else ""
    print(f"vbus listening on {args.host}:{bus.port} at {args.bitrate} bit/s "
          f"(python-can: interface=socketcand host={args.host} port={bus.port} channel=vcan0){capture}", flush=True)
    in_main = threading.current_thread() is threading.main_thread()
    previous = signal.signal(signal.SIGTERM, _interrupt) if in_main else None
    prev, t_prev = None, time.monotonic()
    try:
        while True:
            time.sleep(args.status_every if args.status_every > 0 else 3600)
            if args.status_every > 0:
                stats, now = bus.stats(), time.monotonic()
                print(_line(stats, prev, now - t_prev), flush=True)
                prev, t_prev = stats, now
    except KeyboardInterrupt:
        pass
    finally:
        if in_main:
            signal.signal(signal.SIGTERM, previous)
        bus.stop()  # first: the capture is complete and every node is marked as gone
        stats = bus.stats()
    print(_line(stats, None, None), flush=True)
    for line in channel_lines(stats):
        print(line, flush=True)
    if "capture" in stats:
        c = stats["capture"]
        print(f"capture {c['path']}: {c['frames_written']} frames" + (f", {c['errors']} errors" if c["errors"] else ""),
              flush=True)
        if args.can_profile == "dronecan":
            for line in dronecan_lines(c["path"]):
                print(line, flush=True)
    return 0
