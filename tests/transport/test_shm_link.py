"""The shared-memory link (transport.shm_link): what is particular to it. The fault and round-trip
tests every link passes run on shm too, in test_links.py and tests/hil/test_channel_lockstep.py.

Hygiene: services named per run, two runs at once apart, a killed run's segments removed by the
next link opened on the host, an oversize message refused and counted, /dev/shm checked with one
line, iceoryx2's chatter off the terminal; and the bounded wait: a receiver blocks, never spins.
"""

from __future__ import annotations

import dataclasses
import os
import signal
import subprocess
import sys
import threading
import time
import uuid

import pytest

from tests.transport.peers import wait_for
from transport.faults import FaultConfig
from transport.links import LinkConfig, ShmConfig, open_link
from transport.messages import Command, MessageError, State
from transport.shm_link import check_shm, keys
from transport.zenoh_codec import encode, encoded_size


def cfg_for(rig: str | None = None, **shm) -> LinkConfig:
    return LinkConfig(kind="shm", rig=rig or f"t{uuid.uuid4().hex[:10]}", shm=ShmConfig(**shm), key=b"k" * 16)


def state(seq: int, n: int = 10) -> State:
    return State(seq=seq, t_mono_ns=time.monotonic_ns(), t_sim_ns=seq, x=tuple(0.25 * i + seq for i in range(n)))


def first(link, timeout_s: float = 10.0):
    t_end = time.monotonic() + timeout_s
    while time.monotonic() < t_end:
        msg = link.recv(timeout_s=0.1)
        if msg is not None:
            return msg
    return None


def shm_files() -> set[str]:
    return {f for f in os.listdir("/dev/shm") if f.startswith("iox2_")}


def test_both_directions_carry_the_zenoh_payload_exactly():
    cfg = cfg_for()
    with open_link(cfg, role="plant") as plant, open_link(cfg, role="controller") as ctrl:
        sent = state(1)
        plant.send(sent)
        got = first(ctrl)
        assert got == sent  # float64 exact, as over Zenoh
        ctrl.send(Command(seq=0, t_mono_ns=1, state_seq=1, u=(0.5, -1.0)))
        assert first(plant).u == (0.5, -1.0)
        p, c = plant.stats(), ctrl.stats()
    assert p["kind"] == c["kind"] == "shm"
    assert p["bytes_transmitted"] == len(encode(sent, cfg.key)) == encoded_size(10)
    assert p["received"] == 1 and c["received"] == 1 and p["rejected_total"] == c["rejected_total"] == 0


def test_a_message_larger_than_the_segment_is_refused_and_counted_never_truncated():
    cfg = cfg_for(segment_bytes=encoded_size(3))
    with open_link(cfg, role="plant") as plant, open_link(cfg, role="controller") as ctrl:
        with pytest.raises(MessageError, match=r"State 5: 116 bytes, larger than the shm segment's 60"):
            plant.send(state(5))
        plant.send(state(6, n=3))  # one that fits still goes
        got = first(ctrl)
        assert got is not None and got.seq == 6 and len(got.x) == 3
        assert ctrl.recv(timeout_s=0.05) is None  # the refused one never went, not even cut short
        stats = plant.stats()
    assert stats["oversize_refused"] == 1 and stats["sent"] == 1 and stats["transmitted"] == 1


def test_what_the_run_key_did_not_sign_is_refused_as_foreign():
    cfg = cfg_for()
    other = dataclasses.replace(cfg, key=b"another-run")
    with open_link(cfg, role="plant") as plant, open_link(other, role="controller") as forger:
        forger.send(Command(seq=0, t_mono_ns=1, state_seq=0, u=(9.0,)))  # same services, another key
        assert wait_for(lambda: plant.recv(timeout_s=0.01) is None and plant.stats()["rejected_total"] >= 1, 10)
        assert plant.stats()["rejected"] == {"foreign": 1} and plant.stats()["received"] == 0


def test_two_runs_at_once_never_see_each_other():
    a, b = cfg_for(), cfg_for()
    assert keys(a.rig) != keys(b.rig)
    with open_link(a, role="plant") as pa, open_link(a, role="controller") as ca, \
            open_link(b, role="plant") as pb, open_link(b, role="controller") as cb:
        for k in range(12):  # fewer than a subscriber's buffer (16): none lost to overflow
            pa.send(state(k))
            pb.send(state(1000 + k))
        seen_a = [m.seq for m in iter(lambda: ca.recv(timeout_s=0.2), None)]
        seen_b = [m.seq for m in iter(lambda: cb.recv(timeout_s=0.2), None)]
    assert seen_a == list(range(12)) and seen_b == list(range(1000, 1012))


def test_faults_apply_on_the_sending_side_as_on_zenoh():
    cfg = cfg_for()
    faulty = dataclasses.replace(cfg, faults=FaultConfig(drop=0.3, seed=4))
    with open_link(faulty, role="plant") as plant, open_link(cfg, role="controller") as ctrl:
        for k in range(12):  # fewer than the subscriber's buffer: none lost to overflow
            plant.send(state(k))
        seen = [m.seq for m in iter(lambda: ctrl.recv(timeout_s=0.2), None)]
        stats = plant.stats()
    assert stats["fault_dropped"] >= 1 and len(seen) == 12 - stats["fault_dropped"]


def test_a_waiting_receiver_blocks_after_its_bounded_poll():
    """A long wait with nothing coming costs the waiting thread a small part of its wall time: it
    polls for at most 2 * poll_s, then blocks on the event listener (a spin would cost all of it)."""
    cfg = cfg_for(poll_s=0.001)
    with open_link(cfg, role="controller") as ctrl:
        cpu, wall = [], []

        def wait():
            c0, w0 = time.thread_time(), time.monotonic()
            assert ctrl.recv(timeout_s=0.5) is None
            cpu.append(time.thread_time() - c0)
            wall.append(time.monotonic() - w0)

        t = threading.Thread(target=wait)
        t.start()
        t.join(30)
    assert wall[0] >= 0.5
    assert cpu[0] < 0.25 * wall[0], f"the wait used {cpu[0]:.3f} s of CPU in {wall[0]:.3f} s"


