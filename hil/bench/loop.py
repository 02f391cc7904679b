"""``hil bench loop``: what the two-process loop sustains on this machine.

1. For each link, realtime runs at increasing control rates (the built-in zero-input
   controller, so the loop and the link are measured, not a policy), each for
   ``--seconds`` of wall time; the highest rate the loop keeps up with is reported,
   with state-to-command-applied latency percentiles at each rate. Keeping up means
   all three of: deadline-miss rate <= ``--max-miss`` (default 0.1%), lost messages
   <= the same fraction of the ticks, and latency p99 <= ``--max-latency-periods``
   control periods (default 2). Deadline misses alone are not enough: a saturated
   CAN bus queues frames, so the controller meets every deadline while its commands
   arrive ever later (CAN at 1 kHz can show no misses while its latency grows
   without bound). Physics runs at >= 5 kHz so that the substep
   at which a command takes effect adds at most 0.2 ms.
2. The lockstep loop against the in-process loop of the same flight, side by side, for
   each of ``--flights``: the cargo task from one start state with one fixed controller,
   ``convex-sum`` (the learned Convex Sum policy, θ from the cache as ``hil run`` takes it)
   and ``pd-hover`` (``examples/pd_hover.py:PDHover`` when the repository's ``examples``
   folder is there, else the zero-input controller; the output says which), flown
   (a) in this process through ``gymnasium.make("hil/CargoDelivery-v0")`` and the
   controller's ``act``, and (b) by ``hil run --mode lockstep --link L`` for each L of
   ``--lockstep-links`` (shm and zenoh). Reported:
   simulated seconds per wall second of (a) and of (b)'s plant tick loop (from tick 1,
   once both processes are up, to the last tick), and their ratio (b) / (a), over
   ``--repeat`` alternating pairs (median of each); also (b) end to end (process start
   to report), and where (b)'s tick goes (:func:`lockstep_stages`: the two link hops, the
   controller's compute and the rest of each side).

Re-run: ``hil bench loop [--links zenoh,can,both,shm] [--rates 100,200,500,1000] [--seconds 20]
[--flights convex-sum,pd-hover] [--lockstep-links shm,zenoh]``; the lockstep comparison alone:
``hil bench loop --links ''``.
The machine is shared; absolute figures vary from run to run, ratios much less.
"""

from __future__ import annotations

import json
import shutil
import sys
import tempfile
import time
from pathlib import Path

from hil.signals import AS_PLANNED, describe

HELP = "highest control rate each link sustains in realtime; lockstep real-time factor"


def add_arguments(parser) -> None:
    parser.add_argument("--links", default="zenoh,can,both,shm")
    parser.add_argument("--rates", default="100,250,500,1000", help="control rates to try, Hz, ascending")
    parser.add_argument("--seconds", type=float, default=20.0, help="wall seconds per realtime run")
    parser.add_argument("--max-miss", type=float, default=0.001,
                        help="highest acceptable deadline-miss rate, and lost-message rate")
    parser.add_argument("--max-latency-periods", type=float, default=2.0,
                        help="highest acceptable state-to-command-applied latency p99, in control periods")
    parser.add_argument("--lockstep-duration", type=float, default=15.0, help="simulated seconds of the lockstep run")
    parser.add_argument("--repeat", type=int, default=3, help="in-process / lockstep pairs to alternate (median of each)")
    parser.add_argument("--flights", default="convex-sum,pd-hover",
                        help="lockstep flights to compare with the in-process loop: convex-sum, pd-hover")
    parser.add_argument("--lockstep-links", default="shm,zenoh", help="links the lockstep flights go over")
    parser.add_argument("--out", help="write the results as JSON here")
    parser.add_argument("--keep", help="keep the run folders under this directory")


