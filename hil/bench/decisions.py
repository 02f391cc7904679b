"""``hil bench decide``: what one decision of the built-in cargo controllers costs, and
that it chooses the same inputs as a reference revision.

Two measurements in one process:

1. **Time per decision.** In interleaved rounds (every round times a block of decisions
   of each entry in turn, so load from other processes hits them all alike), each call
   timed on its own in a tight loop:

   - *bare*: the axial policy (``manhattan``, ``convex_sum``, ``axial_sum``) at d = 3 on
     the random concave quadratic ``hil bench policies`` times them on, box [-3, 3]^3: the
     policy's own cost;
   - *act*: the built-in cargo controller ``hil run --task cargo --policy ...`` flies,
     :func:`hil.learn.policy_controller` with a θ, its ``act(obs, t_s)`` on states of a
     recorded cargo trajectory: the policy plus Q(x, u) = θᵀF(model(x, u)) at its inputs;
   - *reference act*: the same controller built by the code of ``--reference`` (default
     :data:`REFERENCE_REVISION`).

   Reported: p50 and p99 per decision, the ratio act / bare (the target of issue 15:
   Convex Sum at most :data:`TARGET_RATIO` times the bare policy) and reference act / act.
2. **Same bits.** Every input the controller chooses, compared bit for bit with the
   reference's: for each policy along its own recorded trajectory (``--steps`` model steps
   of the cargo task from a fixed start, flown by the reference) and at ``--states``
   random states drawn from the task's learning box.

The reference is ``plant/models.py``, ``controller/policies.py``, ``plant/tasks.py`` and
``controller/cafvi.py`` as they are at the revision, read with ``git show`` and loaded
beside today's modules (as ``hil bench learn`` loads its baseline learner); its controller
is built the way ``hil.learn.policy_controller`` built it there. θ is the cached one
(``hil.learn.cached_params``) when the cache has it for this code, learned first with
``--learn``, else :data:`FIXED_THETA` (the output says which).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import re
import tempfile
import time
from pathlib import Path
from types import SimpleNamespace

import numpy as np

from hil.bench.revision import load_module_at

HELP = "time per decision of the built-in cargo controllers against the bare axial policies; same bits as a reference"

REFERENCE_REVISION = "c451ac8"
"""The code before issue 15's speed-ups: the reference for the same-bits check."""
TARGET_RATIO = 2.0
"""Issue 15: a Convex Sum cargo decision costs at most twice the bare ``convex_sum`` at d = 3."""
POLICIES = ("convex-sum", "manhattan", "axial-sum")
FIXED_THETA = {
    "convex-sum": (-99.46651348941035, -2.1457132517916664, -304.63027333258106, -3.120118350173708),
    "manhattan": (-98.0253641090528, -1.0868229650436827, -272.45426616166, -1.2320520779281456),
    "axial-sum": (-98.02537354378804, -1.0868457906988245, -272.4788654285172, -1.23215211111873),
}
"""θ used when the cache has none for this code: what ``hil learn --task cargo`` learned at
:data:`REFERENCE_REVISION` with the default settings, seed 0 (all negative: stable)."""
REFERENCE_FILES = (("models", "plant/models.py"), ("policies", "controller/policies.py"),
                   ("tasks", "plant/tasks.py"), ("cafvi", "controller/cafvi.py"))


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--reference", default=REFERENCE_REVISION,
                        help=f"git revision whose code is the reference (default {REFERENCE_REVISION})")
    parser.add_argument("--rounds", type=int, default=15, help="interleaved timing rounds (default 15)")
    parser.add_argument("--block", type=int, default=200, help="decisions per entry per round (default 200)")
    parser.add_argument("--steps", type=int, default=750, help="model steps of each recorded trajectory (default 750)")
    parser.add_argument("--states", type=int, default=300, help="random states of the same-bits check (default 300)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the quadratic, the start and the random states")
    parser.add_argument("--learn", action="store_true", help="learn θ into the cache where it has none (seconds per policy)")
    parser.add_argument("--quick", action="store_true", help="a small run: 3 rounds of 50, 100 steps, 50 states")
    parser.add_argument("--out", type=Path, help="also write the results as JSON to this file")


