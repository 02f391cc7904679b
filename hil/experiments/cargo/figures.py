"""The cargo experiment's figures: CAFVI Fig. 5 (time to learn and the learning curves) and
Fig. 6 (position and load swing of trial 0, every policy) per stage."""

from __future__ import annotations

import math

import numpy as np

from hil.experiments.cafvi_paper import LABEL
from hil.experiments.cargo.settings import CargoSettings


def write_plots(settings: CargoSettings, params: dict, rows: list[dict], curves) -> list[str]:
    """Fig. 5 (``fig5_learning.png``) and Fig. 6 for every stage with kept trajectories
    (``fig6_<stage>.png``) in ``settings.out``; returns the files' names."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out = settings.out
    written = []
    fig = plot_learning(settings, params, curves, plt)
    fig.savefig(out / "fig5_learning.png", dpi=110)
    plt.close(fig)
    written.append("fig5_learning.png")
    for stage in settings.stages:
        fig = plot_trajectories(stage, rows, plt)
        if fig is None:
            continue
        name = f"fig6_{stage}.png"
        fig.savefig(out / name, dpi=110)
        plt.close(fig)
        written.append(name)
    return written


COLORS = {"discrete": "tab:red", "hoot": "tab:orange", "manhattan": "tab:purple", "axial-sum": "tab:green",
          "convex-sum": "tab:blue"}


def plot_learning(settings: CargoSettings, params: dict, curves, plt):
    """Fig. 5: (a) time to learn per policy (bar: mean over seeds, ticks: each seed);
    (b) learning curve: the accumulated reward of the greedy policy (mean over the evaluation
    start states), one thin line per learning seed and their median, log of its magnitude."""
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(11, 4))
    pols = list(settings.policies)
    for i, pol in enumerate(pols):
        ps = [params[(pol, s)] for s in settings.seeds_for(pol)]
        wall = [p["learn_s"] for p in ps]
        cpu = [p.get("learn_cpu_s", math.nan) for p in ps]
        ax1.bar(i, np.mean(wall), color=COLORS[pol], alpha=0.35, label="wall" if i == 0 else None)
        ax1.plot([i - 0.2] * len(wall), wall, "k_", ms=10)
        if np.all(np.isfinite(cpu)):
            ax1.bar(i + 0.15, np.mean(cpu), width=0.3, color=COLORS[pol], alpha=0.9, label="CPU" if i == 0 else None)
    ax1.set_xticks(range(len(pols)), [LABEL[p] for p in pols], rotation=20)
    ax1.set_ylabel("time to learn (s)")
    ax1.legend(fontsize=8)
    ax1.set_yscale("log")
    ax1.set_title("(a) time to learn: wall (light; ticks: seeds) and CPU (dark)")
    for pol in pols:
        c = curves[curves["policy"] == pol]
        if c.empty:
            continue
        for _, one in c.groupby("seed"):
            ax2.plot(one["iteration"], -one["accumulated_reward"].to_numpy(), color=COLORS[pol], lw=0.5, alpha=0.35)
        # the median over the seeds still learning at each iteration (seeds stop at different iterations)
        med = c.groupby("iteration")["accumulated_reward"].median()
        ax2.plot(med.index, -med.to_numpy(), color=COLORS[pol], lw=1.6, label=f"{LABEL[pol]} (median of {c['seed'].nunique()} seeds)")
    ax2.set_yscale("log")
    ax2.set_xlabel("iteration")
    ax2.set_ylabel("−accumulated reward (log)")
    ax2.set_title(f"(b) learning curve, {settings.learning.eval_trials} starts x {settings.learning.eval_steps} steps")
    ax2.grid(alpha=0.3)
    if ax2.get_legend_handles_labels()[0]:
        ax2.legend(fontsize=8)
    else:
        ax2.text(0.5, 0.5, "no learning curve recorded (--eval-trials 0)", ha="center", transform=ax2.transAxes)
    fig.tight_layout()
    return fig


def plot_trajectories(stage: str, rows: list[dict], plt):
    """Fig. 6 for trial 0 on ``stage``: (a) quadrotor position per axis, (b) load angles, every
    policy; None when no trial 0 trajectory was kept there."""
    kept = [r for r in rows if r["plant"] == stage and r["trial"] == 0 and r.get("trajectory") is not None]
    if not kept:
        return None
    fig, axes = plt.subplots(3, 2, figsize=(11, 7), sharex=True)
    for r in kept:
        tr = r["trajectory"]
        t, X = tr["t_s"], tr["X"]
        style = dict(color=COLORS[r["policy"]], lw=1.2 if r["policy"] == "convex-sum" else 0.9,
                     label=LABEL[r["policy"]] + ("" if r["completed"] else " (not completed)"))
        for k, name in enumerate("xyz"):
            axes[k, 0].plot(t, X[:, k], **style)
            axes[k, 0].set_ylabel(f"{name} (m)")
        axes[0, 1].plot(t, np.degrees(X[:, 6]), **style)
        axes[1, 1].plot(t, np.degrees(X[:, 7]), **style)
        axes[2, 1].plot(t, np.degrees(np.hypot(X[:, 6], X[:, 7])), **style)
    axes[0, 1].set_ylabel("θ (°)")
    axes[1, 1].set_ylabel("φ (°)")
    axes[2, 1].set_ylabel("‖η‖ (°)")
    for ax in axes.ravel():
        ax.grid(alpha=0.3)
    axes[2, 0].set_xlabel("time (s)")
    axes[2, 1].set_xlabel("time (s)")
    axes[0, 0].set_title("(a) quadrotor position")
    axes[0, 1].set_title("(b) load swing")
    axes[0, 0].legend(fontsize=8)
    fig.suptitle(f"cargo delivery, trial 0, {stage} plant")
    fig.tight_layout()
    return fig
