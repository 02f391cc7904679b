"""Model gap: the eq. (16) model against the PyBullet quadrotor under the same inputs.

The controller learns on the simplified model (:func:`plant.models.cargo_step`) and
flies against PyBullet (:class:`plant.quadrotor.QuadrotorWorld`). This experiment
feeds both the same open-loop input sequence from the same start (3 m from the
goal, at rest, load hanging) and records, at every control tick:

* the open-loop divergence of position ‖p_model − p_sim‖ and of the load angles
  ‖η_model − η_sim‖ (and the swing magnitudes ‖η‖ of each);
* the same for eq. (16) plus the exact pendulum's velocity-squared terms
  (``velocity_terms=True``), to show how much of the gap those terms explain;
* the one-step prediction error ‖f(x_sim,k, u_k) − x_sim,k+1‖ — the error the
  learner's model makes from where the real robot actually is.

Input profiles: ``manoeuvre`` (accelerate towards the goal for 1.5 s, decelerate for
1.5 s, then hover: a 3 m transfer) and ``random`` (uniform in ±``--random-accel``
m/s^2, default 1, each held ``--random-hold-s``, default 1 s; seeded). Open-loop
random inputs near the swing period pump the load to swings a controller never
allows, where the open-loop gap is large: the model is judged where a controller keeps
it, by the one-step error.

Why the open-loop swings drift apart (how far is in ``summary.json`` and the terminal
summary): (1) the body in PyBullet is pulled by its load, so a hovering load swings as a
pendulum on a free cart, faster than on the fixed pivot of eq. (16) (ω² = g/L (1 + m/M),
m the load's and M the body's mass), and the phases separate; (2) the Taylor step of
eq. (16) is not energy-conserving: its velocity update uses η̈ at the start of the step,
so a free swing grows by a factor sqrt(1 + (ωΔt)²/2) per step, while the PyBullet swing
keeps its amplitude (docs/decisions/2026-12-17-cargo-model-step.md measures the growth).

Writes ``model_gap.csv`` (one row per profile and tick),
``model_gap.png`` and ``summary.json`` into ``--out``.
"""

from __future__ import annotations

import argparse
import json
import logging
import math
from pathlib import Path

import numpy as np

HELP = "drive the eq. (16) model and the PyBullet quadrotor with the same inputs; CSV + PNG of the divergence"

log = logging.getLogger(__name__)

