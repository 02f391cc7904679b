"""A controller node installs where pybullet has no wheel: the project with --no-deps and
docs/node-requirements.txt in a fresh venv, and that node flies a run (docs/deploy.md)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from hil.lifecycle.pair import launch
from hil.config import RunConfig
from hil.lifecycle.session import new_key

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def node_venv(tmp_path_factory):
    venv = tmp_path_factory.mktemp("node-venv") / "venv"
    subprocess.run([sys.executable, "-m", "venv", str(venv)], check=True, timeout=120)
    pip = [str(venv / "bin" / "python"), "-m", "pip", "install", "-q", "--disable-pip-version-check"]
    r = subprocess.run([*pip, "--no-deps", "-e", str(ROOT)], capture_output=True, text=True, timeout=600)
    if r.returncode == 0:
        r = subprocess.run([*pip, "-r", str(ROOT / "docs" / "node-requirements.txt")], capture_output=True, text=True,
                           timeout=900)
    if r.returncode != 0:
        pytest.skip(f"cannot install into a fresh venv here: {r.stderr.strip().splitlines()[-1:]}")
    return venv / "bin" / "python"


def test_a_controller_node_without_pybullet_flies_a_run(node_venv, tmp_path):
    assert subprocess.run([str(node_venv), "-c", "import pybullet"], capture_output=True).returncode != 0
    key = new_key(tmp_path / "k")
    node = subprocess.Popen([str(node_venv), "-m", "hil", "node", "controller", "--listen", "tcp/127.0.0.1:0", "--key",
                             str(key), "--home", str(tmp_path / "home")], cwd=tmp_path, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    try:
        line = node.stdout.readline()
        assert "listening on " in line, node.stderr.read() if node.poll() is not None else line
        at = line.split("listening on ", 1)[1].split()[0]
        cfg = RunConfig(task="cargo", policy="convex-sum", mode="lockstep", rate_hz=50.0, duration_s=2.0, link="both",
                        seed=1, realtime_sched=False, controller_at=at, key_file=str(key))
        r = launch(cfg, tmp_path / "run", params={"task": "cargo", "policy": "convex-sum",
                                                   "theta": [-98.9, -1.86, -335.9, -2.55]}, plots=False)
        assert r.ok and not r.controller_died, r.child_error
        assert r.metrics["controller_ticks"] == 100 and r.metrics["lost_messages"] == 0
        assert "pybullet" not in (tmp_path / "run" / "controller.log").read_text()
    finally:
        node.terminate()
        node.wait(timeout=30)
