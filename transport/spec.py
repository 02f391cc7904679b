"""``key=value,...`` specs with units: the one parser behind the run options that take them
(``--fault``, ``--sensor``, ``--actuator``, ``--clock``, ``--target-cpu``).

:func:`parse_spec` splits a spec and hands each value to its key's parser; it raises
ValueError naming what the spec configures, the part and what was expected. The unit
tables and :func:`quantity` read values such as ``5ms``, ``0.5mm``, ``0.1deg``,
``10mm/sqrt(s)`` (a bare number only for 0).
"""

from __future__ import annotations

import math
import re
from typing import Callable, Mapping

_DEG = math.pi / 180.0
LENGTH = {"m": 1.0, "cm": 1e-2, "mm": 1e-3, "um": 1e-6, "µm": 1e-6}
TIME = {"s": 1.0, "ms": 1e-3, "us": 1e-6, "µs": 1e-6, "ns": 1e-9}
ANGLE = {"rad": 1.0, "mrad": 1e-3, "deg": _DEG, "°": _DEG}
FREQUENCY = {"Hz": 1.0, "kHz": 1e3}
PPM = {"ppm": 1.0}


def per(units: Mapping[str, float], suffix: str) -> dict[str, float]:
    """``units`` divided by a time: ``per(LENGTH, "/s")`` gives m/s, mm/s, ...; the
    suffixes understood are ``/s``, ``/s^2``, ``/s^3`` and ``/sqrt(s)`` (random walks)."""
    return {f"{name}{suffix}": factor for name, factor in units.items()}


_NUMBER = re.compile(r"^\s*([-+]?(?:[0-9]+\.?[0-9]*|\.[0-9]+)(?:[eE][-+]?[0-9]+)?)\s*(\S*)\s*$")


def quantity(what: str, key: str, text: str, units: Mapping[str, float] | None) -> float:
    """``text`` (e.g. ``"0.5mm"``) in SI units; ``units`` maps each accepted suffix to its
    factor (None: a plain number, ``%`` allowed). A bare number needs no unit only when
    it is 0. Raises ValueError naming ``what``, the key, the bad value and what was expected."""
    m = _NUMBER.match(text)
    if units is None:
        if m and m.group(2) in ("", "%"):
            value = float(m.group(1))
            return value / 100.0 if m.group(2) == "%" else value
        raise ValueError(f"{what}: {key}={text!r}: expected a number such as 0.01 or 1%")
    example = f"{key}=1{next(iter(units))}"
    if not m:
        raise ValueError(f"{what}: {key}={text!r}: expected a number with a unit ({', '.join(units)}), e.g. {example}")
    value, unit = float(m.group(1)), m.group(2)
    if unit == "":
        if value == 0.0:
            return 0.0
        raise ValueError(f"{what}: {key}={text!r}: give a unit ({', '.join(units)}), e.g. {key}={m.group(1)}{next(iter(units))}")
    if unit not in units:
        raise ValueError(f"{what}: {key}={text!r}: unknown unit {unit!r}: expected one of {', '.join(units)}")
    return value * units[unit]


def parse_spec(what: str, spec: str | None, parsers: Mapping[str, Callable[[str], object]]) -> dict[str, object]:
    """Split ``"key=value,..."`` and parse each value with ``parsers[key]``.

    Returns ``{key: parsed}`` in the order given. An empty string, ``none`` or ``off``
    gives ``{}``. Unknown keys, repeated keys and parts without ``=`` raise ValueError
    naming ``what``, the part and what was expected.
    """
    text = (spec or "").strip()
    if text.lower() in ("", "none", "off"):
        return {}
    out: dict[str, object] = {}
    for part in text.split(","):
        if not part.strip():
            continue
        if "=" not in part:
            raise ValueError(f"{what}: {part.strip()!r} in {spec!r}: expected key=value")
        key, _, value = (s.strip() for s in part.partition("="))
        if key not in parsers:
            raise ValueError(f"{what}: unknown key {key!r} in {spec!r}: expected one of {', '.join(parsers)}")
        if key in out:
            raise ValueError(f"{what}: key {key!r} given twice in {spec!r}")
        out[key] = parsers[key](value)
    return out


def integer(what: str, key: str, text: str, lo: int = 0) -> int:
    """``text`` as an integer >= ``lo``; ValueError naming the key otherwise."""
    try:
        value = int(text.strip())
    except ValueError:
        value = lo - 1
    if value < lo:
        raise ValueError(f"{what}: {key}={text!r}: expected an integer >= {lo}")
    return value


def check_number(what: str, name: str, value: object, lo: float = 0.0, hi: float = math.inf,
                 lo_open: bool = False) -> float:
    """``value`` as a finite float in [lo, hi] (or (lo, hi] with ``lo_open``); ValueError otherwise.
    ``hi`` may be inf, in which case inf itself is accepted (meaning "no limit")."""
    ok = not isinstance(value, bool) and isinstance(value, (int, float))
    v = float(value) if ok else math.nan  # type: ignore[arg-type]
    if ok and not math.isnan(v) and (math.isfinite(v) or (v == math.inf and hi == math.inf)):
        if (v > lo or (v == lo and not lo_open)) and v <= hi:
            return v
    bound = f"({lo:g}, {hi:g}]" if lo_open else f"[{lo:g}, {hi:g}]"
    raise ValueError(f"{what}.{name}={value!r}: expected a number in {bound}")


def fmt(value: float, unit: str) -> str:
    """A value for a spec string that parses back to exactly the same float."""
    return f"{value!r}{unit}" if value != 0.0 else "0"
