"""Bad options are refused by the launcher, before any process starts: exit 2, one line naming the option."""

from __future__ import annotations

import subprocess
import sys

import pytest


def hil(*args: str, cwd) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "hil", *args], cwd=cwd, capture_output=True, text=True, timeout=120)


def error_lines(r: subprocess.CompletedProcess) -> list[str]:
    """What the command said on stderr, but PyBullet's build-time banner."""
    return [ln for ln in r.stderr.splitlines() if ln.strip() and not ln.startswith("pybullet build time")]


@pytest.fixture
def bad_zenoh_config(tmp_path):
    path = tmp_path / "zenoh.json5"
    path.write_text('{ mode: "peer", no_such_key: 1 }')
    return str(path)


@pytest.mark.parametrize("option, value, named", [
    ("--fault", "bogus=1", "faults='bogus=1' (--fault): faults: unknown key 'bogus'"),
    ("--fault", "latency=abc", "faults='latency=abc' (--fault): faults: latency='abc': expected a duration"),
    ("--controller", "nope.mod:Foo", "controller='nope.mod:Foo': cannot import module 'nope.mod'"),
    ("--zenoh-config", None, "not a valid Zenoh config"),
    ("--sensor", "preset=vicon", "sensor='preset=vicon'"),
])
def test_each_bad_option_exits_2_with_one_line_and_starts_nothing(tmp_path, bad_zenoh_config, option, value, named):
    out = tmp_path / "run"
    r = hil("run", "--task", "cargo", "--policy", "zero", "--mode", "lockstep", "--duration", "1", option,
            value if value is not None else bad_zenoh_config, "--out", str(out), cwd=tmp_path)
    assert r.returncode == 2, r
    lines = error_lines(r)
    assert len(lines) == 1 and lines[0].startswith("error: ") and named in lines[0], r.stderr
    assert not out.exists()  # nothing was started: no run folder, so no process wrote one


@pytest.mark.parametrize("args, named", [
    (["--actuator", "preset=servo"], "actuator='preset=servo': preset 'servo' models quadruped hardware"),
    (["--sensor", "preset=imu_encoder"], "sensor='preset=imu_encoder': preset 'imu_encoder' models quadruped"),
    (["--target-cpu", "scale=2,cpu=4096"], "target_cpu='scale=2,cpu=4096' (--target-cpu): cpu=4096: expected one of the cores"),
    (["--fault", "drop=0.1,drop=0.2"], "key 'drop' given twice"),
])
def test_an_option_the_run_cannot_honour_is_refused(tmp_path, args, named):
    r = hil("run", "--task", "cargo", "--policy", "zero", "--mode", "lockstep", "--duration", "1", *args,
            "--out", str(tmp_path / "run"), cwd=tmp_path)
    assert r.returncode == 2 and named in r.stderr, r.stderr
    assert not (tmp_path / "run").exists()


@pytest.mark.parametrize("args, named", [
    (["--rate", "-5"], "error: rate_hz=-5.0 (--rate): expected a number > 0"),
    (["--duration", "0"], "error: duration_s=0.0 (--duration): expected a number > 0"),
    (["--deadline", "-1"], "error: deadline_s=-1.0 (--deadline): expected a number > 0"),
    (["--seed", "-3"], "error: seed=-3: expected an integer >= 0"),
])
def test_a_bad_number_names_the_field_and_the_option_that_set_it(tmp_path, args, named):
    r = hil("run", "--task", "cargo", "--policy", "zero", "--mode", "lockstep", *args,
            "--out", str(tmp_path / "run"), cwd=tmp_path)
    lines = error_lines(r)
    assert r.returncode == 2 and lines == [lines[0]] and lines[0].startswith(named), r.stderr
    assert not (tmp_path / "run").exists()


def test_a_bus_capture_is_refused_where_the_launcher_runs_no_bus(tmp_path):
    scenario = tmp_path / "s.toml"
    scenario.write_text('task = "cargo"\npolicy = "zero"\nmode = "lockstep"\nlink = "zenoh"\nbus_capture = "bus.asc"\n')
    r = hil("run", "--scenario", str(scenario), "--out", str(tmp_path / "run"), cwd=tmp_path)
    assert r.returncode == 2 and "bus_capture='bus.asc': only the virtual bus the launcher starts can capture" in r.stderr


@pytest.mark.parametrize("args, named", [
    (["--task", "quadruped", "--policy", "manhattan"], "--policy: CAFVI options; --task quadruped learns every LMDP policy"),
    (["--task", "quadruped", "--states", "100"], "--states: CAFVI options"),
    (["--quick"], "--quick: the quadruped's small LMDP budget"),
    (["--states", "0"], "states_per_iteration=0: expected an integer >= 1"),
    (["--gamma", "1.5"], "gamma=1.5: expected a discount in (0, 1)"),
])
def test_hil_learn_refuses_what_it_would_ignore_or_cannot_use(tmp_path, args, named):
    r = hil("learn", *args, "--out", str(tmp_path / "p.json"), cwd=tmp_path)
    assert r.returncode == 2 and named in r.stderr, r.stderr
    assert not (tmp_path / "p.json").exists()


