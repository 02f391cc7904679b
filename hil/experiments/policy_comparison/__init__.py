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

The paraboloid family. With eccentricity e and rotation alpha of the isolines, the
Hessian is R(alpha) diag(-1, -(1 - e^2)) R(alpha)^T, i.e. Q = a u1^2 + b u1 u2 + c u2^2
+ d u1 + e' u2 with a = -(cos^2 alpha + (1 - e^2) sin^2 alpha),
c = -(sin^2 alpha + (1 - e^2) cos^2 alpha) and b = (a - c) tan(2 alpha), exactly the
relation CAFVI uses; the linear part is fixed at (d, e') = (2, 4) (so the unconstrained
maximiser is (1, 2) for circles and leaves the box as the ellipses stretch), f = 0, box
[-3, 3]^2. All policies run in batch mode (one problem per function).
"""

from __future__ import annotations

import argparse
import logging
import math
import time
from pathlib import Path

import numpy as np

from controller import policies as P

HELP = "known-function study of the action selectors: CAFVI Table II, Fig. 3, Fig. 4 and the ASAP maps"

log = logging.getLogger(__name__)

BOX = 3.0  # the input box is [-BOX, BOX]^d throughout
LINEAR = (2.0, 4.0)  # (d, e) of the paraboloid family
TABLE2_POLICIES = ("manhattan", "axial_sum", "convex_sum", "axial_composition", "discrete", "hoot")
MAP_POLICIES = ("manhattan", "axial_sum", "convex_sum", "axial_composition")
ASAP_A = (-8.0, -5.0, 5.0, 8.0)
LABEL = {
    "manhattan": "Manhattan",
    "convex_sum": "Convex Sum",
    "axial_sum": "Axial Sum",
    "axial_composition": "Axial composition (ASAP)",
    "discrete": "Discrete (13/axis)",
    "discrete_fine": "Discrete (61/axis, step 0.1)",
    "hoot": "HOOT (3 levels)",
}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--out", type=Path, required=True, help="directory for the CSV, Markdown and PNG outputs")
    parser.add_argument("--quick", action="store_true", help="coarse grids and d <= 4 (seconds, for tests)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the random quadratics timed in Fig. 4")
    parser.add_argument("--max-d", type=int, default=10, help="largest input dimension timed (default 10)")
    parser.add_argument("--call-limit-s", type=float, default=1.0,
                        help="stop timing discrete and HOOT once one decision takes longer (default 1 s)")


# --------------------------------------------------------------------------- quadratic families


def batched_quadratic(H: np.ndarray, g: np.ndarray, f: np.ndarray | float = 0.0):
    """q for S quadratics at once: U (S, n, d) -> (S, n), Q_s(u) = u^T H_s u + g_s^T u + f_s."""

    def q(U: np.ndarray) -> np.ndarray:
        return np.einsum("snj,sjk,snk->sn", U, H, U) + np.einsum("snj,sj->sn", U, g) + np.reshape(f, (-1, 1))

    return q


def quadratic_values(H, g, f, U):
    """Q_s at one input per function: U (S, d) -> (S,)."""
    return np.einsum("sj,sjk,sk->s", U, H, U) + np.einsum("sj,sj->s", U, g) + np.asarray(f)


def box_maximiser_2d(H: np.ndarray, g: np.ndarray, lo: float, hi: float) -> np.ndarray:
    """The exact maximiser of u^T H u + g^T u on [lo, hi]^2 for S quadratics (any curvature).

    The maximum of a quadratic on a box lies at an interior stationary point or on an
    edge; on an edge it is at the (clipped) stationary point of a 1-D quadratic or at a
    corner. All those candidates are evaluated and the best is returned: (S, 2).
    """
    S = H.shape[0]
    cands = []
    det = H[:, 0, 0] * H[:, 1, 1] - H[:, 0, 1] ** 2
    ok = np.abs(det) > 1e-12
    safe = np.where(ok, det, 1.0)
    # interior stationary point: 2 H u = -g
    ux = -(H[:, 1, 1] * g[:, 0] - H[:, 0, 1] * g[:, 1]) / (2 * safe)
    uy = -(H[:, 0, 0] * g[:, 1] - H[:, 0, 1] * g[:, 0]) / (2 * safe)
    inside = ok & (ux >= lo) & (ux <= hi) & (uy >= lo) & (uy <= hi)
    cands.append((np.stack([np.where(inside, ux, 0.0), np.where(inside, uy, 0.0)], axis=1), inside))
    always = np.ones(S, dtype=bool)
    for fixed in (0, 1):
        free = 1 - fixed
        for edge in (lo, hi):
            h = H[:, free, free]
            lin = 2 * H[:, 0, 1] * edge + g[:, free]
            t = np.where(h < 0, -lin / (2 * np.where(h < 0, h, -1.0)), lo)
            for value in (np.clip(t, lo, hi), np.full(S, lo), np.full(S, hi)):
                u = np.empty((S, 2))
                u[:, fixed] = edge
                u[:, free] = value
                cands.append((u, always))
    U = np.stack([c[0] for c in cands], axis=1)  # (S, C, 2)
    valid = np.stack([c[1] for c in cands], axis=1)
    values = np.einsum("scj,sjk,sck->sc", U, H, U) + np.einsum("scj,sj->sc", U, g)
    values = np.where(valid, values, -np.inf)
    return U[np.arange(S), np.argmax(values, axis=1)]


def paraboloid_family(n_ecc: int, n_rot: int):
    """CAFVI's concave elliptic paraboloids over an (eccentricity, rotation) grid."""
    ecc = np.linspace(0.0, 0.99, n_ecc)
    alpha = np.linspace(-90.0, 90.0, n_rot, endpoint=False) + 90.0 / n_rot  # avoids the +-45 deg poles
    E, A = np.meshgrid(ecc, alpha, indexing="ij")
    E, A = E.ravel(), A.ravel()
    rad = np.radians(A)
    l1, l2 = -1.0, -(1.0 - E**2)
    cs, sn = np.cos(rad), np.sin(rad)
    a = l1 * cs**2 + l2 * sn**2
    c = l1 * sn**2 + l2 * cs**2
    b = (a - c) * np.tan(2 * rad)
    H = np.empty((E.size, 2, 2))
    H[:, 0, 0], H[:, 1, 1] = a, c
    H[:, 0, 1] = H[:, 1, 0] = b / 2
    g = np.broadcast_to(np.asarray(LINEAR), (E.size, 2)).copy()
    return {"eccentricity": E, "alpha_deg": A, "a": a, "b": b, "c": c}, H, g


