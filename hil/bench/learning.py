"""``hil bench learn``: CAFVI learning time on the cargo task, today's learner against a baseline.

Two measurements, each a ratio of two learners run in the same command:

1. **Same work.** The learner of this checkout (:func:`controller.cafvi.learn`) and the
   baseline learner run the same fixed number of iterations with the same seed and the same
   states per iteration. Their θ must be the same bits (the speed-ups change how the
   algorithm is computed, not what it computes); the ratio of their times is the speed-up
   of the implementation alone.
2. **Default learn.** What a user waits for on an empty cache: Convex Sum (``--policy``)
   learned with this checkout's defaults (:class:`hil.learn.LearnSettings`) against the
   baseline learner with the baseline's defaults (:data:`BASELINE_SETTINGS`), to its own
   stopping rule. The target is at most :data:`TARGET_DEFAULT_LEARN_S` seconds. Both run
   with :func:`hil.learn.keep_freed_memory` in effect, as in ``hil learn`` and ``hil demo``.

The baseline learner is ``controller/cafvi.py`` as it was at ``--baseline`` (a git revision,
default :data:`BASELINE_REVISION`, the learner before the robust defaults), read with
``git show`` and loaded beside today's module; it uses today's policies, task and model, so
only the learner differs. Wall and CPU times are both reported: on a shared machine the
wall clock is inflated by neighbours, the process CPU time much less.
"""

from __future__ import annotations

import argparse
import json
import math
import platform
import tempfile
import time
from pathlib import Path

import numpy as np

from hil.bench.revision import load_module_at

HELP = "CAFVI learning time on cargo: this learner against a baseline revision's, as ratios and seconds"

BASELINE_REVISION = "4fa8f19"
"""The last commit with the learner and defaults before issue 18 (3,000 states, window 20)."""
BASELINE_SETTINGS = {"states_per_iteration": 3000, "max_iterations": 1500, "tol": 1e-3, "window": 20}
"""``hil.learn.LearnSettings`` at :data:`BASELINE_REVISION` (γ = 0.99 in both)."""
TARGET_DEFAULT_LEARN_S = 15.0
"""Issue 18: Convex Sum cargo learns its robust θ from an empty cache in <= 15 s on a 2-core machine."""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from hil.learn import CAFVI_POLICIES

    parser.add_argument("--baseline", default=BASELINE_REVISION,
                        help=f"git revision whose controller/cafvi.py is the baseline learner (default {BASELINE_REVISION})")
    parser.add_argument("--policy", default="convex-sum", choices=CAFVI_POLICIES[:3], help="axial policy to learn (default convex-sum)")
    parser.add_argument("--iterations", type=int, default=40, help="iterations of the same-work comparison (default 40)")
    parser.add_argument("--repeats", type=int, default=3, help="interleaved repeats of the same-work comparison (default 3)")
    parser.add_argument("--seed", type=int, default=0, help="learning seed")
    parser.add_argument("--no-default-learn", action="store_true", help="skip the default-learn comparison (the long one)")
    parser.add_argument("--out", type=Path, help="also write the results as JSON to this file")
    sweep = parser.add_argument_group("robustness sweep (instead of the timing: which settings fly on every seed)")
    sweep.add_argument("--sweep", action="store_true",
                       help="learn every policy of --sweep-policies on every seed at each --sweep-states, then judge "
                            "each stopping rule of --sweep-rules on the recorded iterates by model completion")
    sweep.add_argument("--sweep-states", default="3000", help="states per iteration, comma list (default 3000)")
    sweep.add_argument("--sweep-seeds", default="0-7", help="learning seeds (default 0-7)")
    sweep.add_argument("--sweep-policies", default="convex-sum,manhattan,axial-sum", help="axial policies")
    sweep.add_argument("--sweep-rules", default="20:0.001,200:0.01,200:0.005",
                       help="moving-average rules WINDOW:TOL, comma list (default 20:0.001 = the baseline's, "
                            "200:0.01, 200:0.005)")
    sweep.add_argument("--sweep-iterations", type=int, default=1200, help="iterations recorded per learn (default 1200)")
    sweep.add_argument("--sweep-trials", type=int, default=100, help="model trials per θ (default 100)")
    sweep.add_argument("--sweep-dir", type=Path, default=None,
                       help="keep (and reuse) the recorded iterates here (default: $HIL_CACHE/sweep)")


