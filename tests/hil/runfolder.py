"""Build run folders in the exact on-disk schema of ``docs/logs.md``, for tests.

:func:`simulate` plays the realtime protocol of the two processes with given, exact
delays (no clocks, no randomness): plant tick k starts at T_k = T_0 + k·P and sends
State k ``send_lag_ns`` later; the state reaches the controller ``uplink_ns`` later
(unless dropped); the controller takes the newest waiting state, computes for
``compute_ns`` and sends the command ``send_ns`` after that; the command reaches the
plant ``downlink_ns`` later (unless dropped) and takes effect at the first physics
substep at or after its arrival. It returns pyarrow tables (with the ``hil.header``
metadata) that :func:`write` puts in a folder; tests may alter them in between.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Sequence

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

OBS_NAMES = ["px", "py", "pz", "vx", "vy", "vz", "theta", "phi", "dtheta", "dphi"]
OBS_UNITS = ["m", "m", "m", "m/s", "m/s", "m/s", "rad", "rad", "rad/s", "rad/s"]
CMD_NAMES = ["ax", "ay", "az"]
CMD_UNITS = ["m/s^2", "m/s^2", "m/s^2"]

T0_NS = 1_000_000_000_000


@dataclass
class RunData:
    config: dict
    run_json: dict | None
    plant: pa.Table
    plant_rx: pa.Table
    controller: pa.Table
    truth: dict = field(default_factory=dict)


def trajectory(t_s: np.ndarray) -> np.ndarray:
    """A delivery from 3 m with a decaying swing; columns in OBS_NAMES order."""
    p = 3.0 * np.exp(-t_s / 2.0)
    v = -1.5 * np.exp(-t_s / 2.0)
    theta = 0.15 * np.exp(-t_s / 3.0) * np.sin(4.0 * t_s)
    phi = 0.05 * np.exp(-t_s / 3.0) * np.sin(3.0 * t_s)
    theta_dot = np.gradient(theta, t_s) if t_s.size > 1 else np.zeros_like(t_s)
    phi_dot = np.gradient(phi, t_s) if t_s.size > 1 else np.zeros_like(t_s)
    z = np.zeros_like(t_s)
    return np.column_stack([p, z, z, v, z, z, theta, phi, theta_dot, phi_dot])


def simulate(
    ticks: int = 100,
    rate_hz: float = 50.0,
    physics_hz: float = 4000.0,
    send_lag_ns: int = 50_000,
    uplink_ns: int | Sequence[int] = 100_000,
    compute_ns: int | Sequence[int] | Callable[[int], int] = 200_000,
    send_ns: int = 0,
    downlink_ns: int | Sequence[int] = 150_000,
    deadline_s: float | None = None,
    drop_states: Sequence[int] = (),
    drop_cmds_for_states: Sequence[int] = (),
    controller_dies_at_tick: int | None = None,
    failsafe_silence_ticks: int = 3,
    mode: str = "realtime",
    task: str | None = "cargo",
    with_run_json: bool = True,
) -> RunData:
    """Play one run; per-state ``uplink_ns``/``downlink_ns`` and per-controller-tick
    ``compute_ns`` may be sequences (indexed by state seq / controller tick) or a callable."""
    period_ns = int(round(1e9 / rate_hz))
    dt_ns = int(round(1e9 / physics_hz))
    deadline_ns = int(round((deadline_s if deadline_s is not None else 1.0 / rate_hz) * 1e9))
    end_ns = T0_NS + ticks * period_ns  # the plant stops listening here
    die_ns = T0_NS + controller_dies_at_tick * period_ns if controller_dies_at_tick is not None else math.inf
    drop_states, drop_cmds = set(drop_states), set(drop_cmds_for_states)
    t_sim = np.arange(ticks) / rate_hz
    X = trajectory(t_sim)

    def per(value, i):
        if callable(value):
            return int(value(i))
        return int(value[i]) if isinstance(value, (list, tuple, np.ndarray)) else int(value)

    # -- uplink and controller ----------------------------------------------------------
    sent = [T0_NS + k * period_ns + send_lag_ns for k in range(ticks)]
    arrivals = sorted((sent[k] + per(uplink_ns, k), k) for k in range(ticks) if k not in drop_states)
    arrivals = [(a, k) for a, k in arrivals if a < die_ns]
    ctrl_rows, commands = [], []
    free_ns, i, last_seq = 0, 0, -1
    while i < len(arrivals):
        t_rx = max(arrivals[i][0], free_ns)
        waiting = [k for a, k in arrivals[i:] if a <= t_rx]
        i += len(waiting)
        k = max(waiting)
        if k <= last_seq:
            continue
        last_seq = k
        tick = len(ctrl_rows)
        start = t_rx
        end = start + per(compute_ns, tick)
        if end >= die_ns:
            break
        met = end <= t_rx + deadline_ns
        t_cmd = end + send_ns
        u = np.clip(-X[k, :3], -3.0, 3.0)
        cmd_seq = len(commands)
        commands.append((cmd_seq, k, t_cmd, u))
        ctrl_rows.append({
            "tick": tick, "state_seq": k, "t_state_sent_ns": sent[k], "t_state_rx_ns": t_rx,
            "t_compute_start_ns": start, "t_compute_end_ns": end, "compute_ns": end - start,
            "deadline_ns": t_rx + deadline_ns, "deadline_met": met, "t_cmd_sent_ns": t_cmd, "cmd_seq": cmd_seq,
            "action": "policy" if met else "late", "states_skipped": len(waiting) - 1,
            "state_age_ns": start - sent[k], "error": "",
            **{f"u_{n}": float(v) for n, v in zip(CMD_NAMES, u)},
        })
        free_ns = t_cmd

    # -- downlink and plant ---------------------------------------------------------------
    rx = []
    for cmd_seq, k, t_cmd, u in commands:
        t_rx = t_cmd + per(downlink_ns, k)
        if k in drop_cmds or t_rx >= end_ns:
            continue
        period = (t_rx - T0_NS) // period_ns
        t_k = T0_NS + period * period_ns
        t_eff = t_k + -(-(t_rx - t_k) // dt_ns) * dt_ns  # first substep at or after arrival
        rx.append({"cmd_seq": cmd_seq, "state_seq": k, "t_cmd_sent_ns": t_cmd, "t_rx_ns": t_rx, "t_eff": t_eff, "u": u})
    rx.sort(key=lambda r: (r["t_eff"], r["state_seq"]))
    newest = -1
    for j, r in enumerate(rx):
        same_step = [o for o in rx if o["t_eff"] == r["t_eff"]]
        if r["state_seq"] <= newest:
            r["status"] = "stale"
        elif r is not max(same_step, key=lambda o: o["state_seq"]):
            r["status"] = "superseded"
        else:
            r["status"] = "applied"
            newest = r["state_seq"]
        if r["t_eff"] >= end_ns and r["status"] == "applied":
            r["status"] = "unapplied"
    applied = [r for r in rx if r["status"] == "applied"]
    for r in rx:
        on = r["status"] == "applied"
        r["t_applied_ns"] = r["t_eff"] if on else -1
        r["t_applied_sim_s"] = (r["t_eff"] - T0_NS) / 1e9 if on else math.nan

    plant_rows = []
    for k in range(ticks):
        t_k, t_next = T0_NS + k * period_ns, T0_NS + (k + 1) * period_ns
        new = [r for r in applied if t_k <= r["t_applied_ns"] < t_next]
        in_force = [r for r in applied if r["t_applied_ns"] < t_next]
        cmd = in_force[-1] if in_force else None
        age_ticks = (t_next - cmd["t_applied_ns"]) / period_ns if cmd else math.inf
        failsafe = cmd is None or age_ticks >= failsafe_silence_ticks
        u = np.zeros(3) if failsafe else cmd["u"]
        plant_rows.append({
            "tick": k, "state_seq": k, "t_sim_s": t_sim[k], "t_tick_ns": t_k, "t_state_sent_ns": sent[k],
            **{f"x_{n}": float(v) for n, v in zip(OBS_NAMES, X[k])},
            **{f"u_{n}": float(v) for n, v in zip(CMD_NAMES, u)},
            "cmd_state_seq": cmd["state_seq"] if cmd else -1, "new_cmds": len(new), "failsafe": bool(failsafe),
            "clipped": False, "silence_ticks": int(math.floor(age_ticks + 1e-9)) if cmd else k + 1,
        })

    config = {"task": task, "policy": "convex-sum", "mode": mode, "rate_hz": rate_hz, "duration_s": ticks / rate_hz,
              "link": "zenoh", "faults": {}, "seed": 0, "deadline_s": deadline_ns / 1e9,
              "failsafe_silence_ticks": failsafe_silence_ticks, "some_future_key": {"opaque": True}}
    if task is None:
        del config["task"]
    base = {"obs_names": OBS_NAMES, "obs_units": OBS_UNITS, "cmd_names": CMD_NAMES, "cmd_units": CMD_UNITS,
            "config": config, "realtime": {"sched": "SCHED_OTHER"}, "link_stats": {}, "started_unix_s": 1.7e9}
    plant_header = {"process": "plant", **base}
    ctrl_header = {"process": "controller", **base, "policy": "convex-sum", "overrun_policy": "late",
                   "sched": "SCHED_OTHER", "spin_us": 400}
    died = controller_dies_at_tick is not None
    run_json = {"exit": {"plant": 0, "controller": -9 if died else 0}, "controller_died": died,
                "stopped_by": "duration", "wall_s": ticks / rate_hz + 0.5} if with_run_json else None
    truth = {"dt_ns": dt_ns, "period_ns": period_ns, "deadline_ns": deadline_ns, "commands_sent": len(commands),
             "applied": len(applied), "controller_ticks": len(ctrl_rows)}
    return RunData(
        config=config,
        run_json=run_json,
        plant=_table(plant_rows, plant_schema(), plant_header),
        plant_rx=_table([{c: r[c] for c in RX_SCHEMA.names} for r in rx], RX_SCHEMA, plant_header),
        controller=_table(ctrl_rows, controller_schema(), ctrl_header),
        truth=truth,
    )


def plant_schema() -> pa.Schema:
    return pa.schema(
        [("tick", pa.int64()), ("state_seq", pa.int64()), ("t_sim_s", pa.float64()), ("t_tick_ns", pa.int64()),
         ("t_state_sent_ns", pa.int64())]
        + [(f"x_{n}", pa.float64()) for n in OBS_NAMES] + [(f"u_{n}", pa.float64()) for n in CMD_NAMES]
        + [("cmd_state_seq", pa.int64()), ("new_cmds", pa.int64()), ("failsafe", pa.bool_()), ("clipped", pa.bool_()),
           ("silence_ticks", pa.int64())]
    )


RX_SCHEMA = pa.schema([("cmd_seq", pa.int64()), ("state_seq", pa.int64()), ("t_cmd_sent_ns", pa.int64()),
                       ("t_rx_ns", pa.int64()), ("t_applied_ns", pa.int64()), ("t_applied_sim_s", pa.float64()),
                       ("status", pa.string())])


def controller_schema() -> pa.Schema:
    return pa.schema(
        [("tick", pa.int64()), ("state_seq", pa.int64()), ("t_state_sent_ns", pa.int64()), ("t_state_rx_ns", pa.int64()),
         ("t_compute_start_ns", pa.int64()), ("t_compute_end_ns", pa.int64()), ("compute_ns", pa.int64()),
         ("deadline_ns", pa.int64()), ("deadline_met", pa.bool_()), ("t_cmd_sent_ns", pa.int64()), ("cmd_seq", pa.int64()),
         ("action", pa.string()), ("states_skipped", pa.int64()), ("state_age_ns", pa.int64()), ("error", pa.string())]
        + [(f"u_{n}", pa.float64()) for n in CMD_NAMES]
    )


def _table(rows: list[dict], schema: pa.Schema, header: dict) -> pa.Table:
    columns = {f.name: pa.array([r[f.name] for r in rows], type=f.type) for f in schema}
    return pa.table(columns, schema=schema).replace_schema_metadata({b"hil.header": json.dumps(header)})


def with_header(table: pa.Table, **changes) -> pa.Table:
    """``table`` with its ``hil.header`` updated (a value of None removes the key)."""
    header = json.loads(table.schema.metadata[b"hil.header"])
    for key, value in changes.items():
        if value is None:
            header.pop(key, None)
        else:
            header[key] = value
    return table.replace_schema_metadata({b"hil.header": json.dumps(header)})


def write(run_dir: Path, data: RunData) -> Path:
    run_dir = Path(run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    (run_dir / "config.json").write_text(json.dumps(data.config))
    if data.run_json is not None:
        (run_dir / "run.json").write_text(json.dumps(data.run_json))
    pq.write_table(data.plant, run_dir / "plant.parquet")
    pq.write_table(data.plant_rx, run_dir / "plant_rx.parquet")
    pq.write_table(data.controller, run_dir / "controller.parquet")
    return run_dir


def make_run(run_dir: Path, **options) -> Path:
    return write(run_dir, simulate(**options))


WALL_CLOCK_VERDICTS = ("deadline_met", "action")  # a compute that overran on a loaded machine: late, not wrong


def sim(run) -> dict:
    """Every log column of a loaded run (:func:`hil.logs.load`) that does not hold a wall-clock
    stamp (nor a stamp kept on the controller's own clock, ``*_local``) or a verdict on one
    (a deadline is kept or missed on the wall clock, in lockstep too; with the default overrun
    policy a late command is sent all the same): what two runs of the same lockstep
    configuration must share bit for bit, wherever their processes ran."""
    out = {}
    for name in ("plant", "plant_rx", "controller"):
        df = getattr(run, name)
        out[name] = df[[c for c in df.columns if not c.endswith(("_ns", "_local")) and not (c.startswith("t_") and "sim" not in c)
                        and c != "compute_ns" and c not in WALL_CLOCK_VERDICTS]].reset_index(drop=True)
    return out