def _select(name: str, q, lo, hi, S: int) -> np.ndarray:
    if name == "discrete_fine":
        return P.discrete(q, lo, hi, points=61, batch=S)
    return P.POLICIES[name](q, lo, hi, batch=S)


# --------------------------------------------------------------------------- 4a, 4b: Table II and Fig. 3


def study_paraboloids(n_ecc: int, n_rot: int):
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


def plot_gain_ratio(long, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = ("manhattan", "axial_sum", "convex_sum", "axial_composition")
    fig, axes = plt.subplots(1, 4, figsize=(17, 4.2), sharey=True, constrained_layout=True)
    vmin = min(0.0, float(long[long.policy.isin(names)].gain_ratio.min()))
    for ax, name in zip(axes, names):
        sub = long[long.policy == name]
        grid = sub.pivot(index="eccentricity", columns="alpha_deg", values="gain_ratio")
        mesh = ax.pcolormesh(grid.columns, grid.index, grid.values, vmin=vmin, vmax=1.0, cmap="viridis",
                             shading="nearest")
        if (grid.values <= 0).any():
            ax.contour(grid.columns, grid.index, grid.values, levels=[0.0], colors="red", linewidths=1.2)
        ax.set_title(f"{LABEL[name]}\nmin {np.nanmin(grid.values):.3f}, median {np.nanmedian(grid.values):.3f}")
        ax.set_xlabel("rotation alpha (deg)")
    axes[0].set_ylabel("eccentricity")
    fig.colorbar(mesh, ax=axes, label="gain ratio (Q(u)-Q(0)) / (Q(u*)-Q(0))")
    fig.suptitle("Gain ratio over concave elliptic paraboloids on [-3,3]^2 (CAFVI Fig. 3 analogue; red: ratio 0)")
    fig.savefig(path, dpi=110)
    plt.close(fig)


# --------------------------------------------------------------------------- 4c: Fig. 4


def random_concave(d: int, rng: np.random.Generator):
    """A vectorised concave quadratic q(U) = sum((U H) * U) + U g in d dimensions."""
    A = rng.normal(size=(d, d))
    H = -(A @ A.T / d + 0.5 * np.eye(d))
    g = rng.normal(size=d) * 2.0

    def q(U: np.ndarray) -> np.ndarray:
        return ((U @ H) * U).sum(-1) + U @ g

    return q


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
    calls = [0]

    def counted(U):
        calls[0] += 1
        return q(U)

    policy(counted, lo, hi)
    return calls[0]


def study_decision_time(max_d: int, seed: int, budget_s: float, max_reps: int, call_limit_s: float):
    import pandas as pd

    rng = np.random.default_rng(seed)
    rows = []
    stopped: dict[str, int] = {}
    for d in range(1, max_d + 1):
        q = random_concave(d, rng)
        lo, hi = np.full(d, -BOX), np.full(d, BOX)
        for name, policy in P.POLICIES.items():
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


def plot_decision_time(df, path: Path, call_limit_s: float) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4.8), constrained_layout=True)
    markers = dict(manhattan="o", convex_sum="s", axial_sum="^", axial_composition="v", discrete="x", hoot="+")
    for name in P.POLICIES:
        sub = df[df.policy == name]
        ax.semilogy(sub.d, sub.median_us, marker=markers[name], label=LABEL[name])
    ax.axhline(call_limit_s * 1e6, color="grey", linestyle=":", linewidth=1)
    ax.set_xlabel("input dimension d")
    ax.set_ylabel("median time per decision (us)")
    ax.set_title("Decision time vs input dimension (CAFVI Fig. 4 analogue)")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend()
    fig.savefig(path, dpi=110)
    plt.close(fig)