def load_baseline(revision: str):
    """``controller/cafvi.py`` at ``revision`` as a module (``cafvi_baseline``)."""
    with tempfile.TemporaryDirectory(prefix="hil-bench-learn-") as folder:  # the module is loaded: its file can go
        return load_module_at(revision, "controller/cafvi.py", "cafvi_baseline", Path(folder), option="--baseline")


def _learn(module, policy: str, seed: int, gamma: float, **settings) -> dict:
    from hil.learn import policy_name
    from plant.registry import get_task

    task = get_task("cargo")
    t0, c0 = time.perf_counter(), time.process_time()
    result = module.learn(task.model_step, task.reward, task.features, task.sample_states, policy_name(policy),
                          task.cmd_lo, task.cmd_hi, gamma, rng=seed, **settings)
    return {"wall_s": time.perf_counter() - t0, "cpu_s": time.process_time() - c0, "iterations": result.iterations,
            "converged": bool(result.converged), "theta": [float(t) for t in result.theta],
            "model_samples": int(result.model_samples)}


def same_work(baseline, policy: str, iterations: int, repeats: int, seed: int) -> dict:
    """Both learners, ``iterations`` iterations each at today's states per iteration, interleaved."""
    from controller import cafvi
    from hil.learn import LearnSettings

    s = LearnSettings()
    fixed = {"states_per_iteration": s.states_per_iteration, "max_iterations": iterations,
             "min_iterations": iterations, "window": min(s.window, iterations), "tol": s.tol}
    runs = {"baseline": [], "today": []}
    for _ in range(repeats):
        for name, module in (("baseline", baseline), ("today", cafvi)):
            runs[name].append(_learn(module, policy, seed, s.gamma, **fixed))
    med = {name: {k: float(np.median([r[k] for r in rs])) for k in ("wall_s", "cpu_s")} for name, rs in runs.items()}
    return {
        "policy": policy, "iterations": iterations, "states_per_iteration": s.states_per_iteration, "repeats": repeats,
        "baseline": med["baseline"], "today": med["today"],
        "speedup_wall": med["baseline"]["wall_s"] / med["today"]["wall_s"],
        "speedup_cpu": med["baseline"]["cpu_s"] / med["today"]["cpu_s"],
        "same_theta_bits": all(a["theta"] == b["theta"] for a, b in zip(runs["baseline"], runs["today"])),
    }


def default_learn(baseline, policy: str, seed: int) -> dict:
    """Each learner with its own defaults, to its own stopping rule."""
    from controller import cafvi
    from hil.learn import LearnSettings

    s = LearnSettings()
    today = {"states_per_iteration": s.states_per_iteration, "max_iterations": s.max_iterations, "tol": s.tol,
             "window": s.window}
    base = _learn(baseline, policy, seed, s.gamma, **BASELINE_SETTINGS)
    now = _learn(cafvi, policy, seed, s.gamma, **today)
    return {"policy": policy, "seed": seed, "baseline_settings": BASELINE_SETTINGS, "today_settings": today,
            "baseline": base, "today": now, "ratio_wall": now["wall_s"] / base["wall_s"],
            "ratio_cpu": now["cpu_s"] / base["cpu_s"], "target_s": TARGET_DEFAULT_LEARN_S,
            "target_met": now["wall_s"] <= TARGET_DEFAULT_LEARN_S}


def record_iterates(policy: str, states: int, seed: int, iterations: int, folder: Path) -> dict:
    """Learn without stopping for ``iterations`` iterations and keep every iterate (cached in
    ``folder`` by code version). A stopping rule only decides where to stop and what to
    average, never what the iterates are, so every rule can then be judged on them."""
    from controller import cafvi
    from hil.learn import LearnSettings, code_version, policy_name, store_params
    from plant.registry import get_task

    path = folder / f"{policy}-n{states}-s{seed}-i{iterations}-{code_version()}.json"
    if path.exists():
        return json.loads(path.read_text())
    task = get_task("cargo")
    c0 = time.process_time()
    result = cafvi.learn(task.model_step, task.reward, task.features, task.sample_states, policy_name(policy),
                         task.cmd_lo, task.cmd_hi, LearnSettings.gamma, states_per_iteration=states,
                         max_iterations=iterations, min_iterations=iterations, rng=seed)
    rec = {"policy": policy, "states": states, "seed": seed, "theta": [list(r.theta) for r in result.history],
           "elapsed_s": [r.elapsed_s for r in result.history], "cpu_s": time.process_time() - c0}
    store_params(path, rec)
    return rec


