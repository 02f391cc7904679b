"""``hil vbus``: run the virtual CAN bus (socketcand protocol) until interrupted.

Attach any python-can tool, e.g.::

    hil vbus --port 29536 &
    python -m can.logger -i socketcand -c vcan0 --bus-kwargs host=127.0.0.1 port=29536
"""

from __future__ import annotations

import argparse
import sys
import time

HELP = "run the virtual CAN bus (socketcand protocol, bit-timed wire) until interrupted"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--host", default="127.0.0.1", help="address to listen on (default 127.0.0.1, loopback only)")
    parser.add_argument("--port", type=int, default=29536, help="TCP port (default 29536, socketcand's; 0 picks a free one)")
    parser.add_argument("--bitrate", type=int, default=1_000_000, help="wire bitrate in bit/s (default 1000000)")
    parser.add_argument("--status-every", type=float, default=0.0, metavar="S",
                        help="print frames and bus load every S seconds (default: only at exit)")


def _line(stats: dict, prev: dict | None, dt: float | None) -> str:
    text = (f"clients {stats['clients']}  frames {stats['frames']}  bits {stats['bits']}  "
            f"load {stats['load_pct']:.1f}% (since start)")
    if prev is not None and dt:
        busy = sum(c["busy_s"] for c in stats["channels"].values()) - sum(c["busy_s"] for c in prev["channels"].values())
        text += f"  {100 * busy / dt:.1f}% (last {dt:.0f} s)"
    if stats["clients_dropped"]:
        text += f"  dropped clients {stats['clients_dropped']}"
    return text


def main(args: argparse.Namespace) -> int:
    from transport.vbus import VirtualCanBus

    try:
        bus = VirtualCanBus(host=args.host, port=args.port, bitrate=args.bitrate)
        bus.start()
    except (ValueError, OSError) as exc:
        print(f"hil vbus: {exc}", file=sys.stderr)
        return 2
    print(f"vbus listening on {args.host}:{bus.port} at {args.bitrate} bit/s "
          f"(python-can: interface=socketcand host={args.host} port={bus.port} channel=vcan0)", flush=True)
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
        stats = bus.stats()
        bus.stop()
    print(_line(stats, None, None), flush=True)
    return 0
