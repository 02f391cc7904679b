"""Benchmark the plant worlds: physics steps per second and real-time factor.

For every registered task's world (the built-ins: "cargo", "ground", "rendezvous", "quadruped") at 240 Hz and 1 kHz
physics, in two ways:

* ``per-step``: ``step(u, 1/physics_hz)`` then ``observe()`` after *every* physics
  step — the worst case, and the figure the targets refer to ("including
  observation");
* ``per-period``: ``step(u, P)`` then ``observe()`` once per control period P, as
  the plant process runs (P = 20 ms at 1 kHz; 5 substeps = 20.8 ms at 240 Hz, since
  20 ms is not a whole number of 240 Hz steps).

The baseline, measured in the same run, is a bare PyBullet loop over the same
quadrotor-load multibody (apply the force, step, read the state) without any of
the world's validation or bookkeeping; ``vs bare`` is a world's steps/s divided by
it. Real-time factor = simulated seconds per wall second. The machine may be shared:
absolute numbers move with its load (printed), the ratios much less.

Targets (issue 3): cargo world >= 50,000 steps/s including observation; quadruped
world >= 10,000.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import sys
import time
from pathlib import Path

import numpy as np

HELP = "physics steps/s and real-time factor of each plant world at 240 Hz and 1 kHz"

log = logging.getLogger(__name__)

RATES_HZ = (240.0, 1000.0)
TARGETS = {"cargo": 50_000.0, "quadruped": 10_000.0}  # steps/s, per-step observation, 1 kHz


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--seconds", type=float, default=1.0, help="wall time per measurement, s (default: %(default)s)")
    parser.add_argument("--repeat", type=int, default=3, help="measurements per case; the best is reported (default: %(default)s)")
    parser.add_argument("--worlds", nargs="+", metavar="TASK", help="the tasks whose worlds to measure (default: every "
                        "registered task, `hil tasks`)")
    parser.add_argument("--json", type=Path, help="also write the results to this JSON file")


def _timed(body, seconds: float) -> tuple[int, float]:
    """Run ``body()`` (returns physics steps done) until ``seconds`` pass: (steps, wall s)."""
    steps, t0 = 0, time.perf_counter()
    deadline = t0 + seconds
    while True:
        steps += body()
        now = time.perf_counter()
        if now >= deadline:
            return steps, now - t0


def bare_pybullet(physics_hz: float, seconds: float) -> float:
    """Steps/s of a bare PyBullet loop over the quadrotor-load multibody (force, step, reads)."""
    from plant._bullet import pybullet as p

    from plant import _bullet
    from plant.quadrotor import QuadrotorLoad, QuadrotorParams

    cid = _bullet.connect(False, physics_hz)
    try:
        quad = QuadrotorLoad(cid, QuadrotorParams())
        body, force = quad.body, quad.force
        apply, step, frame = p.applyExternalForce, p.stepSimulation, p.LINK_FRAME
        get_base, get_vel, get_joints = p.getBasePositionAndOrientation, p.getBaseVelocity, p.getJointStates
        origin, joints = (0.0, 0.0, 0.0), (0, 1)

        def hundred() -> int:
            for _ in range(100):
                apply(body, -1, force, origin, frame, physicsClientId=cid)
                step(physicsClientId=cid)
                get_base(body, physicsClientId=cid)
                get_vel(body, physicsClientId=cid)
                get_joints(body, joints, physicsClientId=cid)
            return 100

        steps, wall = _timed(hundred, seconds)
        return steps / wall
    finally:
        _bullet.disconnect(cid)


def measure_world(task: str, physics_hz: float, seconds: float, repeat: int) -> dict:
    """Best-of-``repeat`` steps/s and real-time factor of one world, both ways."""
    import plant

    world = plant.make_world(task, physics_hz=physics_hz)
    try:
        lo, hi = np.asarray(world.cmd_lo, float), np.asarray(world.cmd_hi, float)
        finite = np.isfinite(lo) & np.isfinite(hi)
        rng = np.random.default_rng(0)
        commands = np.where(finite, rng.uniform(np.where(finite, lo, 0), np.where(finite, hi, 0), (64, lo.size)), 0.0)
        commands *= 0.3  # moderate inputs keep every world in a sensible region for the whole run
        h = 1.0 / physics_hz
        n_period = max(1, int(round(0.02 * physics_hz)))
        period = n_period / physics_hz
        out: dict = {"substeps_per_period": n_period, "period_s": period}
        for mode, dt, n in (("per-step", h, 1), ("per-period", period, n_period)):
            best = 0.0
            for _ in range(repeat):
                world.reset(seed=0)
                k = [0]

                def chunk() -> int:
                    for _ in range(max(1, 200 // n)):
                        world.step(commands[k[0] % 64], dt)
                        world.observe()
                        k[0] += 1
                    return max(1, 200 // n) * n

                chunk()  # warm up
                steps, wall = _timed(chunk, seconds)
                best = max(best, steps / wall)
            out[mode] = {"steps_per_s": best, "real_time_factor": best / physics_hz}
        return out
    finally:
        world.close()


def main(args: argparse.Namespace) -> int:
    from plant.registry import get_task, task_names
    from plant.tasks import TaskError

    worlds = args.worlds or list(task_names())
    try:
        if not args.seconds > 0:
            raise ValueError(f"--seconds={args.seconds!r}: expected a duration > 0")
        if args.repeat < 1:
            raise ValueError(f"--repeat={args.repeat!r}: expected >= 1")
        for task in worlds:
            try:
                get_task(task)
            except TaskError as exc:
                raise ValueError(f"--worlds: {exc}") from None
    except ValueError as exc:  # refused before anything is measured: exit 2, one line
        print(f"error: {exc}", file=sys.stderr)
        return 2
    load = os.getloadavg()
    results: dict = {"load_average": load, "cpus": os.cpu_count(), "baseline": {}, "worlds": {}}
    print(f"hil bench plants: best of {args.repeat} x {args.seconds:g} s; load average {load[0]:.2f} on {os.cpu_count()} CPUs")
    for hz in RATES_HZ:
        results["baseline"][f"{hz:g}"] = bare_pybullet(hz, args.seconds)
    print("baseline (bare PyBullet loop, quadrotor-load body): "
          + ", ".join(f"{hz} Hz {v:,.0f} steps/s" for hz, v in results["baseline"].items()))
    print(f"{'world':<11} {'physics':>8} {'per-step obs':>14} {'RTF':>6} {'vs bare':>8} {'per-period obs':>16} {'RTF':>6}")
    for task in worlds:
        results["worlds"][task] = {}
        for hz in RATES_HZ:
            try:
                r = measure_world(task, hz, args.seconds, args.repeat)
            except (ImportError, TaskError) as exc:  # a world that cannot be built here
                results["worlds"][task] = {"missing": str(exc)}
                print(f"{task:<11} missing: {exc}")
                break
            base = results["baseline"][f"{hz:g}"]
            r["per-step"]["vs_bare"] = r["per-step"]["steps_per_s"] / base
            results["worlds"][task][f"{hz:g}"] = r
            s, q = r["per-step"], r["per-period"]
            print(
                f"{task:<11} {hz:>6g} Hz {s['steps_per_s']:>14,.0f} {s['real_time_factor']:>6.1f} "
                f"{s['vs_bare']:>8.2f} {q['steps_per_s']:>16,.0f} {q['real_time_factor']:>6.1f}"
            )
    for task, target in TARGETS.items():
        r = results["worlds"].get(task, {}).get("1000")
        if r:
            got = r["per-step"]["steps_per_s"]
            verdict = "meets" if got >= target else "MISSES"
            print(f"target {task}: >= {target:,.0f} steps/s at 1 kHz with per-step observation: {got:,.0f} ({verdict})")
    print("re-run: hil bench plants [--seconds S --repeat N --worlds ... --json FILE]")
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(results, indent=2) + "\n")
    return 0
