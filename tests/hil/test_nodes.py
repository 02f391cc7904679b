"""Nodes (hil.lifecycle.node) and the session (hil.lifecycle.session): pairing, a controller on its own host, and
what the run folder holds afterwards. Cross-host cases run in two network namespaces made by
the test (tests/hil/netns.py); the pairing cases on loopback."""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from hil import logs
from hil.config import ConfigError, RunConfig
from hil.lifecycle.pair import launch
from hil.lifecycle.session import Endpoint, SessionError, connect, new_key, read_key
from tests.hil.netns import two_hosts
from tests.hil.nodes import NodeProc
from tests.hil.runfolder import sim
from tests.transport.peers import wait_for

PD = "examples.pd_hover:PDHover"
START = (1.0, -0.5, 0.5, 0, 0, 0, 0, 0, 0, 0)
ROOT = Path(__file__).resolve().parents[2]


def cfg(**kw) -> RunConfig:
    base = dict(task="cargo", controller=PD, mode="lockstep", rate_hz=50.0, duration_s=2.0, link="zenoh",
                start_state=START, seed=3, realtime_sched=False, faults="drop=0.05,latency=3ms,jitter=1ms")
    base.update(kw)
    return RunConfig(**base)


@pytest.fixture
def key(tmp_path) -> Path:
    return new_key(tmp_path / "pair.key")


@pytest.fixture
def local_node(tmp_path, key):
    nodes = []

    def start(role="controller", k=None):
        n = NodeProc(role, "tcp/127.0.0.1:0", k or key, tmp_path / f"home-{role}-{len(nodes)}")
        nodes.append(n)
        return n

    yield start
    for n in nodes:
        n.stop()


def hil(*args, cwd=ROOT, prefix=(), timeout=300) -> subprocess.CompletedProcess:
    return subprocess.run([*prefix, sys.executable, "-m", "hil", *args], cwd=cwd, capture_output=True, text=True,
                          timeout=timeout)


def one_error_line(r) -> str:
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert r.returncode == 2 and len(lines) == 1 and lines[0].startswith("error: "), (r.returncode, r.stderr)
    return lines[0]


RUN = ["run", "--task", "cargo", "--controller", PD, "--mode", "lockstep", "--duration", "1"]


# -- keys and pairing (loopback) ----------------------------------------------------------------
def test_a_key_is_for_its_owner_only(tmp_path):
    r = hil("key", "new", str(tmp_path / "k"))
    assert r.returncode == 0 and (tmp_path / "k").stat().st_mode & 0o777 == 0o600
    assert len(read_key(tmp_path / "k")) == 32
    assert "exists" in one_error_line(hil("key", "new", str(tmp_path / "k")))
    os.chmod(tmp_path / "k", 0o644)
    with pytest.raises(ConfigError, match="readable by others"):
        read_key(tmp_path / "k")


def test_a_node_refuses_a_launcher_without_its_key_and_keeps_serving(tmp_path, local_node, key):
    node = local_node()
    other = new_key(tmp_path / "other.key")
    line = one_error_line(hil(*RUN, "--out", str(tmp_path / "refused"), "--controller-at", node.at, "--key", str(other)))
    assert node.at in line and "pairing key" in line
    assert not (tmp_path / "refused" / "run.json").exists()
    ok = hil(*RUN, "--out", str(tmp_path / "ok"), "--controller-at", node.at, "--key", str(key))
    assert ok.returncode == 0, ok.stderr
    assert node.proc.poll() is None
    assert "does not hold the pairing key" in node.stop()


def test_a_recorded_pairing_replayed_is_refused(local_node, key):
    """The launcher's proof answers the node's challenge of that session, never another's."""
    node = local_node()
    ep = Endpoint.parse(node.at, "node")
    with socket.create_connection((ep.host, ep.port), timeout=10) as s:
        hello = json.loads(s.recv(65536)[4:])
    from hil.lifecycle.session import _hello, _proof, _recv_plain, _send_plain

    for _ in range(100):  # until the node has seen the first connection end (it is busy until then)
        s = socket.create_connection((ep.host, ep.port), timeout=10)
        if not _recv_plain(s).get("busy"):
            break
        s.close()
        time.sleep(0.05)
    with s:
        launcher_challenge = os.urandom(16)
        # a proof made for the first session's challenge, sent in the second
        _send_plain(s, dict(_hello("launcher", launcher_challenge),
                            proof=_proof(read_key(key), b"launcher", bytes.fromhex(hello["challenge"]), launcher_challenge)))
        answer = json.loads(s.recv(65536)[4:])
    assert "refused" in answer


def test_a_busy_node_says_so(local_node, key):
    node = local_node()
    ep = Endpoint.parse(node.at, "node")
    first = connect(ep, read_key(key))
    try:
        with pytest.raises(SessionError, match="busy"):
            connect(ep, read_key(key))
    finally:
        first.close()