# --------------------------------------------------------------------------- 4d: ASAP maps


def asap_family(a: float, n_r: int, n_theta: int, r_max: float):
    r = np.linspace(-r_max, r_max, n_r)
    theta = np.linspace(-90.0, 90.0, n_theta, endpoint=False) + 90.0 / n_theta
    R, T = np.meshgrid(r, theta, indexing="ij")
    R, T = R.ravel(), T.ravel()
    coupling = (a - R) * np.tan(2 * np.radians(T))
    S = R.size
    H = np.empty((S, 2, 2))
    H[:, 0, 0], H[:, 1, 1] = a, R
    H[:, 0, 1] = H[:, 1, 0] = coupling / 2
    g = np.stack([np.full(S, -2.0 * a), -4.0 * R], axis=1)
    f = a + 4.0 * R
    concave = (a < 0) & (R < 0) & (a * R - coupling**2 / 4 > 0)
    return {"a": np.full(S, a), "r": R, "theta_deg": T, "coupling": coupling, "concave": concave}, H, g, f


def study_asap(n_r: int, n_theta: int, r_max: float):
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


def plot_asap(long, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.colors import SymLogNorm

    cols = [("axial_composition", "dM"), ("axial_composition", "dQ"), ("convex_sum", "dQ"), ("axial_sum", "dQ"),
            ("discrete", "dQ")]
    fig, axes = plt.subplots(len(ASAP_A), len(cols), figsize=(19, 3.2 * len(ASAP_A)), sharex=True, sharey=True)
    fig.subplots_adjust(left=0.05, right=0.98, bottom=0.05, top=0.92, wspace=0.25, hspace=0.3)
    for i, a in enumerate(ASAP_A):
        sub = long[long.a == a]
        for j, (name, value) in enumerate(cols):
            ax = axes[i, j]
            s = sub[sub.policy == name]
            grid = s.pivot(index="theta_deg", columns="r", values=value)
            x, y, z = grid.columns.to_numpy(), grid.index.to_numpy(), grid.to_numpy()
            if value == "dM":
                mesh = ax.pcolormesh(x, y, z, cmap="magma", shading="nearest")
            else:
                top = max(float(np.abs(z).max()), 1e-6)  # symmetric log scale: the poles at 45 deg are huge
                norm = SymLogNorm(linthresh=1.0, vmin=-top, vmax=top)
                mesh = ax.pcolormesh(x, y, z, cmap="RdBu", norm=norm, shading="nearest")
                if (z < -1e-9).any():
                    ax.contour(x, y, z, levels=[0.0], colors="black", linewidths=0.8)
            concave = s.pivot(index="theta_deg", columns="r", values="concave").to_numpy(dtype=float)
            if 0 < concave.sum() < concave.size:
                ax.contour(x, y, concave, levels=[0.5], colors="lime", linewidths=1.5, linestyles="--")
            fig.colorbar(mesh, ax=ax, shrink=0.85, pad=0.02)
            ax.set_title(f"a={a:+g}: {value}, {LABEL[name]}", fontsize=9)
            if i == len(ASAP_A) - 1:
                ax.set_xlabel("r")
            if j == 0:
                ax.set_ylabel("theta (deg)")
    fig.suptitle("ASAP maps: Q = a(x-1)^2 + r(y-2)^2 + (a-r)tan(2 theta)xy on [-3,3]^2. dQ: red = loses value "
                 "(black line dQ = 0; symmetric log colour scale). Green dashed line: boundary of the concave region (a < 0, r < 0, |coupling| "
                 "small); a > 0 is nowhere concave.", fontsize=10)
    fig.savefig(path, dpi=80)
    plt.close(fig)


# --------------------------------------------------------------------------- output


def markdown_table(df, floatfmt: str = ".4g") -> str:
    cols = list(df.columns)
    lines = ["| " + " | ".join(cols) + " |", "|" + "|".join("---" for _ in cols) + "|"]
    for row in df.itertuples(index=False):
        cells = []
        for v in row:
            if isinstance(v, (float, np.floating)):
                cells.append("" if math.isnan(v) else format(v, floatfmt))
            else:
                cells.append(str(v))
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def run(out: Path, quick: bool, seed: int, max_d: int, call_limit_s: float) -> dict:
    """Run the whole study and write its files; returns the headline numbers."""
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
    (out / "table2.md").write_text(markdown_table(table))
    plot_gain_ratio(long, out / "fig3_gain_ratio.png")

    timing, stopped = study_decision_time(max_d, seed, budget_s, max_reps, call_limit_s)
    timing.to_csv(out / "decision_time.csv", index=False)
    wide = timing.pivot(index="d", columns="policy", values="median_us").reindex(columns=list(P.POLICIES)).reset_index()
    (out / "decision_time.md").write_text(markdown_table(wide, ".1f"))
    plot_decision_time(timing, out / "fig4_decision_time.png", call_limit_s)

    asap, summary = study_asap(n_r, n_theta, r_max)
    asap.to_csv(out / "asap_maps.csv", index=False)
    summary.to_csv(out / "asap_summary.csv", index=False)
    sentences = asap_sentences(asap)
    (out / "asap_summary.md").write_text(markdown_table(summary) + "\n" + "\n\n".join(sentences) + "\n")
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


def write_report(out, table, wide, summary, sentences, headline, quick, max_d, call_limit_s) -> None:
    axial_ok = headline["axial_admissible"]
    lines = [
        "# Action selectors on known functions",
        "",
        f"Generated by `hil experiment policies{' --quick' if quick else ''}` in {headline['elapsed_s']:.0f} s."
        " Timings are wall-clock on a shared machine: compare ratios, not absolute numbers.",
        "",
        "## Table II analogue: concave elliptic paraboloids",
        "",
        f"{headline['functions']} functions Q = a u1^2 + b u1 u2 + c u2^2 + 2 u1 + 4 u2 with b = (a - c) tan 2alpha,"
        " over an (eccentricity, rotation) grid, box [-3, 3]^2. dQ = Q(u) - Q(0); du = ||u - u*|| with u* the exact"
        " box-constrained maximiser.",
        "",
        markdown_table(table),
        ("Manhattan, Axial Sum and Convex Sum gain value on every function (min dQ "
         f"{headline['axial_min_dQ']:.3g} > 0): admissible, as Theorem III.4 says." if axial_ok else
         f"An axial policy lost value (min dQ {headline['axial_min_dQ']:.3g}): this contradicts Theorem III.4."),
        "",
        "![gain ratio](fig3_gain_ratio.png)",
        "",
        "## Fig. 4 analogue: median time per decision (us)",
        "",
        f"Random concave quadratics, box [-3, 3]^d, d = 1..{max_d}; discrete and HOOT stop after the first d whose"
        f" decision takes more than {call_limit_s:g} s.",
        "",
        markdown_table(wide, ".1f"),
        "Growth of the axial policies' time from d = 1 to the largest d: "
        + ", ".join(f"{LABEL[k]} x{v:.1f}" for k, v in headline["time_growth_d1_to_dmax"].items()) + ".",
        "",
        "![decision time](fig4_decision_time.png)",
        "",
        "## ASAP maps",
        "",
        "Q = a(x-1)^2 + r(y-2)^2 + (a - r) tan(2 theta) x y on [-3, 3]^2. dM = distance to the exact box maximiser,"
        " dQ = Q(u) - Q(0); 'concave' marks cells with a negative definite Hessian (only possible for a < 0).",
        "",
        markdown_table(summary),
        *[s + "\n" for s in sentences],
        concave_sentence(summary),
        "",
        "Both grids contain the origin, so their gain can never be negative; Manhattan cannot lose value either"
        " (each axis step maximises a parabola over an interval containing the current point). The selections"
        " that combine axis maxima computed independently (the composition, Convex Sum, Axial Sum) can, once the"
        " coupling (a - r) tan(2 theta) makes Q a saddle or a bowl. Where Q has several equal maxima (the corners"
        " of a non-concave Q), dM measures the distance to the one the exact search returned.",
        "",
        "![ASAP maps](asap_maps.png)",
        "",
    ]
    (out / "policies.md").write_text("\n".join(lines))


def main(args: argparse.Namespace) -> int:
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
