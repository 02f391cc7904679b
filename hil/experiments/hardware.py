"""CAFVI Table IV through the harness: the learned policies flown as on the paper's rig.

The paper flew its policies on an AscTec Hummingbird carrying a 62 cm, 45 g suspended load,
tracked by Vicon at 100 Hz, and reports per policy the maximum load swing and "the energy
needed to produce load oscillations" (Table IV). Here every policy flies the PyBullet
cargo plant (the rig's tether and load) as deployed: the state from a motion-capture
sensor model over Zenoh, the commands over CAN to a vehicle whose attitude loop realises
them with a lag (``--sensor preset=mocap``, ``--actuator preset=hummingbird``; see
docs/realism.md), in realtime by default. The same start states are flown again with no
sensor or actuator model (the ``simulation`` rows), so the table shows what the hardware
models add, as the paper's hardware swing (12-16°) exceeded its simulated one (9.5-13°).

Energy: the time average of the load's swing energy relative to the body over the
delivery (``hil.energy``: m g L (1 − cos θ cos φ) + ½ m L² (θ̇² cos² φ + φ̇²), up to the
time the goal is reached, or the whole flight if it is not); the paper names the quantity
without defining it, so this is our reading, stated beside the table.

Outputs in ``--out``: ``hardware.csv`` (one row per flight), ``hardware.md`` (the table
beside Table IV) and the run folders under ``runs/``.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import time
from pathlib import Path

import numpy as np

HELP = "CAFVI Table IV: the policies flown with motion-capture and vehicle models (realtime, Zenoh + CAN)"


DEFAULT_POLICIES = ("manhattan", "axial-sum", "convex-sum")
"""The axial policies: the grid policies (:data:`~hil.experiments.cargo.settings.GRID_POLICIES`)
fly only with θ learned beforehand (``--params-from``)."""
SETUPS = {
    "hardware": {"sensor": "preset=mocap", "actuator": "preset=hummingbird"},
    "simulation": {"sensor": "", "actuator": ""},
}
FIELDS = ("policy", "setup", "trial", "seed", "completed", "time_to_goal_s", "max_swing_deg", "energy_mean_j",
          "energy_max_j", "final_distance_m", "deadline_misses", "failsafe_ticks", "lost_messages", "rejected_messages",
          "latency_p50_us", "run_dir")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The options of ``hil experiment hardware``."""
    from hil.experiments.cargo.settings import POLICIES

    parser.add_argument("--out", type=Path, required=True, help="output folder")
    parser.add_argument("--policies", default=",".join(DEFAULT_POLICIES),
                        help=f"comma-separated, from {', '.join(POLICIES)} (default: %(default)s)")
    parser.add_argument("--trials", type=int, default=5, help="start states per policy (default: %(default)s)")
    parser.add_argument("--mode", choices=("realtime", "lockstep"), default="realtime", help="timing (default: %(default)s)")
    parser.add_argument("--link", choices=("zenoh", "can", "both"), default="both",
                        help="both: tracking over Zenoh, commands over CAN, as on the rig (default)")
    parser.add_argument("--duration", type=float, default=20.0, help="longest flight, s (default: %(default)s)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the start states (default: %(default)s)")
    parser.add_argument("--params-from", type=Path, help="folder of `hil learn` outputs named POLICY.json (default: learn or cache)")
    parser.add_argument("--sensor", default=SETUPS["hardware"]["sensor"], help="the hardware rows' sensor (default: %(default)s)")
    parser.add_argument("--actuator", default=SETUPS["hardware"]["actuator"], help="the hardware rows' actuator (default: %(default)s)")
    parser.add_argument("--no-simulation", action="store_true", help="fly only the hardware rows")
    parser.add_argument("--controller-at", metavar="tcp/ADDR:PORT",
                        help="fly every controller on this node, on the robot's computer (docs/deploy.md)")
    parser.add_argument("--key", metavar="FILE", help="the pairing key of --controller-at's node")
    parser.add_argument("--quick", action="store_true", help="CI version: convex-sum, 1 trial, lockstep, 12 s")


