"""The experiment's figures (the paper's Fig. 6-9)."""

from __future__ import annotations

from pathlib import Path

from hil.learn_lmdp.settings import LABEL, POLICIES, ExperimentConfig
from plant.quadruped_tasks import composite_task, primitive_tasks

COLOR = {"composite": "black", "composite+learning": "tab:gray", "scratch": "tab:purple", "value-weighted": "tab:orange"}
PRIMITIVE_COLORS = ("tab:green", "tab:blue", "tab:red")


def _landmark_artists(ax, weights=None) -> None:
    from matplotlib.patches import Circle

    marks = primitive_tasks()[0].landmarks_m
    for i, (x, y) in enumerate(marks):
        ax.add_patch(Circle((x, y), 0.05, fill=False, lw=2, color=PRIMITIVE_COLORS[i % 3]))
        ax.annotate(f"L{i + 1}", (x, y), xytext=(6, 6), textcoords="offset points", color=PRIMITIVE_COLORS[i % 3])
    if weights is not None:
        t = composite_task(weights).target_m
        ax.plot([t[0]], [t[1]], marker="*", ms=14, color="gold", mec="k", ls="", label="composite target")


def write_figures(cfg: ExperimentConfig, results: list[dict], out: Path) -> list[str]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import pandas as pd

    names = []
    pc = pd.DataFrame([r for res in results for r in res["primitive_curves"]])
    per_run = pc.groupby(["primitive", "passive_episodes", "run"]).distance_m.mean().reset_index()
    fig, ax = plt.subplots(figsize=(6.4, 4.2))
    for i, grp in per_run.groupby("primitive"):
        agg = grp.groupby("passive_episodes").distance_m.agg(["mean", lambda s: s.std(ddof=0)])
        agg.columns = ["mean", "std"]
        ax.errorbar(agg.index, agg["mean"], yerr=agg["std"], marker="o", capsize=3, color=PRIMITIVE_COLORS[int(i) - 1],
                    label=f"landmark {int(i)}")
    ax.set_xlabel("passive episodes learned from (0: CPG only)")
    ax.set_ylabel("distance to the landmark at episode end [m]")
    ax.set_title(f"Primitive tasks (mean ± std over {len(results)} runs)")
    ax.grid(alpha=0.3)
    ax.legend()
    fig.tight_layout()
    fig.savefig(out / "fig6_primitive_learning.png", dpi=120)
    plt.close(fig)
    names.append("fig6_primitive_learning.png")

    pp = pd.DataFrame([r for res in results for r in res["primitive_positions"]])
    fig, ax = plt.subplots(figsize=(5.6, 5.0))
    if len(pp):
        for i, grp in pp.groupby("primitive"):
            typical = grp[grp.run == grp.run.min()]
            ax.scatter(grp.x_m, grp.y_m, marker="x", s=18, alpha=0.25, color=PRIMITIVE_COLORS[int(i) - 1])
            ax.scatter(typical.x_m, typical.y_m, marker="x", s=60, color=PRIMITIVE_COLORS[int(i) - 1],
                       label=f"primitive {int(i)} (run {int(grp.run.min())}: bold)")
    _landmark_artists(ax)
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_title("End positions of the learned primitives")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out / "fig7_primitive_positions.png", dpi=120)
    plt.close(fig)
    names.append("fig7_primitive_positions.png")

    ep = pd.DataFrame([r for res in results for r in res["episodes"]])
    fig, axes = plt.subplots(1, 3, figsize=(16, 4.4))
    for ax, col, ylabel in ((axes[0], "cost", "task cost of the episode"),
                            (axes[1], "cost_terminal", "terminal cost g' at episode end"),
                            (axes[2], "distance_m", "distance to the composite target at episode end [m]")):
        for name in POLICIES:
            agg = ep[ep.policy == name].groupby("episode")[col].agg(["mean", lambda s: s.std(ddof=0)])
            agg.columns = ["mean", "std"]
            ax.plot(agg.index, agg["mean"], color=COLOR[name], label=LABEL[name], lw=1.8)
            ax.fill_between(agg.index, agg["mean"] - agg["std"], agg["mean"] + agg["std"], color=COLOR[name], alpha=0.12)
        ax.set_xlabel("episode")
        ax.set_ylabel(ylabel)
        ax.set_ylim(bottom=0)
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8)
    fig.suptitle(f"Composite task (mean ± std over {len(results)} runs)")
    fig.tight_layout()
    fig.savefig(out / "fig8_composite_learning.png", dpi=120)
    plt.close(fig)
    names.append("fig8_composite_learning.png")

    fp = pd.DataFrame([r for res in results for r in res["final_positions"]])
    markers = {"composite": "o", "composite+learning": "x", "scratch": "+", "value-weighted": "s"}
    fig, ax = plt.subplots(figsize=(5.6, 5.0))
    for name in POLICIES:
        sub = fp[fp.policy == name]
        if markers[name] in ("o", "s"):
            ax.scatter(sub.x_m, sub.y_m, marker=markers[name], s=30, facecolors="none", edgecolors=COLOR[name], label=LABEL[name])
        else:
            ax.scatter(sub.x_m, sub.y_m, marker=markers[name], s=30, color=COLOR[name], label=LABEL[name])
    _landmark_artists(ax, cfg.weights)
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_title(f"End positions, last {cfg.final_episodes} episodes of each run")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(out / "fig9_composite_positions.png", dpi=120)
    plt.close(fig)
    names.append("fig9_composite_positions.png")
    return names