def test_a_wait_ends_at_its_timeout_even_when_the_next_message_is_expected_later():
    """The poll window opens shortly before the next expected message; a wait whose timeout
    comes first must still end at its timeout (a realtime plant's tick depends on it)."""
    cfg = cfg_for()
    with open_link(cfg, role="plant") as plant, open_link(cfg, role="controller") as ctrl:
        for k in range(2):  # two arrivals 0.5 s apart: the next is expected 0.5 s after the second
            plant.send(state(k))
            assert first(ctrl) is not None
            if k == 0:
                time.sleep(0.5)
        t0 = time.monotonic()
        assert ctrl.recv(timeout_s=0.02) is None
        assert time.monotonic() - t0 < 0.3, "the wait ran on towards the expected message, past its timeout"


def test_waits_of_a_few_microseconds_all_end():
    """A wait whose time left rounds to zero must not become the listener's 'no timeout' (it hung
    a realtime plant): many waits of 0.5-5 µs, some of which reach the listener with less than 1 µs."""
    cfg = cfg_for(poll_s=0.0)
    with open_link(cfg, role="controller") as ctrl:
        done = []

        def waits():
            for i in range(3000):
                assert ctrl.recv(timeout_s=0.5e-6 + (i % 10) * 0.5e-6) is None
            done.append(True)

        t = threading.Thread(target=waits, daemon=True)
        t.start()
        t.join(20.0)
        assert done == [True], "a recv with a timeout of a few µs never returned"
        if t.is_alive():
            ctrl.interrupt()  # let the stuck thread go before the link closes


def test_a_signal_during_a_wait_is_not_a_link_failure():
    """A signal (a stop handler's SIGTERM, a debugger attaching) ends the listener's wait early;
    the wait goes on (its handler has run) and ends at its timeout, or with the message."""
    got = []
    old = signal.signal(signal.SIGUSR1, lambda *_: got.append("handled"))
    try:
        cfg = cfg_for(poll_s=0.0)
        with open_link(cfg, role="controller") as ctrl:
            timer = threading.Timer(0.1, os.kill, (os.getpid(), signal.SIGUSR1))
            timer.start()
            t0 = time.monotonic()
            assert ctrl.recv(timeout_s=0.4) is None
            assert time.monotonic() - t0 >= 0.4
            timer.join()
    finally:
        signal.signal(signal.SIGUSR1, old)
    assert got == ["handled"]


def test_the_poll_window_opens_before_the_next_expected_message():
    """With messages every 30 ms, a receiver that starts waiting long before the next one blocks
    first and still gets every message, each on time."""
    cfg = cfg_for(poll_s=0.002)
    with open_link(cfg, role="plant") as plant, open_link(cfg, role="controller") as ctrl:
        stop = threading.Event()

        def paced():
            k = 0
            while not stop.is_set() and k < 15:
                plant.send(state(k))
                k += 1
                time.sleep(0.03)

        t = threading.Thread(target=paced)
        t.start()
        c0 = time.thread_time()
        got = [m.seq for m in iter(lambda: ctrl.recv(timeout_s=1.0), None)]
        cpu = time.thread_time() - c0
        stop.set()
        t.join(10)
    assert got == list(range(15))
    assert cpu < 0.3  # 15 gaps of 30 ms: blocked for most of each (a spin would use ~0.45 s)


def test_a_killed_runs_segments_are_removed_by_the_next_link(tmp_path):
    rig = f"k{uuid.uuid4().hex[:10]}"
    before = shm_files()
    code = ("import sys, time\n"
            "from transport.links import LinkConfig, open_link\n"
            f"link = open_link(LinkConfig(kind='shm', rig={rig!r}), role='plant')\n"
            "print('open', flush=True)\n"
            "time.sleep(60)\n")
    proc = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            cwd=os.path.dirname(os.path.dirname(os.path.dirname(__file__))))
    try:
        assert proc.stdout.readline().strip() == "open"
        left = shm_files() - before
        assert left, "the link made no segment in /dev/shm"
        proc.send_signal(signal.SIGKILL)
        proc.wait(10)
        assert left <= shm_files(), "nothing to clean: the kill left no segment behind"
        with open_link(cfg_for(), role="controller"):  # the next run on the host
            assert not (left & shm_files()), f"left behind: {sorted(left & shm_files())}"
        assert proc.stderr.read() == ""  # iceoryx2's start-up chatter stayed off the terminal
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(10)


def test_missing_or_small_dev_shm_is_one_clear_line(tmp_path):
    with pytest.raises(ConnectionError, match=r"^shared memory: .*/nope is not there .*--link zenoh\)$"):
        check_shm(str(tmp_path / "nope"))
    with pytest.raises(ConnectionError, match=r"^shared memory: .* KiB free, the shm link needs at least"):
        check_shm(str(tmp_path), needed=1 << 60)
    check_shm()  # this machine's /dev/shm is fine


@pytest.mark.parametrize("kwargs, match", [
    ({"segment_bytes": 10}, "shm.segment_bytes=10"),
    ({"poll_s": 1.0}, "shm.poll_s=1.0: expected seconds in"),
    ({"buffer": 0}, "shm.buffer=0"),
])
def test_shm_config_validation(kwargs, match):
    with pytest.raises(ValueError, match=match):
        ShmConfig(**kwargs)
