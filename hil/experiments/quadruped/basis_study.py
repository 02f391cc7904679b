"""How good the desirability fits can get: held-out error of several Gaussian bases on passive walks.

``python -m hil.experiments.quadruped.basis_study --out DIR [--episodes 200] [--seed 123]``
flies ``--episodes`` passive episodes (CPG + exploration noise, the experiment's settings),
then for every candidate basis fits the three primitives and the composite by LSTD (eq.
20-21) on 60 episodes (the experiment's budget) and scores the fit on all the others, for
three disjoint training sets. The score is the experiment's held-out error
(``controller.lmdp_learning.split_error``): the fraction of the Monte-Carlo desirability's variance the fit
leaves unexplained. Beside it, the same bases regressed directly on the training targets,
and a finer basis regressed on 140 episodes: what a fit of this data can reach at all
(the targets are single noisy returns, so nothing reaches 0). Writes ``basis_study.csv``
and ``basis_study.md``.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import time
from pathlib import Path

import numpy as np

from controller import lmdp
from controller.lmdp_learning import split_error, transitions
from hil.learn_lmdp.episodes import EpisodeSpec, InprocRunner
from hil.learn_lmdp.settings import ExperimentConfig

#: (centres per axis over [p_x, p_y, ψ̂], width in spacings, ridge); the first is the experiment's.
CANDIDATES = (((4, 7, 5), 1.0, 1e-3), ((4, 7, 5), 1.0, 1e-2), ((4, 7, 5), 1.5, 1e-3), ((4, 7, 5), 2.0, 1e-3),
              ((3, 5, 3), 1.0, 1e-3), ((2, 5, 3), 1.5, 1e-3), ((4, 9, 5), 1.0, 1e-3), ((6, 9, 7), 1.0, 1e-3),
              ((4, 7, 3), 1.5, 1e-3))
TRAIN_EPISODES = 60


def passive_samples(cfg: ExperimentConfig, n: int, seed: int, progress=None) -> list:
    rng = np.random.default_rng(seed)
    runner = InprocRunner(cfg)
    try:
        out = []
        for _ in range(n):
            a, b = rng.integers(0, 2**31, 2)
            out.append(transitions(runner.run(EpisodeSpec(None, int(a), int(b), cfg.noise_std)), cfg.spec))
            if progress:
                progress()
        return out
    finally:
        runner.close()


def study(cfg: ExperimentConfig, samples: list) -> list[dict]:
    prims, comp = cfg.tasks()
    tasks = tuple(prims) + (comp,)
    n = len(samples)
    splits = [np.arange(s, s + TRAIN_EPISODES) for s in range(0, n - TRAIN_EPISODES + 1, TRAIN_EPISODES)][:3]
    rows = []
    for n_axis, width, ridge in CANDIDATES:
        basis = lmdp.grid_basis(cfg.basis_lo, cfg.basis_hi, np.array(n_axis), width=width)
        tot = np.zeros((3, len(tasks)))
        for train in splits:
            tot += np.array(split_error(basis, samples, tasks, ridge, train, np.setdiff1d(np.arange(n), train)))
        for i, t in enumerate(tasks):
            rows.append({"basis": "x".join(map(str, n_axis)), "n_z": basis.n_features, "width": width, "ridge": ridge,
                         "task": t.name, "lstd": tot[0, i] / tot[2, i], "regression": tot[1, i] / tot[2, i],
                         "train_episodes": TRAIN_EPISODES, "splits": len(splits)})
    fine = lmdp.grid_basis(cfg.basis_lo, cfg.basis_hi, np.array((4, 9, 7)))
    train = np.arange(int(0.7 * n))
    el, er, et = split_error(fine, samples, tasks, 1e-5, train, np.setdiff1d(np.arange(n), train))
    for i, t in enumerate(tasks):
        rows.append({"basis": "4x9x7 (regression on 70 %)", "n_z": fine.n_features, "width": 1.0, "ridge": 1e-5,
                     "task": t.name, "lstd": float("nan"), "regression": er[i] / et[i], "train_episodes": len(train), "splits": 1})
    return rows


def write(rows: list[dict], out: Path, command: str, n: int, elapsed_s: float) -> None:
    import pandas as pd

    df = pd.DataFrame(rows)
    df.to_csv(out / "basis_study.csv", index=False)
    lines = ["# Desirability fits: held-out error of candidate bases", "",
             f"Reproduce: `{command}` ({elapsed_s:.0f} s; {n} passive episodes). Held-out error: the fraction of the "
             "Monte-Carlo desirability's variance (at every decision state of the held-out passive episodes) the fit "
             f"leaves unexplained; LSTD (eq. 20-21) and direct regression trained on {TRAIN_EPISODES} episodes, tested "
             "on the rest, pooled over disjoint training sets. The last row regresses a finer basis on 70 % of the "
             "episodes: about what any fit of these targets reaches.", "",
             "| basis (centres per axis) | N_z | width | ridge | " + " | ".join(f"{t} LSTD / regression" for t in df.task.unique()) + " |",
             "|---|---|---|---|" + "---|" * df.task.nunique()]
    for (basis, width, ridge), g in df.groupby(["basis", "width", "ridge"], sort=False):
        cells = [f"{r.lstd:.3f} / {r.regression:.3f}" if np.isfinite(r.lstd) else f"– / {r.regression:.3f}" for r in g.itertuples()]
        lines.append(f"| {basis} | {int(g.n_z.iloc[0])} | {width:g} | {ridge:g} | " + " | ".join(cells) + " |")
    (out / "basis_study.md").write_text("\n".join(lines) + "\n")


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="python -m hil.experiments.quadruped.basis_study", description=__doc__.split("\n")[0])
    parser.add_argument("--out", type=Path, required=True)
    parser.add_argument("--episodes", type=int, default=200)
    parser.add_argument("--seed", type=int, default=123)
    args = parser.parse_args(argv)
    if args.episodes < 2 * TRAIN_EPISODES:
        print(f"error: --episodes {args.episodes}: expected at least {2 * TRAIN_EPISODES}", file=sys.stderr)
        return 2
    args.out.mkdir(parents=True, exist_ok=True)
    cfg = dataclasses.replace(ExperimentConfig(), runs=1)
    t0 = time.perf_counter()
    samples = passive_samples(cfg, args.episodes, args.seed)
    rows = study(cfg, samples)
    write(rows, args.out, f"python -m hil.experiments.quadruped.basis_study --out {args.out} --episodes {args.episodes} "
          f"--seed {args.seed}", args.episodes, time.perf_counter() - t0)
    print(f"wrote {args.out}/basis_study.md")
    return 0


if __name__ == "__main__":
    sys.exit(main())
