"""What a 200 ms link cut does to a Zenoh stream between two hosts, per transport and lease.

Two network namespaces joined by a veth pair (tests/hil/netns.py; needs root). A publisher
on host A sends one sample every 10 ms for 14 s; a subscriber on host B records arrivals;
3 s in, host A's end of the veth goes down for 200 ms. Printed per setting: samples
received, the longest gap between arrivals and the sequence numbers around it (a jump:
samples lost; none: they came late, as a burst).

    python benchmarks/zenoh_link_cut.py                    # tcp and udp, leases default / 1000 / 300 ms
"""

from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from tests.hil.netns import two_hosts  # noqa: E402

PEER = r"""
import json, sys, time, zenoh
role, ep, lease = sys.argv[1], sys.argv[2], sys.argv[3]
cfg = {"mode": "peer", "listen": {"endpoints": [ep] if role == "pub" else []},
       "connect": {"endpoints": [] if role == "pub" else [ep],
                   "retry": {"period_init_ms": 20, "period_max_ms": 200, "period_increase_factor": 1.5}},
       "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}, "delay": 0}}
if lease != "default":
    cfg["transport"] = {"link": {"tx": {"lease": int(lease), "keep_alive": 4}}}
s = zenoh.open(zenoh.Config.from_json5(json.dumps(cfg)))
t0 = time.monotonic()
if role == "pub":
    pub, k = s.declare_publisher("probe/x"), 0
    while time.monotonic() - t0 < 14:
        pub.put(json.dumps(k)); k += 1
        time.sleep(0.01)
else:
    sub, arrivals = s.declare_subscriber("probe/x"), []
    while time.monotonic() - t0 < 14:
        smp = sub.try_recv()
        if smp is None:
            time.sleep(0.001)
            continue
        arrivals.append((time.monotonic(), json.loads(bytes(smp.payload.to_bytes()))))
    print(json.dumps(arrivals))
s.close()
"""


def one(hosts, proto: str, lease: str, port: int) -> str:
    ep = f"{proto}/{hosts.addr_a}:{port}"
    pub = subprocess.Popen(hosts.cmd(hosts.a, [sys.executable, "-c", PEER, "pub", ep, lease]))
    time.sleep(0.5)
    sub = subprocess.Popen(hosts.cmd(hosts.b, [sys.executable, "-c", PEER, "sub", ep, lease]), stdout=subprocess.PIPE, text=True)
    try:
        time.sleep(3.0)
        hosts.link(up=False)
        time.sleep(0.2)
        hosts.link(up=True)
        arrivals = json.loads(sub.communicate(timeout=60)[0])
    finally:
        hosts.link(up=True)
        for p in (sub, pub):
            if p.poll() is None:
                p.kill()
            p.wait()
    gaps = sorted(((b[0] - a[0], a[1], b[1]) for a, b in zip(arrivals, arrivals[1:])), reverse=True)
    g, before, after = gaps[0]
    return (f"{proto} lease {lease:>7}: received {len(arrivals)}, longest gap {g * 1e3:.0f} ms "
            f"(seq {before} -> {after}: {after - before - 1} lost)")


def main() -> int:
    with two_hosts() as hosts:
        for i, (proto, lease) in enumerate((p, le) for p in ("tcp", "udp") for le in ("default", "1000", "300")):
            print(one(hosts, proto, lease, 47555 + i), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