PROFILES = ("manoeuvre", "random")
REPORT_TIMES_S = (1.0, 2.0, 5.0, 10.0)
DEG = 180.0 / math.pi


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The options of ``hil experiment model-gap``."""
    parser.add_argument("--out", type=Path, default=Path("out/model-gap"), help="output folder (default: %(default)s)")
    parser.add_argument("--seconds", type=float, default=10.0, help="length of each input sequence, s (default: %(default)s)")
    parser.add_argument("--physics-hz", type=float, default=1000.0, help="PyBullet rate, a multiple of 50 Hz (default: %(default)s)")
    parser.add_argument("--profile", choices=PROFILES + ("both",), default="both", help="input sequence (default: %(default)s)")
    parser.add_argument("--random-accel", type=float, default=1.0, help="amplitude of the random inputs, m/s^2 (default: %(default)s)")
    parser.add_argument("--random-hold-s", type=float, default=1.0, help="how long each random input is held, s (default: %(default)s)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the start direction and random inputs (default: %(default)s)")


def input_sequence(
    profile: str,
    start: np.ndarray,
    n: int,
    dt_s: float,
    rng: np.random.Generator,
    random_accel: float = 1.0,
    random_hold_s: float = 1.0,
) -> np.ndarray:
    """(n, 3) accelerations, m/s^2."""
    if profile == "manoeuvre":
        towards = -start[0:3] / np.linalg.norm(start[0:3])
        t = np.arange(n) * dt_s
        a = np.linalg.norm(start[0:3]) / 1.5**2  # a T² = distance with T = 1.5 s each way
        sign = np.where(t < 1.5 - 1e-9, 1.0, np.where(t < 3.0 - 1e-9, -1.0, 0.0))
        return sign[:, None] * a * towards[None, :]
    if profile == "random":
        hold = max(1, int(round(random_hold_s / dt_s)))
        levels = rng.uniform(-random_accel, random_accel, size=(-(-n // hold), 3))
        return np.repeat(levels, hold, axis=0)[:n]
    raise ValueError(f"profile={profile!r}: expected one of {PROFILES}")


def compare(
    profile: str,
    seconds: float,
    physics_hz: float,
    seed: int,
    random_accel: float = 1.0,
    random_hold_s: float = 1.0,
) -> dict[str, np.ndarray]:
    """Run one profile on the model(s) and the world; every array has one row per tick."""
    from plant import models, tasks
    from plant.quadrotor import QuadrotorWorld

    task = tasks.cargo
    dt = task.control_dt_s
    n = int(round(seconds / dt))
    rng = np.random.default_rng(seed)
    x0 = task.sample_start(rng, 1)[0]
    U = input_sequence(profile, x0, n, dt, rng, random_accel, random_hold_s)

    sim = np.empty((n + 1, 10))
    with QuadrotorWorld(physics_hz=physics_hz) as world:
        sim[0] = world.reset(x0)
        clipped = 0
        for k in range(n):
            clipped += world.step(U[k], dt).clipped
            sim[k + 1] = world.observe()
    if clipped:
        log.warning("%s: %d of %d inputs were clipped by the world", profile, clipped, n)

    def open_loop(velocity_terms: bool) -> np.ndarray:
        X = np.empty((n + 1, 10))
        X[0] = x0
        for k in range(n):
            X[k + 1] = models.cargo_step(X[k], U[k], dt, velocity_terms=velocity_terms)
        return X

    with np.errstate(all="ignore"):  # an open-loop model may diverge (to inf): that is a result
        eq16, full = open_loop(False), open_loop(True)
        one_step = models.cargo_step(sim[:-1], U, dt)  # predicted from where the robot really was
    t = np.arange(n + 1) * dt
    U_rows = np.vstack([U, np.full((1, 3), np.nan)])  # the input applied from each tick on

    def gap(A: np.ndarray, B: np.ndarray, sl: slice) -> np.ndarray:
        return np.linalg.norm(A[:, sl] - B[:, sl], axis=1)

    p, v, eta = slice(0, 3), slice(3, 6), slice(6, 8)
    step_err_p = np.concatenate([[np.nan], gap(one_step, sim[1:], p)])
    step_err_eta = np.concatenate([[np.nan], gap(one_step, sim[1:], eta) * DEG])
    return {
        "t_s": t,
        "u": U_rows,
        "sim": sim,
        "model": eq16,
        "pos_gap_m": gap(eq16, sim, p),
        "vel_gap_mps": gap(eq16, sim, v),
        "swing_gap_deg": gap(eq16, sim, eta) * DEG,
        "swing_sim_deg": np.linalg.norm(sim[:, eta], axis=1) * DEG,
        "swing_model_deg": np.linalg.norm(eq16[:, eta], axis=1) * DEG,
        "full_pos_gap_m": gap(full, sim, p),
        "full_swing_gap_deg": gap(full, sim, eta) * DEG,
        "onestep_pos_err_m": step_err_p,
        "onestep_swing_err_deg": step_err_eta,
    }


def summarise(run: dict[str, np.ndarray]) -> dict:
    """One profile's numbers for ``summary.json``: the open-loop gaps (position m, swing deg;
    with and without the velocity terms) at :data:`REPORT_TIMES_S` within the run and their
    maximum, the largest swing of each, and the one-step errors' median and maximum."""
    t = run["t_s"]

    def at(key: str) -> dict[str, float]:
        out = {}
        for ts in REPORT_TIMES_S:
            if ts <= t[-1] + 1e-9:
                out[f"{ts:g}s"] = float(run[key][int(np.argmin(np.abs(t - ts)))])
        out["max"] = float(np.nanmax(run[key]))
        return out

    return {
        "position_gap_m": at("pos_gap_m"),
        "swing_gap_deg": at("swing_gap_deg"),
        "position_gap_with_velocity_terms_m": at("full_pos_gap_m"),
        "swing_gap_with_velocity_terms_deg": at("full_swing_gap_deg"),
        "max_swing_sim_deg": float(np.max(run["swing_sim_deg"])),
        "max_swing_model_deg": float(np.max(run["swing_model_deg"])),
        "one_step_position_error_m": {
            "median": float(np.nanmedian(run["onestep_pos_err_m"])),
            "max": float(np.nanmax(run["onestep_pos_err_m"])),
        },
        "one_step_swing_error_deg": {
            "median": float(np.nanmedian(run["onestep_swing_err_deg"])),
            "max": float(np.nanmax(run["onestep_swing_err_deg"])),
        },
    }


def to_frame(profile: str, run: dict[str, np.ndarray]):
    """One profile's rows of ``model_gap.csv``: one per tick, the input applied from it, both
    states and every gap (NaN where a quantity has no value at that tick)."""
    import pandas as pd

    from plant.tasks import CARGO_CMD, CARGO_OBS

    cols: dict[str, object] = {"profile": profile, "t_s": run["t_s"]}
    for i, name in enumerate(CARGO_CMD):
        cols[f"u_{name}"] = run["u"][:, i]
    for source in ("sim", "model"):
        for i, name in enumerate(CARGO_OBS):
            cols[f"{source}_{name}"] = run[source][:, i]
    for key in (
        "pos_gap_m",
        "vel_gap_mps",
        "swing_sim_deg",
        "swing_model_deg",
        "swing_gap_deg",
        "full_pos_gap_m",
        "full_swing_gap_deg",
        "onestep_pos_err_m",
        "onestep_swing_err_deg",
    ):
        cols[key] = run[key]
    return pd.DataFrame(cols)


