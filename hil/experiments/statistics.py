"""The summary statistics of trial rows: CAFVI Table III's columns per group, what the
harness did in the lockstep/realtime trials, and the rows as tables (CSV, Parquet).

What holds: every trial that was run counts (a failure lowers ``completed_pct``, it is never
dropped); time to goal averages the completed trials only, every other column all trials.
"""

from __future__ import annotations

import json
import math
from typing import Sequence


SUMMARY_COLUMNS = (
    "plant", "policy", "trials", "completed", "completed_pct",
    "time_to_goal_s_mean", "time_to_goal_s_std",
    "final_distance_cm_mean", "final_distance_cm_std",
    "final_swing_deg_mean", "final_swing_deg_std",
    "max_swing_deg_mean", "max_swing_deg_std",
    "compute_s_mean", "compute_s_std", "compute_cpu_s_mean", "compute_cpu_s_std",
)


def summarise(rows: Sequence[dict], keys: Sequence[str] = ("plant", "policy")):
    """Table III's columns per group of trials (a pandas DataFrame, one row per group).

    time to goal: over the completed trials (NaN when none completed); final distance,
    final swing, maximum swing and compute time: over all trials. ``completed_pct`` counts
    every trial that was run, so failures lower it and are never dropped. Standard
    deviations are sample standard deviations (ddof=1; NaN for one trial).
    """
    import pandas as pd

    df = pd.DataFrame([{k: v for k, v in r.items() if k != "trajectory"} for r in rows])
    out = []
    for key, g in df.groupby(list(keys), sort=False):
        key = key if isinstance(key, tuple) else (key,)
        done = g[g["completed"]]
        rec = dict(zip(keys, key))
        rec.update(
            trials=len(g),
            completed=int(g["completed"].sum()),
            completed_pct=100.0 * g["completed"].mean(),
            time_to_goal_s_mean=done["time_to_goal_s"].mean() if len(done) else math.nan,
            time_to_goal_s_std=done["time_to_goal_s"].std() if len(done) > 1 else math.nan,
            final_distance_cm_mean=100.0 * g["final_distance_m"].mean(),
            final_distance_cm_std=100.0 * g["final_distance_m"].std(),
            final_swing_deg_mean=g["final_swing_deg"].mean(),
            final_swing_deg_std=g["final_swing_deg"].std(),
            max_swing_deg_mean=g["max_swing_deg"].mean(),
            max_swing_deg_std=g["max_swing_deg"].std(),
            compute_s_mean=g["compute_s"].mean(),
            compute_s_std=g["compute_s"].std(),
            compute_cpu_s_mean=g["compute_cpu_s"].mean() if "compute_cpu_s" in g else math.nan,
            compute_cpu_s_std=g["compute_cpu_s"].std() if "compute_cpu_s" in g else math.nan,
        )
        out.append(rec)
    return pd.DataFrame(out, columns=list(keys) + [c for c in SUMMARY_COLUMNS if c not in keys])


def compute_time_s(row: dict) -> float:
    """A summary row's compute time to compare: the CPU time where it was measured (which
    neighbours on a shared machine do not inflate), else the wall time."""
    cpu = row.get("compute_cpu_s_mean")
    return cpu if cpu is not None and math.isfinite(cpu) else row.get("compute_s_mean", math.nan)


def harness_summary(rows: Sequence[dict]):
    """Per plant and policy, what the harness itself did in the lockstep/realtime trials: latency
    (state sent -> command applied), deadline misses, failsafe ticks, lost messages, errors."""
    import pandas as pd

    df = pd.DataFrame([{k: v for k, v in r.items() if k != "trajectory"} for r in rows if r["plant"] != "model"])
    cols = ["plant", "policy", "trials", "latency_p50_us_median", "latency_p99_us_max", "deadline_misses",
            "decisions", "failsafe_ticks", "trials_with_failsafe", "lost_messages", "errors"]
    if df.empty:
        return pd.DataFrame(columns=cols)
    out = []
    for (plant, policy), g in df.groupby(["plant", "policy"], sort=False):
        num = lambda c: pd.to_numeric(g.get(c), errors="coerce")  # noqa: E731
        out.append({
            "plant": plant, "policy": policy, "trials": len(g),
            "latency_p50_us_median": num("latency_p50_us").median(),
            "latency_p99_us_max": num("latency_p99_us").max(),
            "deadline_misses": int(num("deadline_misses").fillna(0).sum()),
            "decisions": int(num("decisions").fillna(0).sum()),
            "failsafe_ticks": int(num("failsafe_ticks").fillna(0).sum()),
            "trials_with_failsafe": int((num("failsafe_ticks").fillna(0) > 0).sum()),
            "lost_messages": int(num("lost_messages").fillna(0).sum()),
            "errors": int((g.get("error", pd.Series([""] * len(g))).fillna("") != "").sum()),
        })
    return pd.DataFrame(out, columns=cols)


def trials_frame(rows: Sequence[dict]):
    """All trial rows as a DataFrame (trajectories left out)."""
    import pandas as pd

    df = pd.DataFrame([{k: v for k, v in r.items() if k != "trajectory"} for r in rows])
    if "x0" in df:
        df["x0"] = df["x0"].map(lambda v: json.dumps([round(float(a), 9) for a in v]))
    return df


def trajectories_frame(rows: Sequence[dict], obs_names: Sequence[str], cmd_names: Sequence[str]):
    """The kept trajectories as one long DataFrame: plant, policy, trial, t_s, x_*, u_*, reward."""
    import pandas as pd

    parts = []
    for r in rows:
        tr = r.get("trajectory")
        if tr is None:
            continue
        d = {"plant": r["plant"], "policy": r["policy"], "trial": r["trial"], "t_s": tr["t_s"]}
        d.update({f"x_{n}": tr["X"][:, i] for i, n in enumerate(obs_names)})
        d.update({f"u_{n}": tr["U"][:, i] for i, n in enumerate(cmd_names)})
        d["reward"] = tr["reward"]
        parts.append(pd.DataFrame(d))
    if not parts:
        return pd.DataFrame()
    return pd.concat(parts, ignore_index=True)