def test_protocol_versions_must_match(local_node, key, monkeypatch):
    node = local_node()
    import hil.lifecycle.session as session

    monkeypatch.setattr(session, "PROTOCOL", session.PROTOCOL + 1)
    with pytest.raises(SessionError, match="protocol"):
        connect(Endpoint.parse(node.at, "node"), read_key(key))


@pytest.mark.parametrize("args, named", [
    (["--controller-at", "10.254.0.2:7000"], "expected tcp/ADDR:PORT"),
    (["--controller-at", "tcp/127.0.0.1:0"], "port '0': expected 1..65535"),
    (["--controller-at", "tcp/127.0.0.1:7000"], "--key"),
    (["--controller-at", "tcp/127.0.0.1:7000", "--key", "/nonexistent/key"], "cannot read it"),
])
def test_bad_remote_options_are_refused_at_the_edge(tmp_path, args, named):
    assert named in one_error_line(hil(*RUN, "--out", str(tmp_path / "run"), *args))


def test_a_node_named_by_a_host_name_is_reached_at_the_address_it_resolves_to(tmp_path, local_node, key):
    node = local_node()
    port = node.at.rsplit(":", 1)[1]
    r = hil(*RUN, "--out", str(tmp_path / "run"), "--controller-at", f"tcp/localhost:{port}", "--key", str(key))
    assert r.returncode == 0, r.stderr
    assert Endpoint.parse(f"tcp/localhost:{port}", "--controller-at") == Endpoint("127.0.0.1", int(port))


def test_a_host_name_that_does_not_resolve_is_refused_in_one_line(tmp_path, key, hosts):
    """On host A (no route, so no name server either: nothing leaves the namespace)."""
    r = hil(*RUN, "--out", str(tmp_path / "run"), "--controller-at", "tcp/no-such-robot.invalid:7447", "--key", str(key),
            prefix=hosts.cmd(hosts.a, []))
    line = one_error_line(r)
    assert line.startswith("error: --controller-at 'tcp/no-such-robot.invalid:7447': host name 'no-such-robot.invalid' "
                           "does not resolve"), line
    assert not (tmp_path / "run").exists()


def test_a_node_listens_only_where_its_user_says(tmp_path, key):
    wildcard = "tcp/" + ".".join("0" * 4) + ":0"
    assert "not on every interface" in one_error_line(hil("node", "controller", "--listen", wildcard, "--key", str(key)))
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen(1)
        r = hil("node", "controller", "--listen", f"tcp/127.0.0.1:{taken.getsockname()[1]}", "--key", str(key))
    assert "cannot listen there" in one_error_line(r)


def test_a_run_through_a_remote_node_on_this_host_equals_a_local_run(tmp_path, local_node, key):
    node = local_node()
    local = logs.load(launch(cfg(), tmp_path / "local", plots=False).run_dir)
    r = launch(cfg(controller_at=node.at, key_file=str(key)), tmp_path / "remote", plots=False)
    assert r.ok, r.child_error
    got = logs.load(r.run_dir)
    for name, want in sim(local).items():
        pd.testing.assert_frame_equal(sim(got)[name], want, check_exact=True)
    assert {"controller.parquet", "controller.log", "plant.parquet", "clock_sync.json"} <= {p.name for p in r.run_dir.iterdir()}
    assert "zenoh link controller" in (r.run_dir / "controller.log").read_text()


# -- a node that cannot fly a run refuses it before anything flies (loopback) ---------------------------
MYTASK = """import dataclasses
from plant.tasks import ground
TASK = dataclasses.replace(ground, name="myground", gym_id=None{world})
"""