def stop_on(iterates: np.ndarray, window: int, tol: float) -> tuple[int, np.ndarray, bool]:
    """What :func:`controller.cafvi.learn`'s moving-average rule (``window``, ``tol``, the default
    ``min_iterations`` of 2 windows) does on these iterates: (iterations run, θ returned, converged)."""
    for l in range(2 * window, len(iterates) + 1):
        recent = np.mean(iterates[l - window:l], axis=0)
        before = np.mean(iterates[l - 2 * window:l - window], axis=0)
        if np.linalg.norm(recent - before) / max(np.linalg.norm(recent), 1e-300) <= tol:
            return l, recent, True
    return len(iterates), np.mean(iterates[-window:], axis=0), False


def sweep(states: list[int], seeds: list[int], policies: list[str], rules: list[tuple[int, float]],
          iterations: int, trials: int, folder: Path, say=lambda msg: None) -> list[dict]:
    """One row per (states, rule, policy, seed): where the rule stops, the θ it returns and how
    that θ flies on the model from ``trials`` start states (those of ``hil experiment cargo``)."""
    from hil.experiments.trials import model_completion, start_states

    starts = start_states("cargo", trials, 0)
    rows = []
    for n in states:
        for policy in policies:
            for seed in seeds:
                rec = record_iterates(policy, n, seed, iterations, folder)
                H = np.asarray(rec["theta"])
                for window, tol in rules:
                    l, theta, converged = stop_on(H, window, tol)
                    reached = model_completion("cargo", policy, theta, starts)
                    done = np.isfinite(reached)
                    rows.append({"states": n, "window": window, "tol": tol, "policy": policy, "seed": seed,
                                 "iterations": l, "converged": converged,
                                 "learn_s": rec["elapsed_s"][l - 1], "theta": [float(t) for t in theta],
                                 "completed_pct": 100.0 * done.mean(),
                                 "time_to_goal_s": float(np.mean(reached[done])) if done.any() else math.nan})
                say(f"  {policy} n={n} seed {seed}: " + ", ".join(
                    f"W{r['window']}/{r['tol']:g} {r['completed_pct']:.0f}% @{r['iterations']}"
                    for r in rows[-len(rules):]))
    return rows


def sweep_table(rows: list[dict]) -> str:
    """Markdown: per setting and policy, completion on every seed, the worst seed, iterations and
    the learning cost in state-iterations (states x iterations: CPU time is about proportional
    to it, whatever the machine's load; ``hil bench learn`` converts it to seconds)."""
    from itertools import groupby

    head = ("| states | window | tol | policy | completed % per seed | worst | seeds >= 95% | iterations (median, max) "
            "| M state-iterations (median, max) |")
    lines = [head, "|" + "---|" * 9]
    def key(r):
        return r["states"], r["window"], r["tol"], r["policy"]

    for (n, w, tol, policy), grp in groupby(sorted(rows, key=key), key=key):
        grp = sorted(grp, key=lambda r: r["seed"])
        pct = [r["completed_pct"] for r in grp]
        its = [r["iterations"] for r in grp]
        ok = sum(p >= 95.0 for p in pct)
        lines.append(f"| {n} | {w} | {tol:g} | {policy} | {' '.join(f'{p:.0f}' for p in pct)} | {min(pct):.0f} "
                     f"| {ok} of {len(pct)} | {np.median(its):.0f}, {max(its)} | {n * np.median(its) / 1e6:.2f}, "
                     f"{n * max(its) / 1e6:.2f} |")
    return "\n".join(lines)


