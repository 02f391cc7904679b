"""A real rig's CAN bus, as far as this machine can show it: a bus the launcher does not run.

On a rig both hosts sit on one physical bus, each with its own adapter (``socketcan`` on
``can0``); the launcher then starts no virtual bus, there is no capture, and the bus report
is built from both ends' own recordings (``bus-plant.log``, ``bus-controller.log``,
:mod:`transport.can_link`, :func:`hil.logs.bus.merged_wire`). This kernel has no vcan or
vxcan, so a socketcan bus cannot be made here (:func:`test_a_socketcan_rig`, skipped with the
reason). The same path is flown with a socketcand bus someone else runs (``can_port``): a
:class:`~transport.vbus.VirtualCanBus` the test starts stands for the physical bus, both ends
attach to it as their own adapters, and its own capture is what the ends' merged view must
equal. A foreign python-can node on that bus sends frames the whole time both ends listen.
"""

from __future__ import annotations

import collections
import json
import subprocess
import threading
import time
from pathlib import Path

import can
import pytest

from hil import logs
from hil.lifecycle.pair import launch
from hil.config import RunConfig
from hil.logs.bus import merged_wire
from transport.can_codec import account, default_codec, frame_crc
from transport.vbus import VirtualCanBus

PD = "examples.pd_hover:PDHover"
START = (1.0, -0.5, 0.5, 0, 0, 0, 0, 0, 0, 0)
UNKNOWN_ID = 0x7A0  # an ID the run's DBC does not define


def cfg(**kw) -> RunConfig:
    base = dict(task="cargo", controller=PD, mode="lockstep", rate_hz=50.0, duration_s=4.0, link="can", start_state=START,
                seed=3, realtime_sched=False)
    base.update(kw)
    return RunConfig(**base)


def foreign_frames() -> list[can.Message]:
    """30 frames of another node: 10 on an ID the DBC does not define, and 10 State headers
    and 10 Command headers laid out by the DBC with a valid CRC that no run key sealed (what
    a second rig or a replaying tool would send)."""
    codec = default_codec()
    out = [can.Message(arbitration_id=UNKNOWN_ID, data=bytes([0xF0, k, 0, 0, 0, 0, 0, 0]), is_extended_id=False)
           for k in range(10)]
    for hdr in (codec.state.hdr_id, codec.command.hdr_id):
        for k in range(10):
            first7 = bytes([k, 0x10 + k, 0, 0, 0, 0, k & 0x0F])
            out.append(can.Message(arbitration_id=hdr, data=first7 + bytes([frame_crc(hdr, first7)]), is_extended_id=False))
    return out


class ForeignNode(threading.Thread):
    """A python-can client of the bus at ``host:port`` that, once the run's two ends have
    joined (three nodes on the channel, bounded wait), sends :func:`foreign_frames`."""

    def __init__(self, host: str, port: int, nodes, wait_s: float = 120.0) -> None:
        super().__init__(name="foreign-node", daemon=True)
        self.bus = can.Bus(interface="socketcand", host=host, port=port, channel="vcan0", tcp_tune=True)
        self.nodes, self.wait_s = nodes, wait_s
        self.sent = 0
        self.error: str | None = None
        self.ends_stopped_first = False

    def run(self) -> None:
        try:
            deadline = time.monotonic() + self.wait_s
            while self.nodes() < 3:
                if time.monotonic() > deadline:
                    self.error = "the run's two ends never joined the bus"
                    return
                time.sleep(0.005)
            time.sleep(0.1)  # past the bus's join grace for the ends
            for msg in foreign_frames():
                if self.nodes() < 3:
                    self.ends_stopped_first = True
                    return
                self.bus.send(msg)
                self.sent += 1
        finally:
            time.sleep(0.2)
            self.bus.shutdown()


def foreign_main(host: str, port: int, wait_s: float = 120.0) -> int:
    """A foreign node as a process of its own (``python -c``, e.g. in a network namespace):
    once it has seen a State and a Command frame (both ends are flying), it sends
    :func:`foreign_frames`; prints how many it sent."""
    codec = default_codec()
    bus = can.Bus(interface="socketcand", host=host, port=port, channel="vcan0", tcp_tune=True)
    try:
        seen: set[int] = set()
        deadline = time.monotonic() + wait_s
        while not {codec.state.hdr_id, codec.command.hdr_id} <= seen and time.monotonic() < deadline:
            msg = bus.recv(0.5)
            if msg is not None:
                seen.add(msg.arbitration_id)
        sent = 0
        if {codec.state.hdr_id, codec.command.hdr_id} <= seen:
            for msg in foreign_frames():
                bus.send(msg)
                sent += 1
        print(f"foreign node sent {sent}", flush=True)
        time.sleep(0.2)
    finally:
        bus.shutdown()
    return 0


