"""The DroneCAN profile against the DBC, measured in one command (docs/dronecan.md).

1. Quantisation: cargo lockstep runs, Convex Sum with the cached learned θ, over --link can,
   the same seeds under ``--can-profile dbc`` (commands as 24-bit fixed point, 1e-4 m/s²) and
   ``--can-profile dronecan`` (commands as float16 of u / 3): completion, time to goal, final
   distance and max swing side by side.
2. Cost per message on this machine, back to back: the profile's own packing (generated from
   the DSDL), the ``dronecan`` package's serialisation and transfer assembly for the same
   transfers, and the DBC codec, each encode (message -> frames) and decode (frames -> message).

    python benchmarks/dronecan_profile.py --seeds 8 --out /tmp/dronecan-bench

Lockstep runs are deterministic for a seed, so part 1's figures repeat exactly; part 2's are
timings on a shared machine (compare them as ratios within one run of the script).
"""

from __future__ import annotations

import argparse
import statistics
import time
from pathlib import Path

from hil.config import RunConfig
from hil.learn import params_for
from hil.lifecycle.pair import ProcessPair


def flights(seeds: int, out: Path, duration_s: float) -> list[dict]:
    rows = []
    with ProcessPair() as pair:
        for seed in range(seeds):
            for profile in ("dbc", "dronecan"):
                cfg = RunConfig(task="cargo", policy="convex-sum", mode="lockstep", link="can", can_profile=profile,
                                duration_s=duration_s, seed=seed, realtime_sched=False)
                r = pair.run(cfg, out / f"seed{seed}-{profile}", params=params_for(cfg), plots=False)
                m = r.metrics or {}
                rows.append({"seed": seed, "profile": profile, "stopped": r.stopped_by, "completed": m.get("completed"),
                             "t_goal_s": m.get("time_to_goal_s"), "final_cm": 100 * (m.get("final_distance_m") or 0),
                             "max_swing_deg": m.get("max_swing_deg"), "frames": (m.get("bus") or {}).get("frames")})
    return rows


def _us(fn, n: int) -> float:
    fn()
    t0 = time.perf_counter()
    for _ in range(n):
        fn()
    return 1e6 * (time.perf_counter() - t0) / n


