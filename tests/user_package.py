"""A user's package as pip leaves it, without pip: its modules and a ``.dist-info`` folder with
its entry points, in a folder that goes on ``sys.path`` / ``PYTHONPATH``, so that
``importlib.metadata`` finds its ``hil.tasks`` entry points as it finds an installed package's."""

from __future__ import annotations

from pathlib import Path


def write_user_package(site: Path, name: str, modules: dict[str, str], tasks: dict[str, str]) -> Path:
    """Write package ``name`` into ``site`` (``modules``: file name -> source, ``__init__.py``
    included) and its distribution, registering ``tasks`` (entry-point name -> "module:attr")
    under ``hil.tasks``; returns ``site``."""
    pkg = site / name
    pkg.mkdir(parents=True)
    for file, source in modules.items():
        (pkg / file).write_text(source)
    info = site / f"{name}-0.1.dist-info"
    info.mkdir()
    (info / "METADATA").write_text(f"Metadata-Version: 2.1\nName: {name}\nVersion: 0.1\n")
    (info / "entry_points.txt").write_text("[hil.tasks]\n" + "".join(f"{k} = {v}\n" for k, v in tasks.items()))
    return site