def capture_frames(path: Path) -> list[tuple[int, bool, bytes]]:
    return [(m.arbitration_id, m.is_extended_id, bytes(m.data)) for m in can.LogReader(str(path))
            if not (m.is_error_frame or m.is_remote_frame)]


def check_against_the_bus(out: Path, wire_frames: list, wire_stats_frames: int, foreign_sent: int) -> dict:
    """The run folder's bus report (from both ends' logs) against the bus's own capture."""
    assert not (out / "bus.log").exists() and not (out / "vbus.json").exists()  # the launcher ran no bus
    assert (out / "bus-plant.log").is_file() and (out / "bus-controller.log").is_file()
    m = json.loads((out / "metrics.json").read_text())["bus"]
    assert m["source"] == "ends' logs"
    assert m["frames"] == len(wire_frames) == wire_stats_frames
    run = logs.load(out)
    merged = merged_wire(run)
    got = collections.Counter(zip(merged["can_id"], merged["extended"], merged["data"]))
    assert got == collections.Counter((i, e, d.hex()) for i, e, d in wire_frames)
    key = bytes.fromhex(json.loads((out / "ports.json").read_text())["key"])
    judged = account(wire_frames, key)  # the bus's own capture, judged as a capture is
    for k in ("ours", "foreign", "replayed", "corrupt"):
        assert m[f"frames_{k}"] == judged[k], k
    assert m["frames_foreign"] == foreign_sent == 30 and m["frames_ours"] > 0
    # both ends were attached while the foreign node sent: a frame one end alone saw came
    # before the other attached or after it left, never lost on the wire
    assert sum(m["seen_by"].values()) == m["frames"]
    assert set(m["one_end_why"]) <= {"before the other attached", "after the other left"}, m["one_end_why"]
    assert m["by_sender"]["others"] == foreign_sent
    # the keyed CRCs refused the foreign node's frames at both ends, and nothing else
    for role in ("plant", "controller"):
        stats = run.meta[f"{role}_header"]["link_stats"]
        assert stats["rejected"].get("foreign") == 10, (role, stats["rejected"])
        assert stats["record"]["dropped"] == 0 and stats["record"]["file"] == f"bus-{role}.log"
    text = (out / "report.md").read_text()
    assert "built from both ends' logs (bus-plant.log and bus-controller.log), not from a bus capture" in text
    return m


@pytest.mark.parametrize("mode", ["lockstep", "realtime"])
def test_a_bus_the_launcher_does_not_run_is_reported_from_both_ends_logs(tmp_path, mode):
    wire = tmp_path / "wire.log"
    with VirtualCanBus(port=0, capture=wire) as vbus:  # "the physical bus": someone else's
        foreign = ForeignNode("127.0.0.1", vbus.port, lambda: vbus.stats()["channels"].get("vcan0", {}).get("nodes", 0))
        foreign.start()
        r = launch(cfg(mode=mode, can_port=vbus.port), tmp_path / "run", plots=False)
        foreign.join(30)
    assert r.ok, r.child_error
    assert foreign.error is None and not foreign.ends_stopped_first and foreign.sent == 30
    stats = vbus.stats()["channels"]["vcan0"]
    check_against_the_bus(tmp_path / "run", capture_frames(wire), stats["frames"], foreign.sent)


def test_a_lockstep_run_on_a_bus_of_its_own_flies_as_on_the_launchers(tmp_path):
    """Recording changes nothing the run does: the same lockstep run, on the launcher's own
    virtual bus and on one someone else runs, leaves the same states and inputs."""
    from tests.hil.runfolder import sim
    import pandas as pd

    own = logs.load(launch(cfg(), tmp_path / "own", plots=False).run_dir)
    with VirtualCanBus(port=0) as vbus:
        other = logs.load(launch(cfg(can_port=vbus.port), tmp_path / "other", plots=False).run_dir)
    for name, want in sim(own).items():
        pd.testing.assert_frame_equal(sim(other)[name], want, check_exact=True)
    assert (tmp_path / "own" / "bus.log").is_file() and not (tmp_path / "own" / "bus-plant.log").exists()
    # the same frames on both wires, judged the same way
    a = json.loads((tmp_path / "own" / "metrics.json").read_text())["bus"]
    b = json.loads((tmp_path / "other" / "metrics.json").read_text())["bus"]
    assert a["source"] == "bus capture" and b["source"] == "ends' logs"
    assert a["frames_ours"] == b["frames_ours"] and a["frames_foreign"] == b["frames_foreign"] == 0


