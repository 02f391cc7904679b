"""When things happened: latency percentiles per stage, deadline misses over time, dropouts."""

from __future__ import annotations

import math
from typing import Iterable

import numpy as np
import pandas as pd

from hil.logs.schema import CONFIG_FILE, STAGES, LogError, Run

def latency_percentiles(run: Run, q: Iterable[float] = (50, 99, 100)) -> pd.DataFrame:
    """Percentiles (linear interpolation) of the per-state latency and of each stage, in µs.

    Index ``q``; columns ``latency_us`` (state sent -> command applied) and one
    ``<stage>_us`` per entry of :data:`STAGES`. Each is taken over the states for which
    it exists (``latency_us``: states whose command was applied); NaN when none.
    """
    qs = _check_q(q)
    out = {}
    for col in ["latency_ns", *(name for name, _ in STAGES)]:
        values = run.joined[col].dropna().to_numpy(dtype=float) / 1e3
        out[col[:-3] + "_us"] = np.percentile(values, qs) if values.size else np.full(len(qs), np.nan)
    return pd.DataFrame(out, index=pd.Index(qs, name="q"))


def _check_q(q: Iterable[float]) -> list[float]:
    try:
        qs = [float(v) for v in q]
    except (TypeError, ValueError):
        raise LogError(f"q={q!r}: expected an iterable of percentiles in [0, 100]") from None
    if not qs or not all(0.0 <= v <= 100.0 for v in qs):
        raise LogError(f"q={q!r}: expected one or more percentiles in [0, 100]")
    return qs


def controller_t_s(run: Run, clock: str = "sim") -> pd.Series:
    """Time of each controller tick, in seconds.

    ``clock="sim"``: simulated time of the state acted on (the plant's ``t_sim_s``; for a
    state missing from the plant log, extrapolated at one period per sequence number).
    ``clock="mono"``: compute start on the monotonic clock, from the plant's first tick.
    A float Series named ``t_s``, one value per row of ``run.controller``, in its order.
    """
    ctrl, plant = run.controller, run.plant
    if clock == "mono":
        t0 = plant["t_tick_ns"].iat[0] if len(plant) else (ctrl["t_state_rx_ns"].min() if len(ctrl) else 0)
        return ((ctrl["t_compute_start_ns"] - t0) / 1e9).rename("t_s")
    if clock != "sim":
        raise LogError(f"clock={clock!r}: expected 'sim' or 'mono'")
    t = ctrl["state_seq"].map(plant.set_index("state_seq")["t_sim_s"])
    if t.isna().any():
        if run.period_s is None:
            raise LogError(f"{run.run_dir}: cannot place controller ticks in simulated time: no rate_hz in {CONFIG_FILE} and too few plant ticks to infer it")
        seq0, t0 = (int(plant["state_seq"].iat[0]), float(plant["t_sim_s"].iat[0])) if len(plant) else (0, 0.0)
        t = t.fillna(t0 + (ctrl["state_seq"] - seq0) * run.period_s)
    return t.astype("float64").rename("t_s")


def deadline_misses(run: Run, window_s: float = 1.0, clock: str = "sim") -> pd.DataFrame:
    """Deadline misses of the controller over time, in windows of ``window_s`` seconds.

    One row per window from t = 0 to the last controller tick (empty windows included):
    ``t_start_s``, ``t_end_s``, ``ticks`` (controller ticks in the window), ``misses``
    (ticks with ``deadline_met`` false) and ``miss_rate`` (NaN for an empty window).
    ``clock`` as in :func:`controller_t_s`.
    """
    if isinstance(window_s, bool) or not isinstance(window_s, (int, float)) or not math.isfinite(window_s) or window_s <= 0:
        raise LogError(f"window_s={window_s!r}: expected a positive number of seconds")
    columns = {"t_start_s": "float64", "t_end_s": "float64", "ticks": "int64", "misses": "int64", "miss_rate": "float64"}
    if run.controller.empty:
        return pd.DataFrame({c: pd.Series(dtype=d) for c, d in columns.items()})
    t = controller_t_s(run, clock).to_numpy()
    # A tick on a window boundary belongs to the later window (1e-9 absorbs float error in k·P).
    k = np.floor(np.clip(t, 0.0, None) / window_s + 1e-9).astype(np.int64)
    n = int(k.max()) + 1
    ticks = np.bincount(k, minlength=n)
    misses = np.bincount(k, weights=(~run.controller["deadline_met"]).to_numpy(dtype=float), minlength=n).astype(np.int64)
    with np.errstate(invalid="ignore", divide="ignore"):
        rate = np.where(ticks > 0, misses / np.maximum(ticks, 1), np.nan)
    start = np.arange(n) * float(window_s)
    return pd.DataFrame({"t_start_s": start, "t_end_s": start + window_s, "ticks": ticks, "misses": misses, "miss_rate": rate}).astype(columns)


