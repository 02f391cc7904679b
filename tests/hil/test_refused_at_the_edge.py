"""Bad options are refused by the launcher, before any process starts: exit 2, one line naming the option."""

from __future__ import annotations

import subprocess
import sys

import pytest


def hil(*args: str, cwd) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "hil", *args], cwd=cwd, capture_output=True, text=True, timeout=120)


@pytest.fixture
def bad_zenoh_config(tmp_path):
    path = tmp_path / "zenoh.json5"
    path.write_text('{ mode: "peer", no_such_key: 1 }')
    return str(path)


@pytest.mark.parametrize("option, value, named", [
    ("--fault", "bogus=1", "--fault 'bogus=1': faults: unknown key 'bogus'"),
    ("--fault", "latency=abc", "--fault 'latency=abc': faults: latency='abc': expected a duration"),
    ("--controller", "nope.mod:Foo", "--controller 'nope.mod:Foo': cannot import module 'nope.mod'"),
    ("--zenoh-config", None, "not a valid Zenoh config"),
    ("--sensor", "preset=vicon", "--sensor 'preset=vicon'"),
])
def test_each_bad_option_exits_2_with_one_line_and_starts_nothing(tmp_path, bad_zenoh_config, option, value, named):
    out = tmp_path / "run"
    r = hil("run", "--task", "cargo", "--policy", "zero", "--mode", "lockstep", "--duration", "1", option,
            value if value is not None else bad_zenoh_config, "--out", str(out), cwd=tmp_path)
    assert r.returncode == 2, r
    lines = [ln for ln in r.stderr.splitlines() if ln.strip() and not ln.startswith("pybullet build time")]
    assert len(lines) == 1 and lines[0].startswith("error: ") and named in lines[0], r.stderr
    assert not out.exists()  # nothing was started: no run folder, so no process wrote one
