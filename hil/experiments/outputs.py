"""What the CAFVI experiments' report writers share: numbers formatted for tables (``n/a`` for
a missing value, never a made-up one), Markdown tables, the head of a report (title, the
command that repeats it, where it was measured), the wall-time table, and JSON without NaN."""

from __future__ import annotations

import dataclasses
import json
import math
import os
from pathlib import Path
from typing import Any, Sequence


def fmt(value: Any, spec: str = ".2f") -> str:
    """A number for a table: ``n/a`` for None/NaN."""
    if value is None:
        return "n/a"
    try:
        v = float(value)
    except (TypeError, ValueError):
        return str(value)
    return "n/a" if not math.isfinite(v) else format(v, spec)


def mean_std(mean: Any, std: Any, spec: str = ".2f") -> str:
    """``mean ± std`` for a table; the mean alone where there is no std (one trial), ``n/a``
    where there is no mean."""
    if fmt(mean) == "n/a":
        return "n/a"
    return f"{fmt(mean, spec)} ± {fmt(std, spec)}" if fmt(std) != "n/a" else fmt(mean, spec)


def markdown_table(header: Sequence[str], rows: Sequence[Sequence[Any]]) -> str:
    """A GitHub Markdown table: one line per row, cells as ``str`` gives them."""
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    lines += ["| " + " | ".join(str(c) for c in r) + " |" for r in rows]
    return "\n".join(lines)


def machine_note() -> str:
    """A line about where the numbers were measured."""
    import platform

    try:
        load = ", ".join(f"{v:.2f}" for v in os.getloadavg())
    except OSError:
        load = "n/a"
    return (f"{platform.python_implementation()} {platform.python_version()} on {platform.machine()}, "
            f"{os.cpu_count()} cores, load average {load} at the end (the machine was shared: absolute times are noisy)")


def write_json(path: Path, data: Any) -> None:
    """``data`` as indented JSON, NaN and infinities written as null (strict JSON readers take it)."""
    from hil.report import _jsonable

    Path(path).write_text(json.dumps(_jsonable(data), indent=2, allow_nan=False) + "\n")


def report_head(title: str, command: str | None) -> list[str]:
    """The first lines of an experiment's Markdown report: ``# title``, the command that
    repeats the run (when known) and where the numbers were measured."""
    lines = [f"# {title}", ""]
    if command:
        lines += [f"Command: `{command}`", ""]
    return lines + [f"Measured on {machine_note()}.", ""]


def wall_time_table(timings: dict[str, float]) -> str:
    """The Markdown table of a run's stages (``timings`` keys end in ``_s``) and their wall time."""
    return markdown_table(["stage", "s"], [[k[:-2], fmt(v, ".1f")] for k, v in timings.items()])


REUSED_NOTE = " (trials reused from earlier runs into the same DIR)"


def wall_time_line(timings: dict[str, float], reused: set[str] | frozenset = frozenset(), head: str = "wall time: ") -> str:
    """The same as one line for the terminal; a stage in ``reused`` (its trials were read, in
    part or whole, from an earlier run into the same folder) says so beside its time."""
    return head + ", ".join(f"{k[:-2]} {v:.0f} s" + (REUSED_NOTE if k[:-2] in reused else "") for k, v in timings.items())


SETTINGS_ORDER = ("out", "trials", "plants", "policies", "executor", "workers", "realtime_workers", "faults",
                  "lockstep_faults", "seed", "horizon_s", "learn_seeds", "grid_learn_seeds", "seed_trials", "states", "window",
                  "max_iterations", "eval_trials", "eval_steps", "eval_every", "keep", "params_from", "shared_theta", "fresh",
                  "progress", "command")
"""The order ``cargo.json`` and ``rendezvous.json`` list their settings in (others follow)."""


def settings_json(settings: Any, rename: dict[str, str] | None = None) -> dict:
    """A settings dataclass as the ``settings`` block of an experiment's JSON: a nested
    dataclass's fields in its place, tuples as lists, paths as strings, the keys in ``rename``
    under their output names, in :data:`SETTINGS_ORDER`."""
    out: dict[str, Any] = {}
    for f in dataclasses.fields(settings):
        value = getattr(settings, f.name)
        if dataclasses.is_dataclass(value):
            out.update(settings_json(value))
            continue
        out[(rename or {}).get(f.name, f.name)] = (list(value) if isinstance(value, tuple) else
                                                   str(value) if isinstance(value, Path) else value)
    rank = {k: i for i, k in enumerate(SETTINGS_ORDER)}
    return dict(sorted(out.items(), key=lambda kv: rank.get(kv[0], len(rank))))
