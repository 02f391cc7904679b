"""The robot's own hardware in the loop (plant.sensors, plant.actuators, controller.target_cpu),
through the harness: two real processes in lockstep, exact for a seed."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from hil import logs
from hil.config import ConfigError, RunConfig
from hil.lifecycle.pair import launch

PD = "examples.pd_hover:PDHover"
START = (1.0, -0.5, 0.5, 0, 0, 0, 0, 0, 0, 0)


def fly(run_dir, **kw):
    base = dict(task="cargo", controller=PD, mode="lockstep", rate_hz=50.0, duration_s=2.0, link="zenoh",
                start_state=START, seed=5, realtime_sched=False)
    r = launch(RunConfig(**{**base, **kw}), run_dir, plots=False)
    assert r.ok, r
    return r, logs.load(run_dir)


def test_all_presets_on_one_seed_one_run_and_another_seed_another(tmp_path):
    kw = dict(sensor="preset=mocap", actuator="preset=hummingbird", target_cpu="scale=3")
    a, ra = fly(tmp_path / "a", **kw)
    b, rb = fly(tmp_path / "b", **kw)
    c, rc = fly(tmp_path / "c", seed=6, **kw)
    cols = [col for col in ra.plant.columns if col.startswith(("x_", "xm_", "u_", "ur_")) or col == "t_sample_s"]
    pd.testing.assert_frame_equal(ra.plant[cols], rb.plant[cols])
    assert not ra.plant[[c for c in cols if c.startswith("xm_")]].equals(rc.plant[[c for c in cols if c.startswith("xm_")]])
    r = a.metrics["realism"]
    assert r["sensor"] == "preset=mocap" and 0 < r["sensor_rms_error"]["px"] < 0.01
    assert r["actuator_rms_lag"]["ax"] > 0


def test_a_sensor_latency_shifts_what_the_controller_gets_by_exactly_that(tmp_path):
    _, run = fly(tmp_path / "lat", sensor="rate=100Hz,latency=30ms")
    p = run.plant
    # at tick k (t = 20k ms) the newest sample available is the one taken at the last 10 ms
    # instant no later than t - 30 ms; after start-up it equals the true state logged then
    t = p["t_sim_s"].to_numpy()
    expect = np.floor((t - 0.030) * 100 + 1e-9) / 100
    late = t >= 0.030
    np.testing.assert_allclose(p.loc[late, "t_sample_s"], expect[late], atol=1e-12)
    true_at = p.set_index("t_sim_s")["x_px"]
    on_tick = late & np.isclose((expect * 50) % 1, 0)  # samples taken at a control tick are in the log
    for k in np.flatnonzero(on_tick):
        assert p["xm_px"].iloc[k] == true_at.loc[round(expect[k], 2)]
    ctrl = run.controller.set_index("state_seq")
    assert (run.meta["controller_header"]["deadline_s"] > 0) and len(ctrl) == len(p)


def test_an_actuator_lag_shows_between_commanded_and_realised(tmp_path):
    _, run = fly(tmp_path / "act", actuator="tau=100ms")
    p = run.plant
    assert not np.allclose(p["u_ax"], p["ur_ax"]) and (p["ur_ax"].abs() <= 3.0).all()


def test_a_slower_target_cpu_scales_compute_in_lockstep(tmp_path):
    _, fast = fly(tmp_path / "fast")
    _, slow = fly(tmp_path / "slow", target_cpu="scale=1000", deadline_s=0.005)
    # 1000x the PD's ~50 µs is ~50 ms: every tick misses a 5 ms deadline, with the commands unchanged
    assert (~slow.controller["deadline_met"]).all()
    pd.testing.assert_series_equal(slow.controller["u_ax"], fast.controller["u_ax"])


@pytest.mark.parametrize("option, value, match", [
    ("sensor", "preset=nope", "sensor='preset=nope'"),
    ("actuator", "tau=-1ms", "actuator='tau=-1ms'"),
    ("target_cpu", "scale=0.5", "target_cpu='scale=0.5'"),
])
def test_bad_models_are_refused_before_anything_starts(tmp_path, option, value, match):
    with pytest.raises(ConfigError, match=match):
        fly(tmp_path / "bad", mode="realtime", **{option: value})
    assert not (tmp_path / "bad").exists()


def test_a_controller_clock_offset_is_recovered_and_the_latencies_stay_true(tmp_path):
    r, run = fly(tmp_path / "clock", clock="offset=250ms,drift=80ppm", duration_s=4.0)
    fit = run.meta["clock_fit"]
    assert fit["offset_s"] == pytest.approx(0.250, abs=0.005)  # NTP-style, from the logs alone
    c = run.controller
    raw_gap = (c["t_state_rx_ns_local"] - c["t_state_sent_ns"]).median()
    assert raw_gap > 0.2e9  # the controller's own stamps are a quarter second ahead
    lat = r.metrics["stage_latency_us"]
    assert 0 < lat["uplink"]["p50"] < 50_000 and 0 < lat["downlink"]["p50"] < 50_000  # aligned: wire times again
    assert r.metrics["realism"]["clock_fit"]["round_trips"] == len(c)
