"""A controller that ran on a clock of its own (``hil run --clock``): its stamps mapped onto the plant's."""

from __future__ import annotations

import numpy as np
import pandas as pd

CONTROLLER_CLOCK_COLUMNS = ("t_state_rx_ns", "t_compute_start_ns", "t_compute_end_ns", "t_cmd_sent_ns", "deadline_ns")


def _align_clocks(plant: pd.DataFrame, rx: pd.DataFrame, ctrl: pd.DataFrame):
    """The controller ran on its own clock (``--clock``): fit it against the plant's from the
    round trips (transport.clocks.fit_clock: plant send t1, controller receive t2 and send t3,
    plant receive t4, joined on the state) and map its stamps onto the plant's clock. The
    raw stamps stay as ``<column>_local``."""
    from transport.clocks import fit_clock

    sent = ctrl.loc[ctrl["cmd_seq"] >= 0, ["state_seq", "cmd_seq", "t_state_sent_ns", "t_state_rx_ns", "t_cmd_sent_ns"]]
    got = rx.loc[~rx["status"].isin(("refused", "duplicate"))].drop_duplicates("cmd_seq")[["cmd_seq", "t_rx_ns"]]
    trips = sent.merge(got, on="cmd_seq")
    if trips.empty:
        return ctrl, rx, None
    fit = fit_clock(trips["t_state_sent_ns"].to_numpy(), trips["t_state_rx_ns"].to_numpy(), trips["t_cmd_sent_ns"].to_numpy(),
                    trips["t_rx_ns"].to_numpy())
    ctrl = ctrl.copy()
    for col in CONTROLLER_CLOCK_COLUMNS:
        raw = ctrl[col].to_numpy()
        ctrl[f"{col}_local"] = raw
        ctrl[col] = np.where(raw >= 0, fit.to_plant_ns(raw), raw)
    ctrl["state_age_ns"] = ctrl["t_compute_start_ns"] - ctrl["t_state_sent_ns"]
    rx = rx.copy()
    rx["t_cmd_sent_ns_local"] = rx["t_cmd_sent_ns"].to_numpy()
    rx["t_cmd_sent_ns"] = fit.to_plant_ns(rx["t_cmd_sent_ns"].to_numpy()) if len(rx) else rx["t_cmd_sent_ns"]
    return ctrl, rx, {"offset_s": fit.model.offset_s, "drift_ppm": fit.model.drift_ppm, "epoch_ns": fit.model.epoch_ns,
                      "round_trips_used": fit.n_used, "round_trips": fit.n_total, "residual_s": fit.residual_s,
                      "delay_s": fit.delay_s}


def session_clock(samples: list[dict]) -> dict | None:
    """The controller host's clock against the launcher's, from the session's four-timestamp
    exchanges (``clock_sync.json``: t1 sent and t4 answered here, t2 / t3 at the node): for
    each, offset θ = ((t2 - t1) + (t3 - t4)) / 2 and round trip δ = (t4 - t1) - (t3 - t2).
    The quarter with the shortest round trips is fitted with a line over time (offset at the
    first exchange, drift); the uncertainty is half the shortest round trip plus the fit's
    residual. None without samples."""
    rows = [s for s in samples if s.get("node") == "controller"]
    if len(rows) < 2:
        return None
    t1, t2, t3, t4 = (np.array([s[k] for s in rows], dtype=np.float64) for k in ("t1_ns", "t2_ns", "t3_ns", "t4_ns"))
    theta = ((t2 - t1) + (t3 - t4)) / 2.0
    delta = (t4 - t1) - (t3 - t2)
    best = np.argsort(delta)[: max(2, len(rows) // 4)]
    x = (t1[best] - t1[0]) / 1e9
    if np.ptp(x) > 1.0:
        drift, offset = np.polyfit(x, theta[best], 1)
    else:  # all within a second: no drift to speak of
        drift, offset = 0.0, float(np.median(theta[best]))
    residual = float(np.std(theta[best] - (offset + drift * x)))
    return {"offset_s": float(offset) / 1e9, "drift_ppm": float(drift) / 1e3, "uncertainty_s": (float(delta.min()) / 2 + residual) / 1e9,
            "round_trip_min_s": float(delta.min()) / 1e9, "exchanges": len(rows), "span_s": float((t1[-1] - t1[0]) / 1e9)}
