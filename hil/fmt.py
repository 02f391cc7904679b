"""Figures for people: significant digits and SI prefixes, never a rounded zero.

Fixed decimals read badly at either end of a scale: ``f"{0.000031:.4f} J"`` prints
``0.0000 J`` (a figure that was measured, shown as nothing) and ``f"{0.4:.0f}x"`` prints
``0x``. The terminal lines and the reports print such figures through these two
functions instead:

- :func:`sig`: a number to ``digits`` significant digits (``0.412``, ``3.40e-05``);
- :func:`si`: a quantity with an SI prefix on its unit (``12.3 mJ``, ``450 µs``,
  ``1.20 kHz``), the mantissa to ``digits`` significant digits.

What holds for every finite input (``tests/hil/test_fmt.py`` checks it with hypothesis):
the text is ``0`` only for an exact zero; it parses back (prefix applied) to the value
within half a unit in its last significant digit; its sign is the value's. ``None`` and
NaN read ``n/a``, without a unit (a figure that is not there); infinities read ``inf`` / ``-inf``.
"""

from __future__ import annotations

import math

__all__ = ["PREFIXES", "si", "sig"]

PREFIXES = {-15: "f", -12: "p", -9: "n", -6: "µ", -3: "m", 0: "", 3: "k", 6: "M", 9: "G", 12: "T"}
"""Exponent -> SI prefix, the ones a figure here can need."""

_FIXED_BELOW = 1e9
"""Magnitudes in [1e-3, this) print in fixed notation; others in scientific notation."""


def _number(value) -> float | None:
    """``value`` as a float, or None for None / NaN (a figure that is not there)."""
    if value is None:
        return None
    v = float(value)
    return None if math.isnan(v) else v


def _round(v: float, digits: int) -> float:
    """``v`` rounded to ``digits`` significant digits (the decimal rounding ``format`` does)."""
    return float(f"{v:.{digits - 1}e}")


def sig(value, digits: int = 3) -> str:
    """``value`` to ``digits`` significant digits: fixed notation for magnitudes from 0.001
    up to 1e9 (``0.00412``, ``41.2``; whole numbers in full: ``41234``), scientific outside it (``3.40e-05``);
    ``0`` only for an exact zero; ``n/a`` for None or NaN, ``inf`` / ``-inf`` for infinities."""
    if digits < 1:
        raise ValueError(f"digits={digits!r}: expected at least 1 significant digit")
    v = _number(value)
    if v is None:
        return "n/a"
    if math.isinf(v):
        return "inf" if v > 0 else "-inf"
    if v == 0:
        return "0"
    r = _round(v, digits)
    if not 1e-3 <= abs(r) < _FIXED_BELOW:
        return f"{v:.{digits - 1}e}"
    exponent = math.floor(math.log10(abs(r)))
    if exponent >= digits - 1:  # a whole number: in full (41234, not 41200)
        return f"{v:.0f}"
    return f"{r:.{digits - 1 - exponent}f}"


def si(value, unit: str, digits: int = 3, *, largest: int = 12) -> str:
    """``value`` (in ``unit``) with the SI prefix that puts its mantissa in [1, 1000), to
    ``digits`` significant digits: ``si(0.0123, "J") == "12.3 mJ"``, ``si(4.5e-4, "s") ==
    "450 µs"``. ``largest`` caps the prefix's exponent (``largest=0`` for seconds: 1234 s,
    not 1.23 ks); past the prefixes there are, the number is :func:`sig`'s (scientific).
    ``0 J`` only for an exact zero; ``n/a`` (no unit) for None or NaN."""
    v = _number(value)
    if v is None:
        return "n/a"
    if math.isinf(v) or v == 0:
        return f"{sig(v, digits)} {unit}"
    r = _round(v, digits)
    exponent = min(3 * math.floor(math.log10(abs(r)) / 3), largest)
    if exponent < min(PREFIXES):
        return f"{sig(v, digits)} {unit}"
    mantissa = v / 10.0**exponent
    if abs(_round(mantissa, digits)) >= 1000 and abs(mantissa) < _FIXED_BELOW:  # capped by ``largest``: in full
        decimals = max(0, digits - 1 - math.floor(math.log10(abs(mantissa))))
        return f"{mantissa:.{decimals}f} {PREFIXES[exponent]}{unit}"
    return f"{sig(mantissa, digits)} {PREFIXES[exponent]}{unit}"
