"""The crane example (examples/crane.py): how well its model predicts its PyBullet world, and
how reliably CAFVI learns it. The figures in docs/byo-robot.md come from this.

    python benchmarks/crane_model_gap.py              # model gap, then learning over 10 seeds
    python benchmarks/crane_model_gap.py --seeds 20

Model gap: the largest and median |world − model| per state component after one control
step and after 1 s open loop (50 steps, one input held), from states drawn by the task's
learning sampler and inputs uniform in the box; for the example's midpoint model and for
CAFVI eq. (16)'s Taylor step (φ̈ taken at φ). Learning: for each sampling region and
states-per-iteration, how many seeds give a stable θ (all negative) and how many of those
deliver the load into the success set from 1 m on the model and on the world.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # examples/ is importable from the repo root

from controller.cafvi import learn, make_policy  # noqa: E402
from examples import crane as example  # noqa: E402
from plant import make_world  # noqa: E402
from plant.models import G_MPS2  # noqa: E402

TASK = "examples.crane:crane"
DEG = example.DEG


def taylor_step(x: np.ndarray, u: np.ndarray, dt_s: float = example.DT_S) -> np.ndarray:
    """CAFVI eq. (16) in one dimension: φ̈ at φ, held over the step."""
    pos, vel, phi, phid, a = x[..., 0], x[..., 1], x[..., 2], x[..., 3], u[..., 0]
    phi_dd = -(G_MPS2 * np.sin(phi) + a * np.cos(phi)) / example.PENDULUM_M
    h = 0.5 * dt_s * dt_s
    return np.stack((pos + dt_s * vel + h * a, vel + dt_s * a, phi + dt_s * phid + h * phi_dd, phid + dt_s * phi_dd), axis=-1)


def model_gap(world, count: int, seed: int) -> None:
    t = example.crane
    rng = np.random.default_rng(seed)
    X = t.sample_states(rng, count)
    U = rng.uniform(t.cmd_lo, t.cmd_hi, size=(count, 1))
    print(f"model gap over {count} states from the learning sampler, inputs uniform in the box "
          "(|world - model| per component x [m], xdot [m/s], phi [rad], phidot [rad/s]):")
    for name, step in (("midpoint (examples.crane)", t.model_step), ("eq. (16) Taylor", taylor_step)):
        for horizon in (1, 50):
            errors = []
            for x, u in zip(X, U):
                world.reset(x)
                xm = x.copy()
                for _ in range(horizon):
                    world.step(u, t.control_dt_s)
                    xm = step(xm, u)
                errors.append(np.abs(world.observe() - xm))
            e = np.array(errors)
            label = "one step" if horizon == 1 else "1 s open loop"
            print(f"  {name:<26} {label:<14} max {np.array2string(e.max(0), precision=2)}  "
                  f"median {np.array2string(np.median(e, 0), precision=2)}")


def deliver(act, step_fn, world=None, steps: int = 1500) -> dict:
    t = example.crane
    x, X = np.array([example.START_M, 0.0, 0.0, 0.0]), []
    if world is not None:
        world.reset(x)
    for _ in range(steps):
        X.append(x)
        u = act(x)
        if world is None:
            x = step_fn(x, u)
        else:
            world.step(u, t.control_dt_s)
            x = world.observe()
    return t.metrics(np.arange(len(X)) * t.control_dt_s, np.array(X))


def learning(world, seeds: int) -> None:
    t = example.crane
    print(f"\nCAFVI convex-sum, gamma 0.99, hil learn's moving-average stop (window 150, tol 1%), {seeds} seeds; "
          "delivery from 1 m, 30 s:")
    regions = ((example.LEARN_HALF_WIDTHS, "the example's"), ((2.0, 2.0, 10 * DEG, 40 * DEG), "swing 10 deg, 40 deg/s"))
    for half, label in regions:
        for states in ((2000, 3000, 5000) if label == "the example's" else (5000,)):
            h = np.asarray(half)

            def sampler(rng, n):
                return rng.uniform(-h, h, size=(int(n), 4))

            stable = on_model = on_world = 0
            times = []
            for seed in range(seeds):
                r = learn(t.model_step, t.reward, t.features, sampler, "convex_sum", t.cmd_lo, t.cmd_hi, 0.99,
                          states_per_iteration=states, max_iterations=2000, tol=1e-2, window=150, rng=seed)
                if not r.stable:
                    continue
                stable += 1
                act = make_policy(t.model_step, t.features, r.theta, "convex_sum", t.cmd_lo, t.cmd_hi)
                m = deliver(act, t.model_step)
                w = deliver(act, None, world)
                on_model += m["completed"]
                on_world += w["completed"]
                if w["completed"]:
                    times.append(w["time_to_goal_s"])
            shown = (f"time to goal on the world {min(times):.1f}-{max(times):.1f} s, median {np.median(times):.1f} s"
                     if times else "")
            print(f"  region {label:<22} |x|<={half[0]:g} m |xdot|<={half[1]:g} m/s |phi|<={half[2] / DEG:g} deg "
                  f"|phidot|<={half[3] / DEG:g} deg/s, {states} states/iteration: stable {stable}/{seeds}, "
                  f"delivered on the model {on_model}, on the world {on_world}; {shown}")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--seeds", type=int, default=10)
    parser.add_argument("--states", type=int, default=200, help="sampled states for the model gap")
    args = parser.parse_args()
    with make_world(TASK) as world:
        model_gap(world, args.states, seed=1)
        learning(world, args.seeds)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
