"""controller.process.judge: the per-tick decision (deadline, overrun, fallback, out-of-range) as a pure function."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from controller.process import ControllerLoopConfig, judge

LO, HI = np.array([-1.0, -1.0]), np.array([1.0, 1.0])


def cfg(**kw) -> ControllerLoopConfig:
    return ControllerLoopConfig(rate_hz=50.0, deadline_s=0.02, **kw)


def test_a_good_command_on_time_is_sent_as_the_policy_s():
    v = judge(np.array([0.5, -0.5]), "", False, True, False, 0, cfg(), LO, HI)
    assert v.action == "policy" and v.error == "" and v.fallback_left == 0
    np.testing.assert_array_equal(v.u, [0.5, -0.5])


def test_an_unusable_output_is_an_error_and_withheld_whatever_the_deadline():
    for met in (True, False):
        v = judge(None, "command has shape (3,): expected (2,)", False, met, False, 0, cfg(overrun="fallback"), LO, HI)
        assert v.u is None and v.action == "error" and "shape" in v.error and v.fallback_left == 0


def test_out_of_range_is_clamped_or_withheld_as_configured():
    u = np.array([2.0, -0.5])
    clamp = judge(u, "", True, True, False, 0, cfg(out_of_range="clamp"), LO, HI)
    np.testing.assert_array_equal(clamp.u, [1.0, -0.5])
    assert clamp.action == "policy" and "clamped" in clamp.error
    withhold = judge(u, "", True, True, False, 0, cfg(out_of_range="withhold"), LO, HI)
    assert withhold.u is None and withhold.action == "error" and "withheld" in withhold.error


@pytest.mark.parametrize("overrun, action, sent, left", [("late", "late", True, 0), ("skip", "skip", False, 0),
                                                          ("fallback", "late", True, 7)])
def test_a_missed_deadline_follows_the_overrun_policy(overrun, action, sent, left):
    v = judge(np.array([0.1, 0.2]), "", False, False, False, 0, cfg(overrun=overrun, fallback_ticks=7), LO, HI)
    assert v.action == action and (v.u is not None) == sent and v.fallback_left == left


def test_fallback_ticks_count_down_and_a_late_fallback_does_not_restart_them():
    c = cfg(overrun="fallback", fallback_ticks=3)
    v = judge(np.array([0.0, 0.0]), "", False, True, True, 3, c, LO, HI)
    assert v.action == "fallback" and v.fallback_left == 2
    late = judge(np.array([0.0, 0.0]), "", False, False, True, 1, c, LO, HI)
    assert late.action == "late" and late.fallback_left == 0  # the fallback itself was late: no new fallback period


@settings(max_examples=150, deadline=None)
@given(st.floats(-3, 3), st.floats(-3, 3), st.booleans(), st.booleans(), st.integers(0, 5),
       st.sampled_from(["late", "skip", "fallback"]), st.sampled_from(["clamp", "withhold"]))
def test_what_is_sent_is_always_within_the_bounds(a, b, met, used_fallback, left, overrun, out_of_range):
    assume(left > 0 or not used_fallback)  # the loop runs the fallback only while ticks are left
    u = np.array([a, b])
    oor = bool(np.any(u < LO) or np.any(u > HI))
    c = cfg(overrun=overrun, out_of_range=out_of_range)
    v = judge(u, "", oor, met, used_fallback, left, c, LO, HI)
    if v.u is not None:
        assert np.all(v.u >= LO) and np.all(v.u <= HI)
    withheld = oor and out_of_range == "withhold"
    expected_action = ("error" if withheld else "skip" if not met and overrun == "skip" else "late" if not met
                       else "fallback" if used_fallback else "policy")
    assert v.action == expected_action
    # a fallback tick uses one of its ticks; a late policy tick under overrun=fallback starts a new period
    restarts = expected_action == "late" and overrun == "fallback" and not used_fallback
    assert v.fallback_left == (c.fallback_ticks if restarts else left - used_fallback)
