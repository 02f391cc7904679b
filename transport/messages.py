"""The one message schema both links carry.

Every message has a per-sender sequence number (``seq``, uint32, starting at 0 and
incremented by one per message sent), the sender's monotonic timestamp
(``t_mono_ns``, ``time.monotonic_ns()`` at send; CLOCK_MONOTONIC is shared by all
processes on one Linux host) and a payload. Sequence numbers make loss,
duplication and reordering visible at the receiver.

Validation happens once, here, at construction: a bad field raises
:class:`MessageError` naming the field, the bad value and what was expected.
Decoders that have checked the fields themselves build messages with
:func:`trusted_state` / :func:`trusted_command` instead.
"""

from __future__ import annotations

import operator
from collections.abc import Iterable
from dataclasses import dataclass, fields
from math import isfinite

UINT32_MAX = 2**32 - 1
T_MAX = 2**63 - 1  # timestamps: non-negative int64 nanoseconds
MAX_VECTOR = 32  # longest state or command vector a message may carry


class MessageError(ValueError):
    """A message field or an encoded payload is malformed."""


class DecodeError(MessageError):
    """An encoded payload or frame is malformed; ``reason`` is a short key for counting.

    Receivers count rejections by ``reason`` (``truncated``, ``bad_crc``, ``unknown_id``...)
    so a run's statistics say *what* went wrong, not just how often.
    """

    def __init__(self, reason: str, detail: str) -> None:
        super().__init__(f"{reason}: {detail}")
        self.reason = reason


def _check_uint(name: str, value: object, hi: int) -> int:
    """``value`` as a plain int in [0, hi]: ints and integer types such as numpy's
    (anything with ``__index__``) pass, bools and floats do not."""
    if type(value) is int and 0 <= value <= hi:  # the common case, checked first: messages are built per tick
        return value
    try:
        as_int = None if isinstance(value, bool) else operator.index(value)  # numpy's bool has no __index__
    except TypeError:
        as_int = None
    if as_int is None or not 0 <= as_int <= hi:
        raise MessageError(f"{name}={value!r}: expected an integer in [0, {hi}]")
    return as_int


def _check_vector(name: str, values: object) -> tuple[float, ...]:
    try:
        vec = tuple(map(float, values))  # type: ignore[arg-type]
    except (TypeError, ValueError) as exc:
        raise MessageError(f"{name}={values!r}: expected a sequence of floats ({exc})") from None
    # A float sum is finite only if every term is (inf and nan propagate), so one C-level
    # sum replaces ten isfinite calls; a long vector or a sum that overflowed looks closer.
    if len(vec) > MAX_VECTOR or not isfinite(sum(vec)):
        _check_finite_vector(name, vec)
    return vec


def _check_finite_vector(name: str, vec: tuple[float, ...]) -> None:
    if len(vec) > MAX_VECTOR:
        raise MessageError(f"{name} has {len(vec)} entries: expected at most {MAX_VECTOR}")
    if not all(map(isfinite, vec)):
        bad = next(i for i, v in enumerate(vec) if not isfinite(v))
        raise MessageError(f"{name}[{bad}]={vec[bad]!r}: expected a finite float")


# State and Command write their own __init__ (init=False) instead of the generated
# __init__ + __post_init__: a message is built on every tick at both ends of a link, and
# the generated one stores each field through object.__setattr__ (frozen) and checks it
# through a further call. Here each field is checked inline, in declaration order (so
# the first bad field is the one named, as before), with the general checks called only
# for what the fast test does not pass, and stored through its slot's descriptor
# (written out at each use: a helper call costs as much as two stores).


