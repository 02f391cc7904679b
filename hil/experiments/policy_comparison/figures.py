"""The study's figures: Fig. 3 (gain ratio over the paraboloids), Fig. 4 (time per decision
against input dimension) and the ASAP maps."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from controller.policies import POLICIES
from hil.experiments.policy_comparison.quadratics import ASAP_A
from hil.experiments.policy_comparison.studies import LABEL, MAP_POLICIES


def plot_gain_ratio(long, path: Path) -> None:
    """Fig. 3 analogue at ``path``: the gain ratio of each axial selection over (eccentricity,
    rotation), its zero contour in red."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = MAP_POLICIES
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


def plot_decision_time(df, path: Path, call_limit_s: float) -> None:
    """Fig. 4 analogue at ``path``: median time per decision against d, log scale, with the call limit dotted."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4.8), constrained_layout=True)
    markers = dict(manhattan="o", convex_sum="s", axial_sum="^", axial_composition="v", discrete="x", hoot="+")
    for name in POLICIES:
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


def plot_asap(long, path: Path) -> None:
    """The ASAP maps at ``path``: one row per a, dM and dQ of the selections over (r, theta),
    the concave region's boundary dashed."""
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
