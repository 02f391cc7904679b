"""A foreign CAN node: ID 0x010 frames at RATE frames/s onto a running hil run's virtual bus
(python-can's socketcand client), until the run ends.

    python benchmarks/can_flood.py RUN 3500 &
    hil run --task cargo --policy convex-sum --mode realtime --rate 100 --duration 12 --link can --seed 3 --out RUN

metrics.json's "bus" then shows the load, our frames and the foreign node's, and the
arbitration contests our frames lost."""
import json
import sys
import time
from pathlib import Path
import can
run = Path(sys.argv[1])
rate = float(sys.argv[2])
while not (run / "ports.json").exists():
    time.sleep(0.01)
ports = json.loads((run / "ports.json").read_text())
bus = can.Bus(interface="socketcand", host="127.0.0.1", port=ports["can_port"], channel="vcan0", tcp_tune=True)
n, t0 = 0, time.monotonic()
try:
    while not (run / "run.json").exists() and time.monotonic() - t0 < 60:
        due = t0 + n / rate
        if time.monotonic() < due:
            time.sleep(max(0.0, due - time.monotonic() - 0.0005))
            continue
        bus.send(can.Message(arbitration_id=0x010, data=bytes(8), is_extended_id=False))
        n += 1
except OSError:
    pass
print(f"flood sent {n} frames in {time.monotonic() - t0:.1f} s", flush=True)
