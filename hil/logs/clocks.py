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
