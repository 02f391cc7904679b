"""PyBullet is imported through plant._bullet, which keeps its build banner off the terminal."""

from __future__ import annotations

import subprocess
import sys

BANNER = "pybullet build time"


def _python(code: str, **kw) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, **kw)


def test_pybullet_imported_directly_prints_its_banner():
    # what plant._bullet is for: without it, the C code writes the banner (this build: to stderr)
    done = _python("import pybullet")
    assert done.returncode == 0 and BANNER in done.stdout + done.stderr


def test_the_banner_is_gone_and_both_streams_work_afterwards():
    done = _python("import os, sys\n"
                   "print('before', flush=True)\n"
                   "from plant._bullet import pybullet as p\n"
                   "print('own line'); sys.stdout.flush(); os.write(1, b'raw 1\\n')\n"
                   "print('own error', file=sys.stderr); os.write(2, b'raw 2\\n')\n"
                   "assert p.connect(p.DIRECT) >= 0\n")
    assert done.returncode == 0, done.stderr
    assert done.stdout == "before\nown line\nraw 1\n" and done.stderr == "own error\nraw 2\n"


def test_a_command_prints_only_its_own_lines(tmp_path):
    out = tmp_path / "run"
    done = subprocess.run([sys.executable, "-m", "hil", "run", "--task", "cargo", "--policy", "zero", "--mode", "lockstep",
                           "--duration", "0.2", "--out", str(out)], capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    assert BANNER not in done.stdout + done.stderr and done.stderr == ""
    assert done.stdout.startswith("run folder: ") and "task: not completed" in done.stdout  # a zero policy stays put
    for log in ("plant.log", "controller.log"):  # the children import it too
        assert BANNER not in (out / log).read_text()


def test_a_failed_import_still_raises_and_leaves_the_streams_open():
    done = _python("import sys, builtins\n"
                   "real = builtins.__import__\n"
                   "def refuse(name, *a, **k):\n"
                   "    if name == 'pybullet': raise ImportError('no pybullet here')\n"
                   "    return real(name, *a, **k)\n"
                   "builtins.__import__ = refuse\n"
                   "try:\n"
                   "    import plant._bullet\n"
                   "except ImportError as exc:\n"
                   "    print('refused:', exc); print('stderr open', file=sys.stderr)\n")
    assert done.stdout == "refused: no pybullet here\n" and done.stderr == "stderr open\n"
