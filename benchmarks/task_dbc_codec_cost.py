"""The CAN codec's per-tick cost with a task's DBC against the codec before it (one process).

Times what a run does per State over CAN (encode it into frames, reassemble them) with three
codecs in alternation, in one process: the ``transport/can_codec.py`` of another checkout
(``--base``, e.g. the commit before the task DBC) on its ``hil.dbc``, this tree's on
``hil.dbc``, and this tree's on the cargo task's DBC (:mod:`transport.dbc`). Reports the
fastest round of each and its ratio to the base (docs/decisions/2026-12-22-task-dbc.md).

    git worktree add /tmp/base c4095a2   # or: git archive c4095a2 transport | tar -x -C /tmp/base
    python benchmarks/task_dbc_codec_cost.py --base /tmp/base
"""

from __future__ import annotations

import argparse
import importlib.util
import sys
import time
from pathlib import Path

from transport.can_codec import CanCodec, Reassembler
from transport.dbc import CanSignals
from transport.messages import State

CARGO = CanSignals("cargo", ("px", "py", "pz", "vx", "vy", "vz", "theta", "phi", "dtheta", "dphi"),
                   ("m",) * 3 + ("m/s",) * 3 + ("rad",) * 2 + ("rad/s",) * 2, ("ax", "ay", "az"), ("m/s^2",) * 3,
                   (-3.0,) * 3, (3.0,) * 3)
X = tuple(0.25 * i - 1.0 for i in range(10))  # a cargo state, as hil bench transport's codec row


def _base_module(base: Path):
    path = base / "transport" / "can_codec.py"
    spec = importlib.util.spec_from_file_location("base_can_codec", path)
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # dataclasses look their module up
    spec.loader.exec_module(module)
    return module


def _round_us(codec, reassembler, n: int) -> float:
    counters, reasm = {}, reassembler(codec, State)
    t0 = time.perf_counter_ns()
    for k in range(n):
        for fid, data in codec.encode(State(seq=k, t_mono_ns=10**12, t_sim_ns=k, x=X), counters):
            reasm.feed(fid, data)
    return (time.perf_counter_ns() - t0) / n / 1e3


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--base", type=Path, required=True, help="a checkout holding the base transport/can_codec.py")
    parser.add_argument("--rounds", type=int, default=80, help="alternations (the fastest of each is kept)")
    parser.add_argument("--n", type=int, default=300, help="States per round")
    args = parser.parse_args()
    base = _base_module(args.base)
    variants = {"before (hil.dbc)": (base.CanCodec(), base.Reassembler), "after (hil.dbc)": (CanCodec(), Reassembler),
                "after (cargo DBC)": (CanCodec(CARGO), Reassembler)}
    best = dict.fromkeys(variants, float("inf"))
    for _ in range(args.rounds):
        for name, (codec, reassembler) in variants.items():
            best[name] = min(best[name], _round_us(codec, reassembler, args.n))
    for name, us in best.items():
        print(f"{name}: {us:.1f} us per State (encode + reassemble), {us / best['before (hil.dbc)']:.3f}x before")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