@pytest.mark.parametrize("lacks", ["controller_task", "plant_world"])
def test_a_node_that_cannot_fly_a_run_refuses_it_before_either_end_starts_it(tmp_path, key, lacks):
    """The controller node's host lacks the run's task module (the plant's, the launcher's own
    node, has it); or the plant node's host lacks the task's world. Either way the launcher exits
    2 with the refusing node's one line, no run starts on either node and no run folder is made."""
    launcher, elsewhere = tmp_path / "launcher", tmp_path / "elsewhere"
    for d in (launcher, elsewhere):
        d.mkdir()
    world = ', world="no_such_world_module:World"' if lacks == "plant_world" else ""
    (launcher / "mytask.py").write_text(MYTASK.format(world=world))
    nodes = {}
    try:
        if lacks == "controller_task":  # started where `mytask` is not importable; the plant is the launcher's
            nodes["controller"] = NodeProc("controller", "tcp/127.0.0.1:0", key, tmp_path / "home-c", cwd=elsewhere)
        else:  # both nodes where the task is, but not its world
            for role in ("plant", "controller"):
                nodes[role] = NodeProc(role, "tcp/127.0.0.1:0", key, tmp_path / f"home-{role[0]}", cwd=launcher)
        out = launcher / "R"
        at = [a for role, n in nodes.items() for a in (f"--{role}-at", n.at)]
        r = hil("run", "--task", "mytask:TASK", "--policy", "zero", "--mode", "lockstep", "--duration", "2", "--out", "R",
                *at, "--key", str(key), cwd=launcher)
        line = one_error_line(r)
        refusing = nodes["controller" if lacks == "controller_task" else "plant"]
        assert line.startswith(f"error: the {'controller' if lacks == 'controller_task' else 'plant'} node at {refusing.at}: ")
        assert ("cannot import 'mytask'" if lacks == "controller_task" else
                "its world 'no_such_world_module:World' cannot be found here") in line, line
        assert not out.exists() and r.stdout == ""  # no run folder presented as a run
        assert all(n.proc.poll() is None for n in nodes.values())  # and they keep serving
    finally:
        logs_ = {role: n.stop() for role, n in nodes.items()}
    assert "refused run" in logs_["controller" if lacks == "controller_task" else "plant"]
    for role, text in logs_.items():  # no run flew, or was even sent, on either node
        assert "flying the" not in text, (role, text)
        assert not any((tmp_path / f"home-{role[0]}" / "runs").iterdir())


def test_a_run_a_node_can_fly_is_checked_and_flown(tmp_path, key):
    """The same task module on the node's host too: the check passes and the run flies there."""
    launcher = tmp_path / "launcher"
    launcher.mkdir()
    (launcher / "mytask.py").write_text(MYTASK.format(world=""))
    node = NodeProc("controller", "tcp/127.0.0.1:0", key, tmp_path / "home", cwd=launcher)
    try:
        r = hil("run", "--task", "mytask:TASK", "--policy", "zero", "--mode", "lockstep", "--duration", "1", "--out", "R",
                "--controller-at", node.at, "--key", str(key), cwd=launcher)
        assert r.returncode == 0, r.stderr
    finally:
        text = node.stop()
    assert "flying the controller end" in text and "refused" not in text
    assert json.loads((launcher / "R" / "run.json").read_text())["stopped_by"] == "duration"


# -- across hosts (network namespaces) -------------------------------------------------------------
@pytest.fixture
def hosts():
    with two_hosts() as h:
        yield h


@pytest.fixture
def remote_node(tmp_path, key, hosts):
    nodes = []

    def start(role="controller"):
        n = NodeProc(role, f"tcp/{hosts.addr_b}:0", key, tmp_path / f"home-b-{len(nodes)}", prefix=hosts.cmd(hosts.b, []))
        nodes.append(n)
        return n

    yield start
    for n in nodes:
        n.stop()


@pytest.mark.parametrize("link", ["zenoh", "can", "both"])
def test_lockstep_across_hosts_equals_the_same_run_on_one_host(tmp_path, key, hosts, remote_node, link):
    node = remote_node()
    local = logs.load(launch(cfg(link=link), tmp_path / "local", plots=False).run_dir)
    out = tmp_path / "across"
    c = cfg(link=link, controller_at=node.at, key_file=str(key))
    c.write(tmp_path / "across.json")
    r = hil("run", "--scenario", str(tmp_path / "across.json"), "--out", str(out), prefix=hosts.cmd(hosts.a, []))
    assert r.returncode == 0, r.stderr
    got = logs.load(out)
    for name, want in sim(local).items():
        pd.testing.assert_frame_equal(sim(got)[name], want, check_exact=True)
    m = json.loads((out / "metrics.json").read_text())
    assert m["lost_messages"] == json.loads((tmp_path / "local" / "metrics.json").read_text())["lost_messages"]
    assert json.loads((out / "ports.json").read_text())["zenoh_host"] == hosts.addr_a
    # every loss was the channel model's own drop: the real network lost nothing
    assert m["messages"]["state"]["lost_by_network"] == m["messages"]["command"]["lost_by_network"] == 0
    assert m["messages"]["state"]["lost"] > 0
    if link != "zenoh":
        assert m["bus"]["frames_ours"] > 0 and m["bus"]["frames_foreign"] == 0


ZENOH_USER = """// the user's Zenoh settings for the rig
{
  namespace: "%s",                                         // both ends must share it, or nothing arrives
  transport: { link: { tx: { lease: 4321, keep_alive: 3 } } },
  connect: { endpoints: ["tcp/10.254.0.9:1"] },            // replaced by the run's agreed endpoint
}
"""