def test_the_hardware_stage_never_learns_behind_a_params_folder(tmp_path):
    r = hil("experiment", "hardware", "--policies", "convex-sum", "--params-from", str(tmp_path), "--out",
            str(tmp_path / "out"), cwd=tmp_path)
    assert r.returncode == 2 and "no convex-sum.json" in r.stdout


REMOTE_KEY = "00" * 32


@pytest.fixture
def key_file(tmp_path):
    path = tmp_path / "pair.key"
    path.write_text(REMOTE_KEY + "\n")
    path.chmod(0o600)
    return str(path)


# a node's address a user gets wrong: what is wrong with it and what is expected, never a traceback
@pytest.mark.parametrize("value, named", [
    ("10.0.0.2:7447", "no scheme; expected tcp/ADDR:PORT"),
    ("tcp://10.0.0.2:7447", "one slash after the scheme"),
    ("udp/10.0.0.2:7447", "a node's session runs over TCP (for a UDP Zenoh link: --zenoh-protocol udp)"),
    ("tls/10.0.0.2:7447", "authenticated by the pairing key; for encryption put both hosts in a tunnel"),
    ("zenoh/10.0.0.2:7447", "unknown scheme 'zenoh'"),
    ("tcp/[::1]:7447", "IPv6 is not supported"),
    ("tcp/::1:7447", "IPv6 is not supported"),
    ("tcp/[::1]", "IPv6 is not supported"),
    ("tcp/10.0.0.2", "no port; expected tcp/ADDR:PORT, e.g. tcp/10.0.0.2:7447"),
    ("tcp/:7447", "no address"),
    ("tcp/10.0.0.2:0", "port '0': expected 1..65535"),
    ("tcp/10.0.0.2:65536", "port '65536': expected 1..65535"),
    ("tcp/10.0.0.2:http", "port 'http': expected 1..65535"),
    ("tcp/300.1.1.1:7447", "'300.1.1.1' is neither an IPv4 address nor a host name"),
    ("tcp/my_robot!:7447", "is neither an IPv4 address nor a host name"),
    ("", "no scheme"),
])
@pytest.mark.parametrize("option", ["--controller-at", "--plant-at"])
def test_a_wrong_node_address_is_refused_naming_the_option_and_the_value(tmp_path, key_file, option, value, named):
    out = tmp_path / "run"
    r = hil("run", "--task", "cargo", "--policy", "zero", "--mode", "lockstep", "--duration", "1", option, value,
            "--key", key_file, "--out", str(out), cwd=tmp_path)
    lines = error_lines(r)
    assert r.returncode == 2 and len(lines) == 1, r.stderr
    assert lines[0].startswith(f"error: {option} {value!r}: ") and named in lines[0], lines[0]
    assert not out.exists()


@pytest.mark.parametrize("argv, option", [
    (["node", "controller", "--listen", "udp/127.0.0.1:0"], "--listen"),
    (["node", "plant", "--listen", "tcp/127.0.0.1"], "--listen"),
    (["node", "fetch", "--node", "tcp/[::1]:7447", "--out", "x"], "--node"),
    (["node", "fetch", "--node", "tcp/127.0.0.1:0", "--out", "x"], "--node"),
    (["experiment", "cargo", "--controller-at", "tls/127.0.0.1:7447", "--out", "x"], "--controller-at"),
])
def test_the_node_commands_refuse_a_wrong_address_in_one_line(tmp_path, key_file, argv, option):
    r = hil(*argv, "--key", key_file, cwd=tmp_path)
    lines = [ln for ln in error_lines(r) + r.stdout.splitlines() if ln.strip()]
    assert r.returncode == 2 and len(lines) == 1 and f"{option} '" in lines[0] and "Traceback" not in r.stderr, (r.stdout, r.stderr)


@pytest.mark.parametrize("text, named", [
    ('{ mode: "peer", no_such_key: 1 }', "not a valid Zenoh config"),
    ("{ mode: 'peer',, }", "not JSON5"),
    ("{ transport: { link: { tx: { lease: 4000 } } } }", "sets transport.link.tx.lease=4000 and --zenoh-lease-ms 500"),
])
def test_a_zenoh_config_is_read_and_refused_on_the_launchers_host_also_with_a_remote_end(tmp_path, key_file, text, named):
    """The launcher reads --zenoh-config (a remote node gets its content with the run): a bad one
    is refused before any node is reached (none listens at the address given here)."""
    path = tmp_path / "zenoh.json5"
    path.write_text(text)
    out = tmp_path / "run"
    r = hil("run", "--task", "cargo", "--policy", "zero", "--mode", "lockstep", "--duration", "1", "--zenoh-config",
            str(path), "--zenoh-lease-ms", "500", "--controller-at", "tcp/127.0.0.1:9", "--key", key_file, "--out", str(out),
            cwd=tmp_path)
    lines = error_lines(r)
    assert r.returncode == 2 and len(lines) == 1, r.stderr
    assert lines[0].startswith(f"error: zenoh_config={str(path)!r} (--zenoh-config): ") and named in lines[0], lines[0]
    assert not out.exists()
