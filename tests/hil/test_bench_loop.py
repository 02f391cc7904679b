"""`hil bench loop`'s verdict of whether a realtime run kept up with its rate."""

from __future__ import annotations

from hil.bench.loop import _not_kept_up


def row(ticks=5000, miss=0.0, lost=0, p99=700.0):
    return {"ticks": ticks, "deadline_miss_rate": miss, "lost_messages": lost, "latency_us": {"p99": p99}}


def test_a_run_within_all_three_limits_kept_up():
    assert _not_kept_up("duration", row(), 500.0, 0.001, 2.0) == ""


def test_a_saturated_bus_meets_its_deadlines_but_did_not_keep_up():
    # measured on the virtual CAN bus at 1 kHz: no deadline misses, commands 0.8 s late, 5,352 lost
    why = _not_kept_up("duration", row(ticks=10000, lost=5352, p99=796316.0), 1000.0, 0.001, 2.0)
    assert why == "5352 lost messages in 10000 ticks > 0.1%"
    assert "latency p99 796316 µs > 2 periods (2000 µs)" == _not_kept_up(
        "duration", row(ticks=10000, p99=796316.0), 1000.0, 0.001, 2.0)


def test_misses_stops_and_missing_statistics_are_named():
    assert _not_kept_up("duration", row(miss=0.01), 500.0, 0.001, 2.0) == "deadline-miss rate 1.000% > 0.1%"
    assert _not_kept_up("timeout", row(), 500.0, 0.001, 2.0) == "the run ended: stopped at its wall-time limit"
    assert _not_kept_up("duration", row(ticks=0), 500.0, 0.001, 2.0) == "no deadline statistics (no ticks logged)"


def test_the_in_process_loop_flies_the_same_controller_the_lockstep_run_gets():
    from hil.bench.loop import inprocess_loop, loop_controller

    spec, name = loop_controller()
    assert name == "examples/pd_hover.py:PDHover" and spec.endswith("examples/pd_hover.py:PDHover")
    r = inprocess_loop((1.0, -0.5, 0.5, 0, 0, 0, 0, 0, 0, 0), 0.2, spec)
    assert r["ticks"] == 10 and r["loop_wall_s"] > 0 and r["loop_real_time_factor"] > 0


def test_the_raw_zenoh_floor_is_one_round_trip_per_measurement():
    from hil.bench.transport import raw_zenoh_round_trips_ns

    rtts = raw_zenoh_round_trips_ns(n=20, warmup=5)
    assert len(rtts) == 20 and all(t > 0 for t in rtts)