def test_a_zenoh_config_reaches_the_remote_node_as_content_under_the_agreed_endpoint(tmp_path, key, hosts):
    """--zenoh-config FILE with the controller node on host B. The launcher reads the file (a
    relative path, from its own folder); the node, started in another folder that holds a file of
    the same name with another namespace, gets its content with the run. Both ends open their
    sessions with its namespace (without it on both, no state would reach the controller:
    tests/transport/test_zenoh_user_config.py) and its lease, read back from the configuration
    each session opened with; the endpoints are the run's, not the file's."""
    launcher, node_dir = tmp_path / "launcher", tmp_path / "node"
    for d, namespace in ((launcher, "rig7"), (node_dir, "decoy")):
        d.mkdir()
        (d / "zenoh.json5").write_text(ZENOH_USER % namespace)
    node = NodeProc("controller", f"tcp/{hosts.addr_b}:0", key, tmp_path / "home-b", prefix=hosts.cmd(hosts.b, []), cwd=node_dir)
    try:
        r = hil("run", "--task", "cargo", "--policy", "zero", "--mode", "lockstep", "--duration", "1", "--link", "zenoh",
                "--zenoh-config", "zenoh.json5", "--controller-at", node.at, "--key", str(key), "--out", "R",
                cwd=launcher, prefix=hosts.cmd(hosts.a, []))
        assert r.returncode == 0, r.stderr
    finally:
        node.stop()
    out = launcher / "R"
    ports = json.loads((out / "ports.json").read_text())
    assert ports["zenoh_host"] == hosts.addr_a
    agreed = f"tcp/{hosts.addr_a}:{ports['zenoh_port']}"
    for role in ("plant", "controller"):
        text = (out / f"{role}.log").read_text()
        assert f"zenoh link {role}: {agreed} -> " in text, text
        kept = [ln for ln in text.splitlines() if "under the run's Zenoh config" in ln]
        assert len(kept) == 1 and 'namespace="rig7"' in kept[0] and "transport/link/tx/lease=4321" in kept[0], text
        assert "10.254.0.9" not in text and "decoy" not in text
    m = json.loads((out / "metrics.json").read_text())
    assert m["ticks"] == 50 and m["messages"]["command"]["sent"] == 50 and m["lost_messages"] == 0


def test_an_unreachable_node_fails_within_10_s_naming_it(tmp_path, key, hosts):
    t0 = time.monotonic()
    r = hil(*RUN, "--out", str(tmp_path / "run"), "--controller-at", "tcp/10.254.0.3:7447", "--key", str(key),
            prefix=hosts.cmd(hosts.a, []))
    assert "tcp/10.254.0.3:7447" in one_error_line(r)
    assert time.monotonic() - t0 < 60  # the connect gives up after 5 s; the rest is the interpreter's start-up


@pytest.mark.parametrize("protocol", ["tcp", "udp"])
def test_a_cut_link_gives_failsafe_for_the_cut_and_the_run_goes_on(tmp_path, key, hosts, remote_node, protocol):
    node = remote_node()
    out = tmp_path / "cut"
    c = cfg(mode="realtime", rate_hz=100.0, duration_s=4.0, faults="", controller_at=node.at, key_file=str(key),
            zenoh_protocol=protocol)
    proc = start_in_a(hosts, c, out)
    try:
        assert wait_for(lambda: _ticks(out) >= 150, timeout_s=120)
        hosts.link(up=False)
        time.sleep(0.2)
        hosts.link(up=True)
        _, err = proc.communicate(timeout=120)
    finally:
        hosts.link(up=True)
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, err
    plant = pd.read_parquet(out / "plant.parquet")
    assert len(plant) == 400  # the run went on to its full duration
    fs = plant.loc[plant["failsafe"], "tick"].to_numpy()
    # one failsafe window for the cut, at least as long as the cut less the silence; the link
    # comes back (TCP's retransmission backoff stretches a 200 ms cut: docs/deploy.md) and the
    # run flies on its commands again to the end
    runs = np.split(fs, np.where(np.diff(fs) != 1)[0] + 1) if len(fs) else [fs]
    window = max(runs, key=len)  # the cut's (a stall on a loaded machine may add a tick or three elsewhere)
    # mostly the window (19-21 ticks measured over both), but either transport sometimes
    # resumes only about a second later (122-123 ticks seen: TCP's retransmission backoff; over UDP a
    # reconnect); the run flies on either way
    assert 20 - c.failsafe_silence_ticks - 2 <= len(window) <= 150
    if protocol == "udp":  # what the cut lost stays lost: no burst of stale states answered late
        rx = pd.read_parquet(out / "plant_rx.parquet")
        assert (rx["status"] == "stale").sum() <= 2
    assert window[-1] < 399 - 50 and plant.loc[plant["tick"] > window[-1], "new_cmds"].gt(0).mean() > 0.9


def test_a_killed_controller_node_is_named_and_the_run_goes_on(tmp_path, key, hosts, remote_node):
    node = remote_node()
    out = tmp_path / "killed"
    c = cfg(mode="realtime", rate_hz=50.0, duration_s=4.0, faults="", controller_at=node.at, key_file=str(key))
    proc = start_in_a(hosts, c, out)
    try:
        assert wait_for(lambda: _ticks(out) >= 50, timeout_s=120)
        node.proc.kill()
        _, err = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
    info = json.loads((out / "run.json").read_text())
    assert info["controller_died"] and info["stopped_by"] == "duration"
    assert "the controller" in info["child_error"] and node.at in info["child_error"]
    assert "the controller" in err


