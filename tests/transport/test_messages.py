"""State and Command: valid fields are stored as given, each bad field is named with its
value and what was expected, and the trusted constructors build equal messages."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from transport.messages import (MAX_VECTOR, T_MAX, UINT32_MAX, Command, MessageError, State, trusted_command,
                                trusted_state)

u32 = st.integers(0, UINT32_MAX)
t64 = st.integers(0, T_MAX)
finite = st.floats(allow_nan=False, allow_infinity=False)
vectors = st.lists(finite, max_size=MAX_VECTOR)


@settings(max_examples=100, deadline=None)
@given(seq=u32, t=t64, t_sim=t64, x=vectors, failsafe=st.booleans())
def test_a_valid_state_keeps_its_fields_and_equals_the_trusted_one(seq, t, t_sim, x, failsafe):
    msg = State(seq=seq, t_mono_ns=t, t_sim_ns=t_sim, x=x, failsafe=failsafe)
    assert (msg.seq, msg.t_mono_ns, msg.t_sim_ns, msg.x, msg.failsafe) == (seq, t, t_sim, tuple(x), failsafe)
    assert msg == trusted_state(seq, t, t_sim, tuple(x), failsafe)


@settings(max_examples=100, deadline=None)
@given(seq=u32, t=t64, state_seq=u32, u=vectors)
def test_a_valid_command_keeps_its_fields_and_equals_the_trusted_one(seq, t, state_seq, u):
    msg = Command(seq=seq, t_mono_ns=t, state_seq=state_seq, u=u)
    assert (msg.seq, msg.t_mono_ns, msg.state_seq, msg.u) == (seq, t, state_seq, tuple(u))
    assert msg == trusted_command(seq, t, state_seq, tuple(u))


def test_integer_fields_accept_numpy_integers_and_store_plain_ints():
    msg = State(seq=np.uint32(7), t_mono_ns=np.int64(5), t_sim_ns=np.int64(0), x=())
    assert (msg.seq, msg.t_mono_ns, msg.t_sim_ns) == (7, 5, 0) and all(type(v) is int for v in (msg.seq, msg.t_mono_ns))
    assert Command(seq=0, t_mono_ns=0, state_seq=np.int32(3), u=()).state_seq == 3
    with pytest.raises(MessageError, match=r"seq=np.True_|seq=True"):
        State(seq=np.bool_(True), t_mono_ns=0, t_sim_ns=0, x=())


def test_vectors_accept_numpy_arrays_and_huge_finite_values():
    # the finiteness check sums the vector first; a sum that overflows must not reject finite values
    msg = State(seq=0, t_mono_ns=0, t_sim_ns=0, x=np.array([1e308, 1e308, -1e308]))
    assert msg.x == (1e308, 1e308, -1e308) and all(type(v) is float for v in msg.x)
    assert Command(seq=0, t_mono_ns=0, state_seq=0, u=()).u == ()  # the explicit "withheld" answer


GOOD_STATE = dict(seq=1, t_mono_ns=2, t_sim_ns=3, x=(0.0, 1.0), failsafe=False)
GOOD_COMMAND = dict(seq=1, t_mono_ns=2, state_seq=3, u=(0.5,))


@pytest.mark.parametrize("cls, good, field, value, message", [
    (State, GOOD_STATE, "seq", -1, "seq=-1: expected an integer in [0, 4294967295]"),
    (State, GOOD_STATE, "seq", UINT32_MAX + 1, "seq=4294967296: expected an integer in [0, 4294967295]"),
    (State, GOOD_STATE, "seq", True, "seq=True: expected an integer"),
    (State, GOOD_STATE, "seq", 1.0, "seq=1.0: expected an integer"),
    (State, GOOD_STATE, "t_mono_ns", -5, "t_mono_ns=-5: expected an integer in [0, 9223372036854775807]"),
    (State, GOOD_STATE, "t_sim_ns", "3", "t_sim_ns='3': expected an integer"),
    (State, GOOD_STATE, "x", (0.0, math.nan), "x[1]=nan: expected a finite float"),
    (State, GOOD_STATE, "x", (math.inf,), "x[0]=inf: expected a finite float"),
    (State, GOOD_STATE, "x", ("a",), "x=('a',): expected a sequence of floats"),
    (State, GOOD_STATE, "x", 3.0, "x=3.0: expected a sequence of floats"),
    (State, GOOD_STATE, "x", (0.0,) * (MAX_VECTOR + 1), f"x has {MAX_VECTOR + 1} entries: expected at most {MAX_VECTOR}"),
    (State, GOOD_STATE, "failsafe", 1, "failsafe=1: expected a bool"),
    (Command, GOOD_COMMAND, "state_seq", -1, "state_seq=-1: expected an integer in [0, 4294967295]"),
    (Command, GOOD_COMMAND, "u", (1.0, -math.inf), "u[1]=-inf: expected a finite float"),
    (Command, GOOD_COMMAND, "u", None, "u=None: expected a sequence of floats"),
])
def test_each_bad_field_is_named_with_its_value_and_what_was_expected(cls, good, field, value, message):
    with pytest.raises(MessageError) as err:
        cls(**{**good, field: value})
    assert message in str(err.value)
    assert isinstance(err.value, ValueError)  # callers may catch ValueError


def test_the_first_bad_field_in_declaration_order_is_the_one_named():
    with pytest.raises(MessageError, match=r"^seq="):
        State(seq=-1, t_mono_ns=-1, t_sim_ns=0, x=(math.nan,))
    with pytest.raises(MessageError, match=r"^t_mono_ns="):
        Command(seq=0, t_mono_ns=-1, state_seq=-1, u=(math.nan,))


def test_messages_are_frozen():
    msg = State(**GOOD_STATE)
    with pytest.raises(dataclasses.FrozenInstanceError):
        msg.seq = 5  # type: ignore[misc]
