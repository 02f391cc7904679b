"""``hil bench policies``: median time per decision of each action selector.

Each policy decides on a vectorised numpy concave quadratic ``q(U) = sum((U H) * U) + U g``
in d = 3 and d = 5 (box [-3, 3]^d), drawn as ``hil experiment policies`` draws those of its
Fig. 4 (:func:`hil.experiments.policy_comparison.quadratics.random_concave`). The policies
are timed in interleaved rounds (every round times a block of decisions of each policy in
turn), so load from other processes on a shared machine hits them all alike; the median
over rounds is reported, with each policy's ratio to ``discrete`` measured in the same run.
Absolute numbers depend on the machine and its load; the ratios are the result.
"""

from __future__ import annotations

import argparse
import json
import platform
import time
from pathlib import Path

import numpy as np

from controller.policies import POLICIES
from hil.experiments.policy_comparison.quadratics import random_concave
from hil.fmt import sig

HELP = "median us per decision of each action selector at d = 3 and 5, and the ratio to discrete"

TARGET_CONVEX_SUM_D3_US = 30.0
"""Target: a Convex Sum decision at d = 3 within this many µs."""
TARGET_SPEEDUP_D5 = 300.0
"""Target: every axial policy at least this many times faster than discrete at d = 5."""
AXIAL = ("manhattan", "convex_sum", "axial_sum", "axial_composition")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The options of ``hil bench policies``."""
    parser.add_argument("--dims", default="3,5", help="comma-separated input dimensions (default 3,5)")
    parser.add_argument("--rounds", type=int, default=15, help="interleaved timing rounds (default 15)")
    parser.add_argument("--block-s", type=float, default=0.01,
                        help="target seconds per policy per round; fast policies repeat to fill it (default 0.01)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the random quadratics")
    parser.add_argument("--out", type=Path, help="also write the results as JSON to this file")


def _block(fn, reps: int) -> float:
    """Mean seconds per call of ``fn`` over ``reps`` back-to-back calls."""
    t0 = time.perf_counter()
    for _ in range(reps):
        fn()
    return (time.perf_counter() - t0) / reps


def bench(dims: list[int], rounds: int, block_s: float, seed: int) -> dict:
    """Per d of ``dims`` and per policy (and, for reference, ``q`` itself on the 3d rows that
    one axial decision evaluates): median and p90 µs per decision over ``rounds`` interleaved rounds of about
    ``block_s`` each, decisions timed, and the ratio to (and speed-up over) ``discrete`` in the
    same rounds, so ``ratio_to_discrete * speedup_vs_discrete == 1``."""
    rng = np.random.default_rng(seed)
    results = {}
    for d in dims:
        q = random_concave(d, rng)
        lo, hi = np.full(d, -3.0), np.full(d, 3.0)
        U3d = np.zeros((3 * d, d))
        calls = {"q (3d rows)": lambda: q(U3d)}
        calls.update({name: (lambda p=policy: p(q, lo, hi)) for name, policy in POLICIES.items()})
        reps = {}
        for name, fn in calls.items():  # warm up (caches, allocator) and size the blocks
            once = min(_block(fn, 1) for _ in range(3))
            reps[name] = max(1, int(block_s / max(once, 1e-7)))
        samples: dict[str, list[float]] = {name: [] for name in calls}
        for _ in range(rounds):
            for name, fn in calls.items():
                samples[name].append(_block(fn, reps[name]))
        median = {name: float(np.median(v)) * 1e6 for name, v in samples.items()}
        base = median["discrete"]
        results[d] = {
            name: {
                "median_us": median[name],
                "p90_us": float(np.percentile(samples[name], 90)) * 1e6,
                "decisions_timed": rounds * reps[name],
                "ratio_to_discrete": median[name] / base,
                "speedup_vs_discrete": base / median[name],
            }
            for name in calls
        }
    return results


def format_table(results: dict) -> str:
    """:func:`bench`'s results as a text table: a row per policy, columns per d (and the growth
    from the smallest d to the largest)."""
    dims = sorted(results)
    names = list(next(iter(results.values())))
    head = f"{'policy':<20}" + "".join(f"{f'd={d} us':>12}{'/discrete':>11}{'x faster':>10}" for d in dims)
    if len(dims) >= 2:
        head += f"{f'd{dims[-1]}/d{dims[0]}':>9}"
    lines = [head, "-" * len(head)]
    for name in names:
        row = f"{name:<20}"
        for d in dims:
            r = results[d][name]
            row += f"{sig(r['median_us']):>12}{sig(r['ratio_to_discrete']):>11}{sig(r['speedup_vs_discrete']):>10}"
        if len(dims) >= 2:
            row += f"{sig(results[dims[-1]][name]['median_us'] / results[dims[0]][name]['median_us']):>9}"
        lines.append(row)
    return "\n".join(lines)


def target_lines(results: dict) -> list[str]:
    """The targets (:data:`TARGET_CONVEX_SUM_D3_US`, :data:`TARGET_SPEEDUP_D5`), each with its
    measured value and ``met`` or ``MISSED``, for the dimensions that were measured."""
    out = []
    if 3 in results:
        cs = results[3]["convex_sum"]["median_us"]
        verdict = "met" if cs <= TARGET_CONVEX_SUM_D3_US else "MISSED"
        out.append(f"target convex_sum at d=3 <= {TARGET_CONVEX_SUM_D3_US:g} us: {sig(cs)} us ({verdict})")
    if 5 in results:
        worst = min(AXIAL, key=lambda n: results[5][n]["speedup_vs_discrete"])
        s = results[5][worst]["speedup_vs_discrete"]
        verdict = "met" if s >= TARGET_SPEEDUP_D5 else "MISSED"
        out.append(f"target axial policies >= {TARGET_SPEEDUP_D5:g}x faster than discrete at d=5: slowest is "
                   f"{worst} at {sig(s)}x ({verdict})")
    return out


def main(args: argparse.Namespace) -> int:
    """``hil bench policies``: 2 for bad options, else 0 (the table and the targets printed)."""
    try:
        dims = [int(x) for x in str(args.dims).split(",") if x.strip()]
    except ValueError:
        print(f"--dims={args.dims!r}: expected comma-separated positive integers such as 3,5")
        return 2
    if not dims or min(dims) < 1 or max(dims) > 6:
        print(f"--dims={args.dims!r}: expected dimensions between 1 and 6 (discrete grows as 13**d)")
        return 2
    if args.rounds < 1 or not args.block_s > 0:
        print("--rounds must be >= 1 and --block-s > 0")
        return 2
    t0 = time.perf_counter()
    results = bench(dims, args.rounds, args.block_s, args.seed)
    print(f"median time per decision, vectorised numpy quadratic q, box [-3, 3]^d; {args.rounds} interleaved rounds")
    print(format_table(results))
    for line in target_lines(results):
        print(line)
    print(f"({time.perf_counter() - t0:.0f} s. Shared machine: absolute times are noisy, the ratios were measured "
          "in the same run. Re-run: hil bench policies [--out FILE])")
    if args.out:
        payload = {
            "benchmark": "policies",
            "machine": {"python": platform.python_version(), "numpy": np.__version__, "processor": platform.machine()},
            "settings": {"dims": dims, "rounds": args.rounds, "block_s": args.block_s, "seed": args.seed},
            "results": {str(d): r for d, r in results.items()},
            "targets": target_lines(results),
        }
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(payload, indent=1) + "\n")
        print(f"wrote {args.out}")
    return 0