def test_a_frame_only_one_end_saw_is_said_so(tmp_path):
    """A foreign frame sent after the controller left is on the plant's log alone: the merged
    view keeps it once and says why the other end has none."""
    with VirtualCanBus(port=0) as vbus:
        out = tmp_path / "run"
        launch(cfg(duration_s=1.0, can_port=vbus.port), out, plots=False, report=False)
    run = logs.load(out)
    before = merged_wire(run)
    n = len(before)
    # what a plant that stayed on the bus after the controller left would have logged
    late = max(before["t_s"]) + 5.0
    with open(out / "bus-plant.log", "a") as f:
        f.write(f"({late:.6f}) vcan0 {UNKNOWN_ID:03X}#0102030405060708 R\n")
    wire = merged_wire(logs.load(out))
    assert len(wire) == n + 1
    row = wire.iloc[-1]
    assert row["seen_by"] == "plant" and row["sender"] == "" and row["why"] == "after the other left"
    assert list(wire.iloc[:-1]["seen_by"]) == list(before["seen_by"])  # the others as they were


def test_a_socketcan_rig():
    """Two adapters on one physical bus need a socketcan interface: a kernel vcan (or a vxcan
    pair across two namespaces). This kernel has neither."""
    r = subprocess.run(["ip", "link", "add", "hilvcan0", "type", "vcan"], capture_output=True, text=True, timeout=10)
    if r.returncode != 0:
        pytest.skip("no socketcan bus here: `ip link add ... type vcan` says " + (r.stderr.strip() or f"exit {r.returncode}")
                    + "; a socketcan rig is flown the same way as the socketcand bus of the other tests")
    try:
        out = Path("/tmp") / f"hil-socketcan-{time.monotonic_ns()}"
        subprocess.run(["ip", "link", "set", "hilvcan0", "up"], check=True, timeout=10)
        r = launch(cfg(can_interface="socketcan", can_channel="hilvcan0"), out, plots=False)
        assert r.ok, r.child_error
        m = json.loads((out / "metrics.json").read_text())["bus"]
        assert m["source"] == "ends' logs" and m["frames_ours"] > 0 and m["seen_by"]["both"] == m["frames"]
    finally:
        subprocess.run(["ip", "link", "del", "hilvcan0"], capture_output=True, timeout=10)


def test_on_link_both_the_controller_end_records_only_what_it_sends(tmp_path):
    """``--link both``: commands over CAN, states over Zenoh; the controller end never reads
    the bus, so the foreign node's frames are on the plant's log alone, and said so."""
    wire = tmp_path / "wire.log"
    with VirtualCanBus(port=0, capture=wire) as vbus:
        foreign = ForeignNode("127.0.0.1", vbus.port, lambda: vbus.stats()["channels"].get("vcan0", {}).get("nodes", 0))
        foreign.start()
        r = launch(cfg(link="both", can_port=vbus.port), tmp_path / "run", plots=False)
        foreign.join(30)
    assert r.ok, r.child_error
    assert foreign.sent == 30 and not foreign.ends_stopped_first
    m = json.loads((tmp_path / "run" / "metrics.json").read_text())["bus"]
    frames = capture_frames(wire)
    assert m["source"] == "ends' logs" and m["frames"] == len(frames) == vbus.stats()["channels"]["vcan0"]["frames"]
    assert m["by_sender"] == {"plant": 0, "controller": m["frames"] - 30, "others": 30}
    assert m["seen_by"]["plant"] == 30 and m["one_end_why"] == {"the other only sends": 30}
    assert m["frames_foreign"] == 30 and m["frames_ours"] == m["frames"] - 30 - m["frames_replayed"]
    rejected = logs.load(tmp_path / "run").meta["plant_header"]["link_stats"]["can"]["rejected"]
    assert rejected.get("foreign") == 10  # the unkeyed Command headers; the State ones are the wrong direction


