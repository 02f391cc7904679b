"""The clock model and the NTP-style analysis that recovers it (transport/clocks.py)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from transport.clocks import ClockConfig, ClockModel, fit_clock, round_trip_offsets

T0_NS = 5_000_000_000_000  # a monotonic clock some 83 minutes after boot


def simulate_round_trips(model: ClockModel, n: int, seed: int, period_ns: int = 20_000_000,
                         asym_ns: int = 0) -> tuple[np.ndarray, ...]:
    """Plant sends at t1 every period; the message takes a random delay up, the controller
    computes for a random time, the answer takes a random delay down. Stamps: t1, t4 on
    the plant's clock; t2, t3 on the controller's (through ``model``)."""
    rng = np.random.default_rng(seed)
    t1 = T0_NS + period_ns * np.arange(n, dtype=np.int64)
    up = 200_000 + rng.exponential(400_000, n).astype(np.int64) + asym_ns
    compute = 100_000 + rng.integers(0, 2_000_000, n)
    down = 200_000 + rng.exponential(400_000, n).astype(np.int64)
    true_rx, true_tx = t1 + up, t1 + up + compute
    t4 = true_tx + down
    t2 = np.array([model.now_ns(int(t)) for t in true_rx], dtype=np.int64)
    t3 = np.array([model.now_ns(int(t)) for t in true_tx], dtype=np.int64)
    return t1, t2, t3, t4


def test_ideal_clock_is_the_identity() -> None:
    m = ClockModel()
    for t in (0, 1, T0_NS, 2**62):
        assert m.now_ns(t) == t and m.to_true(t) == t


def test_offset_and_drift_shift_the_local_clock_as_stated() -> None:
    m = ClockModel(offset_s=0.004, drift_ppm=50.0, epoch_ns=T0_NS)
    assert m.now_ns(T0_NS) == T0_NS + 4_000_000
    # 10 s later a 50 ppm fast clock has gained 500 µs more
    assert m.now_ns(T0_NS + 10_000_000_000) == T0_NS + 10_000_000_000 + 4_000_000 + 500_000


@settings(max_examples=60, deadline=None)
@given(offset_s=st.floats(-10.0, 10.0), drift_ppm=st.floats(-500.0, 500.0),
       t_ns=st.integers(T0_NS - 10**12, T0_NS + 10**12))
def test_to_true_inverts_now_ns(offset_s: float, drift_ppm: float, t_ns: int) -> None:
    m = ClockModel(offset_s, drift_ppm, epoch_ns=T0_NS)
    assert abs(m.to_true(m.now_ns(t_ns)) - t_ns) <= 1


def test_round_trip_offset_is_exact_for_symmetric_delays() -> None:
    # up and down 1 ms each, clock 7 ms ahead: offset 7 ms, delay 2 ms exactly
    t1, t4 = np.array([T0_NS]), np.array([T0_NS + 2_500_000])
    t2, t3 = t1 + 1_000_000 + 7_000_000, t1 + 1_500_000 + 7_000_000
    offset, delay, _ = round_trip_offsets(t1, t2, t3, t4)
    assert offset[0] == 7_000_000 and delay[0] == 2_000_000


def test_fit_recovers_offset_and_drift_from_noisy_round_trips() -> None:
    truth = ClockModel(offset_s=-0.0123, drift_ppm=37.0, epoch_ns=T0_NS)
    fit = fit_clock(*simulate_round_trips(truth, n=3000, seed=1), epoch_ns=T0_NS)  # 60 s at 50 Hz
    assert fit.n_total == 3000 and fit.n_used == 1500
    assert abs(fit.model.offset_s - truth.offset_s) < 50e-6  # delays are ~0.6 ms each way
    assert abs(fit.model.drift_ppm - truth.drift_ppm) < 3.0
    # mapped back, the controller's receive stamps fall between the plant's send and receive
    t1, t2, t3, t4 = simulate_round_trips(truth, n=3000, seed=1)
    on_plant = fit.to_plant_ns(t2)
    inside = (on_plant >= t1 - 50_000) & (on_plant <= t4 + 50_000)
    assert inside.mean() > 0.99


def test_the_fit_sees_a_drift_only_when_there_is_one() -> None:
    truth = ClockModel(offset_s=0.002, drift_ppm=0.0, epoch_ns=T0_NS)
    fit = fit_clock(*simulate_round_trips(truth, n=2000, seed=2), epoch_ns=T0_NS)
    assert abs(fit.model.drift_ppm) < 3.0
    drifting = fit_clock(*simulate_round_trips(ClockModel(0.002, 100.0, T0_NS), n=2000, seed=2), epoch_ns=T0_NS)
    assert abs(drifting.model.drift_ppm - 100.0) < 3.0


def test_asymmetric_delays_bias_the_offset_by_half_the_difference() -> None:
    truth = ClockModel(offset_s=0.0, drift_ppm=0.0, epoch_ns=T0_NS)
    fit = fit_clock(*simulate_round_trips(truth, n=2000, seed=3, asym_ns=1_000_000), keep=1.0)
    assert fit.model.offset_s == pytest.approx(0.0005, abs=40e-6)  # NTP's known limit, not hidden


def test_the_delay_filter_discards_round_trips_queued_one_way() -> None:
    """A third of the states wait 5 ms in a queue on the way up only: their offsets are
    off by 2.5 ms. Keeping the fastest half (NTP's filter) leaves them out."""
    truth = ClockModel(offset_s=0.001, drift_ppm=-20.0, epoch_ns=T0_NS)
    t1, t2, t3, t4 = simulate_round_trips(truth, n=2000, seed=4)
    queued = np.random.default_rng(5).random(2000) < 1 / 3
    t2, t3, t4 = t2 + queued * 5_000_000, t3 + queued * 5_000_000, t4 + queued * 5_000_000
    filtered = fit_clock(t1, t2, t3, t4, keep=0.5, epoch_ns=T0_NS)
    assert abs(filtered.model.offset_s - truth.offset_s) < 50e-6
    assert abs(filtered.model.drift_ppm - truth.drift_ppm) < 3.0
    everything = fit_clock(t1, t2, t3, t4, keep=1.0, epoch_ns=T0_NS)
    assert abs(everything.model.offset_s - truth.offset_s) > 500e-6  # what the filter is for


def test_fit_refuses_bad_input() -> None:
    with pytest.raises(ValueError, match="keep"):
        fit_clock([1], [1], [1], [1], keep=0.0)
    with pytest.raises(ValueError, match="shapes"):
        fit_clock([1, 2], [1], [1], [1])
    with pytest.raises(ValueError, match="no round trips"):
        fit_clock([], [], [], [])


def test_clock_config_spec_round_trip_and_errors() -> None:
    cfg = ClockConfig.from_spec("offset=-5ms,drift=50ppm")
    assert cfg == ClockConfig(offset_s=-0.005, drift_ppm=50.0)
    assert ClockConfig.from_spec(cfg.to_spec()) == cfg
    assert ClockConfig.from_spec("") == ClockConfig() and ClockConfig().to_spec() == ""
    assert cfg.model(T0_NS) == ClockModel(-0.005, 50.0, T0_NS)
    with pytest.raises(ValueError, match=r"offset='5'.*give a unit"):
        ClockConfig.from_spec("offset=5")
    with pytest.raises(ValueError, match=r"unknown key 'skew'.*offset, drift"):
        ClockConfig.from_spec("skew=1ppm")
    with pytest.raises(ValueError, match=r"drift='lots'"):
        ClockConfig.from_spec("drift=lots")
    with pytest.raises(ValueError, match=r"drift_ppm=1000000.0.*expected a number in"):
        ClockConfig.from_spec("drift=1000000ppm")


@settings(max_examples=50, deadline=None)
@given(offset_s=st.floats(-100.0, 100.0, allow_subnormal=False), drift_ppm=st.floats(-1000.0, 1000.0, allow_subnormal=False))
def test_clock_spec_round_trips_exactly(offset_s: float, drift_ppm: float) -> None:
    cfg = ClockConfig(offset_s, drift_ppm)
    assert ClockConfig.from_spec(cfg.to_spec()) == cfg
