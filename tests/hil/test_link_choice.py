"""Which link a run flies: the one asked for, always; without one, shared memory where the harness
starts both ends on this host for itself (trials, sessions, the pytest fixture, hil bench) and Zenoh
for the runs that show the transport (hil run, hil demo). config.json records the link flown."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from hil.config import ConfigError, RunConfig, resolve_link
from hil.experiments.trials import Trial, run_config
from hil.lifecycle.plan import preflight

ZERO = {"task": "cargo", "policy": "zero", "mode": "lockstep", "duration_s": 0.2, "realtime_sched": False}


def hil(*args: str, cwd) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "hil", *args], cwd=cwd, capture_output=True, text=True, timeout=180)


def error_lines(r: subprocess.CompletedProcess) -> list[str]:
    return [ln for ln in r.stderr.splitlines() if ln.strip() and not ln.startswith("pybullet build time")]


def test_not_asked_is_told_from_an_explicit_zenoh():
    assert RunConfig().link is None
    assert resolve_link(RunConfig(), same_host_harness=False).link == "zenoh"
    assert resolve_link(RunConfig(), same_host_harness=True).link == "shm"
    for link in ("zenoh", "can", "both", "shm"):  # an explicit link always wins
        for harness in (False, True):
            assert resolve_link(RunConfig(link=link), same_host_harness=harness).link == link
    with pytest.raises(ConfigError, match="link='tcp': expected one of zenoh, can, both, shm"):
        RunConfig(link="tcp")


def test_a_trial_inside_an_experiment_goes_through_shared_memory_unless_asked():
    trial = Trial(task="cargo", stage="lockstep", policy="convex-sum", theta=(1.0,), trial=0,
                  x0=(1.0, 0, 0, 0, 0, 0, 0, 0, 0, 0), seed=0, horizon_s=1.0)
    assert run_config(trial).link == "shm"
    assert run_config(trial, link="zenoh").link == "zenoh"
    assert run_config(trial, link="both").link == "both"


def test_hil_run_without_link_flies_zenoh_and_records_it(tmp_path):
    r = hil("run", "--task", "cargo", "--policy", "zero", "--mode", "lockstep", "--duration", "0.2",
            "--no-report", "--out", str(tmp_path / "run"), cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    assert json.loads((tmp_path / "run" / "config.json").read_text())["link"] == "zenoh"


def test_hil_run_link_shm_flies_and_records_it(tmp_path):
    r = hil("run", "--task", "cargo", "--policy", "zero", "--mode", "lockstep", "--duration", "0.2", "--link", "shm",
            "--out", str(tmp_path / "run"), cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    assert json.loads((tmp_path / "run" / "config.json").read_text())["link"] == "shm"
    metrics = json.loads((tmp_path / "run" / "metrics.json").read_text())
    assert metrics["messages"]["state"]["delivered"] >= 10 and metrics["lost_messages"] == 0
    assert "No config file was loaded" not in r.stderr + r.stdout


def test_the_pytest_fixture_flies_shm_unless_asked(hil_run):
    assert json.loads((hil_run(**ZERO).run_dir / "config.json").read_text())["link"] == "shm"
    assert json.loads((hil_run(**ZERO, link="zenoh").run_dir / "config.json").read_text())["link"] == "zenoh"


def test_persistent_sessions_fly_shm_unless_asked(tmp_path):
    from hil.lifecycle.pair import ProcessPair

    with ProcessPair(tmp_path / "logs") as pair:
        a = pair.run(RunConfig(**ZERO), tmp_path / "a", report=False)
        b = pair.run(RunConfig(**ZERO, link="zenoh"), tmp_path / "b", report=False)
    assert a.stopped_by == b.stopped_by == "duration"
    assert json.loads((tmp_path / "a" / "config.json").read_text())["link"] == "shm"
    assert json.loads((tmp_path / "b" / "config.json").read_text())["link"] == "zenoh"


@pytest.mark.parametrize("args, named", [
    (["--link", "shm", "--zenoh-config", "z.json5"], "error: zenoh_config='z.json5' (--zenoh-config): --link shm keeps both ends on this host"),
    (["--link", "shm", "--controller-at", "tcp/127.0.0.1:7447", "--key", "k"],
     "error: link='shm': shared memory joins two processes on one host"),
    (["--link", "tcp"], "argument --link: invalid choice: 'tcp' (choose from"),
    (["--link", "can", "--zenoh-config", "z.json5"],
     "error: zenoh_config='z.json5' (--zenoh-config): this run's --link can has no Zenoh session"),
    (["--link", "zenoh", "--scenario", "outside-bus.toml"],
     "error: can_host='10.254.0.9': names a CAN bus; this run's --link zenoh has none"),
])
def test_bad_link_options_are_refused_with_one_line(tmp_path, args, named):
    from hil.lifecycle.session import new_key

    (tmp_path / "z.json5").write_text('{ mode: "peer" }')
    (tmp_path / "outside-bus.toml").write_text('can_host = "10.254.0.9"\ncan_port = 29536\n')  # never reached: refused first
    new_key(tmp_path / "k")  # a key that can be read: what is refused is the link
    r = hil("run", "--task", "cargo", "--policy", "zero", "--mode", "lockstep", "--duration", "1", *args,
            "--out", str(tmp_path / "run"), cwd=tmp_path)
    assert r.returncode == 2, r
    lines = [ln for ln in error_lines(r) if not ln.startswith("usage:") and not ln.startswith(" ")]
    assert len(lines) == 1 and named in lines[0], r.stderr
    assert not (tmp_path / "run").exists()


def test_a_missing_dev_shm_is_refused_before_anything_starts(tmp_path, monkeypatch):
    import transport.shm_link

    monkeypatch.setattr(transport.shm_link, "SHM_DIR", str(tmp_path / "no-shm"))
    with pytest.raises(ConfigError, match=r"^--link shm: shared memory: .*no-shm is not there"):
        preflight(RunConfig(**ZERO, link="shm"))
    preflight(RunConfig(**ZERO, link="zenoh"))  # the other links do not need it
