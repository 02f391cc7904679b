"""The rendezvous experiment's figure: CAFVI Fig. 9 for trial 0 on each stage."""

from __future__ import annotations

import numpy as np

from hil.experiments.cafvi_paper import LABEL
from hil.experiments.rendezvous.settings import RendezvousSettings

STYLE = {"convex-sum": "-", "hoot": "--", "discrete": ":"}
"""Line style per policy (colour tells the robots apart)."""


def write_plots(settings: RendezvousSettings, rows: list[dict]) -> list[str]:
    """``fig9_<stage>.png`` in ``settings.out`` for every stage with a kept trial 0; returns the files' names."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    written = []
    for stage in settings.stages:
        kept = [r for r in rows if r["plant"] == stage and r["trial"] == 0 and r.get("trajectory") is not None]
        if not kept:
            continue
        fig = plot_fig9(kept, stage, plt)
        name = f"fig9_{stage}.png"
        fig.savefig(settings.out / name, dpi=110)
        plt.close(fig)
        written.append(name)
    return written


def plot_fig9(kept: list[dict], stage: str, plt):
    """Fig. 9 for trial 0: (a) the robots' positions in the plane (purple: the quadrotor's
    load, x its start; green: the ground robot's hand-over point, o where it ends; line
    style: policy) and their heights, (b) load swing, (c) accumulated reward."""
    from plant.models import load_position

    fig, (ax1, ax1z, ax2, ax3) = plt.subplots(1, 4, figsize=(18, 4.2))
    for r in kept:
        tr = r["trajectory"]
        t, X = tr["t_s"], tr["X"]
        ok = np.all(np.isfinite(X), axis=1)
        t, X, reward = t[ok], X[ok], tr["reward"][ok]
        ls = STYLE[r["policy"]]
        tag = LABEL[r["policy"]] + ("" if r["completed"] else " (not solved)")
        load = load_position(X)
        ax1.plot(load[:, 0], load[:, 1], ls, color="tab:purple", label=f"{tag}: aerial (load)")
        ax1.plot(X[:, 10], X[:, 11], ls, color="tab:green", label=f"{tag}: ground")
        ax1.plot(X[-1, 10], X[-1, 11], "o", color="tab:green", ms=4)
        ax1.plot(load[0, 0], load[0, 1], "x", color="tab:purple", ms=6)
        ax1z.plot(t, load[:, 2], ls, color="tab:purple", label=f"{tag}: load height")
        ax1z.plot(t, X[:, 12], ls, color="tab:green", label=f"{tag}: hand-over point")
        ax2.plot(t, np.degrees(np.hypot(X[:, 6], X[:, 7])), ls, color="k", label=tag)
        ax3.plot(t, np.cumsum(reward), ls, color="k", label=tag)
    ax1.axis("equal")
    for ax, xlabel, ylabel, title in ((ax1, "x (m)", "y (m)", "(a) positions"), (ax1z, "time (s)", "z (m)", "(a) heights"),
                                      (ax2, "time (s)", "‖η‖ (°)", "(b) load swing"),
                                      (ax3, "time (s)", "accumulated reward", "(c) accumulated reward")):
        ax.set_xlabel(xlabel)
        ax.set_ylabel(ylabel)
        ax.set_title(title)
        ax.legend(fontsize=7)
        ax.grid(alpha=0.3)
    fig.suptitle(f"rendezvous, trial 0, {stage} plant")
    fig.tight_layout()
    return fig
