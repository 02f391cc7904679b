"""The three studies of the action selectors on known functions: Table II and Fig. 3 (value gain
and distance to the box maximiser over CAFVI's paraboloids), Fig. 4 (time per decision against
input dimension) and the ASAP maps; and the findings in words, computed from their tables."""

from __future__ import annotations

import logging
import math
import time

import numpy as np

from controller.policies import POLICIES, discrete
from hil.experiments.policy_comparison.quadratics import (ASAP_A, BOX, asap_family, batched_quadratic, box_maximiser_2d,
                                                          paraboloid_family, quadratic_values, random_concave)

log = logging.getLogger(__name__)

TABLE2_POLICIES = ("manhattan", "axial_sum", "convex_sum", "axial_composition", "discrete", "hoot")
"""The selectors of the Table II analogue (:data:`controller.policies.POLICIES`' names)."""
GRIDS = ("discrete", "hoot")
"""The selectors that search a grid of inputs."""
MAP_POLICIES = tuple(p for p in TABLE2_POLICIES if p not in GRIDS)
"""The axial selections, whose loss of value the ASAP maps look for."""
LABEL = {
    "manhattan": "Manhattan",
    "convex_sum": "Convex Sum",
    "axial_sum": "Axial Sum",
    "axial_composition": "Axial composition (ASAP)",
    "discrete": "Discrete (13/axis)",
    "discrete_fine": "Discrete (61/axis, step 0.1)",
    "hoot": "HOOT (3 levels)",
}
"""The selectors' names in the tables and figures (``discrete_fine``: a 61-point grid)."""


def _select(name: str, q, lo, hi, S: int) -> np.ndarray:
    if name == "discrete_fine":
        return discrete(q, lo, hi, points=61, batch=S)
    return POLICIES[name](q, lo, hi, batch=S)


def study_paraboloids(n_ecc: int, n_rot: int):
    """Every selector of :data:`TABLE2_POLICIES` on every paraboloid: (the long table, one row
    per function and selector, with the gain dQ = Q(u) - Q(0), the distance du to the box
    maximiser u* and the gain ratio dQ / (Q(u*) - Q(0)); Table II, per selector)."""
    import pandas as pd

    params, H, g = paraboloid_family(n_ecc, n_rot)
    S = H.shape[0]
    lo, hi = np.full(2, -BOX), np.full(2, BOX)
    q = batched_quadratic(H, g)
    u_star = box_maximiser_2d(H, g, -BOX, BOX)
    q0 = np.zeros(S)
    best = quadratic_values(H, g, 0.0, u_star) - q0
    frames = []
    for name in TABLE2_POLICIES:
        u = _select(name, q, lo, hi, S)
        gain = quadratic_values(H, g, 0.0, u) - q0
        frames.append(pd.DataFrame({
            **params, "policy": name, "u1": u[:, 0], "u2": u[:, 1],
            "u1_star": u_star[:, 0], "u2_star": u_star[:, 1],
            "dQ": gain, "du": np.linalg.norm(u - u_star, axis=1), "gain_ratio": gain / best,
        }))
    long = pd.concat(frames, ignore_index=True)
    table = (long.groupby("policy", sort=False)
             .agg(min_dQ=("dQ", "min"), max_dQ=("dQ", "max"), min_du=("du", "min"), max_du=("du", "max"),
                  min_gain_ratio=("gain_ratio", "min"), median_gain_ratio=("gain_ratio", "median"),
                  share_dQ_le_0=("dQ", lambda s: float((s <= 0).mean())))
             .reset_index())
    table.insert(1, "functions", S)
    return long, table


def time_decision(policy, q, lo, hi, budget_s: float, max_reps: int, call_limit_s: float):
    """Median seconds per decision (and the number of timed decisions)."""
    times = []
    spent = 0.0
    while len(times) < max_reps and (spent < budget_s or len(times) < 3):
        t0 = time.perf_counter()
        policy(q, lo, hi)
        dt = time.perf_counter() - t0
        times.append(dt)
        spent += dt
        if dt > call_limit_s:
            break
    return float(np.median(times)), len(times)


def count_calls(policy, q, lo, hi) -> int:
    """How many times one decision of ``policy`` calls ``q``."""
    calls = [0]

    def counted(U):
        calls[0] += 1
        return q(U)

    policy(counted, lo, hi)
    return calls[0]


