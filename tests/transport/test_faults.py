"""Fault configuration parsing and the send-side injector."""

from __future__ import annotations

import threading
import time

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from transport.faults import FaultConfig, FaultInjector, Transmission, format_faults, parse_faults


def test_parse_the_documented_example():
    cfg = parse_faults("latency=2ms,jitter=1ms,drop=0.01,duplicate=0.01,reorder=0.01,corrupt=0.001")
    assert cfg == FaultConfig(latency_s=0.002, jitter_s=0.001, drop=0.01, duplicate=0.01, reorder=0.01, corrupt=0.001)
    assert cfg.active and cfg.needs_delay_thread


def test_parse_units_percent_seed_and_empty():
    assert parse_faults("latency=500us, drop=5%").latency_s == pytest.approx(5e-4)
    assert parse_faults("drop=5%").drop == pytest.approx(0.05)
    assert parse_faults("jitter=0").jitter_s == 0
    assert parse_faults("", seed=4) == FaultConfig(seed=4)
    assert parse_faults(None) == FaultConfig()
    assert parse_faults("none") == FaultConfig()
    assert parse_faults("drop=0.1,seed=9", seed=4).seed == 9
    assert not FaultConfig().active


@pytest.mark.parametrize("spec, match", [
    ("lag=2ms", "unknown key 'lag'"),
    ("latency=2", "give a unit"),
    ("latency=fast", "latency='fast'"),
    ("drop=1.5", "drop='1.5'"),
    ("drop=lots", "drop='lots'"),
    ("drop", "expected key=value"),
    ("drop=0.1,drop=0.2", "given twice"),
    ("seed=-1", "seed=-1"),
    ("latency=2h", "latency='2h'"),
    ("latency=120s", "latency_s=120.0"),
])
def test_bad_specs_name_the_key_or_value(spec, match):
    with pytest.raises(ValueError, match=match):
        parse_faults(spec)


def test_config_validation():
    with pytest.raises(ValueError, match="drop=-0.1"):
        FaultConfig(drop=-0.1)
    with pytest.raises(ValueError, match="latency_s=nan"):
        FaultConfig(latency_s=float("nan"))
    with pytest.raises(ValueError, match="seed=1.5"):
        FaultConfig(seed=1.5)


@settings(max_examples=50, deadline=None)
@given(st.builds(FaultConfig, latency_s=st.sampled_from([0.0, 0.002, 0.0005]), jitter_s=st.sampled_from([0.0, 0.001]),
                 drop=st.sampled_from([0.0, 0.01, 0.5]), duplicate=st.sampled_from([0.0, 0.25]),
                 reorder=st.sampled_from([0.0, 0.125]), corrupt=st.sampled_from([0.0, 0.001]),
                 seed=st.integers(0, 99)))
def test_format_round_trips(cfg):
    assert parse_faults(format_faults(cfg)) == cfg


def collect(cfg: FaultConfig, n: int, stream: str = "s"):
    out = []
    lock = threading.Lock()

    def transmit(item, corrupt):
        with lock:
            out.append((time.monotonic_ns(), Transmission(item, corrupt)))

    inj = FaultInjector(cfg, transmit, stream=stream)
    sent_at = {}
    for k in range(n):
        sent_at[k] = time.monotonic_ns()
        inj.submit(k)
    inj.close()
    return inj, out, sent_at


def test_no_faults_transmits_inline_in_order():
    inj, out, _ = collect(FaultConfig(), 50)
    assert [tx.item for _, tx in out] == list(range(50))
    assert all(tx.corrupt is None for _, tx in out)
    assert inj._thread is None


def test_counts_match_what_was_transmitted():
    cfg = FaultConfig(drop=0.1, duplicate=0.1, corrupt=0.1, seed=5)
    inj, out, _ = collect(cfg, 2000)
    c = inj.counts
    items = [tx.item for _, tx in out]
    assert len(set(items)) == 2000 - c["fault_dropped"]
    copies = [(a, b) for (_, a), (_, b) in zip(out, out[1:]) if a.item == b.item]
    assert len(copies) == c["fault_duplicated"]
    assert all(b.corrupt is None for a, b in copies)  # a duplicate is a clean copy right after its original
    assert sum(tx.corrupt is not None for _, tx in out) == c["fault_corrupted"]
    for name in ("fault_dropped", "fault_duplicated", "fault_corrupted"):
        assert 120 < c[name] < 290  # ~200 expected at p = 0.1


def test_same_seed_same_faults_and_probabilities_do_not_shift_each_other():
    a = collect(FaultConfig(drop=0.2, seed=11), 500)[1]
    b = collect(FaultConfig(drop=0.2, seed=11), 500)[1]
    c = collect(FaultConfig(drop=0.2, duplicate=0.3, seed=11), 500)[1]
    d = collect(FaultConfig(drop=0.2, seed=12), 500)[1]
    kept = lambda out: list(dict.fromkeys(tx.item for _, tx in out))  # noqa: E731  (duplicates removed)
    assert kept(a) == kept(b) == kept(c)  # adding duplicates does not change which are dropped
    assert kept(a) != kept(d)
    other_stream = collect(FaultConfig(drop=0.2, seed=11), 500, stream="t")[1]
    assert kept(other_stream) != kept(a)  # each direction of a link draws its own faults


def test_latency_and_jitter_delay_without_reordering():
    cfg = FaultConfig(latency_s=0.003, jitter_s=0.002, seed=2)
    inj, out, sent_at = collect(cfg, 40)
    assert [tx.item for _, tx in out] == list(range(40))
    delays = [t - sent_at[tx.item] for t, tx in out]
    assert min(delays) >= 1_000_000  # latency - jitter
    assert inj.counts["fault_delayed"] == 40


def test_reorder_swaps_with_the_next_message():
    inj, out, _ = collect(FaultConfig(reorder=0.2, seed=1), 300)
    items = [tx.item for _, tx in out]
    assert sorted(items) == list(range(300))
    swaps = [(a, b) for a, b in zip(items, items[1:]) if b < a]
    assert len(swaps) == inj.counts["fault_reordered"] > 20
    assert all(a - b == 1 for a, b in swaps)  # adjacent swaps only


def test_a_held_message_is_released_without_a_successor():
    out = []
    inj = FaultInjector(FaultConfig(reorder=1.0, reorder_hold_s=0.02), lambda item, corrupt: out.append(item), stream="x")
    inj.submit("only")
    t_end = time.monotonic() + 5
    while not out and time.monotonic() < t_end:
        time.sleep(0.005)
    inj.close()
    assert out == ["only"] and inj.counts["fault_reordered"] == 0


def test_transmit_errors_are_counted_not_raised():
    def broken(item, corrupt):
        raise OSError("socket gone")

    inj = FaultInjector(FaultConfig(), broken, stream="x")
    inj.submit(1)
    assert inj.counts["transmit_errors"] == 1


def test_channel_faults_refuse_a_key_given_twice_for_one_direction():
    from transport.faults import parse_channel_faults

    for spec, key in (("drop=0.1,drop=0.2", "'drop'"), ("cmd.latency=1ms,cmd.latency=2ms", "'cmd.latency'")):
        with pytest.raises(ValueError, match=f"key {key} given twice"):
            parse_channel_faults(spec)
    both = parse_channel_faults("drop=0.1,state.drop=0.3")  # a prefixed key overrides the shared one: not twice
    assert (both.state.drop, both.command.drop) == (0.3, 0.1)