def dropouts(run: Run, min_ticks: int = 1) -> pd.DataFrame:
    """Intervals in which no new command took effect at the plant (``new_cmds == 0``).

    One row per maximal run of at least ``min_ticks`` such ticks: ``start_tick``,
    ``end_tick`` (last tick of the run, inclusive), ``ticks``, ``start_s`` and ``end_s``
    (simulated time: start of the first period, end of the last), ``duration_s``,
    ``wall_s`` (the same span on the monotonic clock), ``failsafe_ticks`` (ticks of the
    run with the failsafe input applied) and ``at_end`` (the run lasted to the last tick).
    """
    if isinstance(min_ticks, bool) or not isinstance(min_ticks, (int, np.integer)) or min_ticks < 1:
        raise LogError(f"min_ticks={min_ticks!r}: expected an integer >= 1")
    plant = run.plant
    columns = {"start_tick": "int64", "end_tick": "int64", "ticks": "int64", "start_s": "float64", "end_s": "float64",
               "duration_s": "float64", "wall_s": "float64", "failsafe_ticks": "int64", "at_end": "bool"}
    silent = (plant["new_cmds"] == 0).to_numpy()
    edges = np.diff(np.concatenate([[0], silent.astype(np.int8), [0]]))
    starts, ends = np.flatnonzero(edges == 1), np.flatnonzero(edges == -1) - 1
    keep = (ends - starts + 1) >= min_ticks
    starts, ends = starts[keep], ends[keep]
    if not starts.size:
        return pd.DataFrame({c: pd.Series(dtype=d) for c, d in columns.items()})
    period = run.period_s if run.period_s is not None else 0.0
    t_sim = plant["t_sim_s"].to_numpy()
    t_mono = plant["t_tick_ns"].to_numpy()
    n = len(plant)
    nxt = ends + 1
    at_end = nxt >= n
    end_s = np.where(at_end, t_sim[np.minimum(ends, n - 1)] + period, t_sim[np.minimum(nxt, n - 1)])
    end_ns = np.where(at_end, t_mono[np.minimum(ends, n - 1)] + period * 1e9, t_mono[np.minimum(nxt, n - 1)])
    failsafe = np.concatenate([[0], np.cumsum(plant["failsafe"].to_numpy(dtype=np.int64))])
    return pd.DataFrame({
        "start_tick": plant["tick"].to_numpy()[starts],
        "end_tick": plant["tick"].to_numpy()[ends],
        "ticks": ends - starts + 1,
        "start_s": t_sim[starts],
        "end_s": end_s,
        "duration_s": end_s - t_sim[starts],
        "wall_s": (end_ns - t_mono[starts]) / 1e9,
        "failsafe_ticks": failsafe[ends + 1] - failsafe[starts],
        "at_end": at_end,
    }).astype(columns)


def dropout_summary(run: Run, min_ticks: int = 1) -> dict:
    """pyulog-style summary of :func:`dropouts`: ``count``, and the ``total_s``, ``max_s`` and
    ``mean_s`` of their durations in simulated seconds (all 0 when there is none)."""
    d = dropouts(run, min_ticks)
    if d.empty:
        return {"count": 0, "total_s": 0.0, "max_s": 0.0, "mean_s": 0.0}
    return {"count": len(d), "total_s": float(d["duration_s"].sum()), "max_s": float(d["duration_s"].max()), "mean_s": float(d["duration_s"].mean())}
