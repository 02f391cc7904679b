"""The experiment's figures (the paper's Fig. 6-9), one set per landmark layout."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from hil.experiments.quadruped.statistics import MEASURES
from hil.learn_lmdp.settings import LABEL, LEARNING, ExperimentConfig

COLOR = {"cpg": "tab:green", "composite": "black", "composite+learning": "tab:gray", "scratch": "tab:purple",
         "value-weighted": "tab:orange", "value-weighted-eq14": "tab:brown"}
PRIMITIVE_COLORS = ("tab:green", "tab:blue", "tab:red")


def _landmark_artists(ax, cfg: ExperimentConfig, target: bool = False) -> None:
    from matplotlib.patches import Circle

    prims, comp = cfg.tasks()
    for i, (x, y) in enumerate(prims[0].landmarks_m):
        ax.add_patch(Circle((x, y), 0.05, fill=False, lw=2, color=PRIMITIVE_COLORS[i % 3]))
        ax.annotate(f"L{i + 1}", (x, y), xytext=(6, 6), textcoords="offset points", color=PRIMITIVE_COLORS[i % 3])
    if target:
        t = comp.target_m
        ax.plot([t[0]], [t[1]], marker="*", ms=14, color="gold", mec="k", ls="", label="composite target")


def write_figures(cfg: ExperimentConfig, results: list[dict], out: Path, summary: dict) -> list[str]:
    """Fig. 6-9 of one layout into ``out`` (file names end in ``_<layout>.png``); returns the names."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import pandas as pd

    tag = cfg.layout
    names = []
    pc = pd.DataFrame([r for res in results for r in res["primitive_curves"]])
    fig, ax = plt.subplots(figsize=(6.4, 4.2))
    learn = pc[pc.source != "eval"]
    for i, grp in learn.groupby("primitive"):
        agg = grp.groupby("episode").distance_m.agg(["mean", lambda s: s.std(ddof=0)])
        agg.columns = ["mean", "std"]
        c = PRIMITIVE_COLORS[int(i) - 1]
        ax.plot(agg.index, agg["mean"], color=c, label=f"landmark {int(i)}")
        ax.fill_between(agg.index, agg["mean"] - agg["std"], agg["mean"] + agg["std"], color=c, alpha=0.12)
        ev = pc[(pc.source == "eval") & (pc.primitive == i)].groupby("run").distance_m.mean()
        if len(ev):
            ax.errorbar([cfg.primitive_episodes + 0.5], [ev.mean()], yerr=[ev.std(ddof=0)], marker="o", capsize=3, color=c)
    ax.axvline(cfg.hold_episodes + 0.5, color="0.6", ls=":", lw=1)
    ax.set_xlabel(f"episode of the primitive's own learning (first {cfg.hold_episodes}: CPG only; dot: evaluation)")
    ax.set_ylabel("distance to the landmark at episode end [m]")
    ax.set_title(f"Primitive tasks, {tag} layout (mean ± std over {len(results)} runs)", fontsize=10)
    ax.grid(alpha=0.3)
    ax.legend()
    fig.tight_layout()
    names.append(f"fig6_primitive_learning_{tag}.png")
    fig.savefig(out / names[-1], dpi=110)
    plt.close(fig)

    pp = pd.DataFrame([r for res in results for r in res["primitive_positions"]])
    fig, ax = plt.subplots(figsize=(5.6, 5.0))
    if len(pp):
        for i, grp in pp.groupby("primitive"):
            typical = grp[grp.run == grp.run.min()]
            ax.scatter(grp.x_m, grp.y_m, marker="x", s=18, alpha=0.25, color=PRIMITIVE_COLORS[int(i) - 1])
            ax.scatter(typical.x_m, typical.y_m, marker="x", s=60, color=PRIMITIVE_COLORS[int(i) - 1],
                       label=f"primitive {int(i)} (run {int(grp.run.min())}: bold)")
    _landmark_artists(ax, cfg)
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_title(f"End positions of the learned primitives, {tag} layout", fontsize=10)
    ax.grid(alpha=0.3)
    if len(pp):
        ax.legend(fontsize=8)
    fig.tight_layout()
    names.append(f"fig7_primitive_positions_{tag}.png")
    fig.savefig(out / names[-1], dpi=110)
    plt.close(fig)

    curves = summary["curves"]
    checks = summary["checkpoints"]
    fig, axes = plt.subplots(1, 3, figsize=(16, 4.4))
    for ax, col in zip(axes, MEASURES):
        for name in LEARNING:
            m = np.array([curves[name][str(c)][col]["mean"] for c in checks])
            ci = [curves[name][str(c)][col]["ci"] for c in checks]
            ax.plot(checks, m, marker="o", color=COLOR[name], label=LABEL[name], lw=1.8)
            if all(v is not None for v in ci):
                ax.fill_between(checks, [v[0] for v in ci], [v[1] for v in ci], color=COLOR[name], alpha=0.15)
        for name in ("cpg", "composite", "value-weighted", "value-weighted-eq14"):
            ax.axhline(curves[name]["0"][col]["mean"], color=COLOR[name], ls="--", lw=1, label=LABEL[name] + " (fixed)")
        label, unit = MEASURES[col]
        ax.set_xlabel("learning episodes on the composite task (0: the base)")
        ax.set_ylabel(label + (f" [{unit.strip()}]" if unit else ""), fontsize=8)
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=7)
    fig.suptitle(f"Composite task, {tag} layout: paired evaluation set ({cfg.paired_episodes} episodes per point), "
                 f"mean and 95 % interval over {len(results)} runs", fontsize=10)
    fig.tight_layout()
    names.append(f"fig8_composite_learning_{tag}.png")
    fig.savefig(out / names[-1], dpi=110)
    plt.close(fig)

    pr = pd.DataFrame([r for res in results for r in res["paired"]])
    last = checks[-1]
    marker = {"composite": "o", "composite+learning": "x", "scratch": "+", "value-weighted": "s", "value-weighted-eq14": "D"}
    fig, ax = plt.subplots(figsize=(5.8, 5.2))
    for name, mk in marker.items():
        sub = pr[(pr.policy == name) & (pr.checkpoint == (last if name in LEARNING else 0))]
        if mk in ("o", "s", "D"):
            ax.scatter(sub.x_m, sub.y_m, marker=mk, s=28, facecolors="none", edgecolors=COLOR[name], label=LABEL[name])
        else:
            ax.scatter(sub.x_m, sub.y_m, marker=mk, s=30, color=COLOR[name], label=LABEL[name])
    _landmark_artists(ax, cfg, target=True)
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_title(f"End positions on the paired set, {tag} layout (learners after {last} episodes)", fontsize=9)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=6)
    fig.tight_layout()
    names.append(f"fig9_composite_positions_{tag}.png")
    fig.savefig(out / names[-1], dpi=110)
    plt.close(fig)
    return names