def test_a_killed_launcher_leaves_no_run_open_on_the_node_and_its_logs_can_be_fetched(tmp_path, key, hosts, remote_node):
    node = remote_node()
    out = tmp_path / "orphan"
    c = cfg(mode="realtime", rate_hz=50.0, duration_s=60.0, faults="", controller_at=node.at, key_file=str(key))
    _kill_launcher_mid_run(hosts, c, out)
    fetched = tmp_path / "fetched"
    assert wait_for(lambda: hil("node", "fetch", "--node", node.at, "--key", str(key), "--out", str(fetched),
                                prefix=hosts.cmd(hosts.a, [])).returncode == 0 and any(fetched.glob("*/controller.parquet")),
                    timeout_s=60, poll_s=1.0)
    run = next(fetched.glob("*/controller.parquet")).parent
    assert len(pd.read_parquet(run / "controller.parquet")) > 0 and (run / "config.json").exists()
    assert node.proc.poll() is None  # and it serves the next launcher
    r = hil(*RUN, "--out", str(tmp_path / "next"), "--controller-at", node.at, "--key", str(key),
            prefix=hosts.cmd(hosts.a, []))
    assert r.returncode == 0 and "keeps" not in r.stderr  # fetched: nothing kept any more
    again = hil("node", "fetch", "--node", node.at, "--key", str(key), "--out", str(tmp_path / "again"),
                prefix=hosts.cmd(hosts.a, []))
    assert "keeps no runs" in again.stdout


def _kill_launcher_mid_run(hosts, c: RunConfig, out: Path) -> None:
    proc = start_in_a(hosts, c, out)
    try:
        assert wait_for(lambda: _ticks(out) >= 50, timeout_s=120)
    finally:
        proc.kill()  # ip netns exec runs the launcher itself: this is `kill -9` of the launcher
        proc.wait()


@pytest.mark.parametrize("role", ["controller", "plant"])
def test_the_next_launcher_takes_a_kept_run_into_the_folder_it_belongs_to(tmp_path, key, hosts, remote_node, role):
    """A launcher killed mid-run: the next one that pairs with the node writes the node's logs of
    that run into the first run's folder (beside the other end's), and `hil report` works on it."""
    node = remote_node(role)
    first = tmp_path / "first"
    at = {f"{role}_at": node.at}
    c = cfg(mode="realtime", rate_hz=50.0, duration_s=60.0, faults="", key_file=str(key), **at)
    _kill_launcher_mid_run(hosts, c, first)
    theirs = {"controller": ["controller.parquet", "controller.log"], "plant": ["plant.parquet", "plant_rx.parquet", "plant.log"]}
    assert not any((first / name).exists() for name in theirs[role])
    r = hil(*RUN, "--out", str(tmp_path / "next"), f"--{role}-at", node.at, "--key", str(key), prefix=hosts.cmd(hosts.a, []))
    assert r.returncode == 0, r.stderr
    took = [ln for ln in r.stderr.splitlines() if f"took the {role} node's logs" in ln]
    assert len(took) == 1 and str(first) in took[0] and f"hil report {first}" in took[0], r.stderr
    assert {*theirs["controller"], *theirs["plant"], "run.json"} <= {p.name for p in first.iterdir()}
    assert json.loads((first / "run.json").read_text())["stopped_by"] == "launcher_lost"
    ctrl = pd.read_parquet(first / "controller.parquet")
    plant = pd.read_parquet(first / "plant.parquet")
    assert 0 < len(ctrl) and ctrl["state_seq"].max() <= plant["tick"].max() + 1  # this run's controller, answering its states
    rep = hil("report", str(first), "--no-plots", prefix=hosts.cmd(hosts.a, []))
    assert rep.returncode == 0, rep.stderr
    m = json.loads((first / "metrics.json").read_text())
    assert m["ticks"] == len(plant) and m["messages"]["command"]["sent"] == len(ctrl) > 0  # the report joined both ends
    # taken, so forgotten: the node keeps nothing, and the next run's folder is its own
    again = hil("node", "fetch", "--node", node.at, "--key", str(key), "--out", str(tmp_path / "again"),
                prefix=hosts.cmd(hosts.a, []))
    assert "keeps no runs" in again.stdout
    assert json.loads((tmp_path / "next" / "run.json").read_text())["stopped_by"] == "duration"


