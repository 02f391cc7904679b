"""Parsing and checking the experiments' command-line options, once, at the edge.

Every function raises ValueError naming the option it was given (``--trials``), the bad
value and what was expected, so that ``hil experiment ...`` can print it as it is.
"""

from __future__ import annotations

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