# --------------------------------------------------------------------------- the reference


def load_reference(revision: str) -> SimpleNamespace:
    """The model, policies, tasks and CAFVI modules of ``revision`` as modules named
    ``<name>_<revision>``, each importing the others of the same revision."""
    tag = re.sub(r"\W", "_", revision)
    with tempfile.TemporaryDirectory(prefix="hil-bench-decide-") as folder:  # loaded modules need no files
        modules = {name: load_module_at(revision, path, f"{name}_{tag}", Path(folder), option="--reference")
                   for name, path in REFERENCE_FILES}
    # each module imported today's siblings at its top level: point it at the revision's
    modules["tasks"].models = modules["models"]
    modules["cafvi"]._policies = modules["policies"]
    task = modules["tasks"]._TASKS["cargo"]()
    return SimpleNamespace(revision=revision, task=task, **modules)


def reference_act(ref: SimpleNamespace, policy: str, theta):
    """The controller ``hil.learn.policy_controller`` built at the reference revision."""
    from controller.api import CallableController
    from hil.learn import policy_name

    t = ref.task
    act = ref.cafvi.make_policy(t.model_step, t.features, np.asarray(theta, dtype=float), policy_name(policy),
                                t.cmd_lo, t.cmd_hi)
    return CallableController(lambda obs, t_s: act(np.asarray(obs, dtype=float))).act


# --------------------------------------------------------------------------- θ and states


def thetas(learn: bool, say=lambda msg: None) -> dict[str, dict]:
    """θ for each policy: the cache's for this code (learned first with ``learn``), else :data:`FIXED_THETA`."""
    from hil.learn import cache_path, cached_params

    out = {}
    for policy in POLICIES:
        path = cache_path("cargo", policy)
        if path.exists() or learn:
            params = cached_params("cargo", policy, announce=say)
            out[policy] = {"theta": [float(t) for t in params["theta"]], "source": f"cache {path}"}
        else:
            out[policy] = {"theta": list(FIXED_THETA[policy]),
                           "source": f"FIXED_THETA in hil/bench/decisions.py (learned at {REFERENCE_REVISION}; "
                                     "the cache has none for this code: --learn learns it)"}
    return out


def trajectory(step, act, x0: np.ndarray, steps: int) -> np.ndarray:
    """The states x_0 .. x_(steps-1) of ``act`` flown on the model ``step`` from ``x0``."""
    X = np.empty((steps, x0.size))
    x = x0
    for k in range(steps):
        X[k] = x
        x = step(x[None], act(x, 0.0)[None])[0]
    return X


def same_bits(act, ref_act, X: np.ndarray) -> dict:
    """How many of the states in ``X`` both controllers choose the same float64 bits at."""
    same, first = 0, None
    for i, x in enumerate(X):
        a, b = np.asarray(act(x, 0.0)), np.asarray(ref_act(x, 0.0))
        if a.dtype == b.dtype and a.shape == b.shape and a.tobytes() == b.tobytes():
            same += 1
        elif first is None:
            first = {"index": i, "x": x.tolist(), "u": a.tolist(), "u_reference": b.tolist()}
    return {"same": same, "of": len(X), "first_difference": first}


# --------------------------------------------------------------------------- timing


def _time_block(fn, args: list, out: list) -> None:
    clock = time.perf_counter_ns
    for a in args:
        t0 = clock()
        fn(*a)
        out.append(clock() - t0)


