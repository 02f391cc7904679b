"""Run folders: one run per folder, and what a run writes there.

A run folder holds one run's files and nothing of another run's: a report that read the
previous run's ``bus.log`` would count its frames as foreign. So a command refuses an
``--out`` that is a file, or a folder that already holds files, unless ``--overwrite``
says to remove the previous run's files first (:func:`claim`). Only the files a run
writes (:data:`RUN_FILES`) are removed; anything else is left where it is and named.

``hil run --repeat N`` writes ``OUT/run-000`` ... and may continue an interrupted series
with ``--resume``: the runs that finished (their ``run.json`` is there) are kept, the
others flown again (:func:`claim_series`).

Programs that fly runs through :func:`hil.lifecycle.pair.launch` or a :class:`hil.lifecycle.pair.ProcessPair`
(experiments, the pytest fixture) reuse their own folders: each run clears the previous
run's files first (:func:`clear`), so the two never mix.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

from hil.config import ConfigError

# what a run writes: its configuration and session, both processes' logs, how it ended, the report
RUN_FILES = ("config.json", "ports.json", "ports-*.json", "clock_sync.json", "plant_info.json", "params.json", "run.json", "run.json.tmp", "progress",
             "progress.tmp",
             "metrics.json", "metrics.json.tmp", "report.md", "report.md.tmp", "vbus.json", "run.mcap",
             "plant.log", "controller.log", "bus.log", "bus-plant.log", "bus-controller.log", "bus.dbc", "*.parquet", "*.arrows", "*.png", "*.prof")
SERIES_PREFIX = "run-"
BUS_DBC = "bus.dbc"  # the DBC a CAN run's frames are laid out by (hil.lifecycle.plan.can_signals, transport.dbc)


def end_record(role: str) -> str:
    """The file an end records its CAN frames into when the launcher runs no bus (so there is
    no capture): ``bus-plant.log`` / ``bus-controller.log`` (candump -L, python-can's writer)."""
    return f"bus-{role}.log"


def run_files(run_dir: Path) -> list[Path]:
    """The files in ``run_dir`` that a run wrote (its bus capture under the name its config gave)."""
    run_dir = Path(run_dir)
    found = {p for pattern in RUN_FILES for p in run_dir.glob(pattern) if p.is_file()}
    try:
        capture = json.loads((run_dir / "config.json").read_text()).get("bus_capture")
    except (OSError, ValueError, AttributeError):
        capture = None
    if capture and Path(capture).name == capture and (run_dir / capture).is_file():
        found.add(run_dir / capture)
    return sorted(found)


def clear(run_dir: Path) -> list[Path]:
    """Remove the previous run's files from ``run_dir``; returns what was left (not a run's)."""
    run_dir = Path(run_dir)
    for path in run_files(run_dir):
        path.unlink(missing_ok=True)
    return sorted(run_dir.iterdir()) if run_dir.is_dir() else []


def _names(paths: list[Path], limit: int = 4) -> str:
    shown = ", ".join(p.name for p in paths[:limit])
    return shown + (f" and {len(paths) - limit} more" if len(paths) > limit else "")


def _not_a_file(out: Path, option: str) -> None:
    if out.exists() and not out.is_dir():
        raise ConfigError(f"{option} {str(out)!r}: is a file; expected a folder to create (or an empty one)")


def claim(out: Path, *, overwrite: bool = False, option: str = "--out") -> list[Path]:
    """Make ``out`` ready for one run: refuse a file, or a folder holding files unless
    ``overwrite``, which removes the previous run's files first. Returns the files left in
    the folder that are not a run's (the caller names them). Raises :class:`ConfigError`."""
    out = Path(out)
    _not_a_file(out, option)
    if not out.is_dir() or not any(out.iterdir()):
        return []
    if not overwrite:
        raise ConfigError(f"{option} {str(out)!r}: already holds files ({_names(sorted(out.iterdir()))}); a folder "
                          "holds one run: choose a new folder, or add --overwrite to remove the previous run's files first")
    return clear(out)


@dataclass(frozen=True)
class Series:
    """``hil run --repeat``'s folder once claimed: which runs are kept (finished, ``--resume``)."""

    out: Path
    kept: tuple[int, ...] = ()
    left: tuple[Path, ...] = ()  # files in ``out`` that are not a run's

    def run_dir(self, i: int) -> Path:
        return self.out / f"{SERIES_PREFIX}{i:03d}"


def finished(run_dir: Path) -> bool:
    """Whether a run folder holds a run that ended (its ``run.json`` was written)."""
    return (Path(run_dir) / "run.json").is_file()


def claim_series(out: Path, n: int, config: dict, *, overwrite: bool = False, resume: bool = False,
                 option: str = "--out") -> Series:
    """Make ``out`` ready for ``n`` runs of ``config`` (a :meth:`RunConfig.to_dict`, seed of
    the first run). ``resume`` keeps every run that finished with the same configuration but
    its seed; ``overwrite`` removes every previous run's files. Raises :class:`ConfigError`
    for a file, a folder holding files with neither, or ``resume`` of another configuration."""
    out = Path(out)
    _not_a_file(out, option)
    if overwrite and resume:
        raise ConfigError("--overwrite and --resume: expected one of them (--resume keeps the finished runs, "
                          "--overwrite removes them)")
    if not out.is_dir() or not any(out.iterdir()):
        return Series(out)
    entries = sorted(out.iterdir())
    runs = [p for p in entries if p.is_dir() and p.name.startswith(SERIES_PREFIX)]
    others = [p for p in entries if p not in runs]
    if not overwrite and not resume:
        raise ConfigError(f"{option} {str(out)!r}: already holds files ({_names(entries)}); a folder holds one series "
                          "of runs: choose a new folder, add --resume to keep the runs that finished and fly the rest, "
                          "or --overwrite to remove the previous runs' files first")
    kept: list[int] = []
    left: list[Path] = list(others)
    for run_dir in runs:
        index = run_dir.name[len(SERIES_PREFIX):]
        i = int(index) if index.isdigit() else None
        if resume and i is not None and i < n and finished(run_dir):
            _same_config(run_dir, config, i, option)
            kept.append(i)
            continue
        left += [run_dir / p.name for p in clear(run_dir)]
        if not any(run_dir.iterdir()):
            run_dir.rmdir()
    return Series(out, tuple(kept), tuple(left))


def _same_config(run_dir: Path, config: dict, i: int, option: str) -> None:
    """Refuse ``--resume`` when a kept run was flown with another configuration."""
    try:
        flown = json.loads((run_dir / "config.json").read_text())
    except (OSError, ValueError):
        raise ConfigError(f"--resume {str(run_dir)!r}: has no readable config.json; add --overwrite to fly it again") from None
    expected = dict(config, seed=config["seed"] + i)
    differ = sorted(k for k in set(flown) | set(expected) if flown.get(k) != expected.get(k))
    if differ:
        k = differ[0]
        raise ConfigError(f"--resume {str(run_dir)!r}: was flown with {k}={flown.get(k)!r}, this series has "
                          f"{k}={expected.get(k)!r}; resume with the same options, or add --overwrite")
