"""What the CAFVI experiments' report writers share: the policies' names as the paper prints
them, numbers formatted for tables (``n/a`` for a missing value, never a made-up one),
Markdown tables, the line saying where the numbers were measured, and JSON without NaN."""

from __future__ import annotations

import json
import math
import os
from pathlib import Path
from typing import Any, Sequence

LABEL = {
    "discrete": "Discrete",
    "hoot": "HOOT",
    "manhattan": "Manhattan",
    "axial-sum": "Axial Sum",
    "convex-sum": "Convex Sum",
}
"""The CAFVI policies by their names in the paper's tables."""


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
