"""What recording its frames (``CanConfig.record``, an end on a bus the launcher does not run)
costs a CAN link per tick, against the same link not recording, in one command.

    python benchmarks/can_record_cost.py [TICKS] [ROUNDS]

A plant end and a controller end on a virtual bus (``hil vbus``, a process of its own as
the launcher's bus is to a run's ends) fly TICKS ticks of one
State (10 values, 11 frames) and one Command (3 values) each, in ROUNDS rounds that
alternate not recording / recording (new links each round, so neither order nor warm-up
favours one). Printed: per tick, the plant's ``send`` call (what its loop waits for), the
controller's receive-and-send, and the whole round trip (which the bus's wire time, ~1.5 ms
for 14 frames at 1 Mbit/s, dominates); p50 and p99 of each, and recording / not as a ratio.
"""

from __future__ import annotations

import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from transport.links import CanConfig, LinkConfig, open_link
from transport.messages import Command, State


def _state(seq: int) -> State:
    return State(seq=seq, t_mono_ns=time.monotonic_ns(), t_sim_ns=seq * 10_000_000,
                 x=tuple(round(0.001 * seq + 0.37 * i - 1.0, 4) for i in range(10)))


def one_round(port: int, ticks: int, record_dir: Path | None) -> dict[str, list[float]]:
    def cfg(role: str) -> LinkConfig:
        rec = str(record_dir / f"bus-{role}.log") if record_dir is not None else ""
        return LinkConfig(kind="can", rig="bench", can=CanConfig(port=port, record=rec), key=b"k" * 16)

    out: dict[str, list[float]] = {"send": [], "controller": [], "round_trip": []}
    with open_link(cfg("plant"), "plant") as plant, open_link(cfg("controller"), "controller") as ctrl:
        time.sleep(0.1)  # past the bus's join grace
        for seq in range(ticks + 20):  # the first 20 warm up
            t0 = time.perf_counter()
            plant.send(_state(seq))
            t1 = time.perf_counter()
            got = ctrl.recv(2.0)
            t2 = time.perf_counter()
            ctrl.send(Command(seq=seq, t_mono_ns=time.monotonic_ns(), state_seq=got.seq if got else -1, u=(0.1, -0.2, 0.3)))
            t3 = time.perf_counter()
            if plant.recv(2.0) is None or got is None:
                raise RuntimeError(f"tick {seq}: a message did not arrive within 2 s")
            t4 = time.perf_counter()
            if seq >= 20:
                out["send"].append(t1 - t0)
                out["controller"].append(t3 - t2)
                out["round_trip"].append(t4 - t0)
    return out


def pct(xs: list[float], q: float) -> float:
    return statistics.quantiles(xs, n=100)[q - 1] if q < 100 else max(xs)


def main(ticks: int = 2000, rounds: int = 6) -> None:
    runs: dict[bool, dict[str, list[float]]] = {False: {}, True: {}}
    vbus = subprocess.Popen([sys.executable, "-m", "hil", "vbus", "--port", "0"], stdout=subprocess.PIPE, text=True)
    try:
        port = int(vbus.stdout.readline().split("vbus listening on ", 1)[1].split()[0].rsplit(":", 1)[1])
        with tempfile.TemporaryDirectory() as tmp:
            for r in range(rounds):
                recording = r % 2 == 1
                d = Path(tmp) / f"r{r}" if recording else None
                if d is not None:
                    d.mkdir()
                for k, v in one_round(port, ticks, d).items():
                    runs[recording].setdefault(k, []).extend(v)
    finally:
        vbus.send_signal(2)
        vbus.wait(15)
    print(f"{ticks} ticks x {rounds // 2} rounds each, alternating; µs per tick")
    for k in ("send", "controller", "round_trip"):
        a, b = runs[False][k], runs[True][k]
        p50a, p50b, p99a, p99b = (1e6 * pct(x, q) for x, q in ((a, 50), (b, 50), (a, 99), (b, 99)))
        print(f"{k:11s} not recording p50 {p50a:8.1f} p99 {p99a:8.1f} | recording p50 {p50b:8.1f} p99 {p99b:8.1f} "
              f"| ratio p50 {p50b / p50a:.3f} p99 {p99b / p99a:.3f}")


if __name__ == "__main__":
    main(*(int(a) for a in sys.argv[1:3]))
