"""Parsing and checking the experiments' command-line options, once, at the edge.

Every function raises ValueError naming the option it was given (``--trials``), the bad
value and what was expected, so that ``hil experiment ...`` can print it as it is.
"""

from __future__ import annotations

import math
import sys
from typing import Any, Sequence

import numpy as np


def parse_list(name: str, text: str, allowed: Sequence[str]) -> tuple[str, ...]:
    """``"a,b"`` -> ``("a", "b")``, each checked against ``allowed``; raises ValueError naming ``name``."""
    items = tuple(s.strip() for s in str(text).split(",") if s.strip())
    if not items:
        raise ValueError(f"{name}={text!r}: expected a comma-separated list of {', '.join(allowed)}")
    bad = [s for s in items if s not in allowed]
    if bad:
        raise ValueError(f"{name}={text!r}: {bad[0]!r} is not one of {', '.join(allowed)}")
    if len(set(items)) != len(items):
        raise ValueError(f"{name}={text!r}: lists an entry twice")
    return items


def parse_seeds(name: str, text: str) -> tuple[int, ...]:
    """``"0,1,2"`` or ``"0-3"`` (inclusive) -> seeds; raises ValueError naming ``name``."""
    seeds: list[int] = []
    try:
        for part in str(text).split(","):
            part = part.strip()
            if not part:
                continue
            if "-" in part[1:]:
                a, b = part.split("-", 1)
                lo, hi = int(a), int(b)
                if hi < lo:
                    raise ValueError
                seeds.extend(range(lo, hi + 1))
            else:
                seeds.append(int(part))
    except ValueError:
        raise ValueError(f"{name}={text!r}: expected seeds like '0,1,2' or '0-3'") from None
    if not seeds or any(s < 0 for s in seeds) or len(set(seeds)) != len(seeds):
        raise ValueError(f"{name}={text!r}: expected distinct non-negative seeds like '0,1,2' or '0-3'")
    return tuple(seeds)


def positive_int(name: str, value: Any) -> int:
    """``value`` as an int, if it is an integer >= 1 (a bool is not); raises ValueError naming ``name``."""
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
        raise ValueError(f"{name}={value!r}: expected an integer >= 1")
    return int(value)


def non_negative_int(name: str, value: Any) -> int:
    """``value`` as an int, if it is an integer >= 0 (a bool is not); raises ValueError naming ``name``."""
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 0:
        raise ValueError(f"{name}={value!r}: expected an integer >= 0")
    return int(value)


def positive_duration(name: str, value: Any) -> float:
    """``value`` as seconds, if it is a finite number > 0; raises ValueError naming ``name``."""
    if isinstance(value, bool) or not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
        raise ValueError(f"{name}={value!r}: expected a duration > 0 s")
    return float(value)


def subset(name: str, values: Sequence[str], allowed: Sequence[str]) -> tuple[str, ...]:
    """``values`` as a tuple, if each is one of ``allowed`` and none repeats; raises ValueError naming ``name``."""
    values = tuple(values)
    bad = [v for v in values if v not in allowed]
    if bad or len(set(values)) != len(values):
        raise ValueError(f"{name}={','.join(values)!r}: expected distinct entries from {', '.join(allowed)}")
    return values


def check_faults(name: str, text: str) -> str:
    """``text`` if the transport's fault parser takes it ("" is no faults); raises ValueError naming ``name``."""
    from transport.faults import parse_faults

    if text:
        try:
            parse_faults(text, seed=0)
        except ValueError as exc:
            raise ValueError(f"{name}={text!r}: {exc}") from None
    return text


def command_line(experiment: str) -> str | None:
    """The ``hil experiment EXPERIMENT ...`` command this process was started with, for the
    report (None when it was started otherwise, e.g. from a test)."""
    if sys.argv[1:3] != ["experiment", experiment]:
        return None
    return f"hil experiment {experiment} " + " ".join(sys.argv[3:])
