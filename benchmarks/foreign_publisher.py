"""A foreign Zenoh publisher against a running hil run (the instrument issue's experiment): wait for RUN/ports.json, then publish on the run's
cmd key 50 garbage payloads, 50 truncated ones and 200 well-formed Commands (no key; seq and
state_seq from 1,000,000), as a separate Zenoh peer connected to the plant's port.

    python benchmarks/foreign_publisher.py RUN 2.0 &
    hil run --task cargo --policy convex-sum --mode realtime --rate 100 --duration 12 --link zenoh \
        --seed 3 --stop-on-success --out RUN

The run must complete as without it, with every payload counted in metrics.json
(rejected_by_reason)."""
import json
import os
import sys
import time
from pathlib import Path
import zenoh
from transport.messages import Command
from transport.zenoh_codec import encode
from transport.zenoh_link import loopback_config

run = Path(sys.argv[1])
delay = float(sys.argv[2]) if len(sys.argv) > 2 else 2.0
while not (run / "ports.json").exists():
    time.sleep(0.01)
ports = json.loads((run / "ports.json").read_text())
s = zenoh.open(zenoh.Config.from_json5(json.dumps(loopback_config(ports["zenoh_port"], listen=False))))
pub = s.declare_publisher(f"hil/{ports['rig']}/cmd")
time.sleep(delay)
n = 0
for k in range(50):
    pub.put(os.urandom(60))
    n += 1
    time.sleep(0.002)
for k in range(50):
    pub.put(encode(Command(seq=k, t_mono_ns=1, state_seq=0, u=(3.0, 3.0, 3.0)))[:30])
    n += 1
    time.sleep(0.002)
for k in range(200):
    pub.put(encode(Command(seq=1_000_000 + k, t_mono_ns=time.monotonic_ns(), state_seq=1_000_000 + k, u=(3.0, -3.0, 3.0))))
    n += 1
    time.sleep(0.005)
print(f"attacker published {n} payloads", flush=True)
s.close()