def _params(policy: str, params_from: Path | None) -> dict:
    """θ of ``policy``: ``params_from/POLICY.json`` when given (it must be there), else
    ``hil learn``'s cache (learning it once); a grid policy is never learned here."""
    from hil.experiments.cargo.settings import GRID_POLICIES
    from hil.learn import LearnSettings, cached_params, load_params, stderr_line

    if params_from is not None:  # what the user points at must be there: never learn behind their back
        path = params_from / f"{policy}.json"
        if not path.is_file():
            raise ValueError(f"--params-from {str(params_from)!r}: no {path.name} (write it with "
                             f"`hil learn --task cargo --policy {policy} --out {path}`)")
        return load_params(path, "cargo", policy)
    if policy in GRID_POLICIES:
        raise ValueError(f"--policies {policy}: learning its θ takes hours here; learn it once with `hil learn` "
                         "and pass --params-from DIR")
    return cached_params("cargo", policy, LearnSettings(), progress=True, announce=stderr_line)  # tens of seconds: say so


def fly(policy: str, setup: dict, trial: int, start, params: dict, args, run_dir: Path) -> dict:
    """One flight (:func:`hil.experiments.trials.fly_two_process`, with the setup's sensor and
    actuator); its row of hardware.csv, from the run's ``metrics.json`` and logs."""
    from hil import logs
    from hil.energy import load_energy
    from hil.experiments.trials import Trial, fly_two_process

    flight = Trial(task="cargo", stage=args.mode, policy=policy, theta=tuple(params["theta"]), trial=trial,
                   x0=tuple(float(v) for v in start), seed=args.seed + trial, horizon_s=args.duration, params=params,
                   realtime_sched=args.mode == "realtime")
    fly_two_process(flight, run_dir, link=args.link, controller_at=args.controller_at, key_file=args.key, **setup)
    row = {"policy": policy, "trial": trial, "seed": flight.seed, "run_dir": str(run_dir)}
    try:
        m = json.loads((run_dir / "metrics.json").read_text())
    except (OSError, ValueError):  # the run left no report: fly_two_process logged why
        return {**row, "completed": False}
    run = logs.load(run_dir)
    t_end = m.get("time_to_goal_s") if m.get("completed") else None
    e = load_energy(run.plant, t_end_s=t_end)
    return {**row, "completed": bool(m.get("completed")), "time_to_goal_s": m.get("time_to_goal_s"),
            "max_swing_deg": e["max_swing_deg"], "energy_mean_j": e["energy_mean_j"], "energy_max_j": e["energy_max_j"],
            "final_distance_m": m.get("final_distance_m"), "deadline_misses": m.get("deadline_misses"),
            "failsafe_ticks": m.get("failsafe_ticks"), "lost_messages": m.get("lost_messages"),
            "rejected_messages": m.get("rejected_messages"), "latency_p50_us": (m.get("latency_us") or {}).get("p50")}


def flight_line(row: dict) -> str:
    """The terminal line of one flight: figures to 3 significant digits with SI prefixes
    (:mod:`hil.fmt`), so a small energy reads ``3.10 mJ``, never ``0.0000 J``."""
    from hil.fmt import si, sig

    swing = row.get("max_swing_deg")
    return (f"{row['policy']:10s} {row['setup']:10s} trial {row['trial']}: completed {row.get('completed')}, "
            f"max swing {sig(swing)}{'°' if swing is not None else ''}, energy {si(row.get('energy_mean_j'), 'J')}")


def _mean_sd(values) -> str:
    """``mean ± sd`` of the values that are there (None and NaN left out); ``n/a`` if none."""
    v = np.asarray([x for x in values if x is not None and not (isinstance(x, float) and math.isnan(x))], dtype=float)
    if v.size == 0:
        return "n/a"
    return f"{v.mean():.4g} ± {v.std(ddof=1):.2g}" if v.size > 1 else f"{v[0]:.4g}"