def costs(n: int) -> list[tuple[str, float, float]]:
    import dronecan

    from transport.can_codec import open_profile
    from transport.dronecan import load_dsdl
    from transport.link import CanConfig
    from transport.messages import Command, State

    load_dsdl()
    key = bytes(range(16))
    cfg = CanConfig(profile="dronecan", cmd_lo=(-3.0,) * 3, cmd_hi=(3.0,) * 3)
    st = State(seq=7, t_mono_ns=123_456_789, t_sim_ns=20_000_000, x=[0.01 * i for i in range(10)])
    cmd = Command(seq=7, t_mono_ns=123_456_789, state_seq=7, u=(1.25, -2.5, 0.125))
    out = []
    for name in ("dronecan", "dbc"):
        plant, ctrl = open_profile(name, "plant", key, cfg), open_profile(name, "controller", key, cfg)
        for label, tx, rx, msg in (("State", plant, ctrl, st), ("Command", ctrl, plant, cmd)):
            enc = _us(lambda tx=tx, msg=msg: tx.frames(tx.prepare(msg)), n)
            sets = [tx.frames(tx.prepare(msg)) for _ in range(n)]  # fresh alive counters / transfer IDs, in order
            t0 = time.perf_counter()
            for frames in sets:
                for i, d, e in frames:
                    got = rx.feed(i, d, extended=e)
                assert got is not None
            dec = 1e6 * (time.perf_counter() - t0) / n
            out.append((f"{name} profile, {label} ({len(sets[0])} frames)", enc, dec))
    # the dronecan package, the same transfers: build the object, serialise, cut into frames; and back
    T, F, TM = dronecan.transport.Transfer, dronecan.transport.Frame, dronecan.transport.TransferManager
    Cmd, Arr = dronecan.uavcan.equipment.actuator.Command, dronecan.uavcan.equipment.actuator.ArrayCommand
    Ref, HState = dronecan.thirdparty.hil.CommandRef, dronecan.thirdparty.hil.State
    RawCommand = dronecan.uavcan.equipment.esc.RawCommand
    cases = {
        "dronecan package, esc.RawCommand x4": lambda: [RawCommand(cmd=[100, 200, 300, 400])],
        "dronecan package, ArrayCommand x3": lambda: [Arr(commands=[Cmd(actuator_id=i, command_type=0, command_value=v / 3)
                                                                     for i, v in enumerate(cmd.u)])],
        "dronecan package, ArrayCommand x3 + CommandRef": lambda: [
            Arr(commands=[Cmd(actuator_id=i, command_type=0, command_value=v / 3) for i, v in enumerate(cmd.u)]),
            Ref(seq=7, state_seq=7, t_mono_ns=123_456_789, tag=1)],
        "dronecan package, hil.State x10": lambda: [HState(seq=7, t_mono_ns=1, t_sim_ns=2, flags=0, tag=1, x=list(st.x))],
    }
    for label, build in cases.items():
        frames = [f for p in build() for f in T(transfer_id=1, source_node_id=20, payload=p, transfer_priority=8).to_frames()]

        def decode(frames=frames):
            tm = TM()
            for f in frames:
                got = tm.receive_frame(F(f.message_id, f.bytes))
                if got:
                    T().from_frames(got)
        built = build()
        out.append((f"{label} ({len(frames)} frames)",
                    _us(lambda build=build: [T(transfer_id=1, source_node_id=20, payload=p, transfer_priority=8).to_frames()
                                             for p in build()], n), _us(decode, n)))
        out.append(("  the same, its objects built once", _us(lambda built=built: [
            T(transfer_id=1, source_node_id=20, payload=p, transfer_priority=8).to_frames() for p in built], n), None))
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seeds", type=int, default=8, help="flight seeds 0..N-1 (0: only the cost figures)")
    ap.add_argument("--duration", type=float, default=20.0)
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--n", type=int, default=3000, help="repetitions per cost figure")
    args = ap.parse_args()
    rows = flights(args.seeds, args.out, args.duration) if args.seeds else []
    if rows:
        report(rows)
    print("\nper message, back to back (µs): encode  decode")
    for label, enc, dec in costs(args.n):
        print(f"  {label:58s} {enc:7.1f} " + (f"{dec:7.1f}" if dec is not None else "      -"))


def report(rows: list[dict]) -> None:
    print("seed  profile   stopped    completed  t_goal_s  final_cm  max_swing_deg  frames")
    for r in rows:
        t = f"{r['t_goal_s']:.2f}" if r["t_goal_s"] is not None else "n/a"
        print(f"{r['seed']:4d}  {r['profile']:8s}  {r['stopped']:9s}  {str(r['completed']):9s}  {t:>8s}  "
              f"{r['final_cm']:8.3f}  {r['max_swing_deg']:13.3f}  {r['frames']}")
    for profile in ("dbc", "dronecan"):
        rs = [r for r in rows if r["profile"] == profile]
        done = sum(1 for r in rs if r["completed"])
        print(f"{profile:8s}: completed {done}/{len(rs)}, final distance mean {statistics.mean(r['final_cm'] for r in rs):.3f} cm, "
              f"max swing mean {statistics.mean(r['max_swing_deg'] for r in rs):.3f}°")
    pairs = list(zip(rows[0::2], rows[1::2]))
    print(f"per seed |dronecan - dbc|: final distance max {max(abs(b['final_cm'] - a['final_cm']) for a, b in pairs):.3f} cm, "
          f"max swing max {max(abs(b['max_swing_deg'] - a['max_swing_deg']) for a, b in pairs):.3f}°")


if __name__ == "__main__":
    main()
