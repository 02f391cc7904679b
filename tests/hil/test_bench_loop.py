"""`hil bench loop`'s verdict of whether a realtime run kept up with its rate."""

from __future__ import annotations

from hil.bench.loop import _not_kept_up


def row(ticks=5000, miss=0.0, lost=0, p99=700.0):
    return {"ticks": ticks, "deadline_miss_rate": miss, "lost_messages": lost, "latency_us": {"p99": p99}}


def test_a_run_within_all_three_limits_kept_up():
    assert _not_kept_up("completed", row(), 500.0, 0.001, 2.0) == ""


def test_a_saturated_bus_meets_its_deadlines_but_did_not_keep_up():
    # measured on the virtual CAN bus at 1 kHz: no deadline misses, commands 0.8 s late, 5,352 lost
    why = _not_kept_up("completed", row(ticks=10000, lost=5352, p99=796316.0), 1000.0, 0.001, 2.0)
    assert why == "5352 lost messages in 10000 ticks > 0.1%"
    assert "latency p99 796316 µs > 2 periods (2000 µs)" == _not_kept_up(
        "completed", row(ticks=10000, p99=796316.0), 1000.0, 0.001, 2.0)


def test_misses_stops_and_missing_statistics_are_named():
    assert _not_kept_up("completed", row(miss=0.01), 500.0, 0.001, 2.0) == "deadline-miss rate 1.000% > 0.1%"
    assert _not_kept_up("timeout", row(), 500.0, 0.001, 2.0) == "the run stopped by timeout"
    assert _not_kept_up("completed", row(ticks=0), 500.0, 0.001, 2.0) == "no deadline statistics (no ticks logged)"


def test_the_in_process_loop_flies_the_same_controller_the_lockstep_run_gets():
    from hil.bench.loop import flight_config, inprocess_loop, loop_controller

    spec, name = loop_controller()
    assert name == "examples/pd_hover.py:PDHover" and spec.endswith("examples/pd_hover.py:PDHover")
    start = (1.0, -0.5, 0.5, 0, 0, 0, 0, 0, 0, 0)
    cfg, params, name = flight_config("pd-hover", start, 0.2)
    assert cfg.controller == spec and params is None and cfg.link is None  # the bench sets the link per run
    r = inprocess_loop(start, 0.2, cfg, params)
    assert r["ticks"] == 10 and r["loop_wall_s"] > 0 and r["loop_real_time_factor"] > 0


def test_the_convex_sum_flight_flies_the_learned_policy_in_process():
    from hil.bench.loop import flight_config, inprocess_loop

    start = (1.0, -0.5, 0.5, 0, 0, 0, 0, 0, 0, 0)
    cfg, params, name = flight_config("convex-sum", start, 0.2)
    assert cfg.policy == "convex-sum" and cfg.controller is None and "theta" in str(params)
    r = inprocess_loop(start, 0.2, cfg, params)
    assert r["ticks"] == 10 and r["loop_real_time_factor"] > 0


def test_the_raw_floors_are_one_round_trip_per_measurement():
    from hil.bench.transport import raw_shm_round_trips_ns, raw_zenoh_round_trips_ns

    for measure in (raw_zenoh_round_trips_ns, raw_shm_round_trips_ns):
        rtts = measure(n=20, warmup=5)
        assert len(rtts) == 20 and all(t > 0 for t in rtts)


def test_bad_flight_or_link_names_are_refused(tmp_path):
    import subprocess
    import sys

    for args, named in ((["--flights", "loop-the-loop"], "--flights loop-the-loop: expected some of convex-sum, pd-hover"),
                        (["--lockstep-links", "tcp"], "--lockstep-links tcp: expected some of zenoh, can, both, shm")):
        r = subprocess.run([sys.executable, "-m", "hil", "bench", "loop", "--links", "", *args], cwd=tmp_path,
                           capture_output=True, text=True, timeout=120)
        assert r.returncode == 2 and named in r.stderr, r.stderr