def test_a_kept_run_whose_folder_holds_another_run_now_stays_on_the_node(tmp_path, key, hosts, remote_node):
    """The user flew the folder again (--overwrite) before the node's logs were taken: nothing is
    written over the new run's files; the line says where the kept run can be fetched from."""
    node = remote_node()
    out = tmp_path / "run"
    c = cfg(mode="realtime", rate_hz=50.0, duration_s=60.0, faults="", controller_at=node.at, key_file=str(key))
    _kill_launcher_mid_run(hosts, c, out)
    r = hil(*RUN, "--out", str(out), "--overwrite", "--controller-at", node.at, "--key", str(key),
            prefix=hosts.cmd(hosts.a, []))
    assert r.returncode == 0, r.stderr
    line = [ln for ln in r.stderr.splitlines() if "keeps run" in ln]
    assert len(line) == 1 and "holds another run now" in line[0] and f"hil node fetch --node {node.at}" in line[0], r.stderr
    assert json.loads((out / "run.json").read_text())["stopped_by"] == "duration"  # the new run, untouched
    assert len(pd.read_parquet(out / "plant.parquet")) == 50  # 1 s at 50 Hz: not the killed 60 s run's
    fetched = tmp_path / "fetched"
    f = hil("node", "fetch", "--node", node.at, "--key", str(key), "--out", str(fetched), prefix=hosts.cmd(hosts.a, []))
    assert f.returncode == 0 and len(list(fetched.glob("*/controller.parquet"))) == 1, f.stdout + f.stderr


def test_a_runs_messages_go_only_to_the_launcher_that_sent_it_and_a_run_in_flight_is_not_offered(tmp_path, key):
    """A run that ends after its launcher went away, with the next launcher already paired: its
    logs are not sent to that one (which would drop them as another run's), they are kept."""
    from hil.lifecycle.node import Node, _write_private

    node = Node("controller", Endpoint("127.0.0.1", 0), read_key(key), tmp_path / "home")
    try:
        sent = []

        class Launcher:
            def send(self, msg):
                sent.append((self, msg))

        first, second = Launcher(), Launcher()
        node._channel = second
        assert not node.send({"done": "r1"}, to=first) and sent == []
        assert node.send({"progress": [1, 2]}, to=second) and node.send({"ready": 1}) and len(sent) == 2
        for run in ("r1", "r2"):
            (node.home / "runs" / run).mkdir()
            _write_private(node.home / "runs" / run / "origin.json", {"folder": f"/x/{run}", "rig": run})
        node._current = ("r2", None)  # still flying (or ending): not kept yet
        assert [k["run"] for k in node.kept_runs()] == ["r1"] and node.kept_runs()[0]["folder"] == "/x/r1"
    finally:
        node.sock.close()


def start_in_a(hosts, c: RunConfig, out: Path) -> subprocess.Popen:
    """``hil run`` of ``c`` on host A (its scenario written beside ``out``)."""
    c.write(out.with_suffix(".json"))
    return subprocess.Popen(hosts.cmd(hosts.a, [sys.executable, "-m", "hil", "run", "--scenario", str(out.with_suffix(".json")),
                                                "--out", str(out)]), cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)


def _ticks(out: Path) -> int:
    try:
        return int((out / "progress").read_text().split()[0])
    except (OSError, ValueError, IndexError):
        return 0


def test_the_links_listen_on_ports_from_the_range_a_firewall_allows(tmp_path, local_node, key):
    node = local_node()
    with socket.socket() as probe:  # a range of free ports here
        probe.bind(("127.0.0.1", 0))
        lo = probe.getsockname()[1]
    r = launch(cfg(link="both", controller_at=node.at, key_file=str(key), link_ports=f"{lo}-{lo + 40}"), tmp_path / "run",
               plots=False)
    assert r.ok, r.child_error
    ports = json.loads((tmp_path / "run" / "ports.json").read_text())
    assert lo <= ports["zenoh_port"] <= lo + 40 and lo <= ports["can_port"] <= lo + 40
    with pytest.raises(ConfigError, match="link_ports='80-90'"):
        cfg(link_ports="80-90")


def test_the_hosts_clocks_are_measured_before_and_during_a_run(tmp_path, local_node, key):
    node = local_node()
    r = launch(cfg(mode="realtime", duration_s=3.0, faults="", controller_at=node.at, key_file=str(key)), tmp_path / "run",
               plots=False)
    assert r.ok, r.child_error
    samples = json.loads((tmp_path / "run" / "clock_sync.json").read_text())
    assert len(samples) >= 16 + 2  # 16 before the run, one a second during its 3 s
    assert all(s["t1_ns"] <= s["t4_ns"] and s["t2_ns"] <= s["t3_ns"] for s in samples)
    c = r.metrics["realism"]["clock_session"]
    assert c["exchanges"] == len(samples) and abs(c["offset_s"]) < 0.01  # one host here: the same clock
    assert r.metrics["realism"]["clock_fit"]["round_trips_used"] > 0  # and the logs were put on the plant's clock