def _physics_hz(rate: float) -> float:
    """At least 5 kHz physics: a command takes effect at the next physics substep, so the
    physics step bounds the latency's resolution (0.2 ms here)."""
    n = max(1, -(-5000 // int(rate)))
    return rate * n


def _not_kept_up(stopped_by: str, row: dict, rate_hz: float, max_miss: float, max_periods: float) -> str:
    """Why a realtime run did not keep up ('' if it did)."""
    if stopped_by not in AS_PLANNED:
        return f"the run ended: {describe(stopped_by)}"
    ticks = row.get("ticks") or 0
    miss = row.get("deadline_miss_rate")
    if miss is None or not ticks:
        return "no deadline statistics (no ticks logged)"
    if miss > max_miss:
        return f"deadline-miss rate {100 * miss:.3f}% > {100 * max_miss:g}%"
    lost = row.get("lost_messages") or 0
    if lost > max_miss * ticks:
        return f"{lost} lost messages in {ticks} ticks > {100 * max_miss:g}%"
    p99 = (row.get("latency_us") or {}).get("p99")
    if p99 is None:
        return "no latency statistics"
    limit_us = max_periods * 1e6 / rate_hz
    if p99 > limit_us:
        return f"latency p99 {p99:.0f} µs > {max_periods:g} periods ({limit_us:.0f} µs)"
    return ""


def main(args) -> int:
    links = [s for s in args.links.split(",") if s]
    flights = [s for s in args.flights.split(",") if s]
    lockstep_links = [s for s in args.lockstep_links.split(",") if s]
    from hil.config import LINKS

    for option, given, allowed in (("--links", links, LINKS), ("--flights", flights, FLIGHTS),
                                   ("--lockstep-links", lockstep_links, LINKS)):
        bad = [g for g in given if g not in allowed]
        if bad:
            print(f"hil bench loop: {option} {','.join(bad)}: expected some of {', '.join(allowed)}", file=sys.stderr)
            return 2
    if flights and not lockstep_links:
        print("hil bench loop: --lockstep-links '': the lockstep flights need a link (or --flights '')", file=sys.stderr)
        return 2
    try:
        rates = sorted(float(r) for r in args.rates.split(","))
    except ValueError:
        rates = []
    if not rates or any(not 0 < r <= 5000 for r in rates):
        print(f"hil bench loop: --rates {args.rates!r}: expected control rates in Hz, each in (0, 5000], e.g. 100,500",
              file=sys.stderr)
        return 2
    for option, value in (("--seconds", args.seconds), ("--lockstep-duration", args.lockstep_duration),
                          ("--repeat", args.repeat), ("--max-latency-periods", args.max_latency_periods)):
        if not value > 0:
            print(f"hil bench loop: {option} {value!r}: expected a number > 0", file=sys.stderr)
            return 2
    if not 0 <= args.max_miss <= 1:
        print(f"hil bench loop: --max-miss {args.max_miss!r}: expected a rate in [0, 1]", file=sys.stderr)
        return 2
    root = Path(args.keep) if args.keep else Path(tempfile.mkdtemp(prefix="hil-bench-loop-"))
    try:
        return _run(args, links, rates, root, flights, lockstep_links)
    finally:  # the scratch folder goes on every way out (errors and Ctrl-C included) unless --keep asked for it
        if not args.keep:
            shutil.rmtree(root, ignore_errors=True)


def _run(args, links: list[str], rates: list[float], root: Path, flights: list[str], lockstep_links: list[str]) -> int:
    from hil.config import RunConfig
    from hil.lifecycle.pair import launch

    start = (1.0, -0.5, 0.5, 0, 0, 0, 0, 0, 0, 0)
    results = {"realtime": {}, "lockstep": None}
    if links:
        print(f"{'link':6} {'rate Hz':>8} {'ticks':>7} {'misses':>7} {'miss %':>7} {'lat p50 us':>10} {'lat p99 us':>10} "
              f"{'lat max us':>10} {'lost':>5}")
    for link in links:
        best = None
        rows = []
        for rate in rates:
            cfg = RunConfig(task="cargo", policy="zero", mode="realtime", rate_hz=rate,
                            physics_hz=_physics_hz(rate), duration_s=args.seconds, link=link, start_state=start)
            r = launch(cfg, root / f"{link}-{int(rate)}")
            m = r.metrics or {}
            lat = m.get("latency_us") or {}
            row = {"rate_hz": rate, "ticks": m.get("ticks"), "deadline_misses": m.get("deadline_misses"),
                   "deadline_miss_rate": m.get("deadline_miss_rate"), "latency_us": lat,
                   "lost_messages": m.get("lost_messages"), "stopped_by": r.stopped_by}
            rows.append(row)
            miss = row["deadline_miss_rate"]
            print(f"{link:6} {rate:8.0f} {row['ticks'] or 0:7d} {row['deadline_misses'] or 0:7d} {100 * (miss or 0):7.3f} "
                  f"{lat.get('p50') or float('nan'):10.0f} {lat.get('p99') or float('nan'):10.0f} {lat.get('max') or float('nan'):10.0f} {row['lost_messages'] or 0:5d}")
            why = _not_kept_up(r.stopped_by, row, rate, args.max_miss, args.max_latency_periods)
            row["not_kept_up"] = why
            if why:
                print(f"{link:6} {rate:8.0f} not kept up: {why}")
                break
            best = rate
        results["realtime"][link] = {"highest_sustained_hz": best, "runs": rows}
        print(f"{link}: highest sustained rate {best if best else 'none of the tried'} Hz (deadline misses and lost "
              f"messages <= {100 * args.max_miss:g}%, latency p99 <= {args.max_latency_periods:g} periods)")

    results["lockstep"] = {flight: lockstep_vs_inprocess(root / flight, start, args.lockstep_duration, args.repeat,
                                                         flight, lockstep_links) for flight in flights}
    if args.keep:
        print(f"run folders: {root}")
    if args.out:
        Path(args.out).write_text(json.dumps(results, indent=2, default=float) + "\n")
    return 0


LOCKSTEP_RATE_HZ = 50.0  # the cargo task's control rate (CAFVI's Δt = 0.02 s)


FLIGHTS = ("convex-sum", "pd-hover")


def loop_controller() -> tuple[str | None, str]:
    """The PD hover flight's controller: (``controller`` spec or None for the zero policy, its name)."""
    pd_hover = Path(__file__).resolve().parents[2] / "examples" / "pd_hover.py"
    if pd_hover.is_file():
        return f"{pd_hover}:PDHover", "examples/pd_hover.py:PDHover"
    return None, "the zero-input controller (examples/pd_hover.py not found)"


def flight_config(flight: str, start, duration_s: float):
    """The flight's RunConfig (lockstep, no link yet), its learned parameters (None for none) and its name."""
    from hil.config import RunConfig
    from hil.learn import params_for

    base = dict(task="cargo", mode="lockstep", rate_hz=LOCKSTEP_RATE_HZ, duration_s=duration_s, start_state=start,
                realtime_sched=False)
    if flight == "convex-sum":
        cfg = RunConfig(policy="convex-sum", **base)
        return cfg, params_for(cfg), "the learned Convex Sum policy"
    spec, name = loop_controller()
    return RunConfig(policy="zero", controller=spec, **base), None, name


def inprocess_loop(start, duration_s: float, cfg, params: dict | None = None) -> dict:
    """The flight in this process: the Gymnasium env and the controller's ``act`` (built as the
    controller process builds it from ``cfg`` and ``params``); sim s per wall s from step 1 to the
    last, as the lockstep plant loop is timed."""
    import gymnasium
    import numpy as np

    import plant  # noqa: F401  (registers the environments)
    from hil.lifecycle.process_main import build_controller

    env = gymnasium.make("hil/CargoDelivery-v0")
    try:
        world, task = env.unwrapped.world, env.unwrapped.task
        info = {**task.interface(world.physics_hz), "rate_hz": task.rate_hz}
        if params is not None:
            info["params"] = params
        ctrl = build_controller(cfg, info, params)
        ctrl.reset(info)
        obs, _ = env.reset(options={"state": np.asarray(start, dtype=float)})
        n = max(2, int(round(duration_s / task.control_dt_s)))
        obs, *_ = env.step(ctrl.act(obs, 0.0))
        t0 = time.perf_counter_ns()
        for k in range(1, n):
            obs, *_ = env.step(ctrl.act(obs, k * task.control_dt_s))
        wall = (time.perf_counter_ns() - t0) / 1e9
        return {"ticks": n, "loop_wall_s": wall, "loop_real_time_factor": (n - 1) * task.control_dt_s / wall}
    finally:
        env.close()


def lockstep_loop(root: Path, cfg, params: dict | None = None) -> dict:
    """The same flight through ``hil run --mode lockstep --link cfg.link``: its plant tick loop from tick 1."""
    import pandas as pd

    from hil.lifecycle.pair import launch

    duration_s = cfg.duration_s
    t0 = time.monotonic()
    r = launch(cfg, root, params=params)
    wall = time.monotonic() - t0
    plant = pd.read_parquet(r.run_dir / "plant.parquet", columns=["t_tick_ns", "t_sim_s"])
    # from tick 1: tick 0's time stamp is taken before the handshake, which waits for the
    # controller process to start, which is start-up, not the loop
    loop_wall = (plant["t_tick_ns"].iloc[-1] - plant["t_tick_ns"].iloc[1]) / 1e9
    loop_rtf = (plant["t_sim_s"].iloc[-1] - plant["t_sim_s"].iloc[1]) / loop_wall
    return {"ticks": len(plant), "stopped_by": r.stopped_by, "wall_s": wall, "real_time_factor": duration_s / wall,
            "loop_wall_s": loop_wall, "loop_real_time_factor": loop_rtf, "stages_us": lockstep_stages(r.run_dir)}


STAGES = ("uplink", "controller_before_compute", "compute", "controller_after_compute", "downlink", "plant")


def lockstep_stages(run_dir: Path) -> dict:
    """Where a lockstep tick's wall time goes, median µs per stage over the ticks (from the
    logs' monotonic stamps; both processes read the same clock): ``uplink`` state sent ->
    received by the controller, ``controller_before_compute`` / ``compute`` /
    ``controller_after_compute`` up to the command's send, ``downlink`` command sent ->
    received by the plant, ``plant`` received -> the next state sent (integrating the
    period, observing, logging). They add up to ``tick``."""
    import numpy as np

    from hil import logs

    r = logs.load(run_dir)
    c = r.controller.drop_duplicates("state_seq").set_index("state_seq")
    rx = r.plant_rx.groupby("state_seq").first()
    p = r.plant.set_index("state_seq")
    k = np.array([s for s in p.index[1:-1] if s in c.index and s in rx.index and s + 1 in p.index])
    if k.size == 0:
        return {}
    sent = p.loc[k, "t_state_sent_ns"].to_numpy()
    marks = [sent, c.loc[k, "t_state_rx_ns"].to_numpy(), c.loc[k, "t_compute_start_ns"].to_numpy(),
             c.loc[k, "t_compute_end_ns"].to_numpy(), c.loc[k, "t_cmd_sent_ns"].to_numpy(),
             rx.loc[k, "t_rx_ns"].to_numpy(), p.loc[k + 1, "t_state_sent_ns"].to_numpy()]
    out = {name: float(np.median(b - a)) / 1e3 for name, a, b in zip(STAGES, marks[:-1], marks[1:])}
    out["tick"] = float(np.median(marks[-1] - sent)) / 1e3
    return out


def lockstep_vs_inprocess(root: Path, start, duration_s: float, repeat: int, flight: str = "pd-hover",
                          links: tuple[str, ...] | list[str] = ("zenoh",)) -> dict:
    """``repeat`` alternating rounds of the in-process loop and the lockstep loop over each of
    ``links``; medians and their ratios, per link."""
    import os
    import statistics

    base, params, name = flight_config(flight, start, duration_s)
    load = os.getloadavg()
    print(f"lockstep vs in-process: cargo, {duration_s:g} s simulated at 50 Hz, 1 kHz physics, controller {name}; "
          f"load average {load[0]:.2f} on {os.cpu_count()} CPUs")
    print(f"{'pair':>4} {'link':>6} {'in-process x':>13} {'lockstep loop x':>16} {'ratio':>6} {'lockstep end to end x':>22}")
    rounds = []
    for i in range(max(1, repeat)):
        a = inprocess_loop(start, duration_s, base, params)
        row = {"inprocess": a, "links": {}}
        for link in links:
            b = lockstep_loop(root / f"lockstep-{link}-{i}", base.replace(link=link), params)
            ratio = b["loop_real_time_factor"] / a["loop_real_time_factor"]
            row["links"][link] = {"lockstep": b, "ratio": ratio}
            print(f"{i:4d} {link:>6} {a['loop_real_time_factor']:13.1f} {b['loop_real_time_factor']:16.1f} {ratio:6.2f} "
                  f"{b['real_time_factor']:22.1f}")
        rounds.append(row)
    med_in = statistics.median(r["inprocess"]["loop_real_time_factor"] for r in rounds)
    best_in = max(r["inprocess"]["loop_real_time_factor"] for r in rounds)
    out = {"flight": flight, "controller": name, "sim_s": duration_s, "load_average": load, "rounds": rounds,
           "inprocess_loop_real_time_factor": med_in, "best_inprocess_loop_real_time_factor": best_in, "links": {}}
    inproc_tick_us = 1e6 / LOCKSTEP_RATE_HZ / med_in  # µs of wall time per simulated period
    for link in links:
        runs = [r["links"][link] for r in rounds]
        med = statistics.median(p["lockstep"]["loop_real_time_factor"] for p in runs)
        best = max(p["lockstep"]["loop_real_time_factor"] for p in runs)
        ratio = statistics.median(p["ratio"] for p in runs)
        e2e = statistics.median(p["lockstep"]["real_time_factor"] for p in runs)
        print(f"{link}: median in-process loop {med_in:.1f}x real time, lockstep plant loop {med:.1f}x (from tick 1), "
              f"ratio {ratio:.2f} (median of the pairs; target >= 0.7); lockstep end to end {e2e:.1f}x")
        # on a shared machine each loop is slowed by whatever else runs at that moment: the best
        # of each is what the code does when it gets the CPU
        print(f"{link}: best in-process loop {best_in:.1f}x, lockstep plant loop {best:.1f}x, "
              f"ratio {best / best_in:.2f}; load average now {os.getloadavg()[0]:.2f}")
        stages = {s: statistics.median(p["lockstep"]["stages_us"].get(s, float("nan")) for p in runs)
                  for s in (*STAGES, "tick")}
        print(f"{link}: lockstep tick, median µs: " + ", ".join(f"{s} {v:.0f}" for s, v in stages.items())
              + f" (in-process tick {inproc_tick_us:.0f}; the link's share: uplink + downlink)")
        out["links"][link] = {"loop_real_time_factor": med, "ratio": ratio, "real_time_factor": e2e,
                              "best_loop_real_time_factor": best, "best_ratio": best / best_in, "stages_us": stages}
    # The ceiling: the in-process tick plus one raw round trip of the link's bytes' path, i.e. what
    # the lockstep loop would reach if the harness cost nothing on either side of the two hops.
    from hil.bench.transport import raw_shm_round_trips_ns, raw_zenoh_round_trips_ns

    for link, measure in (("zenoh", raw_zenoh_round_trips_ns), ("shm", raw_shm_round_trips_ns)):
        if link not in links:
            continue
        raw_us = statistics.median(measure()) / 1000.0
        ceiling = inproc_tick_us / (inproc_tick_us + raw_us)
        print(f"ceiling over {link}: a raw {link} round trip here has p50 {raw_us:.0f} µs (the link's bytes' path, no "
              f"harness, measured now); with the in-process tick of {inproc_tick_us:.0f} µs, a lockstep loop that "
              f"paid nothing but those two hops would reach a ratio of {ceiling:.2f}")
        out["links"][link].update(raw_round_trip_p50_us=raw_us, ratio_ceiling=ceiling)
    return out
