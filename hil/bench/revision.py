"""A module of this checkout as it is at an older git revision, loaded beside today's.

The benches that compare against a baseline or a reference (``hil bench learn``,
``hil bench decide``) read the old file with ``git show`` and load it under a name of
its own, so both versions live in one process and are timed alike.
"""

from __future__ import annotations

import importlib.util
import subprocess
import sys
from pathlib import Path
from types import ModuleType

CHECKOUT = Path(__file__).resolve().parents[2]
"""The git checkout the revisions are read from: the one this package lives in."""


def load_module_at(revision: str, path: str, name: str, folder: Path, option: str) -> ModuleType:
    """``path`` (relative to the checkout) as it is at ``revision``, executed as the module ``name``.

    The source is written to ``folder / f"{name}.py"`` and the module registered in
    ``sys.modules`` under ``name`` (dataclasses look their module up there). Its imports
    are today's modules; a caller that wants the revision's siblings points them there.
    A revision or path git cannot show raises ValueError naming ``option`` (the command
    line option that gave the revision), the revision, the path and git's message.
    """
    try:
        source = subprocess.run(["git", "show", f"{revision}:{path}"], cwd=CHECKOUT, check=True,
                                capture_output=True, text=True).stdout
    except (OSError, subprocess.CalledProcessError) as exc:
        detail = getattr(exc, "stderr", "") or exc
        raise ValueError(f"{option}={revision!r}: cannot read {path} at it from the git checkout {CHECKOUT} "
                         f"({str(detail).strip()})") from None
    file = folder / f"{name}.py"
    file.write_text(source)
    spec = importlib.util.spec_from_file_location(name, file)
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module  # dataclasses look their module up here
    spec.loader.exec_module(module)
    return module