def study_decision_time(max_d: int, seed: int, budget_s: float, max_reps: int, call_limit_s: float):
    """Median time per decision and q calls per decision of every selector on one random
    concave quadratic per d = 1..``max_d``: (the table, and for each selector that got slower
    than ``call_limit_s`` the d where it was stopped)."""
    import pandas as pd

    rng = np.random.default_rng(seed)
    rows = []
    stopped: dict[str, int] = {}
    for d in range(1, max_d + 1):
        q = random_concave(d, rng)
        lo, hi = np.full(d, -BOX), np.full(d, BOX)
        for name, policy in POLICIES.items():
            if name in stopped:
                continue
            median_s, reps = time_decision(policy, q, lo, hi, budget_s, max_reps, call_limit_s)
            calls = count_calls(policy, q, lo, hi) if median_s < call_limit_s else math.nan
            rows.append({"policy": name, "d": d, "median_us": median_s * 1e6, "decisions_timed": reps,
                         "q_calls_per_decision": calls})
            log.info("d=%d %s: %.1f us (%d decisions)", d, name, median_s * 1e6, reps)
            if median_s > call_limit_s:
                stopped[name] = d
    return pd.DataFrame(rows), stopped


def study_asap(n_r: int, n_theta: int, r_max: float):
    """The selections on the ASAP maps for every a of :data:`ASAP_A`: (the long table, one row
    per cell and selection with dM, the distance to the box maximiser, and dQ = Q(u) - Q(0);
    the summary per a, selection and concavity)."""
    import pandas as pd

    lo, hi = np.full(2, -BOX), np.full(2, BOX)
    names = ("axial_composition", "convex_sum", "axial_sum", "manhattan", "discrete", "discrete_fine")
    frames = []
    for a in ASAP_A:
        params, H, g, f = asap_family(a, n_r, n_theta, r_max)
        S = H.shape[0]
        q = batched_quadratic(H, g, f)
        u_star = box_maximiser_2d(H, g, -BOX, BOX)
        q0 = quadratic_values(H, g, f, np.zeros((S, 2)))
        for name in names:
            u = _select(name, q, lo, hi, S)
            frames.append(pd.DataFrame({
                **params, "policy": name, "x": u[:, 0], "y": u[:, 1],
                "dM": np.linalg.norm(u - u_star, axis=1), "dQ": quadratic_values(H, g, f, u) - q0,
            }))
    long = pd.concat(frames, ignore_index=True)
    summary = (long.assign(loses=long.dQ < -1e-9)
               .groupby(["a", "policy", "concave"], sort=False)
               .agg(cells=("dQ", "size"), share_dQ_lt_0=("loses", "mean"), min_dQ=("dQ", "min"),
                    median_dM=("dM", "median"), max_dM=("dM", "max"))
               .reset_index())
    return long, summary


def asap_sentences(long) -> list[str]:
    """Where each selection loses value, in words, from the data."""
    out = []
    for a in ASAP_A:
        sub = long[long.a == a]
        parts = []
        for name in ("axial_composition", "convex_sum", "axial_sum", "manhattan", "discrete", "discrete_fine"):
            s = sub[sub.policy == name]
            loses = s[s.dQ < -1e-9]
            if loses.empty:
                parts.append(f"{LABEL[name]} never loses value")
                continue
            cc = int(loses.concave.sum())
            n_cc = int(s.concave.sum())
            n_nc = int((~s.concave).sum())
            th = loses.theta_deg.abs()
            where = f"{len(loses) - cc} of {n_nc} non-concave cells ({(len(loses) - cc) / max(n_nc, 1):.0%})"
            where += f" and {cc} of {n_cc} concave cells ({cc / n_cc:.0%})" if n_cc else " (no cell is concave)"
            parts.append(f"{LABEL[name]} loses value in {where}, at |theta| {th.min():.0f}-{th.max():.0f} deg")
        out.append(f"a = {a:+g}: " + "; ".join(parts) + ".")
    return out


def concave_sentence(summary) -> str:
    """One sentence: did any axial selection lose value where Q is concave?"""
    axial = summary[summary.concave & summary.policy.isin(MAP_POLICIES)]
    if axial.empty:
        return "No cell of the maps is concave."
    worst = axial.loc[axial.share_dQ_lt_0.idxmax()]
    if worst.share_dQ_lt_0 == 0:
        return (f"On the {int(axial.cells.sum() // len(MAP_POLICIES))} concave cells no axial selection lost value"
                f" (smallest dQ there: {axial.min_dQ.min():.3g}).")
    return (f"On concave cells {LABEL[worst.policy]} lost value in {worst.share_dQ_lt_0:.1%} of the cells at"
            f" a = {worst.a:+g} (smallest dQ {worst.min_dQ:.3g}).")
