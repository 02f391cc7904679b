"""Known-function study of the action selectors (CAFVI section IV-A and the ASAP maps).

Writes to ``--out DIR``:

- ``table2.csv`` / ``.md`` — the analogue of CAFVI Table II: over a family of concave
  elliptic paraboloids, min/max of the value gain dQ = Q(u) - Q(0) and of the distance
  du = ||u - u*|| to the true box-constrained maximiser, per policy;
- ``gain_ratio.csv`` and ``fig3_gain_ratio.png`` — the analogue of Fig. 3: gain ratio
  (Q(u) - Q(0)) / (Q(u*) - Q(0)) over eccentricity and rotation;
- ``decision_time.csv`` / ``.md`` and ``fig4_decision_time.png`` — the analogue of Fig. 4:
  median time per decision against input dimension d = 1..10 (log scale);
- ``asap_maps.csv``, ``asap_summary.csv`` / ``.md`` and ``asap_maps.png`` — the ASAP
  paper's maps for Q = a(x-1)^2 + r(y-2)^2 + (a - r) tan(2 theta) x y on [-3, 3]^2;
- ``policies.md`` — all tables and the findings in words, with the figures linked.

This is the experiment that compares the policies (the action selectors of
:mod:`controller.policies`) on functions whose maximiser is known; ``hil bench policies``
times them alone.

The paraboloid family. With eccentricity e and rotation alpha of the isolines, the
Hessian is R(alpha) diag(-1, -(1 - e^2)) R(alpha)^T, i.e. Q = a u1^2 + b u1 u2 + c u2^2
+ d u1 + e' u2 with a = -(cos^2 alpha + (1 - e^2) sin^2 alpha),
c = -(sin^2 alpha + (1 - e^2) cos^2 alpha) and b = (a - c) tan(2 alpha), exactly the
relation CAFVI uses; the linear part is fixed at (d, e') = (2, 4) (so the unconstrained
maximiser is (1, 2) for circles and leaves the box as the ellipses stretch), f = 0, box
[-3, 3]^2. All policies run in batch mode (one problem per function).

Modules: ``quadratics`` (the function families and the exact box maximiser), ``studies`` (the
three studies and their findings in words), ``figures`` and ``report`` (``policies.md``).
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from controller.policies import POLICIES

HELP = "known-function study of the action selectors: CAFVI Table II, Fig. 3, Fig. 4 and the ASAP maps"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The options of ``hil experiment policies``."""
    parser.add_argument("--out", type=Path, required=True, help="directory for the CSV, Markdown and PNG outputs")
    parser.add_argument("--quick", action="store_true", help="coarse grids and d <= 4 (seconds, for tests)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the random quadratics timed in Fig. 4")
    parser.add_argument("--max-d", type=int, default=10, help="largest input dimension timed (default 10)")
    parser.add_argument("--call-limit-s", type=float, default=1.0,
                        help="stop timing discrete and HOOT once one decision takes longer (default 1 s)")


def run(out: Path, quick: bool, seed: int, max_d: int, call_limit_s: float) -> dict:
    """Run the whole study and write its files; returns the headline numbers."""
    from hil.experiments.policy_comparison.figures import plot_asap, plot_decision_time, plot_gain_ratio
    from hil.experiments.policy_comparison.report import frame_markdown, write_report
    from hil.experiments.policy_comparison.studies import (asap_sentences, study_asap, study_decision_time,
                                                           study_paraboloids)

    out.mkdir(parents=True, exist_ok=True)
    t_start = time.perf_counter()
    n_ecc, n_rot = (8, 12) if quick else (50, 72)
    n_r, n_theta = (15, 16) if quick else (81, 80)
    r_max = 10.0
    if quick:
        max_d = min(max_d, 4)
    budget_s, max_reps = (0.02, 50) if quick else (0.15, 2000)

    long, table = study_paraboloids(n_ecc, n_rot)
    long.to_csv(out / "gain_ratio.csv", index=False)
    table.to_csv(out / "table2.csv", index=False)
    (out / "table2.md").write_text(frame_markdown(table))
    plot_gain_ratio(long, out / "fig3_gain_ratio.png")

    timing, stopped = study_decision_time(max_d, seed, budget_s, max_reps, call_limit_s)
    timing.to_csv(out / "decision_time.csv", index=False)
    wide = timing.pivot(index="d", columns="policy", values="median_us").reindex(columns=list(POLICIES)).reset_index()
    (out / "decision_time.md").write_text(frame_markdown(wide, ".1f"))
    plot_decision_time(timing, out / "fig4_decision_time.png", call_limit_s)

    asap, summary = study_asap(n_r, n_theta, r_max)
    asap.to_csv(out / "asap_maps.csv", index=False)
    summary.to_csv(out / "asap_summary.csv", index=False)
    sentences = asap_sentences(asap)
    (out / "asap_summary.md").write_text(frame_markdown(summary) + "\n" + "\n\n".join(sentences) + "\n")
    plot_asap(asap, out / "asap_maps.png")

    axial = table[table.policy.isin(["manhattan", "axial_sum", "convex_sum"])]
    growth = {}
    for name in ("manhattan", "convex_sum", "axial_sum", "axial_composition"):
        sub = timing[timing.policy == name].set_index("d").median_us
        growth[name] = float(sub.iloc[-1] / sub.iloc[0])
    headline = {
        "functions": int(table.functions.iloc[0]),
        "axial_min_dQ": float(axial.min_dQ.min()),
        "axial_admissible": bool((axial.min_dQ > 0).all()),
        "min_gain_ratio": {r.policy: float(r.min_gain_ratio) for r in table.itertuples()},
        "decision_time_us": {f"{r.policy}@d={r.d}": float(r.median_us) for r in timing.itertuples()},
        "time_growth_d1_to_dmax": growth,
        "stopped_at_d": stopped,
        "asap": sentences,
        "elapsed_s": time.perf_counter() - t_start,
    }
    write_report(out, table, wide, summary, sentences, headline, quick, max_d, call_limit_s)
    return headline


def main(args: argparse.Namespace) -> int:
    """``hil experiment policies``: 2 for bad options, else 0 (the headline numbers printed)."""
    if args.max_d < 1:
        print(f"--max-d={args.max_d}: expected at least 1")
        return 2
    if not args.call_limit_s > 0:
        print(f"--call-limit-s={args.call_limit_s}: expected a positive number of seconds")
        return 2
    headline = run(args.out, args.quick, args.seed, args.max_d, args.call_limit_s)
    print(f"wrote {args.out}/policies.md (+ CSV, Markdown and PNG) in {headline['elapsed_s']:.0f} s")
    print(f"Table II: {headline['functions']} concave paraboloids; axial policies min dQ = "
          f"{headline['axial_min_dQ']:.4g} ({'admissible' if headline['axial_admissible'] else 'NOT admissible'})")
    print("min gain ratio: " + ", ".join(f"{k} {v:.3f}" for k, v in headline["min_gain_ratio"].items()))
    print("time growth d=1 -> max d: " + ", ".join(f"{k} x{v:.1f}" for k, v in headline["time_growth_d1_to_dmax"].items()))
    print("discrete/HOOT stopped after d: " + (", ".join(f"{k} {v}" for k, v in headline["stopped_at_d"].items()) or "none"))
    for sentence in headline["asap"]:
        print(sentence)
    return 0
