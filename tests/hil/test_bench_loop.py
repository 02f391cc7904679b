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
                        (["--lockstep-links", "tcp"], "--lockstep-links tcp: expected some of zenoh, can, both, shm"),
                        (["--rates", "x"], "--rates 'x': expected control rates in Hz"),
                        (["--rates", "0"], "--rates '0': expected control rates in Hz"),
                        (["--seconds", "-1"], "--seconds -1.0: expected a number > 0")):
        r = subprocess.run([sys.executable, "-m", "hil", "bench", "loop", "--links", "", *args], cwd=tmp_path,
                           capture_output=True, text=True, timeout=120)
        assert r.returncode == 2 and named in r.stderr, r.stderr


SMALLEST = ["bench", "loop", "--links", "zenoh", "--rates", "100", "--seconds", "0.5", "--lockstep-duration", "0.3",
            "--repeat", "1"]


def test_a_bench_loop_run_leaves_nothing_in_the_temp_folder(tmp_path):
    import os
    import subprocess
    import sys

    tmp = tmp_path / "tmp"
    tmp.mkdir()
    done = subprocess.run([sys.executable, "-m", "hil", *SMALLEST], capture_output=True, text=True, timeout=300,
                          env={**os.environ, "TMPDIR": str(tmp)})
    assert done.returncode == 0, done.stderr
    assert "highest sustained rate" in done.stdout and "run folders:" not in done.stdout
    assert list(tmp.iterdir()) == []


def test_the_scratch_folder_goes_on_an_error_and_on_ctrl_c_and_stays_with_keep(tmp_path, monkeypatch):
    import tempfile

    import pytest

    from hil import cli
    from hil.bench import loop

    tmp = tmp_path / "tmp"
    tmp.mkdir()
    monkeypatch.setattr(tempfile, "tempdir", str(tmp))
    seen = []

    def fails(root, *a, exc=RuntimeError):
        (root / "lockstep-0").mkdir(parents=True)  # a run folder was being written
        seen.append(root)
        raise exc("stopped here")

    monkeypatch.setattr(loop, "lockstep_vs_inprocess", fails)
    with pytest.raises(RuntimeError, match="stopped here"):
        cli.main(["bench", "loop", "--links", ""])
    assert seen[-1].parent.parent == tmp and list(tmp.iterdir()) == []  # the scratch folder held a flight's folder
    monkeypatch.setattr(loop, "lockstep_vs_inprocess", lambda root, *a: fails(root, exc=KeyboardInterrupt))
    assert cli.main(["bench", "loop", "--links", ""]) != 0  # the CLI's Ctrl-C exit
    assert seen[-1].parent.parent == tmp and list(tmp.iterdir()) == []  # the scratch folder held a flight's folder
    kept = tmp_path / "kept"
    monkeypatch.setattr(loop, "lockstep_vs_inprocess", fails)
    with pytest.raises(RuntimeError):
        cli.main(["bench", "loop", "--links", "", "--keep", str(kept)])
    assert (seen[-1] / "lockstep-0").is_dir() and seen[-1].parent == kept


def test_ctrl_c_in_the_middle_of_a_run_leaves_nothing_in_the_temp_folder(tmp_path):
    import os
    import signal
    import subprocess
    import sys
    import time

    tmp = tmp_path / "tmp"
    tmp.mkdir()
    args = [a if a != "0.5" else "20" for a in SMALLEST]  # a realtime run long enough to be interrupted
    proc = subprocess.Popen([sys.executable, "-m", "hil", *args], env={**os.environ, "TMPDIR": str(tmp)},
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        for _ in range(600):  # until the run's processes are writing their logs (at most 60 s)
            if list(tmp.glob("hil-bench-loop-*/zenoh-100/plant.log")):
                break
            time.sleep(0.1)
        assert list(tmp.glob("hil-bench-loop-*/zenoh-100/plant.log")), "the run never started"
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 130 and "interrupted" in err
    assert list(tmp.iterdir()) == []