def table(rows: list[dict], command: str, setups: dict) -> str:
    """``hardware.md``: one row per policy and setup, mean ± sd over its flights, the paper's
    Table IV beside the hardware rows."""
    from hil.energy import TABLE_IV

    lines = [
        "# CAFVI Table IV through the harness",
        "",
        f"Generated by `{command}`; one row per policy and setup, mean ± sd over its flights.",
        "",
        "Hardware rows: " + ", ".join(f"`--{k} {v}`" for k, v in setups["hardware"].items() if v)
        + "; simulation rows: the same start states with no sensor or actuator model. Energy is our reading of the "
        "paper's \"energy needed to produce load oscillations\": the time average of the load's swing energy relative "
        "to the body, up to the goal (hil.energy).",
        "",
        "| policy | setup | flights | completed | max swing (°) | energy (J) | paper max swing (°) | paper energy (J) |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for policy in dict.fromkeys(r["policy"] for r in rows):
        for setup in setups:
            rs = [r for r in rows if r["policy"] == policy and r["setup"] == setup]
            if not rs:
                continue
            paper = TABLE_IV.get(policy, {})
            done = sum(bool(r.get("completed")) for r in rs)
            lines.append(f"| {policy} | {setup} | {len(rs)} | {done} / {len(rs)} | {_mean_sd(r.get('max_swing_deg') for r in rs)} "
                         f"| {_mean_sd(r.get('energy_mean_j') for r in rs)} | "
                         f"{paper.get('max_swing_deg', '') if setup == 'hardware' else ''} | "
                         f"{paper.get('energy_j', '') if setup == 'hardware' else ''} |")
    return "\n".join(lines) + "\n"


def main(args) -> int:
    """``hil experiment hardware``: 2 for bad options (before anything flies), else 0."""
    from hil.experiments.cargo.settings import POLICIES
    from hil.experiments.options import parse_list
    from plant.registry import get_task

    if args.quick:
        args.policies, args.trials, args.mode, args.duration = "convex-sum", 1, "lockstep", 12.0
    try:
        policies = parse_list("--policies", args.policies, POLICIES)
        if args.trials < 1:
            raise ValueError(f"--trials {args.trials}: expected at least 1")
        if args.duration <= 0:
            raise ValueError(f"--duration {args.duration}: expected seconds > 0")
        from hil.config import RunConfig
        from hil.lifecycle.plan import preflight

        preflight(RunConfig(task="cargo", sensor=args.sensor, actuator=args.actuator, mode=args.mode, link=args.link,
                            controller_at=args.controller_at, key_file=args.key))
        params = {p: _params(p, args.params_from) for p in policies}
    except ValueError as exc:
        print(f"hil experiment hardware: {exc}")
        return 2
    setups = {"hardware": {"sensor": args.sensor, "actuator": args.actuator}}
    if not args.no_simulation:
        setups["simulation"] = SETUPS["simulation"]
    starts = get_task("cargo").sample_start(np.random.default_rng(args.seed), args.trials)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    rows = []
    t0 = time.monotonic()
    for policy in policies:
        for setup, options in setups.items():
            for trial, start in enumerate(starts):
                run_dir = out / "runs" / f"{policy}-{setup}-{trial:02d}"
                row = {**fly(policy, options, trial, start, params[policy], args, run_dir), "setup": setup}
                rows.append(row)
                print(flight_line(row), flush=True)
    with open(out / "hardware.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=FIELDS, extrasaction="ignore")
        w.writeheader()
        w.writerows(rows)
    command = "hil experiment hardware " + " ".join(
        f"--{k.replace('_', '-')} {v}" for k, v in (("policies", ",".join(policies)), ("trials", args.trials),
                                                   ("mode", args.mode), ("link", args.link), ("seed", args.seed)))
    (out / "hardware.md").write_text(table(rows, command, setups))
    (out / "summary.json").write_text(json.dumps({"wall_s": time.monotonic() - t0, "flights": len(rows)}, indent=2) + "\n")
    print((out / "hardware.md").read_text())
    return 0