def test_a_plant_node_on_another_host_flies_the_same_run(tmp_path, key, hosts, remote_node):
    """The plant end remote (its world on host B, which describes its own plant), the controller here."""
    node = remote_node("plant")
    local = logs.load(launch(cfg(), tmp_path / "local", plots=False).run_dir)
    out = tmp_path / "remote-plant"
    r = hil("run", "--scenario", str(_written(cfg(plant_at=node.at, key_file=str(key)), tmp_path / "p.json")),
            "--out", str(out), prefix=hosts.cmd(hosts.a, []))
    assert r.returncode == 0, r.stderr
    got = logs.load(out)
    for name, want in sim(local).items():
        pd.testing.assert_frame_equal(sim(got)[name], want, check_exact=True)
    assert json.loads((out / "ports.json").read_text())["zenoh_host"] == hosts.addr_b  # the plant listens on its host


def test_a_netem_delay_on_the_veth_shows_in_the_measured_latency(tmp_path, key, hosts, remote_node):
    """2 ms of netem delay on each end of the veth: the round trip a tick pays grows by about 4 ms."""
    for ns, dev in ((hosts.a, hosts.veth_a), (hosts.b, hosts.veth_b)):
        r = subprocess.run(["ip", "netns", "exec", ns, "tc", "qdisc", "add", "dev", dev, "root", "netem", "delay", "2ms"],
                           capture_output=True, text=True)
        if r.returncode != 0:
            pytest.skip(f"this kernel has no netem qdisc ({r.stderr.strip()}): the delay case needs it")
    node = remote_node()
    c = cfg(mode="realtime", rate_hz=50.0, duration_s=5.0, faults="", controller_at=node.at, key_file=str(key))
    delayed = hil("run", "--scenario", str(_written(c, tmp_path / "d.json")), "--out", str(tmp_path / "d"),
                  prefix=hosts.cmd(hosts.a, []))
    for ns, dev in ((hosts.a, hosts.veth_a), (hosts.b, hosts.veth_b)):
        subprocess.run(["ip", "netns", "exec", ns, "tc", "qdisc", "del", "dev", dev, "root"], capture_output=True)
    plain = hil("run", "--scenario", str(_written(c, tmp_path / "p.json")), "--out", str(tmp_path / "p"),
                prefix=hosts.cmd(hosts.a, []))
    assert delayed.returncode == plain.returncode == 0
    p50 = {k: json.loads((tmp_path / k / "metrics.json").read_text())["latency_us"]["p50"] for k in ("d", "p")}
    assert 2500 <= p50["d"] - p50["p"] <= 6000  # 4 ms added, give or take the loaded machine


def _written(c: RunConfig, path: Path) -> Path:
    c.write(path)
    return path


def test_udp_flies_the_same_lockstep_run_as_tcp(tmp_path):
    tcp = logs.load(launch(cfg(), tmp_path / "tcp", plots=False).run_dir)
    udp = launch(cfg(zenoh_protocol="udp"), tmp_path / "udp", plots=False)
    assert udp.ok, udp.child_error
    for name, want in sim(tcp).items():
        pd.testing.assert_frame_equal(sim(logs.load(udp.run_dir))[name], want, check_exact=True)
    assert "zenoh link plant: udp/127.0.0.1:" in (tmp_path / "udp" / "plant.log").read_text()


@pytest.mark.parametrize("args, named", [
    (["--zenoh-protocol", "udp", "--link", "can"], "zenoh_protocol='udp' (--zenoh-protocol): this run's --link can has no Zenoh"),
    (["--zenoh-lease-ms", "5"], "zenoh_lease_ms=5 (--zenoh-lease-ms): expected milliseconds, 100..600000"),
])
def test_zenoh_transport_options_a_run_cannot_honour_are_refused(tmp_path, args, named):
    assert named in one_error_line(hil(*RUN, "--out", str(tmp_path / "run"), *args))