@dataclass(frozen=True, slots=True, init=False)
class State:
    """Plant -> controller: the observed state at one control tick.

    seq:        plant's sequence number (uint32), one per control period.
    t_mono_ns:  plant's ``time.monotonic_ns()`` when the message was sent.
    t_sim_ns:   simulated time of the observation, ns since reset.
    x:          the observation vector, in the world's ``obs_names`` order and units.
    failsafe:   True when the plant is applying its failsafe input at this tick.
    """

    seq: int
    t_mono_ns: int
    t_sim_ns: int
    x: tuple[float, ...]
    failsafe: bool = False

    def __init__(self, seq: int, t_mono_ns: int, t_sim_ns: int, x: Iterable[float], failsafe: bool = False) -> None:
        if not (type(seq) is int and 0 <= seq <= UINT32_MAX):
            seq = _check_uint("seq", seq, UINT32_MAX)
        if not (type(t_mono_ns) is int and 0 <= t_mono_ns <= T_MAX):
            t_mono_ns = _check_uint("t_mono_ns", t_mono_ns, T_MAX)
        if not (type(t_sim_ns) is int and 0 <= t_sim_ns <= T_MAX):
            t_sim_ns = _check_uint("t_sim_ns", t_sim_ns, T_MAX)
        x = _check_vector("x", x)
        if type(failsafe) is not bool:  # bool cannot be subclassed: the same test as isinstance
            raise MessageError(f"failsafe={failsafe!r}: expected a bool")
        set_seq, set_t_mono, set_t_sim, set_x, set_failsafe = _STATE_SLOTS
        set_seq(self, seq)
        set_t_mono(self, t_mono_ns)
        set_t_sim(self, t_sim_ns)
        set_x(self, x)
        set_failsafe(self, failsafe)


@dataclass(frozen=True, slots=True, init=False)
class Command:
    """Controller -> plant: the input computed for one state.

    seq:        controller's sequence number (uint32), one per command sent.
    t_mono_ns:  controller's ``time.monotonic_ns()`` when the message was sent.
    state_seq:  the ``State.seq`` this command answers (lockstep pairs on it).
    u:          the input vector, in the world's ``cmd_names`` order and units.
    """

    seq: int
    t_mono_ns: int
    state_seq: int
    u: tuple[float, ...]

    def __init__(self, seq: int, t_mono_ns: int, state_seq: int, u: Iterable[float]) -> None:
        if not (type(seq) is int and 0 <= seq <= UINT32_MAX):
            seq = _check_uint("seq", seq, UINT32_MAX)
        if not (type(t_mono_ns) is int and 0 <= t_mono_ns <= T_MAX):
            t_mono_ns = _check_uint("t_mono_ns", t_mono_ns, T_MAX)
        if not (type(state_seq) is int and 0 <= state_seq <= UINT32_MAX):
            state_seq = _check_uint("state_seq", state_seq, UINT32_MAX)
        u = _check_vector("u", u)
        set_seq, set_t_mono, set_state_seq, set_u = _COMMAND_SLOTS
        set_seq(self, seq)
        set_t_mono(self, t_mono_ns)
        set_state_seq(self, state_seq)
        set_u(self, u)


def _slot_setters(cls: type) -> tuple:
    """Each field's slot ``__set__``, in field order: stores that bypass the frozen ``__setattr__``."""
    return tuple(cls.__dict__[f.name].__set__ for f in fields(cls))


_STATE_SLOTS = _slot_setters(State)
_COMMAND_SLOTS = _slot_setters(Command)


Message = State | Command

_new = object.__new__


def trusted_state(seq: int, t_mono_ns: int, t_sim_ns: int, x: tuple[float, ...], failsafe: bool) -> State:
    """A State from fields a decoder has already validated (skips the checks in ``__init__``).

    For codecs only: every field must already hold what ``State`` would accept (``x`` a
    tuple of finite floats). Saves about half the cost of decoding a message.
    """
    msg = _new(State)
    set_seq, set_t_mono, set_t_sim, set_x, set_failsafe = _STATE_SLOTS
    set_seq(msg, seq)
    set_t_mono(msg, t_mono_ns)
    set_t_sim(msg, t_sim_ns)
    set_x(msg, x)
    set_failsafe(msg, failsafe)
    return msg


def trusted_command(seq: int, t_mono_ns: int, state_seq: int, u: tuple[float, ...]) -> Command:
    """A Command from fields a decoder has already validated (see :func:`trusted_state`)."""
    msg = _new(Command)
    set_seq, set_t_mono, set_state_seq, set_u = _COMMAND_SLOTS
    set_seq(msg, seq)
    set_t_mono(msg, t_mono_ns)
    set_state_seq(msg, state_seq)
    set_u(msg, u)
    return msg