def test_a_frame_the_other_end_missed_while_attached_is_lost_on_the_wire(tmp_path):
    with VirtualCanBus(port=0) as vbus:
        out = tmp_path / "run"
        launch(cfg(duration_s=1.0, can_port=vbus.port), out, plots=False, report=False)
    before = merged_wire(logs.load(out))
    lines = (out / "bus-controller.log").read_text().splitlines(keepends=True)
    k = next(i for i, ln in enumerate(lines) if ln.rstrip().endswith(" R") and i > len(lines) // 2)
    (out / "bus-controller.log").write_text("".join(lines[:k] + lines[k + 1:]))  # the controller never got it
    wire = merged_wire(logs.load(out))
    assert len(wire) == len(before)  # the frame is still on the wire: the plant sent it
    lost = wire[wire["why"] == "lost on the wire"]
    assert (before["why"] == "lost on the wire").sum() == 0 and len(lost) == 1
    assert lost.iloc[0]["seen_by"] == "plant" and lost.iloc[0]["sender"] == "plant"
    assert (wire["seen_by"] == "both").sum() == (before["seen_by"] == "both").sum() - 1


@pytest.mark.parametrize("fields, named", [
    (dict(can_host="10.0.0.5"), "can_host='10.0.0.5': names a socketcand bus the launcher does not run; expected can_port too"),
    (dict(can_host="tcp/10.0.0.5", can_port=29536), "can_host='tcp/10.0.0.5': expected an IPv4 address or host name"),
])
def test_a_bus_host_without_its_port_or_malformed_is_refused(fields, named):
    from hil.config import ConfigError

    with pytest.raises(ConfigError) as exc:
        cfg(**fields)
    assert named in str(exc.value)


def test_dronecan_frames_from_both_ends_logs_are_judged_as_a_capture_is(tmp_path):
    """Under DroneCAN (multi-frame transfers, NodeStatus from both nodes, bursts of equal
    frames while the controller starts) the merged view is still the bus's capture, and it
    is judged the same way."""
    from transport.dronecan.profile import account as dronecan_account

    wire = tmp_path / "wire.log"
    with VirtualCanBus(port=0, capture=wire) as vbus:
        r = launch(cfg(policy="zero", controller=None, can_profile="dronecan", mode="realtime", rate_hz=100.0,
                       duration_s=2.0, can_port=vbus.port), tmp_path / "run", plots=False)
    assert r.ok, r.child_error
    out = tmp_path / "run"
    m = json.loads((out / "metrics.json").read_text())["bus"]
    frames = capture_frames(wire)
    assert m["source"] == "ends' logs" and m["frames"] == len(frames) == vbus.stats()["channels"]["vcan0"]["frames"]
    merged = merged_wire(logs.load(out))
    assert collections.Counter(zip(merged["can_id"], merged["data"])) == collections.Counter((i, d.hex()) for i, _, d in frames)
    key = bytes.fromhex(json.loads((out / "ports.json").read_text())["key"])
    judged = dronecan_account(iter(frames), key, (10, 20))
    for k in ("ours", "foreign", "replayed", "corrupt"):
        assert m[f"frames_{k}"] == judged[k], k
    assert m["frames_corrupt"] == 0 and m["frames_ours"] > 0
    assert set(m["one_end_why"]) <= {"before the other attached", "after the other left"}, m["one_end_why"]


def test_the_other_hosts_clock_is_put_on_the_launchers_by_the_session_estimate(tmp_path):
    """A controller whose host's clock reads 5 s ahead: its recording and its log lines are
    5 s ahead too, and the session's four-timestamp exchanges (``clock_sync.json``) say so.
    The merged view pairs the same frames as on one clock; without the exchanges it cannot
    (5 s is beyond the pairing window), so the estimate is what makes it."""
    import re

    with VirtualCanBus(port=0) as vbus:
        out = tmp_path / "run"
        launch(cfg(duration_s=1.0, can_port=vbus.port), out, plots=False, report=False)
    one_clock = merged_wire(logs.load(out))
    ahead = 5.0
    lines = (out / "bus-controller.log").read_text().splitlines(keepends=True)
    (out / "bus-controller.log").write_text("".join(re.sub(r"^\(([0-9.]+)\)", lambda m: f"({float(m[1]) + ahead:.6f})", ln)
                                                    for ln in lines))
    text = (out / "controller.log").read_text()
    (out / "controller.log").write_text(re.sub(r"t_mono ([0-9.]+) s", lambda m: f"t_mono {float(m[1]) + ahead:.6f} s", text))
    t0 = int(one_clock["t_s"].iloc[0] * 1e9)
    rows = [{"node": "controller", "t1_ns": t0 + k * 10**9, "t2_ns": t0 + k * 10**9 + int(ahead * 1e9) + 50_000,
             "t3_ns": t0 + k * 10**9 + int(ahead * 1e9) + 60_000, "t4_ns": t0 + k * 10**9 + 110_000} for k in range(8)]
    (out / "clock_sync.json").write_text(json.dumps(rows))
    two_clocks = merged_wire(logs.load(out))
    assert list(two_clocks["seen_by"]) == list(one_clock["seen_by"]) and (two_clocks["seen_by"] == "both").mean() > 0.9
    assert abs(two_clocks.attrs["shift_s"]) < 0.01
    (out / "clock_sync.json").unlink()
    assert (merged_wire(logs.load(out))["seen_by"] == "both").sum() == 0
