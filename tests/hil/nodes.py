"""A `hil node` process for tests: started, its address read from its first line, stopped at the end."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]  # where the example controllers import from


class NodeProc:
    """A `hil node ROLE` listening on ``listen`` (in a namespace when ``prefix`` says so, e.g.
    ``ip netns exec NS``), run in ``cwd``; ``at`` is the address it names; ``stop()`` returns its log."""

    def __init__(self, role: str, listen: str, key: Path, home: Path, prefix: list[str] = (), cwd: Path = ROOT) -> None:
        self.proc = subprocess.Popen([*prefix, sys.executable, "-m", "hil", "node", role, "--listen", listen, "--key", str(key),
                                      "--home", str(home)], cwd=cwd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        line = self.proc.stdout.readline()
        assert "listening on " in line, (line, self.proc.stderr.read() if self.proc.poll() is not None else "")
        self.at = line.split("listening on ", 1)[1].split()[0]

    def stop(self) -> str:
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(timeout=15)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        return self.proc.stderr.read()
