"""hil.fmt: significant digits and SI prefixes, never a rounded zero (properties with hypothesis)."""

from __future__ import annotations

import math
import re

import pytest
from hypothesis import given
from hypothesis import strategies as st

from hil.fmt import PREFIXES, si, sig

FINITE = st.floats(allow_nan=False, allow_infinity=False, min_value=-1e30, max_value=1e30)
DIGITS = st.integers(min_value=1, max_value=6)
SCALE = {p: 10.0**e for e, p in PREFIXES.items() if p}


def parse(text: str, unit: str = "") -> float:
    """The value a reader takes from ``text`` (prefix applied)."""
    number, _, rest = text.partition(" ")
    if unit:
        assert rest.endswith(unit), text
        prefix = rest[: len(rest) - len(unit)]
        assert prefix == "" or prefix in SCALE, text
        return float(number) * SCALE.get(prefix, 1.0)
    assert rest == "", text
    return float(number)


def within_last_digit(shown: float, value: float, digits: int) -> bool:
    """``shown`` is ``value`` rounded to at least ``digits`` significant digits."""
    unit = 10.0 ** (math.floor(math.log10(abs(shown))) - digits + 1)
    return abs(shown - value) <= 0.5 * unit * (1 + 1e-9) + 1e-12 * abs(value)


@given(FINITE, DIGITS)
def test_sig_is_never_a_rounded_zero_and_reads_back_as_the_value(value, digits):
    text = sig(value, digits)
    assert (text == "0") == (value == 0)
    if value:
        shown = parse(text)
        assert shown != 0 and math.copysign(1, shown) == math.copysign(1, value)
        assert within_last_digit(shown, value, digits), (value, text)


@given(FINITE, DIGITS, st.sampled_from(["J", "s", "Hz", "m"]))
def test_si_is_never_a_rounded_zero_and_reads_back_as_the_value(value, digits, unit):
    text = si(value, unit, digits)
    assert (text == f"0 {unit}") == (value == 0)
    if value:
        shown = parse(text, unit)
        assert shown != 0 and math.copysign(1, shown) == math.copysign(1, value)
        assert within_last_digit(shown, value, digits), (value, text)
        mantissa = float(text.partition(" ")[0])
        if 1e-15 <= abs(value) < 1e15:  # a prefix exists: the mantissa is in [1, 1000)
            assert 1 <= abs(mantissa) < 1000, text


@given(st.floats(min_value=1e-9, max_value=1e8), DIGITS)
def test_seconds_are_never_scaled_up_to_kiloseconds(value, digits):
    text = si(value, "s", digits, largest=0)
    assert re.fullmatch(r"[0-9.e+-]+ [pnµm]?s", text), text
    assert within_last_digit(parse(text, "s"), value, digits)


def test_the_figures_the_issue_names():
    assert si(0.0000312, "J") == "31.2 µJ" and si(0.0123, "J") == "12.3 mJ" and si(0.00310, "J") == "3.10 mJ"
    assert sig(0.4) == "0.400" and sig(1234.5) == "1234" and sig(3.4e-5, 2) == "3.4e-05" and sig(12.3456) == "12.3"
    assert si(4.5e-4, "s") == "450 µs" and si(999.96e-6, "s") == "1.00 ms" and si(1200.0, "Hz") == "1.20 kHz"
    assert si(1234.5, "s", largest=0) == "1234 s" and si(1e-20, "J") == "1.00e-20 J"


def test_missing_and_infinite_figures_read_as_such():
    assert sig(None) == sig(float("nan")) == si(None, "J") == si(float("nan"), "J") == "n/a"
    assert sig(float("inf")) == "inf" and sig(-math.inf) == "-inf" and si(math.inf, "s") == "inf s"
    with pytest.raises(ValueError, match="digits=0"):
        sig(1.0, 0)