def report(results: dict) -> list[str]:
    lines = []
    sw = results["same_work"]
    lines.append(f"same work: {sw['policy']}, {sw['iterations']} iterations x {sw['states_per_iteration']} states, "
                 f"median of {sw['repeats']}")
    lines.append(f"  {'learner':<10}{'wall s':>9}{'cpu s':>9}")
    for name in ("baseline", "today"):
        lines.append(f"  {name:<10}{sw[name]['wall_s']:>9.2f}{sw[name]['cpu_s']:>9.2f}")
    lines.append(f"  speed-up {sw['speedup_wall']:.2f}x wall, {sw['speedup_cpu']:.2f}x cpu; "
                 f"theta {'the same bits' if sw['same_theta_bits'] else 'DIFFERENT (the learners do not compute the same)'}")
    dl = results.get("default_learn")
    if dl:
        lines.append(f"default learn: {dl['policy']} seed {dl['seed']}, each learner with its own defaults, empty cache")
        lines.append(f"  {'learner':<10}{'states':>8}{'window':>8}{'tol':>7}{'iters':>7}{'wall s':>9}{'cpu s':>9}")
        for name, cfg in (("baseline", dl["baseline_settings"]), ("today", dl["today_settings"])):
            r = dl[name]
            lines.append(f"  {name:<10}{cfg['states_per_iteration']:>8}{cfg['window']:>8}{cfg['tol']:>7g}"
                         f"{r['iterations']:>7}{r['wall_s']:>9.2f}{r['cpu_s']:>9.2f}")
        lines.append(f"  today / baseline: {dl['ratio_wall']:.2f}x wall, {dl['ratio_cpu']:.2f}x cpu")
        lines.append(f"target {dl['policy']} learns in <= {dl['target_s']:g} s: {dl['today']['wall_s']:.1f} s wall "
                     f"({'met' if dl['target_met'] else 'MISSED'})")
    return lines


def main(args: argparse.Namespace) -> int:
    from hil.experiments.outputs import machine_note

    if args.iterations < 2 or args.repeats < 1:
        print(f"--iterations={args.iterations} --repeats={args.repeats}: expected >= 2 and >= 1")
        return 2
    from hil.learn import keep_freed_memory

    keep_freed_memory()  # as hil learn does, for both learners
    if args.sweep:
        return main_sweep(args)
    try:
        baseline = load_baseline(args.baseline)
    except ValueError as exc:
        print(f"hil bench learn: {exc}")
        return 2
    t0 = time.perf_counter()
    results = {"same_work": same_work(baseline, args.policy, args.iterations, args.repeats, args.seed)}
    if not args.no_default_learn:
        results["default_learn"] = default_learn(baseline, args.policy, args.seed)
    print(f"CAFVI on cargo: this checkout's learner against controller/cafvi.py at {args.baseline}")
    for line in report(results):
        print(line)
    print(f"({time.perf_counter() - t0:.0f} s; {machine_note()}; each ratio was measured in this run. "
          "Re-run: hil bench learn [--out FILE])")
    if args.out:
        payload = {"benchmark": "learn", "baseline": args.baseline,
                   "machine": {"python": platform.python_version(), "numpy": np.__version__, "note": machine_note()},
                   "results": results, "report": report(results)}
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(payload, indent=1) + "\n")
        print(f"wrote {args.out}")
    return 0 if results["same_work"]["same_theta_bits"] else 1


def main_sweep(args: argparse.Namespace) -> int:
    from hil.experiments.options import parse_list, parse_seeds, positive_int
    from hil.experiments.outputs import machine_note
    from hil.learn import cache_dir

    try:
        states = [positive_int("--sweep-states", int(x)) for x in args.sweep_states.split(",")]
        seeds = list(parse_seeds("--sweep-seeds", args.sweep_seeds))
        policies = list(parse_list("--sweep-policies", args.sweep_policies, ("convex-sum", "manhattan", "axial-sum")))
        rules = [(positive_int("window", int(w)), float(t)) for w, t in (r.split(":") for r in args.sweep_rules.split(","))]
        positive_int("--sweep-trials", args.sweep_trials)
        if any(2 * w > args.sweep_iterations for w, _ in rules):
            raise ValueError(f"--sweep-iterations={args.sweep_iterations}: expected at least two windows of every rule")
    except ValueError as exc:
        print(f"hil bench learn --sweep: {exc}")
        return 2
    folder = args.sweep_dir or cache_dir() / "sweep"
    folder.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    rows = sweep(states, seeds, policies, rules, args.sweep_iterations, args.sweep_trials, folder,
                 say=lambda msg: print(msg, flush=True))
    print(sweep_table(rows))
    print(f"({time.perf_counter() - t0:.0f} s; {machine_note()}. Re-run: hil bench learn --sweep --sweep-states "
          f"{args.sweep_states} --sweep-seeds "
          f"{args.sweep_seeds} --sweep-policies {args.sweep_policies} --sweep-rules {args.sweep_rules})")
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps({"benchmark": "learn-sweep", "machine": machine_note(), "rows": rows,
                                        "table": sweep_table(rows)}, indent=1) + "\n")
        print(f"wrote {args.out}")
    return 0