def plot(runs: dict[str, dict[str, np.ndarray]], path: Path, physics_hz: float) -> None:
    """``model_gap.png`` at ``path``: per profile, the open-loop position gap, both swings and
    their gap, and the one-step errors (log scale)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(3, len(runs), figsize=(6 * len(runs), 9), squeeze=False, sharex="col")
    for j, (profile, run) in enumerate(runs.items()):
        t = run["t_s"]
        ax = axes[0, j]
        ax.plot(t, run["pos_gap_m"], label="eq. (16)")
        ax.plot(t, run["full_pos_gap_m"], "--", label="eq. (16) + velocity terms")
        ax.set_ylabel("‖p_model − p_sim‖ (m)")
        ax.set_title(f"{profile}: open loop, same inputs")
        ax.legend()
        ax = axes[1, j]
        ax.plot(t, run["swing_sim_deg"], label="PyBullet ‖η‖")
        ax.plot(t, run["swing_model_deg"], label="eq. (16) ‖η‖")
        ax.plot(t, run["swing_gap_deg"], ":", label="‖η_model − η_sim‖")
        ax.set_ylabel("swing (deg)")
        ax.legend()
        ax = axes[2, j]
        ax.semilogy(t[1:], run["onestep_pos_err_m"][1:], label="position (m)")
        ax.semilogy(t[1:], run["onestep_swing_err_deg"][1:], label="swing (deg)")
        ax.set_ylabel("one-step prediction error")
        ax.set_xlabel("t (s)")
        ax.legend()
    fig.suptitle(f"Model gap: CAFVI eq. (16) at 50 Hz vs PyBullet at {physics_hz:g} Hz")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(args: argparse.Namespace) -> int:
    """``hil experiment model-gap``: exits naming the option for a bad one, else writes the
    outputs, prints the summary and returns 0."""
    import pandas as pd

    from plant.world import substeps_for

    if not (math.isfinite(args.seconds) and args.seconds > 0):
        raise SystemExit(f"--seconds={args.seconds!r}: expected a duration > 0")
    try:
        substeps_for(0.02, args.physics_hz)
    except ValueError as exc:
        raise SystemExit(f"--physics-hz: {exc}") from None
    profiles = PROFILES if args.profile == "both" else (args.profile,)
    if not (math.isfinite(args.random_accel) and args.random_accel > 0):
        raise SystemExit(f"--random-accel={args.random_accel!r}: expected an acceleration > 0 m/s^2")
    if not (math.isfinite(args.random_hold_s) and args.random_hold_s > 0):
        raise SystemExit(f"--random-hold-s={args.random_hold_s!r}: expected a duration > 0 s")
    runs = {
        name: compare(name, args.seconds, args.physics_hz, args.seed, args.random_accel, args.random_hold_s)
        for name in profiles
    }
    args.out.mkdir(parents=True, exist_ok=True)
    pd.concat([to_frame(name, run) for name, run in runs.items()], ignore_index=True).to_csv(
        args.out / "model_gap.csv", index=False
    )
    plot(runs, args.out / "model_gap.png", args.physics_hz)
    summary = {
        "physics_hz": args.physics_hz,
        "control_dt_s": 0.02,
        "seconds": args.seconds,
        "seed": args.seed,
        "random_accel_mps2": args.random_accel,
        "random_hold_s": args.random_hold_s,
        "profiles": {name: summarise(run) for name, run in runs.items()},
    }
    (args.out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")

    print(f"model gap: eq. (16) at 50 Hz vs PyBullet at {args.physics_hz:g} Hz, same open-loop inputs")
    for name, s in summary["profiles"].items():
        pg, sg = s["position_gap_m"], s["swing_gap_deg"]
        times = [k for k in pg if k != "max"]
        print(f"  {name}:")
        print("    position gap (m):   " + "  ".join(f"{k} {pg[k]:.4f}" for k in times) + f"  max {pg['max']:.4f}")
        print("    swing gap (deg):    " + "  ".join(f"{k} {sg[k]:.2f}" for k in times) + f"  max {sg['max']:.2f}")
        fp, fs = s["position_gap_with_velocity_terms_m"], s["swing_gap_with_velocity_terms_deg"]
        print(f"    with velocity terms: position max {fp['max']:.4f} m, swing max {fs['max']:.2f} deg")
        print(
            f"    max swing: PyBullet {s['max_swing_sim_deg']:.2f} deg, model {s['max_swing_model_deg']:.2f} deg; "
            f"one-step error: position median {s['one_step_position_error_m']['median']:.2e} m "
            f"(max {s['one_step_position_error_m']['max']:.2e}), swing median "
            f"{s['one_step_swing_error_deg']['median']:.3f} deg (max {s['one_step_swing_error_deg']['max']:.3f})"
        )
    print(f"wrote {args.out / 'model_gap.csv'}, {args.out / 'model_gap.png'}, {args.out / 'summary.json'}")
    return 0