def timing(entries: dict, rounds: int, block: int) -> dict:
    """Each entry ``name -> (fn, argument tuples)`` timed call by call, ``block`` calls per
    round, the entries in turn within every round. Per entry: p50 and p99 in µs."""
    samples = {name: [] for name in entries}
    for name, (fn, args) in entries.items():  # warm up: caches, allocator, lazy imports
        _time_block(fn, args[: min(len(args), 20)], [])
    for _ in range(rounds):
        for name, (fn, args) in entries.items():
            cycle = [args[i % len(args)] for i in range(block)]
            _time_block(fn, cycle, samples[name])
    return {name: {"p50_us": float(np.percentile(v, 50)) / 1e3, "p99_us": float(np.percentile(v, 99)) / 1e3,
                   "decisions": len(v)} for name, v in samples.items()}


def _concave_quadratic():
    """The random concave quadratic ``hil bench policies`` times the policies on."""
    try:
        from hil.experiments.policy_comparison.quadratics import random_concave
    except ImportError:  # before that module existed, hil bench policies had its own
        from hil.bench.policies import concave_quadratic as random_concave
    return random_concave


def bench(args: argparse.Namespace, say=lambda msg: None) -> dict:
    from controller import policies as P
    from hil.learn import policy_controller, policy_name
    from plant.registry import get_task

    ref = load_reference(args.reference)
    task = get_task("cargo")
    rng = np.random.default_rng(args.seed)
    theta = thetas(args.learn, say)
    x0 = task.sample_start(np.random.default_rng(args.seed), 1)[0]
    random_states = task.sample_states(np.random.default_rng(args.seed + 1), args.states)

    acts, ref_acts, checks, flown = {}, {}, {}, {}
    for policy in POLICIES:
        acts[policy] = policy_controller("cargo", policy, {"theta": theta[policy]["theta"]}).act
        ref_acts[policy] = reference_act(ref, policy, theta[policy]["theta"])
        flown[policy] = trajectory(ref.task.model_step, ref_acts[policy], x0, args.steps)
        along = same_bits(acts[policy], ref_acts[policy], flown[policy])
        at_random = same_bits(acts[policy], ref_acts[policy], random_states)
        checks[policy] = {"trajectory": along, "random_states": at_random,
                          "same": along["same"] + at_random["same"], "of": along["of"] + at_random["of"]}
        say(f"  {policy}: same bits at {checks[policy]['same']} of {checks[policy]['of']} states")

    d = 3
    q = _concave_quadratic()(d, rng)
    lo, hi = np.full(d, -3.0), np.full(d, 3.0)
    entries = {}
    for policy in POLICIES:
        name = policy_name(policy)
        states = [(x, 0.0) for x in flown[policy][:: max(1, len(flown[policy]) // 100)]]
        entries[f"bare {policy}"] = (getattr(P, name), [(q, lo, hi)])
        entries[f"act {policy}"] = (acts[policy], states)
        entries[f"reference bare {policy}"] = (getattr(ref.policies, name), [(q, lo, hi)])
        entries[f"reference act {policy}"] = (ref_acts[policy], states)
    times = timing(entries, args.rounds, args.block)

    rows = {}
    for policy in POLICIES:
        r = {key: times[f"{label} {policy}"] for key, label in
             (("bare", "bare"), ("act", "act"), ("reference_bare", "reference bare"), ("reference_act", "reference act"))}
        r["act_over_bare"] = r["act"]["p50_us"] / r["bare"]["p50_us"]
        r["reference_act_over_reference_bare"] = r["reference_act"]["p50_us"] / r["reference_bare"]["p50_us"]
        r["reference_act_over_act"] = r["reference_act"]["p50_us"] / r["act"]["p50_us"]
        rows[policy] = r
    total = sum(c["same"] for c in checks.values()), sum(c["of"] for c in checks.values())
    ratio = rows["convex-sum"]["act_over_bare"]
    return {"reference": args.reference, "rounds": args.rounds, "block": args.block, "steps": args.steps,
            "states": args.states, "seed": args.seed, "theta": theta, "timing": rows, "same_bits": checks,
            "same_bits_total": {"same": total[0], "of": total[1]},
            "target": {"ratio": TARGET_RATIO, "convex_sum_act_over_bare": ratio, "met": ratio <= TARGET_RATIO}}


def report(results: dict) -> list[str]:
    lines = [f"one decision at d = 3, us per call (p50 / p99), {results['rounds']} interleaved rounds of "
             f"{results['block']} calls; bare: the policy on a numpy quadratic, act: the cargo controller of hil run; "
             f"reference: the code at {results['reference']}"]
    lines.append(f"  {'policy':<12}{'bare':>14}{'act':>14}{'act/bare':>10}{'ref bare':>14}{'ref act':>14}"
                 f"{'ref act/bare':>14}{'ref act/act':>13}  same bits")

    def cell(t: dict) -> str:
        return f"{t['p50_us']:.1f} / {t['p99_us']:.0f}"

    for policy, r in results["timing"].items():
        c = results["same_bits"][policy]
        lines.append(f"  {policy:<12}{cell(r['bare']):>14}{cell(r['act']):>14}{r['act_over_bare']:>10.2f}"
                     f"{cell(r['reference_bare']):>14}{cell(r['reference_act']):>14}"
                     f"{r['reference_act_over_reference_bare']:>14.2f}{r['reference_act_over_act']:>13.2f}"
                     f"  {c['same']} of {c['of']}")
    t = results["same_bits_total"]
    lines.append(f"same bits: {t['same']} of {t['of']} (every chosen input against {results['reference']}'s: "
                 f"{results['steps']} trajectory steps and {results['states']} random states per policy)")
    for policy, c in results["same_bits"].items():
        for where in ("trajectory", "random_states"):
            first = c[where]["first_difference"]
            if first:
                lines.append(f"  {policy} {where.replace('_', ' ')}: first difference at {first['index']}: "
                             f"u = {first['u']} against {first['u_reference']}")
    tg = results["target"]
    lines.append(f"target convex-sum act <= {tg['ratio']:g} x bare convex_sum: {tg['convex_sum_act_over_bare']:.2f}x "
                 f"({'met' if tg['met'] else 'MISSED'})")
    for policy, th in results["theta"].items():
        lines.append(f"  theta {policy}: {th['source']}")
    return lines


def _load() -> str:
    try:
        return ", ".join(f"{v:.2f}" for v in os.getloadavg())
    except OSError:
        return "n/a"


def main(args: argparse.Namespace) -> int:
    if args.quick:
        args.rounds, args.block, args.steps, args.states = 3, 50, 100, 50
    if min(args.rounds, args.block, args.steps) < 1 or args.states < 0:
        print(f"--rounds={args.rounds} --block={args.block} --steps={args.steps} --states={args.states}: "
              "expected positive counts (--states >= 0)")
        return 2
    load_before = _load()
    t0 = time.perf_counter()
    try:
        results = bench(args, say=lambda msg: print(msg, flush=True))
    except ValueError as exc:
        print(f"hil bench decide: {exc}")
        return 2
    load_after = _load()
    for line in report(results):
        print(line)
    print(f"({time.perf_counter() - t0:.0f} s; {platform.python_implementation()} {platform.python_version()}, "
          f"numpy {np.__version__}, {os.cpu_count()} cores, load average {load_before} before and {load_after} after: "
          "absolute times are noisy on a shared machine, the ratios were measured in this run. "
          "Re-run: hil bench decide [--out FILE])")
    if args.out:
        payload = {"benchmark": "decide",
                   "machine": {"python": platform.python_version(), "numpy": np.__version__, "cores": os.cpu_count(),
                               "load_average_before": load_before, "load_average_after": load_after},
                   "results": results, "report": report(results)}
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(payload, indent=1) + "\n")
        print(f"wrote {args.out}")
    total = results["same_bits_total"]
    return 0 if total["same"] == total["of"] else 1