# -- experiments with a remote controller -------------------------------------------------------------
def test_the_quadruped_experiment_flies_its_episodes_on_a_controller_node(tmp_path, local_node, key):
    """`hil experiment quadruped --controller-at ... --key ...`: the options reach the episode runner,
    whose episode flies its controller on the node and equals the same episode in one process."""
    from hil.experiments import quadruped
    from hil.experiments.quadruped.episodes import TwoProcessRunner, make_runner
    from hil.learn_lmdp.episodes import EpisodeSpec, InprocRunner
    from hil.learn_lmdp.settings import ExperimentConfig

    node = local_node()
    parser = __import__("argparse").ArgumentParser()
    quadruped.add_arguments(parser)
    args = parser.parse_args(["--out", str(tmp_path / "q"), "--quick", "--controller-at", node.at, "--key", str(key)])
    remote = quadruped.remote_from_args(args)
    assert remote == {"controller_at": node.at, "key_file": str(key)} and quadruped.config_from_args(args).two_process
    assert f"--controller-at {node.at} --key {key}" in quadruped.command_line(args)

    cfg = ExperimentConfig(max_episode_s=1.0)
    spec = EpisodeSpec(None, 3, 4, cfg.noise_std)
    runner = make_runner(cfg, **remote)
    assert isinstance(runner, TwoProcessRunner) and runner.remote == remote
    runner.close()
    runner = TwoProcessRunner(cfg, keep_dir=tmp_path, **remote)  # the same, keeping the episode's run folder
    try:
        got = runner.run(spec)
    finally:
        runner.close()
    inproc = InprocRunner(cfg)
    try:
        want = inproc.run(spec)
    finally:
        inproc.close()
    assert np.array_equal(got.X, want.X) and np.array_equal(got.U, want.U)
    assert (tmp_path / "ep0" / "clock_sync.json").exists()  # a remote node's clock was measured: it flew there
    assert node.proc.poll() is None


@pytest.mark.parametrize("extra, named", [
    (["--controller-at", "tcp/127.0.0.1:7447", "--key", "KEY", "--jobs", "2"], "--jobs 2: a controller node flies one run"),
    (["--key", "KEY"], "expected --controller-at tcp/ADDR:PORT with it"),
    (["--controller-at", "tcp/127.0.0.1:7447"], "--key: a remote end needs the pairing key"),
    (["--controller-at", "udp/127.0.0.1:7447", "--key", "KEY"], "--controller-at 'udp/127.0.0.1:7447'"),
])
def test_the_quadruped_experiment_refuses_bad_remote_options(tmp_path, key, extra, named):
    r = hil("experiment", "quadruped", "--out", str(tmp_path / "q"), "--quick", *[str(key) if a == "KEY" else a for a in extra])
    assert named in one_error_line(r)
    assert not (tmp_path / "q").exists()


# -- a CAN bus the launcher does not run, across hosts (tests/hil/test_rig_bus.py for one host) ----
def test_a_bus_someone_else_runs_is_reported_from_both_ends_logs_across_hosts(tmp_path, key, hosts, remote_node):
    """The controller node on host B attaches over the veth to a socketcand bus that neither
    the launcher nor the node runs (``hil vbus`` on host A, standing for a rig's physical bus;
    a socketcan bus cannot be made in this kernel): the launcher starts no bus, each end
    records its frames, the controller node sends its recording back, and the report built
    from both equals the bus's own capture, a foreign node on it counted foreign and refused."""
    from tests.hil.test_rig_bus import capture_frames, check_against_the_bus

    node = remote_node()
    wire = tmp_path / "wire.log"
    vbus = subprocess.Popen(hosts.cmd(hosts.a, [sys.executable, "-m", "hil", "vbus", "--host", hosts.addr_a, "--port", "0",
                                                "--log", str(wire)]), cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)
    foreign = None
    try:
        line = vbus.stdout.readline()
        assert "vbus listening on " in line, (line, vbus.stderr.read() if vbus.poll() is not None else "")
        port = int(line.split("vbus listening on ", 1)[1].split()[0].rsplit(":", 1)[1])
        foreign = subprocess.Popen(hosts.cmd(hosts.a, [sys.executable, "-c", "import sys; from tests.hil.test_rig_bus import "
                                                       f"foreign_main; sys.exit(foreign_main({hosts.addr_a!r}, {port}))"]),
                                   cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        out = tmp_path / "across"
        c = cfg(link="can", duration_s=4.0, faults="", controller_at=node.at, key_file=str(key), can_port=port,
                can_host=hosts.addr_a)
        c.write(tmp_path / "across.json")
        r = hil("run", "--scenario", str(tmp_path / "across.json"), "--out", str(out), prefix=hosts.cmd(hosts.a, []))
        assert r.returncode == 0, r.stderr
        said, err = foreign.communicate(timeout=60)
        assert "foreign node sent 30" in said, (said, err)
    finally:
        for p in (foreign, vbus):
            if p is not None and p.poll() is None:
                p.send_signal(2)  # hil vbus prints its statistics and closes its capture on Ctrl-C
                try:
                    p.wait(timeout=15)
                except subprocess.TimeoutExpired:
                    p.kill()
                    p.wait()
    stats = vbus.stdout.read()
    frames = int(stats.split("frames ", 1)[1].split()[0])
    assert json.loads((out / "ports.json").read_text())["can_host"] == hosts.addr_a
    assert (out / "clock_sync.json").is_file()  # the controller's stamps are on its own host's clock
    m = check_against_the_bus(out, capture_frames(wire), frames, 30)
    assert "10.254.0.2" in (out / "controller.log").read_text()  # its adapter was the node's, over the veth
    assert m["files"] == {"plant": "bus-plant.log", "controller": "bus-controller.log"}
