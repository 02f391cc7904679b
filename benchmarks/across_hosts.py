"""Realtime runs with the controller on another host against the same runs on one host.

Two network namespaces joined by a veth pair stand for two hosts (tests/hil/netns.py: made
here, deleted at the end; needs root). For each rate, the same realtime cargo run (PD hover,
``--link zenoh`` and ``--link both``) is flown twice, alternating: with both ends on
loopback in host A, and with the controller node in host B across the veth. It prints the
state-sent -> command-applied latency p50 / p99 of each (the round trip a tick pays) and
their ratio, and writes them as JSON.

    python benchmarks/across_hosts.py --rates 200,1000 --seconds 5 --out across.json
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from hil.config import RunConfig  # noqa: E402
from hil.lifecycle.session import new_key  # noqa: E402
from tests.hil.netns import two_hosts  # noqa: E402


def fly(hosts, cfg: RunConfig, out: Path) -> dict:
    cfg.write(out.with_suffix(".json"))
    r = subprocess.run(hosts.cmd(hosts.a, [sys.executable, "-m", "hil", "run", "--scenario", str(out.with_suffix(".json")),
                                           "--out", str(out)]), cwd=ROOT, capture_output=True, text=True, timeout=600)
    if r.returncode != 0:
        raise SystemExit(f"run {out} failed: {r.stderr.strip().splitlines()[-1:]}")
    m = json.loads((out / "metrics.json").read_text())
    return {"p50_us": m["latency_us"]["p50"], "p99_us": m["latency_us"]["p99"], "deadline_misses": m["deadline_misses"],
            "lost": m["lost_messages"], "failsafe_ticks": m["failsafe_ticks"]}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rates", default="200,1000")
    ap.add_argument("--links", default="zenoh,both")
    ap.add_argument("--seconds", type=float, default=5.0)
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument("--out", default="across_hosts.json")
    args = ap.parse_args(argv)
    rows = []
    with tempfile.TemporaryDirectory(prefix="hil-across-") as tmp, two_hosts() as hosts:
        tmp = Path(tmp)
        key = new_key(tmp / "k")
        node = subprocess.Popen(hosts.cmd(hosts.b, [sys.executable, "-m", "hil", "node", "controller", "--listen",
                                                    f"tcp/{hosts.addr_b}:0", "--key", str(key), "--home", str(tmp / "home")]),
                                cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
        try:
            at = node.stdout.readline().split("listening on ", 1)[1].split()[0]
            for link in args.links.split(","):
                for rate in (float(r) for r in args.rates.split(",")):
                    base = dict(task="cargo", controller="examples.pd_hover:PDHover", mode="realtime", rate_hz=rate,
                                duration_s=args.seconds, link=link, seed=1, start_state=(0.3, 0, 0.2, 0, 0, 0, 0, 0, 0, 0))
                    got = {"loopback": [], "across": []}
                    for i in range(args.repeats):  # alternating, so the machine's load falls on both alike
                        got["loopback"].append(fly(hosts, RunConfig(**base), tmp / f"l-{link}-{rate:g}-{i}"))
                        got["across"].append(fly(hosts, RunConfig(**base, controller_at=at, key_file=str(key)),
                                                 tmp / f"a-{link}-{rate:g}-{i}"))
                    med = {k: {s: sorted(r[s] for r in v)[len(v) // 2] for s in ("p50_us", "p99_us")} for k, v in got.items()}
                    row = {"link": link, "rate_hz": rate, **{f"{k}_{s}": med[k][s] for k in med for s in med[k]},
                           "ratio_p50": med["across"]["p50_us"] / med["loopback"]["p50_us"], "runs": got}
                    rows.append(row)
                    print(f"{link:5s} {rate:6.0f} Hz: loopback p50 {med['loopback']['p50_us']:.0f} µs / p99 "
                          f"{med['loopback']['p99_us']:.0f} µs; across the veth p50 {med['across']['p50_us']:.0f} µs / p99 "
                          f"{med['across']['p99_us']:.0f} µs ({row['ratio_p50']:.2f}x p50)", flush=True)
        finally:
            node.terminate()
            node.wait(timeout=30)
    Path(args.out).write_text(json.dumps(rows, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
